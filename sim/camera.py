"""The simulated pinhole camera: PyBullet (TinyRenderer) render passes in REP 103 terms, and the
lens distortion that turns the ideal render into what the sensor sees.

PyBullet's OpenGL camera looks along -z with +y up; the optical frame looks along +z with +y
down. That conversion happens here and nowhere else (``gl_view_matrix``). Pixel ``(u, v)``
is the centre of column u, row v, so the principal point of a centred lens is
``((W - 1) / 2, (H - 1) / 2)``.
"""
from dataclasses import dataclass, field

import cv2
import numpy as np
import pybullet as p

__all__ = ['CameraModel', 'gl_view_matrix', 'gl_projection_matrix', 'render_pass',
           'DistortionMap', 'back_project']

# The optical frame seen from OpenGL's camera frame: a half turn about x.
_OPTICAL_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class CameraModel:
    """Intrinsics (pixels), plumb_bob distortion and clipping planes (m) of a camera."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    near: float = 0.05
    far: float = 3.0

    @property
    def K(self) -> np.ndarray:
        """3 x 3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width, height, undistorted=True) -> 'CameraModel':
        """The same lens on a sensor of another resolution (for auxiliary depth passes)."""
        sx, sy = width / self.width, height / self.height
        return CameraModel(width, height, self.fx * sx, self.fy * sy,
                           (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
                           np.zeros(5) if undistorted else self.D, self.near, self.far)

    @classmethod
    def from_config(cls, cam: dict) -> 'CameraModel':
        """Build from the ``camera`` block of ``cell.yaml`` (principal point centred unless
        ``cx``/``cy`` are given)."""
        w, h = int(cam['width']), int(cam['height'])
        D = np.asarray(cam.get('distortion', [0] * 5), float)
        return cls(w, h, float(cam['fx']), float(cam['fy']), float(cam.get('cx', (w - 1) / 2)),
                   float(cam.get('cy', (h - 1) / 2)), D, float(cam.get('near', 0.05)),
                   float(cam.get('far', 3.0)))


def gl_view_matrix(T_world_optical) -> list:
    """PyBullet view matrix (16 floats, column-major) of a camera at ``T_world_optical``."""
    T_world_gl = np.asarray(T_world_optical, float) @ _OPTICAL_TO_GL
    return list(np.linalg.inv(T_world_gl).T.ravel())


def gl_projection_matrix(model: CameraModel) -> list:
    """PyBullet projection matrix (column-major) with the model's exact fx, fy, cx, cy."""
    w, h, n, f = model.width, model.height, model.near, model.far
    P = np.zeros((4, 4))
    # TinyRenderer samples column j at x = j from the left edge and row j at y = j from the
    # bottom edge (then flips the rows); these offsets put pixel (u, v) = (cx, cy) on the
    # optical axis (measured: test_world_point_projects_to_predicted_pixel).
    P[0, 0] = 2 * model.fx / w
    P[0, 2] = 1 - 2 * model.cx / w
    P[1, 1] = 2 * model.fy / h
    P[1, 2] = 2 * (model.cy + 1) / h - 1
    P[2, 2] = -(f + n) / (f - n)
    P[2, 3] = -2 * f * n / (f - n)
    P[3, 2] = -1.0
    return list(P.T.ravel())


def render_pass(client, T_world_optical, model: CameraModel, colour=True):
    """Render the ideal (undistorted) view. Returns ``(albedo, depth, seg)``: albedo H x W x 3
    uint8, unlit (the sim shades it itself; None when ``colour`` is false), depth H x W float32
    metres along the optical z (NaN where nothing was hit), seg H x W int32 body ids (-1: none).
    """
    _, _, rgba, zbuf, seg = p.getCameraImage(
        model.width, model.height, gl_view_matrix(T_world_optical), gl_projection_matrix(model),
        renderer=p.ER_TINY_RENDERER, shadow=0, lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0,
        lightSpecularCoeff=0.0, physicsClientId=client)
    zbuf = np.asarray(zbuf, dtype=np.float64).reshape(model.height, model.width)
    n, f = model.near, model.far
    depth = (f * n / (f - (f - n) * zbuf)).astype(np.float32)
    seg = np.asarray(seg, dtype=np.int32).reshape(model.height, model.width)
    depth[seg < 0] = np.nan
    rgb = None
    if colour:
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(model.height, model.width, 4)[..., :3]
    return rgb, depth, seg


def back_project(depth, model: CameraModel) -> np.ndarray:
    """H x W x 3 points (optical frame, m) of an undistorted depth image (NaN stays NaN)."""
    v, u = np.mgrid[0:model.height, 0:model.width].astype(np.float32)
    x = (u - model.cx) / model.fx
    y = (v - model.cy) / model.fy
    return np.stack([x * depth, y * depth, depth], axis=-1)


class DistortionMap:
    """Resampling of an ideal render into the distorted sensor image of the same model.

    For each sensor pixel the ideal pixel it sees is found by undistorting its coordinate
    (cv2.undistortPoints, iterated to convergence), once per model; images are then
    remapped with cv2.remap.
    """

    def __init__(self, model: CameraModel):
        self.model = model
        self.identity = not np.any(model.D)
        v, u = np.mgrid[0:model.height, 0:model.width].astype(np.float64)
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        if self.identity:
            ideal = pts
        else:
            # Iterate to convergence: the default 5 iterations leave errors in the corners.
            ideal = cv2.undistortPoints(
                pts, model.K, model.D, None, None, model.K,
                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9))
        ideal = ideal.reshape(model.height, model.width, 2)
        self.map_x = ideal[..., 0].astype(np.float32)
        self.map_y = ideal[..., 1].astype(np.float32)
        # Nearest neighbours by rounding (cv2.remap's INTER_NEAREST truncates, a bias of up
        # to half a pixel).
        self.near_x = np.clip(np.rint(self.map_x), 0, model.width - 1).astype(np.intp)
        self.near_y = np.clip(np.rint(self.map_y), 0, model.height - 1).astype(np.intp)

    def image(self, img: np.ndarray) -> np.ndarray:
        """Bilinear resampling of a colour or grey image."""
        if self.identity:
            return img
        return cv2.remap(img, self.map_x, self.map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    def labels(self, seg: np.ndarray) -> np.ndarray:
        """Nearest-neighbour resampling of a label image (int32)."""
        if self.identity:
            return seg
        return np.asarray(seg)[self.near_y, self.near_x]

    def depth(self, depth: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Depth (m, NaN for nothing) at each sensor pixel. Inverse depth is affine in the
        image on a plane, so its bilinear interpolation is exact there; across a label edge
        the nearest sample is taken instead of a blend of two surfaces."""
        if self.identity:
            return depth
        inv = np.where(np.isfinite(depth), 1.0 / np.where(np.isfinite(depth), depth, 1.0), 0.0)
        inv = inv.astype(np.float32)
        lin = cv2.remap(inv, self.map_x, self.map_y, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        near = inv[self.near_y, self.near_x]
        segf = seg.astype(np.float32)
        lo = cv2.erode(segf, np.ones((3, 3), np.uint8))
        hi = cv2.dilate(segf, np.ones((3, 3), np.uint8))
        uniform = (lo == hi)[self.near_y, self.near_x]
        out = np.where(uniform, lin, near)
        with np.errstate(divide='ignore'):
            res = np.where(out > 0, 1.0 / out, np.nan).astype(np.float32)
        return res
