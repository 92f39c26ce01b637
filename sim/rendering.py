"""How the sim's camera forms an industrial image from the PyBullet render passes.

TinyRenderer gives the ideal geometry (unlit albedo, depth, body ids); the light transport is
done here, in linear radiance, per pixel:

- a point lamp at a varying position: Lambert diffuse with 1/r^2 fall-off, Blinn-Phong
  highlights, and cast shadows from a shadow map (a depth pass seen from the lamp);
- mirror-like glare: the view ray reflected at each surface (normals roughened by a
  world-fixed noise field) hits rectangular ceiling fixtures, giving the bright, blotchy
  patches that polished tables and sheet metal show;
- a brushed / stained texture fixed to the world, so that the table is not a flat colour;
- the stripe projector (``projector.py``) adds its light in the same radiance units;
- the lens: vignetting (cos^4), distortion (``DistortionMap``), a slight blur; the sensor:
  shot and read noise, exposure, gamma, 8-bit quantisation with saturation.
"""
from dataclasses import dataclass, field

import cv2
import numpy as np

from workpiece_grasp.core.geometry import look_at_rotation, make_transform

from .camera import CameraModel, back_project, render_pass

__all__ = ['Material', 'Lighting', 'random_lighting', 'SurfaceFrame', 'surface_frame',
           'shade', 'shadow_test', 'sensor', 'noise_field', 'auto_exposure']


@dataclass(frozen=True)
class Material:
    """Reflectance of a body: diffuse scale, Blinn-Phong (ks, shininess), mirror glare
    strength, normal roughness (rad) and texture contrast."""

    diffuse: float = 1.0
    ks: float = 0.15
    shininess: float = 30.0
    mirror: float = 0.0
    roughness: float = 0.05
    texture: float = 0.0


@dataclass
class Lighting:
    """The lamp (world position, m; intensity), the ambient level, the glare fixtures
    (``panels``: rows of centre x, y, z, half sizes hx, hy, radiance) and the exposure."""

    lamp: np.ndarray
    lamp_intensity: float
    ambient: float
    panels: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    exposure: float = 1.0
    vignetting: float = 1.0


def random_lighting(rng: np.random.Generator, centre=(0.5, 0.2)) -> Lighting:
    """Uneven shop-floor light: a lamp somewhere above the work area, 1 to 3 fixtures."""
    cx, cy = centre
    lamp = np.array([cx + rng.uniform(-0.7, 0.7), cy + rng.uniform(-0.7, 0.7),
                     rng.uniform(0.7, 1.6)])
    n_panels = int(rng.integers(1, 4))
    panels = np.column_stack([
        cx + rng.uniform(-0.5, 0.5, n_panels), cy + rng.uniform(-0.5, 0.5, n_panels),
        rng.uniform(1.2, 2.2, n_panels), rng.uniform(0.05, 0.3, n_panels),
        rng.uniform(0.02, 0.12, n_panels), rng.uniform(0.8, 2.2, n_panels)])
    return Lighting(lamp=lamp, lamp_intensity=float(rng.uniform(0.8, 1.6)),
                    ambient=float(rng.uniform(0.12, 0.3)), panels=panels,
                    exposure=float(rng.uniform(0.85, 1.15)),
                    vignetting=float(rng.uniform(0.6, 1.0)))


def noise_field(seed: int, size=256) -> np.ndarray:
    """A tileable smooth noise texture (size x size, zero mean, unit std), made from a few
    octaves of blurred white noise; fixed by ``seed``."""
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(size)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    out = np.zeros((size, size))
    for octave, weight in ((4, 1.0), (12, 0.5), (40, 0.25)):
        # A Gaussian blur done in the Fourier domain is periodic, so the texture tiles.
        sigma = size / octave / 2
        white = np.fft.fft2(rng.standard_normal((size, size)))
        out += weight * np.real(np.fft.ifft2(white * np.exp(-2 * (np.pi * sigma) ** 2 * f2)))
    out = (out - out.mean()).astype(np.float32)
    return out / out.std()


def _sample(texture, u, v):
    """Bilinear lookup of a tileable texture at texel coordinates (wrapping)."""
    return cv2.remap(texture, np.mod(u, texture.shape[1]).astype(np.float32),
                     np.mod(v, texture.shape[0]).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_WRAP)


@dataclass
class SurfaceFrame:
    """Per-pixel geometry of an ideal render: world points (H x W x 3), unit world normals
    facing the camera, unit view directions (camera to point), the camera-frame points and
    the body ids; ``valid`` where something was hit."""

    points: np.ndarray
    normals: np.ndarray
    view: np.ndarray
    points_cam: np.ndarray
    seg: np.ndarray
    valid: np.ndarray


def surface_frame(depth, seg, model: CameraModel, T_world_cam) -> SurfaceFrame:
    """World geometry of every pixel of an ideal render (depth in m along optical z)."""
    valid = np.isfinite(depth)
    d = np.where(valid, depth, model.far).astype(np.float32)
    pc = back_project(d, model)
    # Normals from the depth image: cross product of the central differences in u and v.
    du = np.zeros_like(pc)
    dv = np.zeros_like(pc)
    du[:, 1:-1] = pc[:, 2:] - pc[:, :-2]
    dv[1:-1, :] = pc[2:, :] - pc[:-2, :]
    n = np.cross(dv, du)
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    flip = np.sum(n * pc, axis=-1) > 0
    n[flip] *= -1
    R = np.asarray(T_world_cam)[:3, :3].astype(np.float32)
    t = np.asarray(T_world_cam)[:3, 3].astype(np.float32)
    pw = pc @ R.T + t
    nw = n @ R.T
    view = pc / (np.linalg.norm(pc, axis=-1, keepdims=True) + 1e-12)
    return SurfaceFrame(pw, nw, view @ R.T, pc, seg, valid)


def shadow_test(client, frame: SurfaceFrame, source, size=768, bias=0.002,
                penumbra_px=2.0) -> np.ndarray:
    """How much of the lamp at ``source`` (world, m) each pixel's surface point sees: a
    depth pass from ``source`` (a shadow map whose field of view is fitted to the points in
    view, so that its texels stay small), sampled with a 3 x 3 percentage-closer filter and
    softened by ``penumbra_px``. Returns H x W float32 in [0, 1]."""
    pts = frame.points[frame.valid]
    if pts.size == 0:
        return np.ones(frame.valid.shape, np.float32)
    source = np.asarray(source, float)
    target = pts.mean(axis=0)
    forward = target - source
    up = [0, 0, 1] if abs(forward[2]) < 0.9 * np.linalg.norm(forward) else [1, 0, 0]
    T_world_src = make_transform(look_at_rotation(forward, up), source)
    local = (pts[::97] - source) @ T_world_src[:3, :3]
    half = np.arctan(np.max(np.abs(local[:, :2]) / np.maximum(local[:, 2:], 1e-6))) + 0.03
    f = size / 2 / np.tan(min(half, np.radians(75)))
    model = CameraModel(size, size, f, f, (size - 1) / 2, (size - 1) / 2, near=0.05, far=5.0)
    _, depth_src, _ = render_pass(client, T_world_src, model, colour=False)
    lit = visibility_from(depth_src, model, T_world_src, frame.points, bias, pcf=True)
    return cv2.GaussianBlur(lit, (0, 0), penumbra_px) if penumbra_px > 0 else lit


def visibility_from(depth_src, model: CameraModel, T_world_src, points, bias,
                    pcf=False) -> np.ndarray:
    """1 where ``points`` (H x W x 3 world) are not behind the surface in ``depth_src`` (a
    depth pass of ``model`` at ``T_world_src``), 0 where occluded; outside its view: 1. With
    ``pcf`` the test is averaged over the 3 x 3 neighbouring texels (soft shadow edges)."""
    T = np.linalg.inv(T_world_src).astype(np.float32)
    ps = points @ T[:3, :3].T + T[:3, 3]
    z = ps[..., 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        u = model.fx * ps[..., 0] / z + model.cx
        v = model.fy * ps[..., 1] / z + model.cy
    inside = (z > 0) & (u >= 0) & (u <= model.width - 1) & (v >= 0) & (v <= model.height - 1)
    far = np.where(np.isfinite(depth_src), depth_src, np.inf).astype(np.float32)
    threshold = z - bias * (1 + 2 * z)
    offsets = [(du, dv) for du in (-1, 0, 1) for dv in (-1, 0, 1)] if pcf else [(0, 0)]
    lit = np.zeros(z.shape, np.float32)
    for du, dv in offsets:
        ui = np.clip(np.round(u) + du, 0, model.width - 1).astype(np.int32)
        vi = np.clip(np.round(v) + dv, 0, model.height - 1).astype(np.int32)
        lit += (far[vi, ui] >= threshold)
    lit /= len(offsets)
    return np.where(inside, lit, 1.0).astype(np.float32)


def shade(albedo_u8, frame: SurfaceFrame, lighting: Lighting, materials: dict,
          default: Material, lamp_visible, texture, glare_texture) -> np.ndarray:
    """Linear radiance image (H x W x 3 float32) of the ambient scene (projector off)."""
    h, w = frame.seg.shape
    albedo = albedo_u8.astype(np.float32) / 255.0
    props = _material_maps(frame.seg, materials, default)
    diffuse_k, ks, shin, mirror, rough, tex_k = props
    # A world-fixed texture: stains and brushing that move with the table, not the image.
    tex = (_sample(texture, frame.points[..., 0] * 300.0, frame.points[..., 1] * 300.0)
           + 0.3 * _sample(texture, frame.points[..., 0] * 2500.0 + 50.0,
                           frame.points[..., 1] * 150.0))  # stains, then brushing along x
    albedo *= np.clip(1.0 + tex_k * 0.25 * tex, 0.2, 2.0)[..., None]
    n = frame.normals
    # Roughened normals for glare: a gentle, low-frequency tilt fixed to the world (warped
    # sheet, uneven polish); the finer roughness blurs the reflection instead (below).
    gx = _sample(glare_texture, frame.points[..., 0] * 120.0, frame.points[..., 1] * 120.0)
    gy = _sample(glare_texture, frame.points[..., 1] * 120.0 + 97.0,
                 frame.points[..., 0] * 120.0 + 31.0)
    n_r = n.copy()
    n_r[..., 0] += 0.25 * rough * gx
    n_r[..., 1] += 0.25 * rough * gy
    n_r /= np.linalg.norm(n_r, axis=-1, keepdims=True) + 1e-12
    to_lamp = lighting.lamp.astype(np.float32) - frame.points
    dist2 = np.sum(to_lamp * to_lamp, axis=-1)
    L = to_lamp / np.sqrt(dist2)[..., None]
    falloff = lighting.lamp_intensity / np.maximum(dist2, 0.05)
    ndotl = np.clip(np.sum(n * L, axis=-1), 0.0, 1.0)
    H = L - frame.view
    H /= np.linalg.norm(H, axis=-1, keepdims=True) + 1e-12
    ndoth = np.clip(np.sum(n_r * H, axis=-1), 0.0, 1.0)
    spec = ks * ndoth ** shin * falloff * lamp_visible * (ndotl > 0)
    direct = diffuse_k * ndotl * falloff * lamp_visible
    radiance = albedo * (lighting.ambient + direct)[..., None] + spec[..., None]
    # Mirror glare from the ceiling fixtures.
    d = frame.view
    r = d - 2 * np.sum(d * n_r, axis=-1, keepdims=True) * n_r
    glare = np.zeros((h, w), np.float32)
    for cx, cy, cz, hx, hy, power in lighting.panels:
        with np.errstate(divide='ignore', invalid='ignore'):
            s = (cz - frame.points[..., 2]) / r[..., 2]
        hit_x = frame.points[..., 0] + s * r[..., 0] - cx
        hit_y = frame.points[..., 1] + s * r[..., 1] - cy
        soft = 0.02 + 2.0 * rough * np.abs(s)  # the reflection blurs with roughness and range
        inside = (_smoothstep((hx - np.abs(hit_x)) / soft)
                  * _smoothstep((hy - np.abs(hit_y)) / soft))
        glare += np.where((s > 0) & np.isfinite(s), power * inside, 0.0).astype(np.float32)
    radiance += (mirror * glare)[..., None] * np.array([1.0, 0.98, 0.95], np.float32)
    radiance[~frame.valid] = lighting.ambient * 0.3
    return radiance


def _smoothstep(x):
    x = np.clip(x + 0.5, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _material_maps(seg, materials: dict, default: Material):
    """Per-pixel material parameters by body id (a lookup table over the ids present)."""
    ids = np.unique(seg)
    maps = []
    for name in ('diffuse', 'ks', 'shininess', 'mirror', 'roughness', 'texture'):
        lut = {int(i): getattr(materials.get(int(i), default), name) for i in ids}
        out = np.full(seg.shape, getattr(default, name), np.float32)
        for i, value in lut.items():
            out[seg == i] = value
        maps.append(out)
    return maps


def auto_exposure(radiance, lighting: Lighting, target=0.22) -> float:
    """Exposure gain that puts the scene's median radiance at ``target`` of full scale (what a
    camera's auto-exposure does), times the lighting's own exposure error."""
    median = float(np.median(radiance[::8, ::8].mean(axis=-1)))
    return lighting.exposure * target / max(median, 1e-3)


def sensor(radiance, model: CameraModel, distortion, lighting: Lighting, rng, gain=1.0,
           blur_sigma=0.7, full_well=2000.0, read_noise=2.5) -> np.ndarray:
    """From linear radiance (ideal geometry) to the 8-bit RGB the sensor delivers: exposure
    ``gain``, vignetting, lens distortion, blur, shot + read noise, gamma 1/2.2, saturation."""
    h, w = radiance.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((u - model.cx) / model.fx) ** 2 + ((v - model.cy) / model.fy) ** 2
    cos4 = 1.0 / (1.0 + r2) ** 2
    vig = (1 - lighting.vignetting) + lighting.vignetting * cos4
    img = radiance * (vig * gain)[..., None]
    img = distortion.image(img.astype(np.float32))
    img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    electrons = np.clip(img, 0, 4.0) * full_well * 0.5
    electrons = rng.poisson(electrons).astype(np.float32)
    electrons += rng.normal(0.0, read_noise, electrons.shape).astype(np.float32)
    linear = np.clip(electrons / (full_well * 0.5), 0.0, None)
    out = 255.0 * np.clip(linear / 1.0, 0.0, 1.0) ** (1 / 2.2)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
