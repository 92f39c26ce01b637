"""Light-plane triangulation (METHOD.md eq. 10, 12, 14) and the way into the `world` frame.

A stripe pixel ``(u, v)`` seen on light plane ``a x + b y + c z = d`` (camera optical frame,
metres) lies on the camera ray through the pixel. With lens distortion removed first
(``cv2.undistortPoints``), the ray is ``(x', y', 1)`` in normalised coordinates, and

    z_c = d / (a x' + b y' + c),   x_c = z_c x',   y_c = z_c y'                    (14, 10)

which is eq. 14 with ``x' = (u - u0) / k_x`` and ``y' = (v - v0) / k_y`` once the pixel is
undistorted. Points then go to `world` through ``T_world_camera`` (the forward kinematics of the
capture's joint state composed with the hand-eye transform; capture_node publishes it as
``capture/camera_pose``).
"""
from dataclasses import dataclass

import cv2
import numpy as np

from workpiece_grasp.core.geometry import transform_points

__all__ = ['undistort_pixels', 'intersect_rays_with_planes', 'triangulate_stripe_pixels',
           'TriangulatedPoints']

# undistortPoints runs 5 fixed iterations by default and never checks convergence; iterate
# until the reprojection error is below 1e-9 px instead (a few more iterations at most).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-9)
# A ray within this cosine of lying in the light plane gives no usable depth.
_MIN_RAY_PLANE_COS = 1e-6


@dataclass
class TriangulatedPoints:
    """Triangulated stripe pixels.

    points_camera: N x 3 float64, metres, camera optical frame (NaN rows were dropped).
    points_world: N x 3 float64, metres, `world` frame (equals points_camera when no
        transform was given).
    stripe: N int32, the light-plane index of every point.
    pixels: N x 2 float64, the (u, v) pixel each point came from (distorted image).
    """

    points_camera: np.ndarray
    points_world: np.ndarray
    stripe: np.ndarray
    pixels: np.ndarray


def _check_camera(K, D):
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f'K must be 3 x 3 with positive focal lengths, got {K.tolist()}')
    D = np.zeros(5) if D is None else np.asarray(D, dtype=float).ravel()
    if D.size not in (4, 5, 8, 12, 14):
        raise ValueError(f'D must have 4, 5, 8, 12 or 14 coefficients, got {D.size}')
    return K, D


def undistort_pixels(pixels, K, D) -> np.ndarray:
    """Normalised, undistorted image coordinates of distorted pixels.

    pixels: N x 2 (u right, v down; pixel units, any float dtype). K: 3 x 3 intrinsics.
    D: plumb_bob distortion [k1, k2, p1, p2, k3] (or any OpenCV length; None for none).
    Returns N x 2 float64 ``(x', y')`` with ``(x', y', 1)`` the ray in the optical frame.
    """
    K, D = _check_camera(K, D)
    pixels = np.asarray(pixels, dtype=np.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 2:
        raise ValueError(f'pixels must be N x 2, got shape {pixels.shape}')
    if pixels.shape[0] == 0:
        return np.empty((0, 2))
    if not np.any(D):
        return (pixels - K[:2, 2]) / np.diag(K)[:2]
    out = cv2.undistortPoints(pixels.reshape(-1, 1, 2), K, D, criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2).astype(np.float64)


def intersect_rays_with_planes(rays, planes) -> np.ndarray:
    """Intersect camera rays with planes, one plane per ray (eq. 14 then eq. 10).

    rays: N x 2 normalised coordinates ``(x', y')`` (see undistort_pixels).
    planes: N x 4 ``[a, b, c, d]`` (``a x + b y + c z = d``, unit normal, metres, camera
        frame), or a single 4-vector used for every ray.
    Returns N x 3 float64 points in metres; NaN where the ray (nearly) lies in the plane or the
    intersection is behind the camera.
    """
    rays = np.asarray(rays, dtype=np.float64)
    if rays.ndim != 2 or rays.shape[1] != 2:
        raise ValueError(f'rays must be N x 2, got shape {rays.shape}')
    planes = np.asarray(planes, dtype=np.float64)
    if planes.shape == (4,):
        planes = np.broadcast_to(planes, (rays.shape[0], 4))
    if planes.shape != (rays.shape[0], 4):
        raise ValueError(f'planes must be 4 or N x 4 with N = {rays.shape[0]}, '
                         f'got shape {planes.shape}')
    denom = planes[:, 0] * rays[:, 0] + planes[:, 1] * rays[:, 1] + planes[:, 2]
    norm = np.sqrt(rays[:, 0] ** 2 + rays[:, 1] ** 2 + 1.0)
    usable = np.abs(denom) > _MIN_RAY_PLANE_COS * norm
    z = np.full(rays.shape[0], np.nan)
    z[usable] = planes[usable, 3] / denom[usable]
    z[z <= 0] = np.nan
    return np.column_stack([z * rays[:, 0], z * rays[:, 1], z])


def triangulate_stripe_pixels(pixels, stripe, light_planes, K, D,
                              T_world_camera=None) -> TriangulatedPoints:
    """Points of identified stripe pixels, in the camera frame and in `world`.

    pixels: N x 2 sub-pixel stripe centres (u, v) in the distorted image.
    stripe: N integer light-plane indices into ``light_planes``.
    light_planes: P x 4 ``[a, b, c, d]`` in the camera optical frame (calibration file).
    K: 3 x 3 intrinsics; D: distortion coefficients (plumb_bob).
    T_world_camera: optional 4 x 4 transform `world` <- camera optical frame.
    Points whose ray misses their plane are dropped (with their pixel and index).
    """
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    stripe = np.asarray(stripe).ravel()
    if stripe.shape[0] != pixels.shape[0]:
        raise ValueError(f'{pixels.shape[0]} pixels but {stripe.shape[0]} stripe indices')
    if stripe.size and not np.issubdtype(stripe.dtype, np.integer):
        raise ValueError(f'stripe indices must be integers, got dtype {stripe.dtype}')
    light_planes = np.asarray(light_planes, dtype=np.float64)
    if light_planes.ndim != 2 or light_planes.shape[1] != 4:
        raise ValueError(f'light_planes must be P x 4, got shape {light_planes.shape}')
    if stripe.size and (stripe.min() < 0 or stripe.max() >= light_planes.shape[0]):
        raise ValueError(f'stripe indices must lie in 0..{light_planes.shape[0] - 1}')
    rays = undistort_pixels(pixels, K, D)
    points = intersect_rays_with_planes(rays, light_planes[stripe.astype(np.intp)])
    keep = np.isfinite(points[:, 2])
    points, pixels, stripe = points[keep], pixels[keep], stripe[keep].astype(np.int32)
    if T_world_camera is None:
        world = points.copy()
    else:
        T = np.asarray(T_world_camera, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f'T_world_camera must be 4 x 4, got shape {T.shape}')
        world = transform_points(T, points)
    return TriangulatedPoints(points_camera=points, points_world=world, stripe=stripe,
                              pixels=pixels)
