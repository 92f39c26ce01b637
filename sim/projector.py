"""The stripe projector: a fan of light planes through one centre, rigidly beside the camera.

Plane i (0..N-1, left to right in the image) contains the projector's y axis; in the projector
frame its unit normal is ``(cos t_i, 0, -sin t_i)`` with ``t_i = (i - (N - 1) / 2) * spacing``.
A lit point at angle ``a`` from the plane gets the sheet's cross-profile ``exp(-a^2 / 2 s^2)``,
times cos(incidence) and a 1/r^2 fall-off, unless the projector cannot see it (a depth pass
from the projector's centre: ``rendering.visibility_from``).
"""
from dataclasses import dataclass

import numba
import numpy as np

from .camera import CameraModel, render_pass
from .rendering import SurfaceFrame, visibility_from

__all__ = ['Projector']


@dataclass
class Projector:
    """Light-plane fan. ``T_cam_proj``: projector frame in the camera optical frame."""

    T_cam_proj: np.ndarray
    planes: int = 9
    spacing: float = np.radians(4.6)
    sigma: float = 0.0011
    colour: tuple = (1.0, 0.12, 0.10)
    power: float = 1.0
    reference_distance: float = 0.4

    @classmethod
    def from_config(cls, cfg: dict, T_cam_proj) -> 'Projector':
        """From ``carry_arm.projector`` of cell.yaml and the mount transform."""
        return cls(np.asarray(T_cam_proj, float), int(cfg['planes']),
                   float(np.radians(cfg['spacing_deg'])), float(cfg['stripe_sigma_rad']),
                   tuple(cfg['colour']), float(cfg.get('power', 1.0)),
                   float(cfg['converge_distance']))

    def angles(self) -> np.ndarray:
        """Plane angles t_i (rad) about the projector's y axis."""
        return (np.arange(self.planes) - (self.planes - 1) / 2) * self.spacing

    def planes_in_camera(self) -> np.ndarray:
        """N x 4 rows (a, b, c, d) in the camera optical frame: a x + b y + c z = d, unit normal
        (the calibration file's convention), the ground truth for calibration."""
        t = self.angles()
        n_proj = np.column_stack([np.cos(t), np.zeros_like(t), -np.sin(t)])
        R, o = self.T_cam_proj[:3, :3], self.T_cam_proj[:3, 3]
        n_cam = n_proj @ R.T
        return np.column_stack([n_cam, n_cam @ o])

    def model(self, size=(640, 512)) -> CameraModel:
        """Pinhole model of the projector's view (for its occlusion pass), wide enough for the
        fan and the sheets' height."""
        w, h = size
        half = (self.planes - 1) / 2 * self.spacing + 4 * self.sigma + np.radians(3)
        fx = (w / 2) / np.tan(half)
        return CameraModel(w, h, fx, fx, (w - 1) / 2, (h - 1) / 2, near=0.05, far=3.0)

    def radiance(self, client, frame: SurfaceFrame, T_world_cam, reflectance) -> tuple:
        """Stripe light at every pixel of an ideal camera frame: returns ``(rgb radiance
        H x W x 3 float32, intensity H x W float32, nearest plane index H x W int16, -1 where
        unlit)``. ``reflectance``: H x W diffuse response of the surface to the light."""
        T_world_proj = np.asarray(T_world_cam) @ self.T_cam_proj
        model = self.model()
        _, depth_proj, _ = render_pass(client, T_world_proj, model, colour=False)
        visible = visibility_from(depth_proj, model, T_world_proj, frame.points, bias=0.0015)
        intensity = np.empty(frame.valid.shape, np.float32)
        index = np.empty(frame.valid.shape, np.int16)
        _stripe_kernel(frame.points_cam, frame.normals,
                       np.asarray(T_world_cam, float)[:3, :3].copy(),
                       np.linalg.inv(self.T_cam_proj), visible, frame.valid,
                       reflectance.astype(np.float32), float(self.angles()[0]),
                       float(self.spacing), int(self.planes), float(self.sigma),
                       float(self.power), float(self.reference_distance), intensity, index)
        rgb = intensity[..., None] * np.asarray(self.colour, np.float32) * 4.0
        return rgb.astype(np.float32), intensity, index


@numba.njit(cache=True)
def _stripe_kernel(points_cam, normals_world, R_world_cam, T_proj_cam, visible, valid,
                   reflectance, t0, spacing, planes, sigma, power, ref_dist, intensity, index):
    """Per pixel: the point in the projector frame, its nearest light plane k, the angle a
    to it (sin a = r_xz sin(phi - t_k) / |p|), the sheet's profile exp(-a^2 / 2 sigma^2) times
    the incidence cosine, the 1/r^2 fall-off, visibility and reflectance. Float64 inside: the
    stripe's position is what the cloud is measured by."""
    h, w = valid.shape
    R, o = T_proj_cam[:3, :3], T_proj_cam[:3, 3]
    for v in range(h):
        for u in range(w):
            if not valid[v, u] or visible[v, u] <= 0.0:
                intensity[v, u] = 0.0
                index[v, u] = -1
                continue
            X, Y, Z = points_cam[v, u, 0], points_cam[v, u, 1], points_cam[v, u, 2]
            px = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + o[0]
            py = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + o[1]
            pz = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + o[2]
            dist = max(np.sqrt(px * px + py * py + pz * pz), 1e-9)
            r_xz = np.sqrt(px * px + pz * pz)
            phi = np.arctan2(px, pz)
            k = int(np.floor((phi - t0) / spacing + 0.5))
            k = min(max(k, 0), planes - 1)
            sa = min(max(r_xz * np.sin(phi - (t0 + k * spacing)) / dist, -1.0), 1.0)
            a = np.arcsin(sa)
            profile = np.exp(-0.5 * (a / sigma) ** 2)
            # Incidence: the normal (camera frame) against the direction back to the projector
            # (-p / |p| in the projector frame, rotated into the camera frame by R^T).
            nwx, nwy, nwz = normals_world[v, u, 0], normals_world[v, u, 1], normals_world[v, u, 2]
            ncx = R_world_cam[0, 0] * nwx + R_world_cam[1, 0] * nwy + R_world_cam[2, 0] * nwz
            ncy = R_world_cam[0, 1] * nwx + R_world_cam[1, 1] * nwy + R_world_cam[2, 1] * nwz
            ncz = R_world_cam[0, 2] * nwx + R_world_cam[1, 2] * nwy + R_world_cam[2, 2] * nwz
            lx = -(R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz) / dist
            ly = -(R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz) / dist
            lz = -(R[0, 2] * px + R[1, 2] * py + R[2, 2] * pz) / dist
            cos_i = min(max(ncx * lx + ncy * ly + ncz * lz, 0.0), 1.0)
            value = power * profile * cos_i * (ref_dist / dist) ** 2 * visible[v, u] \
                * reflectance[v, u]
            intensity[v, u] = value
            index[v, u] = k if value > 1e-3 else -1
