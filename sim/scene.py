"""The simulated cell at work: seeded scenes (a target workpiece among distractors, light and
glare), the carry arm's view pose, and captures of ambient and stripe images with their
ground truth (depth, instance mask, the target's true planes, pose, centre of mass).

``SimCell`` is what the sim node and the dataset writer drive; it owns one ``Cell``.
"""
from dataclasses import dataclass, field
import time

import pybullet as p

import numpy as np

from workpiece_grasp.core.geometry import look_at_rotation, make_transform, transform_points
from workpiece_grasp.core.kinematics import IKError

from . import workpieces as wpl
from .camera import DistortionMap, render_pass
from .cell import Cell
from .projector import Projector
from .rendering import (Material, auto_exposure, noise_field, optics, random_lighting,
                        read_out, shade, shadow_test, surface_frame, warm_noise)

__all__ = ['SimCell', 'Capture', 'PartInScene', 'METAL', 'TABLE']

TABLE = Material(diffuse=1.0, ks=0.35, shininess=25.0, mirror=0.55, roughness=0.07, texture=1.0)
METAL = Material(diffuse=0.85, ks=0.8, shininess=60.0, mirror=0.9, roughness=0.05, texture=0.4)
PLASTIC = Material(diffuse=1.0, ks=0.25, shininess=15.0, mirror=0.05, roughness=0.2)
PAINT = Material(diffuse=1.0, ks=0.1, shininess=8.0, mirror=0.02, roughness=0.3, texture=0.5)

# Where targets lie (world x, y, m): in the carry arm's reach and away from the jig.
TARGET_AREA = ((0.42, 0.60), (0.08, 0.36))


@dataclass
class PartInScene:
    """A workpiece placed in the world: its model, body id, pose and material."""

    part: object
    body: int
    T_world_part: np.ndarray
    material: Material
    stripe_reflectance: float


@dataclass
class Capture:
    """One camera frame as the sensor delivers it (distorted, noisy) plus ground truth."""

    image: np.ndarray            # H x W x 3 uint8 RGB
    depth: np.ndarray            # H x W float32, m along optical z, NaN where nothing
    instance: np.ndarray         # H x W int32 body ids (-1 nothing)
    stripe_index: np.ndarray     # H x W int16 light plane lighting each pixel (-1 none)
    T_world_camera: np.ndarray
    joint_positions: dict
    projector_on: bool
    seconds: float = 0.0
    exposure: float = 1.0        # relative to the auto exposure (a bracket's short frame < 1)


@dataclass
class _Ideal:
    """The cached ideal render of one view: reused by the projector-off and -on frames."""

    key: tuple
    radiance: np.ndarray
    stripes: np.ndarray
    stripe_index: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    gain: float
    exposed: dict = field(default_factory=dict)   # projector on -> the optics' image


@dataclass
class SceneInfo:
    """What a new scene is: its seed, target, distractors and the view joints."""

    seed: int
    target: PartInScene
    distractors: list = field(default_factory=list)
    view_joints: np.ndarray = None


class SimCell:
    """Cell + camera + projector + scene randomiser. ``seed`` fixes textures and scenes."""

    def __init__(self, cfg=None, seed=0, width=None, height=None, planes=None):
        self.cell = Cell(cfg)
        cfg = self.cell.cfg
        cam_cfg = dict(cfg['carry_arm']['camera'])
        if width or height:
            scale_w = (width or cam_cfg['width']) / cam_cfg['width']
            cam_cfg['fx'] *= scale_w
            cam_cfg['fy'] *= scale_w
            cam_cfg['width'] = width or cam_cfg['width']
            cam_cfg['height'] = height or cam_cfg['height']
        self.camera_model = type(self.cell.camera_model).from_config(cam_cfg)
        self.distortion = DistortionMap(self.camera_model)
        warm_noise(self.camera_model.width, self.camera_model.height)
        proj_cfg = dict(cfg['carry_arm']['projector'])
        if planes:
            proj_cfg['planes'] = int(planes)
        T_cam_proj = np.linalg.inv(self.cell.tool_frames['camera_optical_frame']) \
            @ self.cell.tool_frames['projector_frame']
        self.projector = Projector.from_config(proj_cfg, T_cam_proj)
        self.projector_enabled = False
        self.texture = noise_field(seed)
        self.glare_texture = noise_field(seed + 1)
        self.materials = {b: (TABLE if name == 'table' else PAINT)
                          for name, b in self.cell.static_bodies.items()}
        for body in self.cell.arms.values():
            self.materials[body] = PLASTIC
        self.lighting = random_lighting(np.random.default_rng(seed))
        self.scene = None
        self.parts = []
        self.clutter = []
        self._ideal = None
        self._version = 0

    # --- scenes --------------------------------------------------------------------------
    def clear_parts(self) -> None:
        """Remove every workpiece and the clutter from the world."""
        for body in [part.body for part in self.parts] + self.clutter:
            p.removeBody(body, physicsClientId=self.cell.client)
            self.materials.pop(body, None)
        self.parts = []
        self.clutter = []
        self._version += 1

    def add_clutter(self, rng, placed, count) -> list:
        """Static shop-floor clutter on the table (bolts, nuts, offcuts of tube, cable duct,
        a marker pen) in varied paints, kept off the workpieces (``placed``: (centre, radius)
        circles) and off the jig. Returns the body ids."""
        c = self.cell.client
        (x0, x1), (y0, y1) = TARGET_AREA
        bodies = []
        for _ in range(count):
            kind = rng.choice(['box', 'cylinder', 'tube'])
            size = rng.uniform(0.006, 0.03, 3)
            colour = [*rng.choice([[0.8, 0.35, 0.05], [0.1, 0.1, 0.1], [0.15, 0.3, 0.7],
                                   [0.75, 0.7, 0.1], [0.45, 0.45, 0.42]]), 1.0]
            if kind == 'box':
                half = [size[0] * 2, size[1], size[2] / 2]
                vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=colour,
                                          physicsClientId=c)
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
                radius, z = float(np.hypot(half[0], half[1])), half[2]
                orn = p.getQuaternionFromEuler([0, 0, rng.uniform(-np.pi, np.pi)])
            else:
                r, length = size[0], size[1] * 3
                vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=length,
                                          rgbaColor=colour, physicsClientId=c)
                col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=length,
                                             physicsClientId=c)
                lying = kind == 'tube'
                radius = float(np.hypot(r, length / 2)) if lying else r
                z = r if lying else length / 2
                orn = p.getQuaternionFromEuler([np.pi / 2 if lying else 0.0, 0,
                                                rng.uniform(-np.pi, np.pi)])
            for _attempt in range(20):
                xy = np.array([rng.uniform(x0 - 0.15, x1 + 0.15), rng.uniform(y0 - 0.1, y1 + 0.1)])
                if all(np.linalg.norm(xy - cc) > rc + radius + 0.01 for cc, rc in placed) \
                        and self._clear_of_jig(xy, radius):
                    break
            else:
                p.removeCollisionShape(col, physicsClientId=c)
                continue
            body = p.createMultiBody(0.0, col, vis, basePosition=[xy[0], xy[1], z],
                                     baseOrientation=orn, physicsClientId=c)
            self.materials[body] = PAINT if kind != 'tube' else METAL
            placed.append((xy, radius))
            bodies.append(body)
        self.clutter += bodies
        self._version += 1
        return bodies

    def add_part(self, part, T_world_part, rng, static=False) -> PartInScene:
        """Spawn a workpiece at a pose, with a randomised metal finish."""
        body = wpl.spawn(self.cell.client, part, T_world_part, static=static)
        mat = Material(diffuse=METAL.diffuse, ks=float(rng.uniform(0.5, 1.0)),
                       shininess=float(rng.uniform(30, 90)),
                       mirror=float(rng.uniform(0.5, 1.0)),
                       roughness=float(rng.uniform(0.03, 0.1)), texture=METAL.texture)
        placed = PartInScene(part, body, np.asarray(T_world_part, float), mat,
                             float(rng.uniform(0.6, 1.0)))
        self.materials[body] = mat
        self.parts.append(placed)
        self._version += 1
        return placed

    def new_scene(self, seed: int, distractors=None, kind=None, settle=1.0) -> SceneInfo:
        """A seeded scene: a target, 0 to 4 distractors around it (sometimes touching its
        neighbourhood), new light and glare, ``settle`` seconds of physics for the parts to
        come to rest, and the carry arm at a view pose above the target."""
        rng = np.random.default_rng(seed)
        self.clear_parts()
        self.lighting = random_lighting(rng)
        target_part = wpl.random_workpiece(rng, kind=kind)
        (x0, x1), (y0, y1) = TARGET_AREA
        tx, ty, tyaw = rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)
        target = self.add_part(target_part, wpl.resting_transform(target_part, tx, ty, tyaw),
                               rng)
        placed = [(np.array([tx, ty]), _radius(target_part))]
        n_distractors = int(rng.integers(0, 5)) if distractors is None else int(distractors)
        others = []
        for _ in range(n_distractors):
            part = wpl.random_workpiece(rng)
            r = _radius(part)
            for _attempt in range(30):
                ang = rng.uniform(-np.pi, np.pi)
                # Half of them close enough to touch the target's neighbourhood.
                gap = rng.uniform(0.002, 0.02) if rng.random() < 0.5 else rng.uniform(0.02, 0.1)
                centre = np.array([tx, ty]) + (placed[0][1] + r + gap) * np.array(
                    [np.cos(ang), np.sin(ang)])
                if all(np.linalg.norm(centre - c) > rc + r + 0.002 for c, rc in placed) \
                        and self._clear_of_jig(centre, r):
                    break
            else:
                continue
            placed.append((centre, r))
            T = wpl.resting_transform(part, centre[0], centre[1], rng.uniform(-np.pi, np.pi))
            others.append(self.add_part(part, T, rng))
        # Clutter from its own random stream, so that it never changes the workpieces of a seed.
        clutter_rng = np.random.default_rng([seed, 7])
        self.add_clutter(clutter_rng, placed, int(clutter_rng.integers(0, 6)))
        self.cell.step(int(round(settle / self.cell.time_step)))  # let physics settle them
        for part in self.parts:
            part.T_world_part = wpl.part_pose(self.cell.client, part.body)
        view = self.view_pose(target, rng)
        self.scene = SceneInfo(seed, target, others, view)
        return self.scene

    def _clear_of_jig(self, centre, radius, margin=0.01) -> bool:
        """Whether a footprint circle keeps ``margin`` m off the jig (where parts go)."""
        j = self.cell.cfg['world']['jig']
        half = np.asarray(j['size'][:2]) / 2
        d = np.maximum(np.abs(np.asarray(centre) - np.asarray(j['position'][:2])) - half, 0.0)
        return bool(np.linalg.norm(d) > radius + margin)

    def view_pose(self, target: PartInScene, rng, distance=None) -> np.ndarray:
        """Carry-arm joints that put the camera about ``distance`` (default 0.37 to 0.43 m)
        above the target, tilted up to 12 degrees, the target near the image centre."""
        kin = self.cell.kinematics['carry_arm']
        T_tool_cam = self.cell.tool_frames['camera_optical_frame']
        centre = transform_points(target.T_world_part, target.part.com[None])[0]
        centre[2] = max(centre[2], 0.0)
        seed_q = np.asarray(self.cell.cfg['carry_arm']['home'], float)
        for _ in range(50):
            dist = distance or rng.uniform(0.37, 0.43)
            tilt, azimuth = np.radians(rng.uniform(0, 12)), rng.uniform(-np.pi, np.pi)
            direction = np.array([np.sin(tilt) * np.cos(azimuth),
                                  np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])
            aim = centre + np.r_[rng.uniform(-0.015, 0.015, 2), 0.0]
            yaw = rng.uniform(-0.5, 0.5)
            up = np.array([np.cos(yaw), np.sin(yaw), 0.0])  # image up roughly along +x
            R = look_at_rotation(direction, up)
            T_world_cam = make_transform(R, aim - dist * direction)
            try:
                q = kin.ik(T_world_cam @ np.linalg.inv(T_tool_cam), seed_q).q
            except IKError:
                continue
            self.cell.set_joints('carry_arm', q)
            self._version += 1
            return q
        raise IKError('no reachable view pose above the target')

    # --- capture -------------------------------------------------------------------------
    def _ideal_render(self) -> _Ideal:
        """Ideal render of the current view (cached until the view or the scene changes)."""
        T = self.cell.camera_pose()
        key = self._view_key(T)
        if self._ideal is not None and _same_view(self._ideal.key, key):
            return self._ideal
        model = self.camera_model
        albedo, depth, seg = render_pass(self.cell.client, T, model)
        frame = surface_frame(depth, seg, model, T)
        lamp_visible = shadow_test(self.cell.client, frame, self.lighting.lamp)
        radiance = shade(albedo, frame, self.lighting, self.materials, PAINT, lamp_visible,
                         self.texture, self.glare_texture)
        reflectance = np.full(seg.shape, 0.7, np.float32)
        for part in self.parts:
            reflectance[seg == part.body] = part.stripe_reflectance
        stripes, intensity, index = self.projector.radiance(self.cell.client, frame, T,
                                                            reflectance)
        d = self.distortion
        self._ideal = _Ideal(key, radiance, stripes,
                             d.labels(index.astype(np.int32)).astype(np.int16),
                             d.depth(depth, seg), d.labels(seg),
                             auto_exposure(radiance, self.lighting))
        return self._ideal

    def prerender(self):
        """Render the current view's ideal layers and their noise-free sensor images (both
        projector states) now: they are reused by the next captures until the view or a part
        moves. Returns the layers."""
        ideal = self._ideal_render()
        for on in (False, True):
            self._exposed(ideal, on)
        return ideal

    def _exposed(self, ideal: _Ideal, on: bool) -> np.ndarray:
        """The optics' image (``rendering.optics``) of a view with the projector on or off,
        made once per view: a frame then only draws its noise."""
        if on not in ideal.exposed:
            radiance = ideal.radiance + ideal.stripes if on else ideal.radiance
            ideal.exposed[on] = optics(radiance, self.camera_model, self.distortion,
                                       self.lighting, gain=ideal.gain)
        return ideal.exposed[on]

    def _view_key(self, T_world_cam) -> tuple:
        """What the ideal render depends on: the scene's version, the camera pose (4 x 4),
        where the parts are (P x 7: position m, quaternion x, y, z, w) and their radii (P, m);
        ``_same_view`` compares two of them."""
        poses = [p.getBasePositionAndOrientation(part.body, physicsClientId=self.cell.client)
                 for part in self.parts]
        return (self._version, np.array(T_world_cam, float),
                np.array([[*pos, *orn] for pos, orn in poses], float).reshape(-1, 7),
                np.array([_radius(part.part) for part in self.parts], float))

    def capture(self, rng=None, projector_on=None, exposure=1.0) -> Capture:
        """One sensor frame of the current view, with the projector as set (or as given);
        ``exposure`` multiplies the auto exposure (``rendering.read_out``)."""
        t0 = time.perf_counter()
        rng = rng or np.random.default_rng()
        on = self.projector_enabled if projector_on is None else projector_on
        ideal = self._ideal_render()
        image = read_out(self._exposed(ideal, on), rng, exposure=exposure)
        q = self.cell.joints('carry_arm')
        names = self.cell.joint_names('carry_arm')
        return Capture(image, ideal.depth, ideal.instance,
                       ideal.stripe_index if on else np.full_like(ideal.stripe_index, -1),
                       self.cell.camera_pose(), dict(zip(names, map(float, q))), on,
                       time.perf_counter() - t0, float(exposure))

    def target_truth(self) -> dict:
        """The target's ground truth in the world: planes (n . x = d), pose, com, mass."""
        t = self.scene.target
        T = wpl.part_pose(self.cell.client, t.body)  # where physics has it now
        return {'planes': [{'normal': [float(v) for v in pl['normal']],
                            'offset': float(pl['offset'])}
                           for pl in wpl.top_planes(t.part, T)],
                'T_world_part': [float(v) for v in T.ravel()],
                'com': [float(v) for v in transform_points(T, t.part.com[None])[0]],
                'mass': float(t.part.mass), 'kind': t.part.kind, 'name': t.part.name,
                'body': int(t.body)}

    def close(self) -> None:
        """Release the physics client."""
        self.cell.close()


def _same_view(a, b, camera_tol=1e-6, part_tol=5e-5) -> bool:
    """Whether two view keys (``SimCell._view_key``) render alike: the same scene version,
    the camera within ``camera_tol`` (per matrix entry) and no point of any part moved more
    than ``part_tol`` m (its centre's shift plus the rotation angle times its radius; 50 um is
    a fifth of a pixel at the working distance). A tolerance against the rendered view, not
    rounding: resting parts jitter and rock by micrometres, and rounded values near a rounding
    boundary flip, which forced a full render (seconds) at nearly every frame."""
    if a[0] != b[0] or a[2].shape != b[2].shape:
        return False
    if np.max(np.abs(a[1] - b[1])) > camera_tol:
        return False
    cos_half = np.clip(np.abs(np.sum(a[2][:, 3:] * b[2][:, 3:], axis=1)), 0.0, 1.0)
    moved = np.linalg.norm(a[2][:, :3] - b[2][:, :3], axis=1) + 2 * np.arccos(cos_half) * a[3]
    return bool(np.all(moved <= part_tol))


def _radius(part) -> float:
    """Radius of the part's footprint around its centre of mass (m)."""
    v = np.asarray(part.vertices)[:, :2] - np.asarray(part.com)[:2]
    return float(np.max(np.linalg.norm(v, axis=1)))
