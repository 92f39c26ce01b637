"""The simulated dual-arm cell: one PyBullet client (DIRECT mode) owning the table, the robot
bench, the welding jig, the carry arm (suction cup, camera, projector) and the welding arm.

Like PyBullet's BulletClient, one ``Cell`` owns one physics client and passes its id to every
call; nothing here uses the implicit default client.
"""
from pathlib import Path
import tempfile

import numpy as np
import pybullet as p

from workpiece_grasp.core.geometry import make_transform
from workpiece_grasp.core.kinematics import ArmKinematics, UR5_JOINTS

from .camera import CameraModel
from .robot_model import carry_tool_transforms, load_cell_config, rpy_matrix, write_arm_urdfs

__all__ = ['Cell', 'ARM_PREFIXES']

# Joint-name prefixes of the two arms on the shared joint_states topic.
ARM_PREFIXES = {'carry_arm': 'carry_', 'welding_arm': 'weld_'}


def _base_transform(base: dict) -> np.ndarray:
    return make_transform(rpy_matrix(0.0, 0.0, base.get('yaw', 0.0)), base['position'])


class Cell:
    """The cell's static world and its two arms. ``time_step`` in seconds."""

    def __init__(self, cfg=None, time_step=1.0 / 240.0):
        self.cfg = cfg or load_cell_config()
        self.client = p.connect(p.DIRECT)
        p.resetSimulation(physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(time_step, physicsClientId=self.client)
        # Bullet keeps a contact point until its bodies part by this much (default 20 mm, for
        # metre-sized bodies). A 1.5 mm sheet on the table then keeps stale points from the
        # other side of its thickness: a corner of it could sink 1.3 mm into the table and
        # rock there for good (0.35 rad/s, seeds 1050, 1110, 1186, 1193), and a cup sealing
        # on it read the table pushing the part out against the seal (a -9 N pull, 1.5 N m).
        p.setPhysicsEngineParameter(contactBreakingThreshold=0.001,
                                    physicsClientId=self.client)
        self.time_step = time_step
        self._urdf_dir = tempfile.TemporaryDirectory(prefix='workpiece_grasp_cell_')
        urdfs = write_arm_urdfs(self.cfg, Path(self._urdf_dir.name))
        self.urdf_paths = urdfs
        self.tool_frames = carry_tool_transforms(self.cfg)
        self.camera_model = CameraModel.from_config(self.cfg['carry_arm']['camera'])
        self.static_bodies = self._build_static_world()
        self.arms, self.kinematics, self._joints, self._links = {}, {}, {}, {}
        self._commanded = {}
        for arm, prefix in ARM_PREFIXES.items():
            T_base = _base_transform(self.cfg[arm]['base'])
            body = p.loadURDF(str(urdfs[arm]), basePosition=T_base[:3, 3],
                              baseOrientation=p.getQuaternionFromEuler(
                                  [0, 0, self.cfg[arm]['base'].get('yaw', 0.0)]),
                              useFixedBase=True, flags=p.URDF_USE_SELF_COLLISION,
                              physicsClientId=self.client)
            self.arms[arm] = body
            self.kinematics[arm] = ArmKinematics(T_base, prefix=prefix)
            joints, links = {}, {}
            for j in range(p.getNumJoints(body, physicsClientId=self.client)):
                info = p.getJointInfo(body, j, physicsClientId=self.client)
                links[info[12].decode()] = j
                if info[2] == p.JOINT_REVOLUTE:
                    joints[info[1].decode()] = j
            self._joints[arm] = [joints[n] for n in UR5_JOINTS]
            self._links[arm] = links
            self.set_joints(arm, self.cfg[arm]['home'])

    # --- static world -------------------------------------------------------------------
    def _box(self, half, position, rgba, specular=(0.2, 0.2, 0.2), mass=0.0):
        c = self.client
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba,
                                  specularColor=specular, physicsClientId=c)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        return p.createMultiBody(mass, col, vis, basePosition=position, physicsClientId=c)

    def _build_static_world(self) -> dict:
        w = self.cfg['world']
        t = w['table']
        table = self._box([t['size'][0] / 2, t['size'][1] / 2, t['thickness'] / 2],
                          [t['centre'][0], t['centre'][1], -t['thickness'] / 2],
                          [0.55, 0.56, 0.58, 1])
        b = w['bench']
        bench = self._box([b['size'][0] / 2, b['size'][1] / 2, 0.02],
                          [b['centre'][0], b['centre'][1], -0.02], [0.2, 0.22, 0.25, 1])
        j = w['jig']
        sx, sy, sz = j['size']
        jig = self._box([sx / 2, sy / 2, sz / 2], [j['position'][0], j['position'][1], sz / 2],
                        [0.35, 0.3, 0.25, 1])
        # Two stops just outside the jig's -x and -y edges (an L-shaped fence) frame the place.
        stop_x = self._box([0.005, sy / 2, 0.01],
                           [j['position'][0] - sx / 2 - 0.005, j['position'][1], sz + 0.01],
                           [0.6, 0.5, 0.1, 1])
        stop_y = self._box([sx / 2, 0.005, 0.01],
                           [j['position'][0], j['position'][1] - sy / 2 - 0.005, sz + 0.01],
                           [0.6, 0.5, 0.1, 1])
        return {'table': table, 'bench': bench, 'jig': jig, 'jig_stop_x': stop_x,
                'jig_stop_y': stop_y}

    # --- arms --------------------------------------------------------------------------
    def joint_names(self, arm) -> list:
        """The arm's joint names as published on joint_states (with the arm's prefix)."""
        return self.kinematics[arm].joint_names

    def set_joints(self, arm, q, velocities=None) -> None:
        """Put the arm at joint positions q (6,), rad. The arms are kinematic: like a real
        arm's servo loop they are exactly where commanded (no sag under gravity), and they
        push the parts they touch."""
        q = np.asarray(q, dtype=float)
        qd = np.zeros(6) if velocities is None else np.asarray(velocities, dtype=float)
        self._commanded[arm] = (q, qd)
        for j, value, rate in zip(self._joints[arm], q, qd):
            p.resetJointState(self.arms[arm], j, float(value), float(rate),
                              physicsClientId=self.client)

    def joints(self, arm) -> np.ndarray:
        """Current joint positions (6,), rad."""
        states = p.getJointStates(self.arms[arm], self._joints[arm], physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def link_pose(self, arm, link) -> np.ndarray:
        """World pose (4 x 4) of a link frame of an arm, as PyBullet has it."""
        state = p.getLinkState(self.arms[arm], self._links[arm][link],
                               computeForwardKinematics=True, physicsClientId=self.client)
        return make_transform(np.asarray(state[5]), state[4])

    def camera_pose(self) -> np.ndarray:
        """T_world_optical of the eye-in-hand camera, from the carry arm's joints."""
        return self.kinematics['carry_arm'].fk(self.joints('carry_arm')) \
            @ self.tool_frames['camera_optical_frame']

    def projector_pose(self) -> np.ndarray:
        """T_world_projector (the light fan's centre) from the carry arm's joints."""
        return self.kinematics['carry_arm'].fk(self.joints('carry_arm')) \
            @ self.tool_frames['projector_frame']

    def step(self, n=1) -> None:
        """Advance the physics by n time steps."""
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
            for arm, (q, qd) in self._commanded.items():  # kinematic arms stay put
                for j, value, rate in zip(self._joints[arm], q, qd):
                    p.resetJointState(self.arms[arm], j, float(value), float(rate),
                                      physicsClientId=self.client)

    def close(self) -> None:
        """Disconnect the physics client and remove the generated URDFs."""
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None
        self._urdf_dir.cleanup()
