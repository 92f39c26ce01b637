"""capture_node's exposure bracket in-process, against a stand-in camera node (its trigger,
projector and exposure parameter, served through rclpy's own parameter service): a glaring
stripe frame brings a short stripe and ambient pair with the capture's stamp, published
before ``capture/stripes``, and the exposure back at 1.0; without glare nothing changes; a
camera without the parameter service still gives the normal capture."""
import threading

import numpy as np
import pytest

pytest.importorskip('rclpy')

TIMEOUT = 30.0   # s, per wait; nothing is timed


def _camera(ctx, glare):
    """A 64 x 48 camera: grey 100 x exposure, the upper half white (saturated) when ``glare``
    and the exposure is over 0.5. Records (projector on, exposure) per trigger."""
    import rclpy
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import Header
    from std_srvs.srv import SetBool, Trigger
    from workpiece_grasp.conversions import numpy_to_camera_info, numpy_to_image
    from workpiece_grasp.nodes.common import RELIABLE_QOS

    node = rclpy.create_node('fake_camera', context=ctx)
    node.declare_parameter('exposure_scale', 1.0)
    node.frames = []
    state = {'on': False}
    image_pub = node.create_publisher(Image, 'camera/image_raw', RELIABLE_QOS)
    info_pub = node.create_publisher(CameraInfo, 'camera/camera_info', RELIABLE_QOS)

    def projector(request, response):
        state['on'] = bool(request.data)
        response.success = True
        return response

    def trigger(_request, response):
        exposure = float(node.get_parameter('exposure_scale').value)
        node.frames.append((state['on'], exposure))
        image = np.full((48, 64, 3), int(100 * exposure), np.uint8)
        if glare and exposure > 0.5:
            image[:24] = 255
        header = Header(stamp=node.get_clock().now().to_msg(), frame_id='camera_optical_frame')
        image_pub.publish(numpy_to_image(image, 'rgb8', header))
        info_pub.publish(numpy_to_camera_info(np.eye(3), np.zeros(5), 64, 48, header))
        response.success = True
        return response

    node.create_service(SetBool, 'projector/enable', projector)
    node.create_service(Trigger, 'camera/trigger', trigger)
    return node


@pytest.fixture
def cell(rclpy_context):
    """``run(glare, camera_node)``: one capture; returns (reply, published topic order,
    stamps per topic, the camera's frames, its exposure parameter afterwards)."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    from workpiece_grasp.nodes.capture_node import CaptureNode

    made = []

    def run(glare, camera_node='fake_camera'):
        camera = _camera(rclpy_context, glare)
        capture = CaptureNode(context=rclpy_context, parameter_overrides=[
            Parameter('camera_node', value=camera_node), Parameter('image_timeout', value=2.0)])
        client_node = rclpy.create_node('capture_client', context=rclpy_context)
        made.extend([camera, capture, client_node])
        order, stamps = [], {}
        for pub in (capture.pub_ambient, capture.pub_stripes, capture.pub_stripes_short,
                    capture.pub_ambient_short):
            def publish(msg, pub=pub, original=pub.publish):
                order.append(pub.topic_name)
                stamps[pub.topic_name] = (msg.header.stamp.sec, msg.header.stamp.nanosec)
                original(msg)
            pub.publish = publish
        executor = MultiThreadedExecutor(4, context=rclpy_context)
        for node in (camera, capture, client_node):
            executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            client = client_node.create_client(Trigger, 'capture')
            assert client.wait_for_service(timeout_sec=TIMEOUT)
            future = client.call_async(Trigger.Request())
            done = threading.Event()
            future.add_done_callback(lambda _f: done.set())
            assert done.wait(TIMEOUT), 'no capture reply'
            exposure = camera.get_parameter('exposure_scale').value
            return future.result(), order, stamps, list(camera.frames), exposure
        finally:
            executor.shutdown()
            spinner.join(TIMEOUT)

    yield run
    for node in made:
        node.destroy_node()


def test_glare_brings_a_short_pair_first_and_restores_the_exposure(cell):
    reply, order, stamps, frames, exposure = cell(glare=True)
    assert reply.success and 'bracket at 0.25 exposure' in reply.message, reply.message
    assert frames == [(False, 1.0), (True, 1.0), (True, 0.25), (False, 0.25)]
    assert exposure == 1.0
    assert order == ['/capture/ambient', '/capture/stripes_short', '/capture/ambient_short',
                     '/capture/stripes']
    assert len(set(stamps.values())) == 1   # the capture's one stamp


def test_no_glare_no_bracket(cell):
    reply, order, _, frames, exposure = cell(glare=False)
    assert reply.success and 'no bracket' in reply.message, reply.message
    assert frames == [(False, 1.0), (True, 1.0)] and exposure == 1.0
    assert order == ['/capture/ambient', '/capture/stripes']


def test_a_camera_without_the_parameter_service_still_captures(cell):
    reply, order, _, frames, _ = cell(glare=True, camera_node='no_such_camera')
    assert reply.success and 'bracket failed' in reply.message, reply.message
    assert frames == [(False, 1.0), (True, 1.0)]
    assert order == ['/capture/ambient', '/capture/stripes']


def test_capture_yaml_holds_the_node_defaults(rclpy_context):
    from pathlib import Path
    import yaml
    from workpiece_grasp.nodes.capture_node import CaptureNode
    path = Path(__file__).resolve().parents[1] / 'config' / 'capture.yaml'
    values = yaml.safe_load(path.read_text())['capture_node']['ros__parameters']
    node = CaptureNode(context=rclpy_context)
    try:
        assert values and all(node.get_parameter(k).value == v for k, v in values.items())
    finally:
        node.destroy_node()
