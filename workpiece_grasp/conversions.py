"""Messages to and from numpy: the one place that packs and unpacks message bytes.

Image (rgb8, bgr8, mono8, mono16, 32FC1), CameraInfo, PointCloud2 (float32 x, y, z plus an
optional int32 ``stripe`` field), PoseStamped / Pose and 4 x 4 transforms. Every unpacking
function validates sizes and raises ``ConversionError`` (a ValueError) with the reason, so
that nodes can log it and carry on.
"""
import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from workpiece_grasp.core.geometry import make_transform, quat_from_matrix

__all__ = ['ConversionError', 'image_to_numpy', 'numpy_to_image', 'camera_info_to_numpy',
           'numpy_to_camera_info', 'cloud_to_numpy', 'numpy_to_cloud', 'pose_to_matrix',
           'matrix_to_pose', 'matrix_to_pose_stamped', 'MAX_IMAGE_PIXELS']

# Anything larger than this is refused before any buffer is touched (about 8 K x 8 K).
MAX_IMAGE_PIXELS = 64_000_000

_ENCODINGS = {  # encoding: (dtype, channels)
    'rgb8': (np.uint8, 3), 'bgr8': (np.uint8, 3), 'mono8': (np.uint8, 1),
    '8UC1': (np.uint8, 1), 'mono16': (np.uint16, 1), '16UC1': (np.uint16, 1),
    '32FC1': (np.float32, 1),
}


class ConversionError(ValueError):
    """A message that cannot be turned into an array: the text says why."""


def _as_bytes(data):
    # rclpy hands uint8[] fields over as array.array or bytes; both expose the buffer protocol,
    # a plain list (built by hand in a test) does not.
    return data if isinstance(data, (bytes, bytearray, memoryview)) else memoryview(data) \
        if hasattr(data, 'typecode') else bytes(data)


def image_to_numpy(msg: Image, encodings=None) -> np.ndarray:
    """Return the image as an H x W x 3 (colour) or H x W array, a copy.

    ``encodings``, if given, lists the accepted encodings. The channel order is the message's
    (bgr8 stays BGR). Raises ConversionError on an unknown encoding or inconsistent sizes.
    """
    enc = msg.encoding
    if enc not in _ENCODINGS or (encodings is not None and enc not in encodings):
        accepted = sorted(encodings or _ENCODINGS)
        raise ConversionError(f'unsupported image encoding {enc!r} (accepted: {accepted})')
    dtype, channels = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise ConversionError(f'image has no pixels ({w} x {h})')
    if h * w > MAX_IMAGE_PIXELS:
        raise ConversionError(f'image of {w} x {h} is larger than {MAX_IMAGE_PIXELS} pixels')
    row = w * channels * np.dtype(dtype).itemsize
    if step < row:
        raise ConversionError(f'step {step} is less than width x pixel size = {row}')
    if len(msg.data) != step * h:
        raise ConversionError(f'data size {len(msg.data)} != step x height = {step * h}')
    buf = np.frombuffer(_as_bytes(msg.data), dtype=np.uint8).reshape(h, step)[:, :row]
    order = '>' if msg.is_bigendian else '<'
    arr = np.ascontiguousarray(buf).view(np.dtype(dtype).newbyteorder(order))
    arr = arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)
    return arr.astype(dtype, copy=True)


def numpy_to_image(arr: np.ndarray, encoding: str, header=None) -> Image:
    """Pack an H x W (x C) array into an Image with the given encoding and header."""
    if encoding not in _ENCODINGS:
        raise ConversionError(f'unsupported image encoding {encoding!r}')
    dtype, channels = _ENCODINGS[encoding]
    arr = np.ascontiguousarray(arr, dtype=dtype)
    if arr.ndim != (3 if channels > 1 else 2) or (channels > 1 and arr.shape[2] != channels):
        raise ConversionError(f'array of shape {arr.shape} does not fit encoding {encoding}')
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(arr.shape[1] * channels * arr.itemsize)
    msg.data = arr.tobytes()
    return msg


def camera_info_to_numpy(msg: CameraInfo):
    """Return ``(K, D, width, height)``: K 3 x 3, D the plumb_bob distortion (5,)."""
    K = np.asarray(msg.k, dtype=float).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ConversionError('CameraInfo has no intrinsics (K[0,0] or K[1,1] <= 0)')
    D = np.zeros(5)
    d = np.asarray(msg.d, dtype=float)
    D[:min(5, d.size)] = d[:5]
    return K, D, int(msg.width), int(msg.height)


def numpy_to_camera_info(K, D, width: int, height: int, header=None) -> CameraInfo:
    """CameraInfo for an undistorted-projection pinhole camera (plumb_bob, P = [K | 0])."""
    msg = CameraInfo()
    if header is not None:
        msg.header = header
    msg.width, msg.height = int(width), int(height)
    msg.distortion_model = 'plumb_bob'
    msg.d = [float(v) for v in np.asarray(D, dtype=float).ravel()[:5]]
    K = np.asarray(K, dtype=float).reshape(3, 3)
    msg.k = [float(v) for v in K.ravel()]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    P = np.zeros((3, 4))
    P[:, :3] = K
    msg.p = [float(v) for v in P.ravel()]
    return msg


_CLOUD_FIELDS = [('x', PointField.FLOAT32), ('y', PointField.FLOAT32),
                 ('z', PointField.FLOAT32), ('stripe', PointField.INT32)]
_FIELD_DTYPES = {PointField.INT8: 'i1', PointField.UINT8: 'u1', PointField.INT16: 'i2',
                 PointField.UINT16: 'u2', PointField.INT32: 'i4', PointField.UINT32: 'u4',
                 PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8'}


def numpy_to_cloud(points: np.ndarray, stripe=None, header=None) -> PointCloud2:
    """Pack N x 3 points (metres) and optional N stripe indices into an unorganised
    PointCloud2 (height 1): float32 x, y, z, then int32 ``stripe`` when given."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = _CLOUD_FIELDS if stripe is not None else _CLOUD_FIELDS[:3]
    dtype = np.dtype([(name, _FIELD_DTYPES[t]) for name, t in fields])
    rec = np.empty(points.shape[0], dtype=dtype)
    rec['x'], rec['y'], rec['z'] = points[:, 0], points[:, 1], points[:, 2]
    if stripe is not None:
        rec['stripe'] = np.asarray(stripe, dtype=np.int32).ravel()
    msg = PointCloud2()
    if header is not None:
        msg.header = header
    msg.height, msg.width = 1, int(points.shape[0])
    msg.fields = [PointField(name=name, offset=dtype.fields[name][1], datatype=t, count=1)
                  for name, t in fields]
    msg.is_bigendian = False
    msg.point_step = dtype.itemsize
    msg.row_step = dtype.itemsize * int(points.shape[0])
    msg.is_dense = bool(np.isfinite(points).all())
    msg.data = rec.tobytes()
    return msg


def cloud_to_numpy(msg: PointCloud2):
    """Return ``(points N x 3 float64, stripe N int32 or None)`` from a PointCloud2 with at
    least float x, y, z fields. Raises ConversionError on a malformed cloud."""
    names = {f.name: f for f in msg.fields}
    missing = [n for n in 'xyz' if n not in names]
    if missing:
        raise ConversionError(f'PointCloud2 lacks fields {missing}')
    n = int(msg.width) * int(msg.height)
    if msg.point_step <= 0 or len(msg.data) < n * msg.point_step:
        raise ConversionError(f'PointCloud2 data size {len(msg.data)} < '
                              f'{n} points x point_step {msg.point_step}')
    order = '>' if msg.is_bigendian else '<'
    fields = {}
    for name in ('x', 'y', 'z', 'stripe'):
        f = names.get(name)
        if f is None:
            continue
        if f.datatype not in _FIELD_DTYPES:
            raise ConversionError(f'PointCloud2 field {name} has unknown datatype {f.datatype}')
        fields[name] = (order + _FIELD_DTYPES[f.datatype], f.offset)
    dtype = np.dtype({'names': list(fields), 'formats': [v[0] for v in fields.values()],
                      'offsets': [v[1] for v in fields.values()], 'itemsize': msg.point_step})
    raw = _as_bytes(msg.data)
    rows = []
    row_step = int(msg.row_step) or int(msg.point_step) * int(msg.width)
    for r in range(int(msg.height)):
        start = r * row_step
        rows.append(np.frombuffer(raw, dtype=dtype, count=int(msg.width), offset=start))
    rec = np.concatenate(rows) if rows else np.empty(0, dtype=dtype)
    points = np.column_stack([rec['x'], rec['y'], rec['z']]).astype(np.float64)
    stripe = rec['stripe'].astype(np.int32) if 'stripe' in fields else None
    return points, stripe


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """4 x 4 transform of a geometry_msgs Pose."""
    q = pose.orientation
    p = pose.position
    return make_transform(np.array([q.x, q.y, q.z, q.w]), [p.x, p.y, p.z])


def matrix_to_pose(T) -> Pose:
    """geometry_msgs Pose of a 4 x 4 transform."""
    T = np.asarray(T, dtype=float)
    q = quat_from_matrix(T[:3, :3])
    return Pose(position=Point(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                       w=float(q[3])))


def matrix_to_pose_stamped(T, header) -> PoseStamped:
    """PoseStamped of a 4 x 4 transform with the given header."""
    return PoseStamped(header=header, pose=matrix_to_pose(T))
