"""segmentation_node at topic level: the node in a subprocess, fed by this test's publishers.

One node process serves the whole sequence: the pairing rule (an image waits for a polygon of
its stamp), every bad input (nothing published, a warning logged, the node keeps running),
and good pairs whose mask and overlay come back with the image's header.
"""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from geometry_msgs.msg import Point32, PolygonStamped  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from workpiece_grasp.conversions import image_to_numpy, numpy_to_image  # noqa: E402
from test_segmentation import plate_scene  # noqa: E402

DEADLINE = 180.0  # s per wait: start-up and numba compilation on a loaded 2-core machine


def _polygon(points, sec):
    msg = PolygonStamped()
    msg.header.stamp.sec = sec
    msg.header.frame_id = 'camera_optical_frame'
    msg.polygon.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in points]
    return msg


def _image(array, encoding, sec):
    msg = numpy_to_image(array, encoding)
    msg.header.stamp.sec = sec
    msg.header.frame_id = 'camera_optical_frame'
    return msg


def test_node_topics_pairing_and_bad_input(rclpy_context, ros_domain, tmp_path):
    img, polygon, truth = plate_scene(1)
    log_path = tmp_path / 'node.log'
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    with open(log_path, 'w') as log:
        proc = subprocess.Popen(
            [sys.executable, '-m', 'workpiece_grasp.nodes.segmentation_node', '--ros-args',
             '-p', 'max_image_pixels:=100000', '-p', 'k_steps:=3'],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    node = rclpy.create_node('segmentation_test', context=rclpy_context)
    executor = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    masks, overlays = [], []
    try:
        from workpiece_grasp.nodes.common import RELIABLE_QOS
        img_pub = node.create_publisher(Image, 'capture/ambient', RELIABLE_QOS)
        roi_pub = node.create_publisher(PolygonStamped, 'workpiece/roi', RELIABLE_QOS)
        node.create_subscription(Image, 'segmentation/mask', masks.append, RELIABLE_QOS)
        node.create_subscription(Image, 'segmentation/overlay', overlays.append, RELIABLE_QOS)

        def spin_until(cond, what):
            end = time.monotonic() + DEADLINE
            while not cond():
                assert proc.poll() is None, 'node died: ' + log_path.read_text()
                assert time.monotonic() < end, f'timed out waiting for {what}'
                executor.spin_once(timeout_sec=0.05)

        spin_until(lambda: img_pub.get_subscription_count() >= 1
                   and roi_pub.get_subscription_count() >= 1
                   and len(node.get_publishers_info_by_topic('segmentation/mask')) >= 1,
                   'discovery')
        # An image before any polygon waits; the polygon of its stamp releases it.
        img_pub.publish(_image(img, 'rgb8', 1))
        spin_until(lambda: 'image waits' in log_path.read_text(), 'the waiting image')
        roi_pub.publish(_polygon(polygon, 1))
        spin_until(lambda: len(masks) >= 1 and len(overlays) >= 1, 'the first mask')
        assert masks[0].header.stamp.sec == 1 and overlays[0].header.stamp.sec == 1
        assert masks[0].header.frame_id == 'camera_optical_frame'
        assert masks[0].encoding == 'mono8' and overlays[0].encoding == 'rgb8'
        mask = image_to_numpy(masks[0])
        assert set(np.unique(mask)) <= {0, 255}
        labelled = truth != 128
        err = np.sum((mask == 255)[labelled] != (truth == 255)[labelled]) / np.sum(truth == 255)
        assert err < 0.05
        assert image_to_numpy(overlays[0]).shape == img.shape

        # Bad input, one at a time (each waits for its warning): nothing is published.
        roi_pub.publish(_polygon([[10, 10], [40, 40]], 10))
        spin_until(lambda: 'N >= 3' in log_path.read_text(), 'too few points')
        roi_pub.publish(_polygon([[10, 10], [40, 40], [70, 70]], 11))
        spin_until(lambda: 'zero area' in log_path.read_text(), 'zero area')
        # Rejected polygons are dropped, so this image waits for the polygon of its stamp
        # whichever of the two arrives first.
        img_pub.publish(_image(img, 'rgb8', 12))
        roi_pub.publish(_polygon([[500, 500], [600, 500], [600, 600]], 12))
        spin_until(lambda: 'outside' in log_path.read_text(), 'outside')
        short = _image(img, 'rgb8', 22)
        short.data = bytes(short.data)[:-7]
        wrong_step = _image(img, 'rgb8', 23)
        wrong_step.step = wrong_step.step - 3
        bad_images = [(_image(img[:, :, 0].astype(np.uint16), 'mono16', 21),
                       'unsupported image encoding'), (short, 'data size'),
                      (wrong_step, 'step 477'),
                      (_image(np.zeros((300, 400, 3), np.uint8), 'rgb8', 24),
                       'max_image_pixels')]
        for msg, reason in bad_images:
            img_pub.publish(msg)
            spin_until(lambda: reason in log_path.read_text(), reason)
        # Then good images: bgr8 and mono8 are accepted too.
        img_pub.publish(_image(np.ascontiguousarray(img[:, :, ::-1]), 'bgr8', 30))
        roi_pub.publish(_polygon(polygon, 30))
        spin_until(lambda: len(masks) >= 2, 'the bgr8 mask')
        img_pub.publish(_image(img[:, :, 1].copy(), 'mono8', 31))
        spin_until(lambda: len(masks) >= 3 and len(overlays) >= 3, 'the mono8 mask')
        stamps = [m.header.stamp.sec for m in masks]
        assert stamps == [1, 30, 31]
        np.testing.assert_array_equal(image_to_numpy(masks[1]), mask)
        assert proc.poll() is None
    finally:
        node.destroy_node()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            rc = proc.wait(timeout=DEADLINE)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            rc = proc.wait(timeout=DEADLINE)
    assert rc == 0, log_path.read_text()
