"""cloud_node in-process with one executor: a synthetic capture in, a cloud in `world` out;
and the failure cases (stamps that never match, a mask of another size, no stripes): a
warning, nothing published, the node still serving the next capture."""
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')

from test_stripes import D, GLARE, K, PLANES, render_scene  # noqa: E402

from workpiece_grasp.core.calibration import Calibration, save_calibration  # noqa: E402
from workpiece_grasp.core.geometry import make_transform, transform_points  # noqa: E402
from workpiece_grasp.nodes.common import StampCache  # noqa: E402

_TOPICS = ('capture/stripes', 'capture/ambient', 'segmentation/mask', 'capture/camera_info',
           'capture/camera_pose')
T_WORLD_CAMERA = make_transform(np.array([1.0, 0.0, 0.0, 0.0]), [0.5, 0.2, 0.45])


@pytest.fixture(scope='module')
def scene():
    return render_scene(hole=(0.02, 0.01, 0.01))


@pytest.fixture
def harness(rclpy_context, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2
    from workpiece_grasp.nodes.cloud_node import CloudNode
    from workpiece_grasp.nodes.common import RELIABLE_QOS

    path = tmp_path / 'cal.yaml'
    save_calibration(Calibration(640, 512, K, D, PLANES), path)
    node = CloudNode(context=rclpy_context, parameter_overrides=[
        Parameter('calibration_file', value=str(path)),
        Parameter('match_timeout', value=0.3)])
    warnings = []
    node._log.warn = lambda key, text: warnings.append(text)
    feeder = rclpy.create_node('cloud_feeder', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(feeder)
    clouds = []
    feeder.create_subscription(PointCloud2, 'workpiece/points', clouds.append, RELIABLE_QOS)

    class Harness:
        def __init__(self):
            self.node, self.feeder, self.clouds, self.warnings = node, feeder, clouds, warnings
            self.pubs = {}

        def publisher(self, topic, kind):
            if topic not in self.pubs:
                self.pubs[topic] = feeder.create_publisher(kind, topic, RELIABLE_QOS)

        def spin_until(self, done, seconds=20.0):
            deadline = time.monotonic() + seconds
            while not done() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            return done()

        def connected(self):
            return self.spin_until(lambda: all(p.get_subscription_count() > 0
                                               for p in self.pubs.values()))

    yield Harness()
    executor.shutdown()
    feeder.destroy_node()
    node.destroy_node()


def _capture(h, scene, sec, mask=None, stripes=None, skip=(), mask_sec=None):
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import Header
    from workpiece_grasp.conversions import (matrix_to_pose_stamped, numpy_to_camera_info,
                                             numpy_to_image)

    def header(s):
        hd = Header(frame_id='camera_optical_frame')
        hd.stamp.sec = s
        return hd
    msgs = {
        'capture/stripes': (Image, numpy_to_image(scene.stripes if stripes is None else stripes,
                                                  'rgb8', header(sec))),
        # bgr8 on purpose: the node must turn it round
        'capture/ambient': (Image, numpy_to_image(scene.ambient[..., ::-1], 'bgr8',
                                                  header(sec))),
        'segmentation/mask': (Image, numpy_to_image(scene.mask if mask is None else mask,
                                                    'mono8', header(mask_sec or sec))),
        'capture/camera_info': (CameraInfo, numpy_to_camera_info(K, D, 640, 512, header(sec))),
        'capture/camera_pose': (PoseStamped, matrix_to_pose_stamped(T_WORLD_CAMERA,
                                                                    header(sec))),
    }
    for topic, (kind, msg) in msgs.items():
        h.publisher(topic, kind)
        if topic not in skip:
            h.pubs[topic].publish(msg)


def _short_pair(h, scene, sec, skip=()):
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header
    from workpiece_grasp.conversions import numpy_to_image
    for name in ('stripes', 'ambient'):
        topic = f'capture/{name}_short'
        h.publisher(topic, Image)
        if topic not in skip:
            header = Header(frame_id='camera_optical_frame')
            header.stamp.sec = sec
            h.pubs[topic].publish(numpy_to_image(getattr(scene, name), 'rgb8', header))


@pytest.fixture(scope='module')
def bracket():
    return render_scene(seed=11, **GLARE), render_scene(seed=12, exposure=0.25, **GLARE)


def test_a_bracket_fills_the_cloud_in_and_a_lone_short_stripe_frame_waits_bounded(
        harness, bracket):
    from workpiece_grasp.conversions import cloud_to_numpy
    long_, short = bracket
    _short_pair(harness, short, 1, skip=('capture/stripes_short', 'capture/ambient_short'))
    _wait_connected(harness, long_)
    _capture(harness, long_, 41)   # no short pair: the normal exposure alone, at once
    assert harness.spin_until(lambda: len(harness.clouds) == 1)
    alone = cloud_to_numpy(harness.clouds[0])[0].shape[0]
    _short_pair(harness, short, 42)   # as capture_node sends it: before capture/stripes
    harness.spin_until(lambda: False, seconds=0.3)
    _capture(harness, long_, 42)
    assert harness.spin_until(lambda: len(harness.clouds) == 2)
    assert harness.clouds[1].header.stamp.sec == 42
    assert cloud_to_numpy(harness.clouds[1])[0].shape[0] > 1.4 * alone
    assert not harness.warnings
    # The short ambient frame never comes: bracket_timeout (1 s) later, the normal exposure.
    _short_pair(harness, short, 43, skip=('capture/ambient_short',))
    harness.spin_until(lambda: False, seconds=0.3)
    _capture(harness, long_, 43)
    assert harness.spin_until(lambda: len(harness.clouds) == 3, seconds=10)
    assert cloud_to_numpy(harness.clouds[2])[0].shape[0] == alone
    assert any('no capture/ambient_short' in w for w in harness.warnings)


def _wait_connected(h, scene):
    _capture(h, scene, 1, skip=_TOPICS)
    assert h.connected()


def test_a_capture_gives_the_cloud_in_world(harness, scene):
    from workpiece_grasp.conversions import cloud_to_numpy
    _wait_connected(harness, scene)
    _capture(harness, scene, 7)
    assert harness.spin_until(lambda: harness.clouds)
    msg = harness.clouds[0]
    assert msg.header.frame_id == 'world' and msg.header.stamp.sec == 7
    points, stripe = cloud_to_numpy(msg)
    assert points.shape[0] > 1000 and stripe is not None
    assert set(stripe.tolist()) <= set(range(9)) and len(set(stripe.tolist())) >= 7
    # The part is the plane z = 0.4 m in the camera frame.
    camera = transform_points(np.linalg.inv(T_WORLD_CAMERA), points)
    assert np.sqrt(np.mean((camera[:, 2] - 0.40) ** 2)) < 0.2e-3
    assert not harness.warnings


def test_inputs_that_never_match_are_dropped_with_a_warning(harness, scene):
    _wait_connected(harness, scene)
    _capture(harness, scene, 11, mask_sec=12)
    assert harness.spin_until(lambda: len(harness.warnings) >= 2, seconds=10)
    assert not harness.clouds
    text = ' '.join(harness.warnings)
    assert 'never all arrived' in text and 'missing mask' in text
    _capture(harness, scene, 13)   # still serving
    assert harness.spin_until(lambda: harness.clouds)


def test_a_mask_of_another_size_is_refused(harness, scene):
    _wait_connected(harness, scene)
    _capture(harness, scene, 21, mask=scene.mask[:-8])
    assert harness.spin_until(lambda: harness.warnings)
    assert 'does not match' in harness.warnings[0] and not harness.clouds
    _capture(harness, scene, 22)
    assert harness.spin_until(lambda: harness.clouds)


def test_no_stripes_publishes_nothing(harness, scene):
    _wait_connected(harness, scene)
    _capture(harness, scene, 31, stripes=scene.ambient)
    assert harness.spin_until(lambda: harness.warnings)
    assert 'no stripes' in harness.warnings[0]
    harness.spin_until(lambda: harness.clouds, seconds=0.5)
    assert not harness.clouds


def test_stamp_cache_matches_expires_and_ignores_late_duplicates():
    now = [0.0]
    cache = StampCache(('a', 'b'), timeout=1.0, size=2, clock=lambda: now[0])
    assert cache.add((1, 0), 'a', 'A1') is None
    assert cache.add((1, 0), 'b', 'B1') == {'a': 'A1', 'b': 'B1'}
    assert cache.add((1, 0), 'a', 'late') is None and cache.expire() == []
    for sec in (2, 3, 4):
        cache.add((sec, 0), 'a', 'A')
    assert cache.expire() == [((2, 0), ['b'])]       # beyond size
    now[0] = 5.0
    assert sorted(cache.expire()) == [((3, 0), ['b']), ((4, 0), ['b'])]
