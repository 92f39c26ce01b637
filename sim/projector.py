"""The stripe projector: a fan of light planes through one centre, rigidly beside the camera.

Plane i (0..N-1, left to right in the image) contains the projector's y axis; in the projector
frame its unit normal is ``(cos t_i, 0, -sin t_i)`` with ``t_i = (i - (N - 1) / 2) * spacing``.
A lit point at angle ``a`` from the plane gets the sheet's cross-profile ``exp(-a^2 / 2 s^2)``,
times cos(incidence) and a 1/r^2 fall-off, unless the projector cannot see it (a depth pass
from the projector's centre: ``rendering.visibility_from``).
"""
from dataclasses import dataclass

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
        T_proj_cam = np.linalg.inv(self.T_cam_proj).astype(np.float32)
        pp = frame.points_cam @ T_proj_cam[:3, :3].T + T_proj_cam[:3, 3]
        dist = np.linalg.norm(pp, axis=-1)
        r_xz = np.hypot(pp[..., 0], pp[..., 2])
        phi = np.arctan2(pp[..., 0], pp[..., 2])
        t = self.angles()
        k = np.clip(np.round((phi - t[0]) / self.spacing), 0, self.planes - 1).astype(np.int16)
        # The angle to the nearest plane: sin a = (n . p) / |p| = r_xz sin(phi - t) / |p|.
        a = np.arcsin(np.clip(r_xz * np.sin(phi - t[k]) / np.maximum(dist, 1e-9), -1, 1))
        profile = np.exp(-0.5 * (a / self.sigma) ** 2)
        # Incidence: cosine between the normal and the direction back to the projector.
        to_light_cam = -(pp / np.maximum(dist, 1e-9)[..., None]) @ T_proj_cam[:3, :3]
        n_cam = frame.normals @ np.asarray(T_world_cam)[:3, :3].astype(np.float32)
        cos_i = np.clip(np.sum(n_cam * to_light_cam, axis=-1), 0.0, 1.0)
        intensity = (self.power * profile * cos_i * (self.reference_distance / dist) ** 2
                     * visible * frame.valid * reflectance).astype(np.float32)
        index = np.where(intensity > 1e-3, k, -1).astype(np.int16)
        rgb = intensity[..., None] * np.asarray(self.colour, np.float32) * 4.0
        return rgb.astype(np.float32), intensity, index
