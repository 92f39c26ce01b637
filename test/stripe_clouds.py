"""Synthetic workpiece clouds with known planes, for the plane and grasp tests and benchmark.

A part is a list of planar faces (rectangles with round holes and rectangular notches). A
stripe cloud is what a fan of light planes from a projector 0.1 m beside a camera ~0.4 m
above the part would give: each light plane cut with each face, sampled along the cut every
``step`` metres, with Gaussian noise and a few wrong points. A dense cloud samples the faces
uniformly (another kind of 3-D camera). A camera view is the segmentation mask a camera
straight above a face would give (with plumb_bob lens distortion if asked). Metres; world z
up.
"""
from dataclasses import dataclass, field

import cv2
import numpy as np

from workpiece_grasp.core.geometry import make_transform


@dataclass
class Face:
    """A planar rectangle ``origin + u * U + v * V`` for 0 <= u <= size[0], 0 <= v <= size[1],
    minus round holes ``(u, v, r)`` and rectangular notches ``(u0, v0, u1, v1)``."""

    origin: np.ndarray
    U: np.ndarray
    V: np.ndarray
    size: tuple
    holes: list = field(default_factory=list)
    notches: list = field(default_factory=list)

    @property
    def normal(self):
        n = np.cross(self.U, self.V)
        n = n / np.linalg.norm(n)
        return n if n[2] >= 0 else -n

    @property
    def offset(self):
        return float(self.normal @ self.origin)

    def inside(self, uv):
        u, v = uv[:, 0], uv[:, 1]
        ok = (u >= 0) & (u <= self.size[0]) & (v >= 0) & (v <= self.size[1])
        for hu, hv, r in self.holes:
            ok &= (u - hu) ** 2 + (v - hv) ** 2 > r * r
        for u0, v0, u1, v1 in self.notches:
            ok &= ~((u >= u0) & (u <= u1) & (v >= v0) & (v <= v1))
        return ok

    def to_world(self, uv):
        return self.origin + uv[:, :1] * self.U + uv[:, 1:] * self.V

    def transformed(self, T):
        R, t = T[:3, :3], T[:3, 3]
        return Face(R @ self.origin + t, R @ self.U, R @ self.V, self.size, self.holes,
                    self.notches)


def plate(size=(0.16, 0.12), holes=(), notches=(), height=0.002):
    """A flat plate lying on the table, its top face at ``height``; centred at the origin."""
    return [Face(np.array([-size[0] / 2, -size[1] / 2, height]), np.array([1.0, 0, 0]),
                 np.array([0, 1.0, 0]), size, list(holes), list(notches))]


def bent_part(base=(0.10, 0.12), flange=0.09, angle_deg=45.0, holes=(), height=0.002):
    """A part bent along the line u = base[0]: a base face and a flange rising at angle."""
    a = np.radians(angle_deg)
    f0 = Face(np.array([-base[0] / 2, -base[1] / 2, height]), np.array([1.0, 0, 0]),
              np.array([0, 1.0, 0]), base, list(holes))
    f1 = Face(np.array([base[0] / 2, -base[1] / 2, height]),
              np.array([np.cos(a), 0, np.sin(a)]), np.array([0, 1.0, 0]), (flange, base[1]))
    return [f0, f1]


def posed(faces, yaw=0.0, tilt=0.0, t=(0.55, 0.0, 0.0)):
    """The faces turned by ``yaw`` about z, tilted by ``tilt`` about x, moved by ``t``."""
    cy, sy, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
    return [f.transformed(make_transform(Rx @ Rz, t)) for f in faces]


def stripe_cloud(faces, stripes=9, spacing_deg=4.6, distance=0.4, baseline=0.1, step=3e-4,
                 noise=1e-4, outliers=0.005, seed=0):
    """Stripe cloud of ``faces``: returns ``(points N x 3, stripe N int32, face N int64)``.

    The camera sits ``distance`` above the faces' centre, the projector ``baseline`` beside
    it along world x; light planes contain world y and are fanned ``spacing_deg`` apart about
    the ray to the centre. ``outliers`` is the share of points moved 2 to 5 mm off (face -1).
    """
    rng = np.random.default_rng(seed)
    centre = np.mean([f.to_world(np.array([[f.size[0] / 2, f.size[1] / 2]]))[0]
                      for f in faces], axis=0)
    proj = centre + np.array([baseline, 0.0, distance])
    phi_c = np.arctan2(centre[0] - proj[0], proj[2] - centre[2])
    pts, stripe_ids, face_ids = [], [], []
    for k in range(stripes):
        phi = phi_c + np.radians(spacing_deg) * (k - (stripes - 1) / 2)
        nl = np.cross([0.0, 1.0, 0.0], [np.sin(phi), 0.0, -np.cos(phi)])
        for i, f in enumerate(faces):
            a, b, c = nl @ f.U, nl @ f.V, nl @ (proj - f.origin)
            if a * a + b * b < 1e-12:
                continue
            p0 = np.array([a, b]) * c / (a * a + b * b)
            d = np.array([-b, a]) / np.hypot(a, b)
            reach = float(np.hypot(*f.size)) + np.linalg.norm(p0)
            s = np.arange(-reach, reach, step)
            uv = p0 + s[:, None] * d
            uv = uv[f.inside(uv)]
            pts.append(f.to_world(uv))
            stripe_ids.append(np.full(uv.shape[0], k, np.int32))
            face_ids.append(np.full(uv.shape[0], i, np.int64))
    points = np.concatenate(pts)
    stripe = np.concatenate(stripe_ids)
    face = np.concatenate(face_ids)
    points = points + rng.normal(0.0, noise, points.shape)
    bad = rng.random(points.shape[0]) < outliers
    normals = np.stack([f.normal for f in faces])[face[bad]]
    points[bad] += normals * rng.uniform(0.002, 0.005, (bad.sum(), 1)) * \
        rng.choice([-1.0, 1.0], (bad.sum(), 1))
    face[bad] = -1
    return points, stripe, face


def dense_cloud(faces, count=20000, noise=1e-4, seed=0):
    """Uniform samples of the faces (about ``count``): ``(points N x 3, face N int64)``."""
    rng = np.random.default_rng(seed)
    areas = np.array([f.size[0] * f.size[1] for f in faces])
    pts, face_ids = [], []
    for i, f in enumerate(faces):
        m = int(count * areas[i] / areas.sum() * 1.3)
        uv = rng.random((m, 2)) * np.array(f.size)
        uv = uv[f.inside(uv)]
        pts.append(f.to_world(uv))
        face_ids.append(np.full(uv.shape[0], i, np.int64))
    points = np.concatenate(pts)
    return points + rng.normal(0.0, noise, points.shape), np.concatenate(face_ids)


def camera_view(faces, shape=(512, 640), f=600.0, height=0.4, D=(0.0, 0.0, 0.0, 0.0, 0.0)):
    """What a camera ``height`` m straight above the centre of ``faces`` (one Face or a list)
    sees of them: ``(mask (H x W) bool, True where the pixel's ray meets a face's material;
    K (3 x 3); D (5,) plumb_bob; T_world_camera (4 x 4, optical frame))``. Each pixel's ray
    is found by undoing the distortion ``D`` (cv2.undistortPoints), so the mask is the
    distorted image."""
    faces = [faces] if isinstance(faces, Face) else list(faces)
    h, w = shape
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    D = np.asarray(D, float)
    centre = np.mean([x.to_world(np.array([[x.size[0] / 2, x.size[1] / 2]]))[0]
                      for x in faces], axis=0)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])           # optical z down onto the table
    T[:3, 3] = centre + [0.0, 0.0, height]
    v, u = np.mgrid[0:h, 0:w]
    pix = np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)
    xy = cv2.undistortPoints(pix.reshape(-1, 1, 2), K, D).reshape(-1, 2)
    ray = np.column_stack([xy, np.ones(xy.shape[0])]) @ T[:3, :3].T
    mask = np.zeros(h * w, bool)
    for face in faces:
        t = (face.offset - face.normal @ T[:3, 3]) / (ray @ face.normal)
        q = T[:3, 3] + ray * t[:, None] - face.origin
        mask |= (t > 0) & face.inside(np.column_stack([q @ face.U, q @ face.V]))
    return mask.reshape(h, w), K, D, T
