"""`sim_node`: the simulated cell behind the topics and services a real cell would offer.

Publishes ``joint_states`` (both arms, prefixed names), ``camera/image_raw`` (rgb8) and
``camera/camera_info`` (same stamp, frame ``camera_optical_frame``) on each ``camera/trigger``,
and ``suction/state``; parameter ``exposure_scale`` multiplies the camera's auto exposure
(what capture_node's exposure bracket sets through the parameter service); executes
``carry_arm/joint_trajectory`` and ``welding_arm/joint_trajectory`` (the arms follow them
exactly); services ``projector/enable``, ``suction/enable`` (SetBool), ``sim/reset``
(Trigger: the scene of parameter ``scene_seed``, which then counts up) and
``sim/get_truth`` (Trigger: the target's pose now, JSON).
``sim/ground_truth`` (std_msgs/String, JSON) carries, per trigger, the frame's stamp, the
target's truth and the operator's polygon, for the orchestrator and tests. The polygon goes
out on ``sim/operator_roi`` (PolygonStamped, pixels) at each ``sim/reset`` (the scene's view)
and with each trigger's stamp.
"""
from dataclasses import dataclass
import json
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import Point32, PolygonStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool, Header, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from workpiece_grasp.conversions import numpy_to_camera_info, numpy_to_image
from workpiece_grasp.nodes.common import RELIABLE_QOS, declare, run_node

from .dataset import operator_polygon
from .scene import SimCell
from .suction import SuctionCup

__all__ = ['SimNode', 'TrajectoryError', 'validate_trajectory', 'main']


class TrajectoryError(ValueError):
    """A joint trajectory the arm must not execute; the text says why."""


@dataclass
class _Plan:
    """A validated trajectory: times (s, from its start) and positions (T x 6, arm order)."""

    times: np.ndarray
    positions: np.ndarray
    start: float


def validate_trajectory(names, points, arm_joints, lower, upper, q_now) -> _Plan:
    """Check a JointTrajectory's content against the arm and return it in the arm's joint
    order, starting from ``q_now``. ``points``: (time_from_start s, positions) pairs.
    Raises TrajectoryError for unknown or missing joints, no points, non-finite or
    out-of-limit positions, or times that do not increase."""
    names = list(names)
    unknown = sorted(set(names) - set(arm_joints))
    if unknown:
        raise TrajectoryError(f'unknown joint names {unknown} (this arm has {arm_joints})')
    missing = [n for n in arm_joints if n not in names]
    if missing or len(names) != len(arm_joints):
        raise TrajectoryError(f'trajectory must name each of {arm_joints} once; missing '
                              f'{missing}' if missing else 'a joint is named twice')
    if not points:
        raise TrajectoryError('trajectory has no points')
    order = [names.index(n) for n in arm_joints]
    times, rows = [], []
    for k, (t, pos) in enumerate(points):
        pos = np.asarray(pos, dtype=float)
        if pos.shape != (len(names),):
            raise TrajectoryError(f'point {k} has {pos.size} positions for {len(names)} joints')
        if not np.all(np.isfinite(pos)) or not np.isfinite(t):
            raise TrajectoryError(f'point {k} has a non-finite position or time')
        q = pos[order]
        bad = np.flatnonzero((q < lower) | (q > upper))
        if bad.size:
            j = int(bad[0])
            raise TrajectoryError(f'point {k}: {arm_joints[j]} = {q[j]:.4f} rad is outside '
                                  f'[{lower[j]:.4f}, {upper[j]:.4f}]')
        if times and t <= times[-1]:
            raise TrajectoryError(f'point {k}: time_from_start {t:.4f} s does not increase')
        if t < 0:
            raise TrajectoryError(f'point {k}: negative time_from_start')
        times.append(float(t))
        rows.append(q)
    if times[0] > 0:
        times.insert(0, 0.0)
        rows.insert(0, np.asarray(q_now, float))
    return _Plan(np.asarray(times), np.asarray(rows), 0.0)


def _interpolate(plan: _Plan, t: float) -> np.ndarray:
    return np.array([np.interp(t, plan.times, plan.positions[:, j]) for j in range(6)])


class SimNode(Node):
    """The ROS face of ``SimCell``."""

    def __init__(self):
        super().__init__('sim_node')
        seed = declare(self, 'seed', 0, 'seed of textures and of the first scene', 0,
                       2 ** 31 - 1, read_only=True)
        width = declare(self, 'width', 1280, 'image width, pixels', 64, 4096, read_only=True)
        height = declare(self, 'height', 1024, 'image height, pixels', 48, 4096,
                         read_only=True)
        planes = declare(self, 'stripe_planes', 9, 'light planes of the projector', 1, 31,
                         read_only=True)
        self.scene_seed = declare(self, 'scene_seed', seed, 'seed of the next sim/reset scene',
                                  0, 2 ** 31 - 1)
        rate = declare(self, 'joint_state_rate', 50.0, 'joint_states rate, Hz', 1.0, 500.0,
                       read_only=True)
        self.frame_id = declare(self, 'camera_frame', 'camera_optical_frame',
                                'frame_id of images and CameraInfo', read_only=True)
        self.time_scale = declare(self, 'time_scale', 1.0,
                                  'simulated seconds per wall-clock second (faster than real '
                                  'time for benchmarks)', 0.1, 10.0, read_only=True)
        declare(self, 'exposure_scale', 1.0,
                "multiplier on the camera's auto exposure for the next frames (an exposure "
                "bracket's short frame: < 1)", 0.01, 4.0)
        self.distractors = declare(self, 'distractors', -1,
                                   'distractor parts per scene (-1: random 0 to 4)', -1, 8)
        self.sim = SimCell(seed=seed, width=width, height=height, planes=planes)
        self.sim.new_scene(self.scene_seed, distractors=self._distractor_count())
        self.rng = np.random.default_rng(seed + 7)
        pressure = declare(self, 'suction_pressure', 60e3, 'vacuum pressure of the cup, Pa',
                           1e3, 95e3, read_only=True)
        compliance = declare(self, 'suction_compliance', 0.003,
                             "travel of the cup's bellows either way, m", 0.0005, 0.02,
                             read_only=True)
        self.cup = SuctionCup(self.sim, pressure=pressure, compliance=compliance)
        self.plans = {}
        self.sim_time = 0.0
        self._last_wall = time.monotonic()
        q = RELIABLE_QOS
        self.pub_joints = self.create_publisher(JointState, 'joint_states', q)
        self.pub_image = self.create_publisher(Image, 'camera/image_raw', q)
        self.pub_info = self.create_publisher(CameraInfo, 'camera/camera_info', q)
        self.pub_suction = self.create_publisher(Bool, 'suction/state', q)
        self.pub_truth = self.create_publisher(String, 'sim/ground_truth', q)
        self.pub_roi = self.create_publisher(PolygonStamped, 'sim/operator_roi', q)
        for arm in ('carry_arm', 'welding_arm'):
            self.create_subscription(JointTrajectory, f'{arm}/joint_trajectory',
                                     lambda msg, arm=arm: self._on_trajectory(arm, msg), q)
        self.create_service(Trigger, 'camera/trigger', self._on_trigger)
        self.create_service(SetBool, 'projector/enable', self._on_projector)
        self.create_service(SetBool, 'suction/enable', self._on_suction)
        self.create_service(Trigger, 'sim/reset', self._on_reset)
        self.create_service(Trigger, 'sim/get_truth', self._on_get_truth)
        self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(
            f'sim ready: {width} x {height} camera, {planes} light planes, scene seed '
            f'{self.scene_seed} ({self.sim.scene.target.part.kind} target, '
            f'{len(self.sim.scene.distractors)} distractors)')
        self.scene_seed += 1

    def _distractor_count(self):
        return None if self.distractors < 0 else self.distractors

    # --- time and motion ---------------------------------------------------------------
    def _tick(self):
        now = time.monotonic()
        # Physics follows wall time (times time_scale), at most 0.1 s of wall time per tick:
        # a long render pauses the world.
        dt = min(now - self._last_wall, 0.1) * self.time_scale
        self._last_wall = now
        steps = max(1, int(round(dt / self.sim.cell.time_step)))
        for _ in range(steps):
            self.sim_time += self.sim.cell.time_step
            for arm, plan in list(self.plans.items()):
                t = self.sim_time - plan.start
                # With its velocity, so that a held part is carried, not yanked, each step.
                dt = self.sim.cell.time_step
                q = _interpolate(plan, t)
                self.sim.cell.set_joints(arm, q, (_interpolate(plan, t + dt) - q) / dt)
                if t > plan.times[-1]:
                    del self.plans[arm]
            self.sim.cell.step()
            event = self.cup.update(self.sim_time)
            if event:
                self._log_suction(event)
        self._publish_joints()
        self.pub_suction.publish(Bool(data=self.cup.state.sealed))

    def _log_suction(self, event):
        # rclpy refuses one call site logging at two severities: one site per severity.
        if self.cup.state.sealed:
            self.get_logger().info(f'suction: {event}')
        else:
            self.get_logger().warning(f'suction: {event}')

    def _publish_joints(self):
        arms = ('carry_arm', 'welding_arm')
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = [n for arm in arms for n in self.sim.cell.joint_names(arm)]
        msg.position = [float(v) for arm in arms for v in self.sim.cell.joints(arm)]
        self.pub_joints.publish(msg)

    def _on_trajectory(self, arm, msg: JointTrajectory):
        kin = self.sim.cell.kinematics[arm]
        points = [(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9, list(p.positions))
                  for p in msg.points]
        try:
            plan = validate_trajectory(msg.joint_names, points, kin.joint_names, kin.lower,
                                       kin.upper, self.sim.cell.joints(arm))
        except TrajectoryError as exc:
            self.get_logger().error(f'{arm}/joint_trajectory rejected, arm unchanged: {exc}')
            return
        plan.start = self.sim_time
        self.plans[arm] = plan
        self.get_logger().info(f'{arm}: executing {len(plan.times)} points over '
                               f'{plan.times[-1]:.2f} s')

    # --- services ----------------------------------------------------------------------
    def _on_trigger(self, _request, response):
        t0 = time.perf_counter()
        exposure = float(self.get_parameter('exposure_scale').value)
        cap = self.sim.capture(self.rng, exposure=exposure)
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id=self.frame_id)
        self.pub_image.publish(numpy_to_image(cap.image, 'rgb8', header))
        m = self.sim.camera_model
        self.pub_info.publish(numpy_to_camera_info(m.K, m.D, m.width, m.height, header))
        truth = {'stamp': {'sec': header.stamp.sec, 'nanosec': header.stamp.nanosec},
                 'scene_seed': int(self.sim.scene.seed), 'target': self.sim.target_truth(),
                 'projector_on': cap.projector_on, 'exposure_scale': exposure,
                 'T_world_camera': [float(v) for v in cap.T_world_camera.ravel()]}
        poly = self._operator_polygon(cap.instance, cap.T_world_camera)
        if poly is not None:
            truth['polygon'] = poly.tolist()
            self._publish_roi(poly, header)
        self.pub_truth.publish(String(data=json.dumps(truth)))
        response.success = True
        response.message = (f'stamp {header.stamp.sec}.{header.stamp.nanosec:09d}, projector '
                            f'{"on" if cap.projector_on else "off"}, exposure {exposure:g}, '
                            f'{(time.perf_counter() - t0) * 1e3:.0f} ms')
        return response

    def _publish_roi(self, poly, header):
        roi = PolygonStamped(header=header)
        roi.polygon.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in poly]
        self.pub_roi.publish(roi)

    def _operator_polygon(self, instance, T_world_camera):
        """The polygon an operator draws once per scene and view (None: target not seen)."""
        key = (self.sim.scene.seed, tuple(np.round(T_world_camera.ravel(), 6)))
        if getattr(self, '_polygon_key', None) != key:
            target = instance == self.sim.scene.target.body
            self._polygon = operator_polygon(target, np.random.default_rng(
                self.sim.scene.seed)) if target.sum() >= 3 else None
            self._polygon_key = key
        return self._polygon

    def _on_projector(self, request, response):
        self.sim.projector_enabled = bool(request.data)
        response.success = True
        response.message = f'projector {"on" if request.data else "off"}'
        return response

    def _on_suction(self, request, response):
        (self.cup.enable if request.data else self.cup.disable)()
        response.success = True
        response.message = f'suction {"on" if request.data else "off"}: {self.cup.state.reason}'
        return response

    def _on_reset(self, _request, response):
        seed = int(self.get_parameter('scene_seed').value)
        self.distractors = int(self.get_parameter('distractors').value)
        try:
            scene = self.sim.new_scene(seed, distractors=self._distractor_count())
        except Exception as exc:  # an unreachable scene must not kill the cell
            response.success = False
            response.message = f'scene {seed} failed: {exc}'
            self.get_logger().error(response.message)
            return response
        self.plans.clear()
        self.set_parameters([rclpy.parameter.Parameter('scene_seed', value=seed + 1)])
        # Like a free-running camera, the view is exposed while the arm stands still, so that a
        # trigger only reads the sensor out.
        ideal = self.sim.prerender()
        poly = self._operator_polygon(ideal.instance, self.sim.cell.camera_pose())
        if poly is not None:
            # The operator draws it when the scene is shown, before any capture: the
            # segmentation has it when the first ambient frame comes (which capture_node
            # sends on at once, maybe ahead of the trigger's own copy of the polygon).
            self._publish_roi(poly, Header(stamp=self.get_clock().now().to_msg(),
                                           frame_id=self.frame_id))
        response.success = True
        response.message = (f'scene {seed}: {scene.target.part.kind} target '
                            f'{scene.target.part.name}, {len(scene.distractors)} distractors')
        self.get_logger().info(response.message)
        return response

    def _on_get_truth(self, _request, response):
        """The target's truth now (pose, planes, com; JSON in the message), the sim time and
        the cup's state: what the orchestrator scores a placement against."""
        state = self.cup.state
        response.success = True
        response.message = json.dumps({
            'sim_time': self.sim_time, 'target': self.sim.target_truth(),
            'suction': {'sealed': state.sealed, 'reason': state.reason,
                        'lost_at': state.lost_at, 'lost_reason': state.lost_reason}})
        return response

    def destroy_node(self):
        """Release the physics client with the node."""
        self.sim.close()
        return super().destroy_node()


def main(args=None) -> int:
    """Console script `sim_node`."""
    return run_node(SimNode, args)


if __name__ == '__main__':
    sys.exit(main())
