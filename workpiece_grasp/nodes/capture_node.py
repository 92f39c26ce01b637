"""`capture_node`: one `capture` call gives an ambient and a stripe image of the same view.

The ``capture`` service (std_srvs/Trigger) switches the projector off, triggers the camera,
waits for the frame and publishes it as ``capture/ambient`` at once (segmentation runs while
the stripe frame is taken), switches the projector on, triggers again, waits, publishes
``capture/stripes``, ``capture/camera_info`` and ``capture/camera_pose`` (PoseStamped,
``world`` <- camera optical frame: the carry arm's FK at capture time times the hand-eye
transform of the calibration file), all with the ambient frame's stamp, and switches the
projector off. When the stripe frame fails, the call fails and the consumers that match by
stamp drop the lone ambient image (cloud_node warns). The service waits on other callbacks,
so the node spins a multi-threaded executor and the waits run in a reentrant group.

Exposure bracket: when more than ``bracket_share`` of the stripe frame's pixels are saturated
in every channel (glare, where the camera is blind to the stripe), the camera driver's
exposure parameter (``exposure_parameter`` of node ``camera_node``, a multiplier on its
auto exposure: the sim's ``exposure_scale``) is set to ``short_exposure`` through the
standard parameter service, a stripe frame and an ambient frame are taken at it and
published as ``capture/stripes_short`` and ``capture/ambient_short`` (the capture's stamp),
and the exposure is set back to 1.0; only then are ``capture/stripes`` and the rest
published. The short stripe frame so goes out at least a frame's time before
``capture/stripes``: cloud_node, seeing it, knows to wait for its ambient twin. Without
glare nothing changes (no extra frame, no extra call). A bracket that fails (no parameter
service, a frame missing) is a warning: the capture goes on with the normal exposure alone.
"""
import sys
import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import SetBool, Trigger

from workpiece_grasp.conversions import image_to_numpy, matrix_to_pose_stamped
from workpiece_grasp.core.calibration import CalibrationError, load_calibration
from workpiece_grasp.core.geometry import make_transform
from workpiece_grasp.core.kinematics import ArmKinematics
from workpiece_grasp.core.stripes import BracketPolicy
from workpiece_grasp.nodes.common import RELIABLE_QOS, declare, run_node, since_stamp_ms

__all__ = ['CaptureNode', 'main']


class CaptureError(RuntimeError):
    """A capture step failed; the text says which."""


class CaptureNode(Node):
    """Sequences projector and camera; publishes the stamped image pair and camera pose."""

    def __init__(self, **kwargs):
        super().__init__('capture_node', **kwargs)
        prefix = declare(self, 'joint_prefix', 'carry_',
                         'prefix of the carry arm joints in joint_states', read_only=True)
        xyz = declare(self, 'arm_base_xyz', [0.0, 0.32, 0.0],
                      'carry arm base position in world, m', read_only=True)
        yaw = declare(self, 'arm_base_yaw', 0.0, 'carry arm base yaw about world z, rad',
                      -3.1416, 3.1416, read_only=True)
        path = declare(self, 'calibration_file', '',
                       'calibration YAML (DESIGN.md); its hand_eye places the camera on tool0',
                       read_only=True)
        self.timeout = declare(self, 'image_timeout', 10.0,
                               'seconds to wait for each frame and service reply (and, with '
                               "a calibration, for the arm's first joint_states)", 0.1, 120.0)
        self.world_frame = declare(self, 'world_frame', 'world', 'frame of capture/camera_pose',
                                   read_only=True)
        defaults = BracketPolicy()
        self.bracket = BracketPolicy(
            declare(self, 'bracket_share', defaults.share,
                    'share of the stripe frame saturated in every channel above which a '
                    'short-exposure pair is added (1.0: never)', 0.0, 1.0, read_only=True),
            declare(self, 'short_exposure', defaults.exposure,
                    "the short pair's exposure, times the camera's own", 0.01, 0.95,
                    read_only=True))
        camera_node = declare(self, 'camera_node', 'sim_node',
                              'node whose parameter service sets the exposure',
                              read_only=True)
        self.exposure_parameter = declare(self, 'exposure_parameter', 'exposure_scale',
                                          "the camera node's exposure multiplier parameter "
                                          '(1.0: its normal exposure)', read_only=True)
        c, s = np.cos(yaw), np.sin(yaw)
        T_world_base = make_transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), xyz)
        self.kin = ArmKinematics(T_world_base, prefix=prefix)
        self.T_tool0_camera = None
        if path:
            try:
                self.T_tool0_camera = load_calibration(path).T_tool0_camera
            except CalibrationError as exc:
                self.get_logger().error(f'{exc}: capture/camera_pose will not be published')
        else:
            self.get_logger().warning('no calibration_file: capture/camera_pose will not be '
                                      'published (run `workpiece-grasp calibrate`)')
        waits = ReentrantCallbackGroup()
        data = MutuallyExclusiveCallbackGroup()
        q = RELIABLE_QOS
        self._lock = threading.Lock()
        self._frame_event = threading.Event()
        self._info_event = threading.Event()
        self._joints_event = threading.Event()
        self._frame = None
        self._info = None
        self._joints = None
        self.create_subscription(Image, 'camera/image_raw', self._on_image, q,
                                 callback_group=data)
        self.create_subscription(CameraInfo, 'camera/camera_info', self._on_info, q,
                                 callback_group=data)
        self.create_subscription(JointState, 'joint_states', self._on_joints, q,
                                 callback_group=data)
        self.pub_ambient = self.create_publisher(Image, 'capture/ambient', q)
        self.pub_stripes = self.create_publisher(Image, 'capture/stripes', q)
        self.pub_stripes_short = self.create_publisher(Image, 'capture/stripes_short', q)
        self.pub_ambient_short = self.create_publisher(Image, 'capture/ambient_short', q)
        self.pub_info = self.create_publisher(CameraInfo, 'capture/camera_info', q)
        self.pub_pose = self.create_publisher(PoseStamped, 'capture/camera_pose', q)
        self.cli_trigger = self.create_client(Trigger, 'camera/trigger', callback_group=waits)
        self.cli_projector = self.create_client(SetBool, 'projector/enable',
                                                callback_group=waits)
        self.cli_exposure = self.create_client(SetParameters, f'{camera_node}/set_parameters',
                                               callback_group=waits)
        self.create_service(Trigger, 'capture', self._on_capture, callback_group=waits)
        self._busy = threading.Lock()

    # --- inputs ------------------------------------------------------------------------
    def _on_image(self, msg: Image):
        with self._lock:
            self._frame = msg
        self._frame_event.set()

    def _on_info(self, msg: CameraInfo):
        with self._lock:
            self._info = msg
        self._info_event.set()

    def _on_joints(self, msg: JointState):
        try:
            q = self.kin.joints_from_state(msg.name, msg.position)
        except ValueError:
            return  # another arm's or a partial state: not ours
        with self._lock:
            self._joints = q
        self._joints_event.set()

    # --- the sequence ------------------------------------------------------------------
    def _call(self, client, request, what, check=True):
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise CaptureError(f'{what}: service {client.srv_name} not available')
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(self.timeout):
            raise CaptureError(f'{what}: no reply within {self.timeout:.1f} s')
        result = future.result()
        if check and (result is None or not result.success):
            raise CaptureError(f'{what} failed: {getattr(result, "message", "no result")}')
        return result

    def _set_exposure(self, scale: float):
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(scale))
        request = SetParameters.Request(
            parameters=[ParameterMsg(name=self.exposure_parameter, value=value)])
        what = f'exposure {self.exposure_parameter} := {scale:g}'
        result = self._call(self.cli_exposure, request, what, check=False)
        if result is None or not result.results or not result.results[0].successful:
            reason = result.results[0].reason if result and result.results else 'no result'
            raise CaptureError(f'{what} refused: {reason}')

    def _bracket(self, header) -> str:
        """The short-exposure pair, published with ``header``; a note for the reply."""
        try:
            self._set_exposure(self.bracket.exposure)
            try:
                stripes = self._grab(True)
                stripes.header = header
                self.pub_stripes_short.publish(stripes)
                ambient = self._grab(False)
                ambient.header = header
                self.pub_ambient_short.publish(ambient)
            finally:
                self._set_exposure(1.0)
        except CaptureError as exc:
            self.get_logger().warning(f'capture: exposure bracket failed, the normal exposure '
                                      f'alone goes on: {exc}')
            return 'bracket failed'
        return f'bracket at {self.bracket.exposure:g} exposure'

    def _saturated(self, frame: Image) -> bool:
        try:
            return self.bracket.wanted(image_to_numpy(frame))
        except ValueError as exc:   # an encoding the share is not defined for
            self.get_logger().warning(f'capture: no exposure bracket: {exc}')
            return False

    def _grab(self, projector_on: bool) -> Image:
        self._call(self.cli_projector, SetBool.Request(data=projector_on),
                   f'projector {"on" if projector_on else "off"}')
        self._frame_event.clear()
        with self._lock:
            self._frame = None
        self._call(self.cli_trigger, Trigger.Request(), 'camera trigger')
        if not self._frame_event.wait(self.timeout):
            raise CaptureError(f'no camera/image_raw within {self.timeout:.1f} s of the trigger')
        with self._lock:
            return self._frame

    def _on_capture(self, _request, response):
        if not self._busy.acquire(blocking=False):
            response.success = False
            response.message = 'a capture is already running'
            return response
        t0 = time.perf_counter()
        try:
            if self.T_tool0_camera is not None:
                # A capture asked for just after start-up may come before the arm's first
                # joint_states: the camera pose needs it (once here, it stays).
                self._joints_event.wait(self.timeout)
            ambient = self._grab(False)
            with self._lock:
                joints = self._joints  # the arm's pose when the first frame was taken
            # The camera publishes its CameraInfo just after the image: on the first capture
            # it may not be here yet.
            if not self._info_event.wait(self.timeout):
                raise CaptureError(f'no camera/camera_info within {self.timeout:.1f} s')
            with self._lock:
                info = self._info
            header = ambient.header
            # Out at once: segmentation works on it while the stripe frame is taken.
            self.pub_ambient.publish(ambient)
            ambient_out = since_stamp_ms(self, header.stamp)
            stripes = self._grab(True)
            bracket_note = self._bracket(header) if self._saturated(stripes) else 'no bracket'
            stripes.header = header
            info.header = header
            self.pub_stripes.publish(stripes)
            self.pub_info.publish(info)
            pose_note = 'no camera pose (no calibration)'
            if self.T_tool0_camera is not None and joints is not None:
                T = self.kin.fk(joints) @ self.T_tool0_camera
                pose = matrix_to_pose_stamped(T, header)
                pose.header.frame_id = self.world_frame
                self.pub_pose.publish(pose)
                pose_note = 'camera pose published'
            elif joints is None:
                pose_note = 'no camera pose (no joint_states received)'
            self._call(self.cli_projector, SetBool.Request(data=False), 'projector off')
            stamp = f'{header.stamp.sec}.{header.stamp.nanosec:09d}'
            ms = (time.perf_counter() - t0) * 1e3
            response.success = True
            response.message = f'capture {stamp}: {ambient.width} x {ambient.height}, ' \
                               f'{pose_note}, {bracket_note}, {ms:.0f} ms (ambient out ' \
                               f'{ambient_out:.0f} ms after its stamp)'
            self.get_logger().info(response.message)
        except CaptureError as exc:
            response.success = False
            response.message = str(exc)
            self.get_logger().warning(f'capture failed: {exc}')
            try:  # the projector is not left on after a failed stripe frame
                self._call(self.cli_projector, SetBool.Request(data=False), 'projector off')
            except CaptureError as off:
                self.get_logger().warning(f'capture: {off}')
        finally:
            self._busy.release()
        return response


def main(args=None) -> int:
    """Console script `capture_node` (multi-threaded executor, see the module docstring)."""
    from rclpy.executors import MultiThreadedExecutor
    return run_node(CaptureNode, args, executor_factory=lambda: MultiThreadedExecutor(4))


if __name__ == '__main__':
    sys.exit(main())
