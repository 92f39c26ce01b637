"""sim_node and capture_node at topic level, each in its own process."""
import json

import numpy as np
import pytest

from node_harness import call, spin_until, start_node, stop_node

TIMEOUT = 90.0  # s: process start-up and 1280 x 1024 renders on a loaded 2-core machine


@pytest.fixture
def node(rclpy_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    n = rclpy.create_node('sim_node_test', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(n)
    yield n, ex
    ex.shutdown()
    n.destroy_node()


def _latest(node, topic, msg_type):
    from workpiece_grasp.nodes.common import RELIABLE_QOS
    box = []
    node.create_subscription(msg_type, topic, box.append, RELIABLE_QOS)
    return box


def _with_stamp(messages, stamp):
    from workpiece_grasp.orchestration.commander import stamp_key
    return [m for m in messages if stamp_key(m.header) == stamp]


def _truth_of(truth, stamp):
    # The sim's truth records of a capture: its ambient frame (the capture's stamp) and the
    # stripe frame after it, in order.
    records = [json.loads(m.data) for m in truth]
    first = [i for i, r in enumerate(records)
             if (r['stamp']['sec'], r['stamp']['nanosec']) == stamp]
    return records[first[0]:first[0] + 2] if first else []


def test_trigger_gives_image_and_info_with_one_stamp(node, tmp_path):
    from geometry_msgs.msg import PolygonStamped
    from sensor_msgs.msg import CameraInfo, Image, JointState
    from std_srvs.srv import SetBool, Trigger
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from workpiece_grasp.nodes.common import RELIABLE_QOS
    n, ex = node
    proc = start_node('workpiece_grasp_sim.sim_node', '-p', 'width:=320', '-p', 'height:=256',
                      log=tmp_path / 'sim.log')
    try:
        images, infos = _latest(n, 'camera/image_raw', Image), _latest(n, 'camera/camera_info',
                                                                       CameraInfo)
        joints = _latest(n, 'joint_states', JointState)
        rois = _latest(n, 'sim/operator_roi', PolygonStamped)
        trigger = n.create_client(Trigger, 'camera/trigger')
        projector = n.create_client(SetBool, 'projector/enable')
        # sim/reset shows the operator the scene: its polygon comes before any trigger (the
        # segmentation has it when the first ambient frame arrives). Reset again (at most 3
        # times) if the first went out before the endpoints matched.
        reset = n.create_client(Trigger, 'sim/reset')
        assert spin_until(ex, lambda: n.count_publishers('sim/operator_roi'), TIMEOUT)
        for _ in range(3):
            assert call(ex, reset, Trigger.Request(), TIMEOUT).success
            if spin_until(ex, lambda: rois, 10.0):
                break
        assert rois and len(rois[-1].polygon.points) >= 3 and not images
        reply = call(ex, trigger, Trigger.Request(), TIMEOUT)
        assert reply is not None and reply.success, (tmp_path / 'sim.log').read_text()
        assert spin_until(ex, lambda: images and infos, TIMEOUT)
        img, info = images[-1], infos[-1]
        assert img.header.stamp == info.header.stamp
        assert img.header.frame_id == info.header.frame_id == 'camera_optical_frame'
        assert (img.width, img.height, img.encoding) == (320, 256, 'rgb8')
        assert info.k[0] == pytest.approx(1400.0 / 4) and info.distortion_model == 'plumb_bob'
        # Projector on: the next frame is redder where the stripes are.
        assert call(ex, projector, SetBool.Request(data=True), TIMEOUT).success
        call(ex, trigger, Trigger.Request(), TIMEOUT)
        assert spin_until(ex, lambda: len(images) >= 2, TIMEOUT)
        a = np.frombuffer(images[0].data, np.uint8).reshape(256, 320, 3).astype(float)
        b = np.frombuffer(images[1].data, np.uint8).reshape(256, 320, 3).astype(float)
        assert (b[..., 0] - a[..., 0]).max() > 40

        # Joint states: both arms, prefixed names.
        assert spin_until(ex, lambda: joints, TIMEOUT)
        names = list(joints[-1].name)
        assert 'carry_shoulder_pan_joint' in names and 'weld_wrist_3_joint' in names
        before = dict(zip(names, joints[-1].position))
        pub = n.create_publisher(JointTrajectory, 'carry_arm/joint_trajectory', RELIABLE_QOS)
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0, TIMEOUT)
        # A bad request (unknown joint) changes nothing.
        bad = JointTrajectory(joint_names=['carry_shoulder_pan_joint', 'nope'])
        bad.points = [JointTrajectoryPoint(positions=[0.1, 0.2])]
        bad.points[0].time_from_start.sec = 1
        pub.publish(bad)
        # A good one moves the pan joint by 0.2 rad within 0.5 s.
        good = JointTrajectory(joint_names=[f'carry_{j}' for j in (
            'shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
            'wrist_2_joint', 'wrist_3_joint')])
        target = [before[j] for j in good.joint_names]
        target[0] += 0.2
        good.points = [JointTrajectoryPoint(positions=target)]
        good.points[0].time_from_start.nanosec = 500_000_000
        spin_until(ex, lambda: False, 1.0)
        moved = dict(zip(joints[-1].name, joints[-1].position))
        assert moved['carry_shoulder_pan_joint'] == pytest.approx(
            before['carry_shoulder_pan_joint'], abs=1e-9)
        pub.publish(good)
        assert spin_until(ex, lambda: abs(dict(zip(joints[-1].name, joints[-1].position))[
            'carry_shoulder_pan_joint'] - target[0]) < 1e-6, TIMEOUT)
    finally:
        assert stop_node(proc) == 0


def test_capture_sequence_one_stamp_and_true_camera_pose(node, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    from workpiece_grasp.conversions import pose_to_matrix
    from workpiece_grasp.core.calibration import save_calibration
    from workpiece_grasp.orchestration.commander import capture_stamp
    from workpiece_grasp_sim.dataset import truth_calibration
    from workpiece_grasp_sim.scene import SimCell
    n, ex = node
    sim = SimCell(width=320, height=256)
    cal = tmp_path / 'cal.yaml'
    save_calibration(truth_calibration(sim), cal)
    sim.close()
    procs = [start_node('workpiece_grasp_sim.sim_node', '-p', 'width:=320', '-p',
                        'height:=256', log=tmp_path / 'sim.log'),
             start_node('workpiece_grasp.nodes.capture_node', '-p', f'calibration_file:={cal}',
                        log=tmp_path / 'capture.log')]
    try:
        got = {t: _latest(n, t, ty) for t, ty in [
            ('capture/ambient', Image), ('capture/stripes', Image),
            ('capture/camera_info', CameraInfo), ('capture/camera_pose', PoseStamped)]}
        truth = _latest(n, 'sim/ground_truth', String)
        client = n.create_client(Trigger, 'capture')
        # Publishers discovered first; a message sent before the endpoints matched is still
        # lost on a loaded machine, so the capture is called again (at most 3 times) until
        # one capture's four messages and its two frames' truth have all arrived.
        assert spin_until(ex, lambda: all(n.count_publishers(t) for t in [
            *got, 'sim/ground_truth']), TIMEOUT)
        for _ in range(3):
            reply = call(ex, client, Trigger.Request(), TIMEOUT)
            assert reply is not None and reply.success, (tmp_path / 'capture.log').read_text()
            stamp = capture_stamp(reply.message)
            if spin_until(ex, lambda: all(_with_stamp(m, stamp) for m in got.values())
                          and len(_truth_of(truth, stamp)) >= 2, 20.0):
                break
        else:
            pytest.fail('three captures, none complete: ' + (tmp_path / 'capture.log').read_text())
        assert got['capture/camera_pose'][-1].header.frame_id == 'world'
        records = _truth_of(truth, stamp)
        assert [r['projector_on'] for r in records[:2]] == [False, True]
        T_true = np.asarray(records[0]['T_world_camera']).reshape(4, 4)
        T_pub = pose_to_matrix(_with_stamp(got['capture/camera_pose'], stamp)[0].pose)
        assert np.allclose(T_pub, T_true, atol=1e-6)
    finally:
        assert [stop_node(p) for p in procs] == [0, 0]


def test_validate_trajectory_rejects_bad_requests():
    from workpiece_grasp_sim.sim_node import TrajectoryError, validate_trajectory
    joints = [f'carry_j{i}' for i in range(6)]
    lower, upper = np.full(6, -3.0), np.full(6, 3.0)
    q_now = np.zeros(6)
    target = 0.4 * np.arange(6)
    good = validate_trajectory(joints[::-1], [(0.5, list(target[::-1]))], joints, lower,
                               upper, q_now)
    assert np.allclose(good.positions[-1], target) and good.times.tolist() == [0.0, 0.5]
    cases = {
        'unknown joint names': (joints[:5] + ['x'], [(1.0, [0] * 6)]),
        'missing': (joints[:5], [(1.0, [0] * 5)]),
        'no points': (joints, []),
        'outside': (joints, [(1.0, [0, 0, 4.0, 0, 0, 0])]),
        'non-finite': (joints, [(1.0, [0, 0, float('nan'), 0, 0, 0])]),
        'does not increase': (joints, [(1.0, [0] * 6), (0.5, [0] * 6)]),
        'positions for': (joints, [(1.0, [0] * 5)]),
    }
    for text, (names, points) in cases.items():
        with pytest.raises(TrajectoryError, match=text):
            validate_trajectory(names, points, joints, lower, upper, q_now)


def test_capture_without_the_camera_fails_clearly(node, tmp_path):
    # capture_node alone: no projector or camera service. The call must fail with a message
    # naming what is missing (after image_timeout), and the node keeps running.
    from std_srvs.srv import Trigger
    n, ex = node
    proc = start_node('workpiece_grasp.nodes.capture_node', '-p', 'image_timeout:=1.0',
                      log=tmp_path / 'capture.log')
    try:
        reply = call(ex, n.create_client(Trigger, 'capture'), Trigger.Request(), TIMEOUT)
        assert reply is not None and not reply.success
        assert 'not available' in reply.message, reply.message
        assert proc.poll() is None
    finally:
        assert stop_node(proc) == 0
