"""A blocking commander over the cell's ROS graph (after nav2_simple_commander): reset a scene,
capture, wait for what the pipeline derives from that capture, move the arms, switch the
vacuum. Every wait has a deadline; results carry the reason when something did not happen.

It relays the polygon the cell offers on ``sim/operator_roi`` to ``workpiece/roi`` (in a real
cell an operator or an upstream detector publishes it).
"""
from collections import OrderedDict
from dataclasses import dataclass
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import Bool, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import MarkerArray

from workpiece_grasp.nodes.common import RELIABLE_QOS

__all__ = ['CellCommander', 'capture_stamp', 'stamp_key', 'Timed']

# What the commander listens to, by topic.
TOPICS = {
    'capture/ambient': Image, 'capture/stripes': Image, 'capture/camera_pose': PoseStamped,
    'segmentation/mask': Image, 'segmentation/overlay': Image,
    'workpiece/points': PointCloud2, 'grasp/pose': PoseStamped,
    'grasp/candidates': PoseArray, 'grasp/markers': MarkerArray,
}


def stamp_key(header) -> tuple:
    """(sec, nanosec) of a header: how messages of one capture are matched."""
    return (int(header.stamp.sec), int(header.stamp.nanosec))


def capture_stamp(reply_message) -> tuple:
    """(sec, nanosec) of a capture from capture_node's reply "capture SEC.NANOSEC: ...";
    ValueError when the text is not such a reply."""
    try:
        sec, nsec = reply_message.split()[1].rstrip(':').split('.')
        return int(sec), int(nsec)
    except (IndexError, ValueError):
        raise ValueError(f'not a capture reply: {reply_message!r}') from None


@dataclass
class Timed:
    """A message and the monotonic time it arrived."""

    msg: object
    arrived: float


class CellCommander:
    """Blocking calls on the cell. Owns an rclpy context on ``domain_id``. ``topics``: the
    names of ``TOPICS`` to hold by stamp (default all of them; a benchmark that needs no
    pictures leaves the 4 MB images out)."""

    def __init__(self, domain_id: int, name='orchestrator', keep=8, topics=None):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.keep = keep
        self.by_stamp = {topic: OrderedDict() for topic in topics or TOPICS}
        for topic in self.by_stamp:
            self.node.create_subscription(TOPICS[topic], topic,
                                          lambda m, t=topic: self._store(t, m), RELIABLE_QOS)
        self.truth = OrderedDict()
        self.joints = {}
        self.suction_state = None
        self.suction_changes = []
        self.node.create_subscription(String, 'sim/ground_truth', self._on_truth, RELIABLE_QOS)
        self.node.create_subscription(JointState, 'joint_states', self._on_joints, RELIABLE_QOS)
        self.node.create_subscription(Bool, 'suction/state', self._on_suction, RELIABLE_QOS)
        self.roi_pub = self.node.create_publisher(PolygonStamped, 'workpiece/roi', RELIABLE_QOS)
        self.node.create_subscription(PolygonStamped, 'sim/operator_roi', self.roi_pub.publish,
                                      RELIABLE_QOS)
        self.traj_pub = {arm: self.node.create_publisher(JointTrajectory,
                                                         f'{arm}/joint_trajectory',
                                                         RELIABLE_QOS)
                         for arm in ('carry_arm', 'welding_arm')}
        self.clients = {
            'capture': self.node.create_client(Trigger, 'capture'),
            'reset': self.node.create_client(Trigger, 'sim/reset'),
            'suction': self.node.create_client(SetBool, 'suction/enable'),
            'truth': self.node.create_client(Trigger, 'sim/get_truth'),
        }

    # --- plumbing ----------------------------------------------------------------------
    def _store(self, topic, msg):
        box = self.by_stamp[topic]
        # A MarkerArray has no header of its own: its markers carry the stamp.
        header = msg.markers[0].header if isinstance(msg, MarkerArray) and msg.markers \
            else getattr(msg, 'header', None)
        if header is None:
            return
        box[stamp_key(header)] = Timed(msg, time.monotonic())
        while len(box) > self.keep:
            box.popitem(last=False)

    def _on_truth(self, msg):
        import json
        data = json.loads(msg.data)
        self.truth[(data['stamp']['sec'], data['stamp']['nanosec'])] = data
        while len(self.truth) > 4 * self.keep:
            self.truth.popitem(last=False)

    def _on_joints(self, msg):
        self.joints = dict(zip(msg.name, msg.position))

    def _on_suction(self, msg):
        if self.suction_state is not None and msg.data != self.suction_state:
            self.suction_changes.append((time.monotonic(), bool(msg.data)))
        self.suction_state = bool(msg.data)

    def spin(self, seconds=0.05):
        """Process callbacks for up to ``seconds``."""
        self.executor.spin_once(timeout_sec=seconds)

    def spin_until(self, done, timeout) -> bool:
        """Spin until ``done()`` or ``timeout`` seconds; returns done()."""
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def call(self, client_name, request, timeout):
        """Call a service (waiting for it); returns ``(response or None, seconds, reason)``."""
        client = self.clients[client_name]
        t0 = time.monotonic()
        if not self.spin_until(client.service_is_ready, timeout):
            return None, time.monotonic() - t0, f'service {client.srv_name} not available'
        future = client.call_async(request)
        if not self.spin_until(future.done, max(0.0, timeout - (time.monotonic() - t0))):
            return None, time.monotonic() - t0, f'{client.srv_name}: no reply in {timeout} s'
        result = future.result()
        reason = '' if result.success else result.message
        return result, time.monotonic() - t0, reason

    # --- high-level calls ----------------------------------------------------------------
    def reset(self, timeout=60.0):
        """A new scene (sim/reset); returns (ok, message)."""
        result, _, reason = self.call('reset', Trigger.Request(), timeout)
        return bool(result and result.success), (result.message if result else reason)

    def capture(self, timeout=60.0):
        """Call ``capture``; returns ``(stamp or None, seconds, reason)``. The stamp is that
        of the capture's ambient frame (parsed from the reply, confirmed by the topic)."""
        result, seconds, reason = self.call('capture', Trigger.Request(), timeout)
        if not result or not result.success:
            return None, seconds, reason or 'capture failed'
        return capture_stamp(result.message), seconds, ''

    def wait_for(self, topic, stamp, timeout) -> Timed:
        """The message on ``topic`` with ``stamp`` (waiting up to ``timeout`` s), or None."""
        box = self.by_stamp[topic]
        self.spin_until(lambda: stamp in box, timeout)
        return box.get(stamp)

    def wait_for_any(self, topics, stamp, timeout) -> bool:
        """Wait up to ``timeout`` s until a message with ``stamp`` is on any of ``topics``."""
        return self.spin_until(lambda: any(stamp in self.by_stamp[t] for t in topics), timeout)

    def wait_for_grasp(self, stamp, timeout):
        """grasp_node's answer to a capture: ``(pose, no_grasp)``. It publishes the pose when
        there is one, then its candidates, so candidates of the stamp without a pose (1 s
        later) are its "no grasp" (``(None, True)``); nothing within ``timeout`` s is
        ``(None, False)``, a lost message or a node that never answered."""
        self.wait_for_any(('grasp/pose', 'grasp/candidates'), stamp, timeout)
        pose = self.wait_for('grasp/pose', stamp, 1.0)
        return pose, pose is None and stamp in self.by_stamp['grasp/candidates']

    def truth_for(self, stamp, timeout=5.0):
        """The sim's ground truth record of a frame (the sim only), or None."""
        self.spin_until(lambda: stamp in self.truth, timeout)
        return self.truth.get(stamp)

    def move(self, arm, joint_names, times, positions, timeout=30.0, tolerance=1e-4):
        """Send a joint trajectory and wait until the arm reports its last point (having
        left it first, when the path leaves it: a path that ends where it starts, like a weld
        and back, is not done at once); returns (ok, seconds, reason)."""
        msg = JointTrajectory(joint_names=list(joint_names))
        for t, q in zip(times, positions):
            pt = JointTrajectoryPoint(positions=[float(v) for v in q])
            pt.time_from_start.sec = int(t)
            pt.time_from_start.nanosec = int(round((t - int(t)) * 1e9))
            msg.points.append(pt)
        t0 = time.monotonic()
        pub = self.traj_pub[arm]
        if not self.spin_until(lambda: pub.get_subscription_count() > 0, timeout):
            return False, 0.0, f'nobody subscribes {arm}/joint_trajectory'
        pub.publish(msg)
        goal = np.asarray(positions[-1], float)
        left = [not np.any(np.abs(np.asarray(positions, float) - goal) >= tolerance)]

        def reached():
            try:
                q = np.array([self.joints[n] for n in joint_names])
            except KeyError:
                return False
            there = bool(np.all(np.abs(q - goal) < tolerance))
            left[0] = left[0] or not there
            return there and left[0]
        ok = self.spin_until(reached, timeout)
        return ok, time.monotonic() - t0, '' if ok else f'{arm} did not reach its goal'

    def get_truth(self, timeout=10.0):
        """The sim's truth now (``sim/get_truth``, the sim only): a dict, or None."""
        import json
        result, _, _ = self.call('truth', Trigger.Request(), timeout)
        return json.loads(result.message) if result and result.success else None

    def joint_positions(self, names) -> np.ndarray:
        """Latest positions of the named joints (waits for a joint state), or None."""
        if not self.spin_until(lambda: all(n in self.joints for n in names), 10.0):
            return None
        return np.array([self.joints[n] for n in names])

    def wait_suction(self, state: bool, timeout) -> bool:
        """Wait until ``suction/state`` reports ``state``."""
        return self.spin_until(lambda: self.suction_state is state, timeout)

    def suction(self, on: bool, timeout=10.0):
        """Switch the vacuum; returns (ok, reason)."""
        result, _, reason = self.call('suction', SetBool.Request(data=on), timeout)
        return bool(result and result.success), reason

    def close(self):
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
