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
import numba
import numpy as np

from workpiece_grasp.core.geometry import look_at_rotation, make_transform

from .camera import CameraModel, back_project, render_pass

__all__ = ['Material', 'Lighting', 'random_lighting', 'SurfaceFrame', 'surface_frame',
           'shade', 'shadow_test', 'sensor', 'optics', 'read_out', 'noise_field',
           'auto_exposure']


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
    far = np.where(np.isfinite(depth_src), depth_src, np.inf).astype(np.float32)
    out = np.empty(points.shape[:2], np.float32)
    _visibility_kernel(np.ascontiguousarray(points, np.float32), T, far, np.float32(model.fx),
                       np.float32(model.fy), np.float32(model.cx), np.float32(model.cy),
                       np.float32(bias), 1 if pcf else 0, out)
    return out


@numba.njit(cache=True, fastmath=True)
def _visibility_kernel(points, T, far, fx, fy, cx, cy, bias, radius, out):
    h, w, _ = points.shape
    sh, sw = far.shape
    for v in range(h):
        for u in range(w):
            X, Y, Z = points[v, u, 0], points[v, u, 1], points[v, u, 2]
            x = T[0, 0] * X + T[0, 1] * Y + T[0, 2] * Z + T[0, 3]
            y = T[1, 0] * X + T[1, 1] * Y + T[1, 2] * Z + T[1, 3]
            z = T[2, 0] * X + T[2, 1] * Y + T[2, 2] * Z + T[2, 3]
            if z <= 0:
                out[v, u] = 1.0
                continue
            us = fx * x / z + cx
            vs = fy * y / z + cy
            if us < 0 or us > sw - 1 or vs < 0 or vs > sh - 1:
                out[v, u] = 1.0
                continue
            threshold = z - bias * (1 + 2 * z)
            ui, vi = int(np.floor(us + 0.5)), int(np.floor(vs + 0.5))
            lit, n = 0.0, 0
            for dv in range(-radius, radius + 1):
                for du in range(-radius, radius + 1):
                    a = min(max(vi + dv, 0), sh - 1)
                    b = min(max(ui + du, 0), sw - 1)
                    lit += far[a, b] >= threshold
                    n += 1
            out[v, u] = lit / n


def shade(albedo_u8, frame: SurfaceFrame, lighting: Lighting, materials: dict,
          default: Material, lamp_visible, texture, glare_texture) -> np.ndarray:
    """Linear radiance image (H x W x 3 float32) of the ambient scene (projector off)."""
    ids, inverse = np.unique(frame.seg, return_inverse=True)
    table = np.array([[getattr(materials.get(int(i), default), n) for n in _MATERIAL_FIELDS]
                      for i in ids], np.float32)
    out = np.empty(albedo_u8.shape, np.float32)
    _shade_kernel(albedo_u8, frame.points, frame.normals, frame.view, frame.valid,
                  lamp_visible.astype(np.float32), inverse.reshape(frame.seg.shape).astype(
                      np.int32), table, texture, glare_texture,
                  np.asarray(lighting.lamp, np.float32), np.float32(lighting.lamp_intensity),
                  np.float32(lighting.ambient), np.asarray(lighting.panels, np.float32), out)
    return out


_MATERIAL_FIELDS = ('diffuse', 'ks', 'shininess', 'mirror', 'roughness', 'texture')


@numba.njit(cache=True, fastmath=True)
def _texel(tex, x, y):
    """Bilinear lookup of a tileable texture at texel coordinates, wrapping."""
    n, m = tex.shape
    fx, fy = np.floor(x), np.floor(y)
    ax, ay = x - fx, y - fy
    i0, j0 = int(fy) % n, int(fx) % m
    i1, j1 = (i0 + 1) % n, (j0 + 1) % m
    return ((1 - ay) * ((1 - ax) * tex[i0, j0] + ax * tex[i0, j1])
            + ay * ((1 - ax) * tex[i1, j0] + ax * tex[i1, j1]))


@numba.njit(cache=True, fastmath=True)
def _smooth(x):
    x = min(max(x + 0.5, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@numba.njit(cache=True, fastmath=True)
def _shade_kernel(albedo, points, normals, view, valid, lamp_visible, material, table,
                  texture, glare_texture, lamp, power, ambient, panels, out):
    """Per pixel: albedo with a world-fixed texture (stains, then brushing along x) x (ambient
    + Lambert x lamp visibility / r^2), a Blinn-Phong highlight on the roughened normal (a
    gentle low-frequency tilt fixed to the world: warped sheet, uneven polish), and mirror
    glare of the ceiling fixtures (the view ray reflected on the roughened normal hitting a
    fixture's rectangle, with soft edges that widen with roughness and range)."""
    h, w = valid.shape
    for v in range(h):
        for u in range(w):
            if not valid[v, u]:
                for c in range(3):
                    out[v, u, c] = ambient * 0.3
                continue
            kd, ks, shin, mirror, rough, tk = table[material[v, u]]
            X, Y, Z = points[v, u, 0], points[v, u, 1], points[v, u, 2]
            tex = (_texel(texture, X * 300.0, Y * 300.0)
                   + 0.3 * _texel(texture, X * 2500.0 + 50.0, Y * 150.0))
            gain = min(max(1.0 + tk * 0.25 * tex, 0.2), 2.0) / 255.0
            gx = _texel(glare_texture, X * 120.0, Y * 120.0)
            gy = _texel(glare_texture, Y * 120.0 + 97.0, X * 120.0 + 31.0)
            nx, ny, nz = normals[v, u, 0], normals[v, u, 1], normals[v, u, 2]
            rx, ry, rz = nx + 0.25 * rough * gx, ny + 0.25 * rough * gy, nz
            inv = 1.0 / (np.sqrt(rx * rx + ry * ry + rz * rz) + 1e-12)
            rx, ry, rz = rx * inv, ry * inv, rz * inv
            lx, ly, lz = lamp[0] - X, lamp[1] - Y, lamp[2] - Z
            d2 = lx * lx + ly * ly + lz * lz
            inv = 1.0 / np.sqrt(d2)
            lx, ly, lz = lx * inv, ly * inv, lz * inv
            fall = power / max(d2, 0.05)
            lit = lamp_visible[v, u]
            ndotl = min(max(nx * lx + ny * ly + nz * lz, 0.0), 1.0)
            vx, vy, vz = view[v, u, 0], view[v, u, 1], view[v, u, 2]
            hx, hy, hz = lx - vx, ly - vy, lz - vz
            inv = 1.0 / (np.sqrt(hx * hx + hy * hy + hz * hz) + 1e-12)
            ndoth = min(max((rx * hx + ry * hy + rz * hz) * inv, 0.0), 1.0)
            spec = 0.0
            if ndotl > 0.0:
                spec = ks * ndoth ** shin * fall
            direct = kd * ndotl * fall
            # Mirror glare.
            dn = vx * rx + vy * ry + vz * rz
            qx, qy, qz = vx - 2 * dn * rx, vy - 2 * dn * ry, vz - 2 * dn * rz
            glare = 0.0
            if qz > 1e-9:
                for k in range(panels.shape[0]):
                    cx, cy, cz, hx_, hy_, pw = panels[k]
                    t = (cz - Z) / qz
                    if t <= 0.0:
                        continue
                    soft = 0.02 + 2.0 * rough * t
                    ex = hx_ - abs(X + t * qx - cx)
                    ey = hy_ - abs(Y + t * qy - cy)
                    glare += pw * _smooth(ex / soft) * _smooth(ey / soft)
            light = ambient + direct * lit
            spec *= lit
            out[v, u, 0] = albedo[v, u, 0] * gain * light + spec + mirror * glare
            out[v, u, 1] = albedo[v, u, 1] * gain * light + spec + mirror * glare * 0.98
            out[v, u, 2] = albedo[v, u, 2] * gain * light + spec + mirror * glare * 0.95


def auto_exposure(radiance, lighting: Lighting, target=0.22) -> float:
    """Exposure gain that puts the scene's median radiance at ``target`` of full scale (what a
    camera's auto-exposure does), times the lighting's own exposure error."""
    median = float(np.median(radiance[::8, ::8].mean(axis=-1)))
    return lighting.exposure * target / max(median, 1e-3)


def sensor(radiance, model: CameraModel, distortion, lighting: Lighting, rng, gain=1.0,
           blur_sigma=0.7, full_well=2000.0, read_noise=2.5) -> np.ndarray:
    """From linear radiance (ideal geometry) to the 8-bit RGB the sensor delivers: exposure
    ``gain``, vignetting (cos^4), lens distortion, blur, shot noise (Poisson in its Gaussian
    limit: a full well of ``full_well`` electrons at twice full scale, so counts are
    hundreds) and read noise, gamma 1/2.2, saturation. ``rng`` seeds the noise. The same as
    ``read_out(optics(...), rng)``: a caller that takes many frames of one view keeps the
    optics' image and reads it out per frame."""
    return read_out(optics(radiance, model, distortion, lighting, gain, blur_sigma), rng,
                    full_well, read_noise)


def optics(radiance, model: CameraModel, distortion, lighting: Lighting, gain=1.0,
           blur_sigma=0.7) -> np.ndarray:
    """The noise-free part of ``sensor``: exposure ``gain``, vignetting, lens distortion and
    blur of H x W x 3 linear radiance; H x W x 3 float32, 1 = half the full well."""
    img = np.empty_like(radiance, dtype=np.float32)
    _expose(radiance.astype(np.float32, copy=False), np.float32(gain),
            np.float32(lighting.vignetting), np.float32(model.fx), np.float32(model.fy),
            np.float32(model.cx), np.float32(model.cy), img)
    return cv2.GaussianBlur(distortion.image(img), (0, 0), blur_sigma)


def read_out(img, rng, full_well=2000.0, read_noise=2.5, exposure=1.0) -> np.ndarray:
    """The noisy part of ``sensor``: shot and read noise, gamma, saturation of ``optics``'
    H x W x 3 float32 image; H x W x 3 uint8 RGB. ``rng`` seeds the noise. ``exposure``
    scales the exposure the optics' image was made with (a bracket's shorter frame: < 1):
    the light collected, so the shot noise, scales with it."""
    if not exposure > 0:
        raise ValueError(f'exposure must be > 0, not {exposure}')
    h, w = img.shape[:2]
    out = np.empty((h, w, 3), np.uint8)
    table = _noise_table(h * w * 3)
    _read_out(img, np.float32(exposure), np.float32(full_well * 0.5), np.float32(read_noise),
              _GAMMA_LUT, table, np.int64(rng.integers(0, table.size - h * w * 3)), out)
    return out


_NOISE = {}


def warm_noise(width, height) -> None:
    """Draw the noise table of an image size and load the compiled read-out kernels now:
    otherwise the first frame pays for both (hundreds of ms)."""
    _noise_table(width * height * 3)
    tiny = np.zeros((2, 2, 3), np.float32)
    _expose(tiny, np.float32(1), np.float32(0), np.float32(1), np.float32(1), np.float32(0),
            np.float32(0), tiny.copy())
    _read_out(tiny, np.float32(1), np.float32(1), np.float32(1), _GAMMA_LUT, _noise_table(12),
              np.int64(0), np.empty((2, 2, 3), np.uint8))


def _noise_table(n) -> np.ndarray:
    """Standard normal samples, drawn once per image size (plus a margin): each frame reads
    them from its own random offset, which is as white within a frame and far cheaper than
    drawing millions of normals per frame."""
    if n not in _NOISE:
        _NOISE[n] = np.random.default_rng(12345).standard_normal(n + 1_000_003,
                                                                 dtype=np.float32)
    return _NOISE[n]


# Linear full scale [0, 1] in 4096 steps to gamma-encoded 8 bits (rounded).
_GAMMA_LUT = np.round(255.0 * np.linspace(0.0, 1.0, 4096) ** (1 / 2.2)).astype(np.uint8)


@numba.njit(cache=True, fastmath=True)
def _expose(radiance, gain, vignetting, fx, fy, cx, cy, out):
    h, w, _ = radiance.shape
    for v in range(h):
        y = (v - cy) / fy
        for u in range(w):
            x = (u - cx) / fx
            r2 = x * x + y * y
            k = gain * ((1.0 - vignetting) + vignetting / ((1.0 + r2) * (1.0 + r2)))
            for c in range(3):
                out[v, u, c] = radiance[v, u, c] * k


@numba.njit(cache=True, fastmath=True)
def _read_out(img, exposure, full_scale, read_noise, lut, noise, offset, out):
    h, w, _ = img.shape
    top = lut.shape[0] - 1
    k = offset
    for v in range(h):
        for u in range(w):
            for c in range(3):
                e = min(max(img[v, u, c] * exposure, 0.0), 4.0) * full_scale
                e += np.sqrt(e + read_noise * read_noise) * noise[k]
                k += 1
                i = int(e / full_scale * top + 0.5)
                out[v, u, c] = lut[min(max(i, 0), top)]
