"""Forward and inverse kinematics of a UR5 arm with Pinocchio (SI units, radians).

The model is the UR5 URDF of example-robot-data (the same file the simulator loads), placed in
the world by ``T_world_base``. Joint names are the URDF's, optionally with a prefix (the cell
has two arms on one ``joint_states`` topic: ``carry_shoulder_pan_joint``, ...).
"""
from dataclasses import dataclass
from pathlib import Path
import site
import sys

import numpy as np
import pinocchio as pin

__all__ = ['ur5_urdf_path', 'robots_share_dir', 'ArmKinematics', 'IKError', 'IKResult',
           'UR5_JOINTS']

UR5_JOINTS = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
              'wrist_2_joint', 'wrist_3_joint')


class IKError(ValueError):
    """No joint solution reaches the target within tolerance (or within the joint limits)."""


def robots_share_dir() -> Path:
    """The ``share`` folder that holds ``example-robot-data/robots`` (pip installs it under
    ``site-packages/cmeel.prefix``; a ROS install under ``/opt/ros/...``)."""
    candidates = [Path(p) / 'cmeel.prefix' / 'share' for p in site.getsitepackages() + sys.path
                  if p]
    candidates += [Path(sys.prefix) / 'share', Path('/opt/openrobots/share')]
    for c in candidates:
        if (c / 'example-robot-data' / 'robots').is_dir():
            return c
    raise FileNotFoundError('example-robot-data not found (pip install example-robot-data)')


def ur5_urdf_path() -> Path:
    """Path of example-robot-data's ``ur5_robot.urdf``."""
    return robots_share_dir() / 'example-robot-data/robots/ur_description/urdf/ur5_robot.urdf'


@dataclass
class IKResult:
    """An IK solution: joints (6,), position error (m), rotation error (rad), iterations."""

    q: np.ndarray
    position_error: float
    rotation_error: float
    iterations: int


class ArmKinematics:
    """FK, Jacobian and damped-least-squares IK of one arm, tip frame ``tip`` (default tool0)."""

    def __init__(self, T_world_base=None, tip='tool0', prefix='', urdf_path=None,
                 T_tip_tcp=None):
        self.model = pin.buildModelFromUrdf(str(urdf_path or ur5_urdf_path()))
        self.data = self.model.createData()
        self.T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base,
                                                                              float)
        self.T_tip_tcp = np.eye(4) if T_tip_tcp is None else np.asarray(T_tip_tcp, float)
        if not self.model.existFrame(tip):
            raise ValueError(f'frame {tip!r} not in the URDF')
        self.tip_id = self.model.getFrameId(tip)
        self.prefix = prefix
        self.joint_names = [prefix + n for n in UR5_JOINTS]
        self._idx = [self.model.joints[self.model.getJointId(n)].idx_q for n in UR5_JOINTS]
        self.lower = self.model.lowerPositionLimit[self._idx].copy()
        self.upper = self.model.upperPositionLimit[self._idx].copy()

    def _full_q(self, q):
        q = np.asarray(q, dtype=float).ravel()
        if q.shape != (6,):
            raise ValueError(f'expected 6 joint positions, got shape {q.shape}')
        full = pin.neutral(self.model)
        full[self._idx] = q
        return full

    def joints_from_state(self, names, positions) -> np.ndarray:
        """Pick this arm's 6 joints (in order) out of a JointState's names and positions."""
        lookup = dict(zip(names, positions))
        missing = [n for n in self.joint_names if n not in lookup]
        if missing:
            raise ValueError(f'joint state lacks {missing}')
        return np.array([lookup[n] for n in self.joint_names], dtype=float)

    def fk(self, q) -> np.ndarray:
        """4 x 4 pose of the TCP (tip frame times ``T_tip_tcp``) in the world for joints q."""
        pin.framesForwardKinematics(self.model, self.data, self._full_q(q))
        T_base_tip = self.data.oMf[self.tip_id].homogeneous
        return self.T_world_base @ T_base_tip @ self.T_tip_tcp

    def ik(self, T_world_tcp, q_seed, tol_pos=1e-5, tol_rot=1e-5, max_iter=300,
           damping=1e-3) -> IKResult:
        """Damped least-squares IK (Levenberg-Marquardt on the SE(3) log error, in the tip's
        local frame) from ``q_seed``; joints clamped to the URDF limits. When the seed leads
        into a local minimum, it starts again from the seed with the shoulder turned towards
        the target (the usual cause). Raises IKError when the target is not reached within
        ``tol_pos`` (m) and ``tol_rot`` (rad)."""
        try:
            return self._ik(T_world_tcp, q_seed, tol_pos, tol_rot, max_iter, damping)
        except IKError as first:
            to_base = np.linalg.inv(self.T_world_base)
            target = (to_base @ np.asarray(T_world_tcp, float))[:2, 3]
            now = (to_base @ self.fk(q_seed))[:2, 3]
            q = np.asarray(q_seed, float).copy()
            # Turn the pan joint by the bearing from the tool's position to the target's.
            turn = np.arctan2(target[1], target[0]) - np.arctan2(now[1], now[0])
            q[0] += (turn + np.pi) % (2 * np.pi) - np.pi
            try:
                return self._ik(T_world_tcp, q, tol_pos, tol_rot, max_iter, damping)
            except IKError:
                raise first from None

    def _ik(self, T_world_tcp, q_seed, tol_pos, tol_rot, max_iter, damping) -> IKResult:
        target = pin.SE3(np.asarray(T_world_tcp, float))
        base = pin.SE3(self.T_world_base)
        tcp = pin.SE3(self.T_tip_tcp)
        goal_tip = base.inverse() * target * tcp.inverse()
        q = self._full_q(q_seed)
        err = np.full(6, np.inf)
        for it in range(1, max_iter + 1):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[self.tip_id]
            err = pin.log6(current.inverse() * goal_tip).vector
            if np.linalg.norm(err[:3]) < tol_pos and np.linalg.norm(err[3:]) < tol_rot:
                break
            J = pin.computeFrameJacobian(self.model, self.data, q, self.tip_id, pin.LOCAL)
            J = J[:, self._idx]
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
            q[self._idx] = np.clip(q[self._idx] + dq, self.lower, self.upper)
        pos_err, rot_err = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        if pos_err >= tol_pos or rot_err >= tol_rot:
            raise IKError(f'IK did not converge: position error {pos_err * 1e3:.3f} mm, '
                          f'rotation error {np.degrees(rot_err):.4f} deg after {it} iterations')
        qa = q[self._idx]
        # Wrap to (-pi, pi] where the limits allow, so that trajectories stay short.
        wrapped = (qa + np.pi) % (2 * np.pi) - np.pi
        ok = (wrapped >= self.lower) & (wrapped <= self.upper)
        qa = np.where(ok, wrapped, qa)
        return IKResult(qa.copy(), pos_err, rot_err, it)
