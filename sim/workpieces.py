"""Parametric, seeded sheet-metal workpieces for the simulated cell, and their PyBullet bodies.

Three families, like the paper's test parts: flat ``plate`` parts with holes and slots, ``bent``
parts with two flanges at a 20 to 70 degree bend (``mul01``) and ``outline`` parts with a
complicated boundary (``bridge01``: arches between legs, notches). Every part is a set of planar
faces (flanges) of one sheet thickness; each face is a polygon with holes in its own face frame
whose z = 0 plane is the TOP (camera-facing) surface, the sheet lying between z = -thickness and
z = 0.

Frames and units: SI (metres, kilograms). The part frame is the part's resting frame: its
x-y plane is the table top the part lies on (z up) and its origin the centre of the footprint's
bounding box, so ``resting_transform`` only places and turns it. Polygons are ``(K, 2)``
float64 rings without a repeated last vertex; outlines run counter-clockwise, holes clockwise.

Everything a generator returns follows from the ``np.random.Generator`` it is given: the same
generator state gives the same part, vertex for vertex.
"""
import itertools
import os
import shutil
import tempfile
from dataclasses import dataclass

import mapbox_earcut
import numpy as np
import pybullet as p
from scipy.spatial import ConvexHull

from workpiece_grasp.core.geometry import invert_transform, make_transform, quat_from_matrix

__all__ = ['Face', 'Workpiece', 'KINDS', 'STEEL_DENSITY', 'CUP_RADIUS', 'make_plate', 'make_bent',
           'make_outline', 'random_workpiece', 'plate_from_outline', 'spawn', 'part_pose',
           'resting_transform', 'top_planes', 'on_material', 'edge_distance', 'cup_positions',
           'footprint']

KINDS = ('plate', 'bent', 'outline')
STEEL_DENSITY = 7850.0           # kg/m^3
CUP_RADIUS = 0.020               # m, outer radius of the carry arm's cup (cell.yaml)
THICKNESSES = (0.0015, 0.002, 0.0025, 0.003)
COLLISION_MARGIN = 1e-4          # m; Bullet's default convex margin leaves thin parts 1 mm high

_CHORD = 0.0015                  # m, longest chord when a circle or arc becomes a polygon
_CUP_STEP = 0.002                # m, grid on which the cup test looks for a seat
_MAX_TRIES = 200
_CHUNK = 4096                    # points per block in the vectorised polygon queries
_OBJ_COUNTER = itertools.count()


@dataclass(frozen=True, eq=False)
class Face:
    """One planar flange of a sheet part.

    outline: (K, 2) float64, outer ring, counter-clockwise, face-local metres.
    holes: tuple of (Kh, 2) float64 rings (round holes, slots), clockwise, face-local metres.
    T_part_face: (4, 4) float64; the face-local x-y plane (z = 0) is the TOP surface and +z
        its outward normal; the material lies between z = -thickness and 0.
    bend_edges: indices i of outline edges (outline[i] -> outline[i + 1]) along which the face
        joins the other flange through the bend (no free sheet edge there, but still the end
        of this plane: ``edge_distance`` counts it).
    """

    outline: np.ndarray
    holes: tuple
    T_part_face: np.ndarray
    bend_edges: tuple = ()

    @property
    def area(self) -> float:
        """Area of the top surface in m^2 (outline minus holes)."""
        return _signed_area(self.outline) + sum(_signed_area(h) for h in self.holes)


@dataclass(frozen=True, eq=False)
class Workpiece:
    """A sheet part: its faces, mass properties, appearance and exact mesh (part frame).

    thickness: m; areal_density: kg/m^2 (STEEL_DENSITY * thickness).
    mass: kg; com: (3,) m; inertia: (3, 3) kg m^2 about the com, both in the part frame,
        integrated over the closed mesh (holes and the bend included).
    rgba: (4,) in [0, 1]; specular: (3,) in [0, 1].
    vertices: (V, 3) float64 m; normals: (V, 3) unit; indices: (F, 3) int32, counter-clockwise
        seen from outside. Flat-shaded: every planar patch has its own vertices.
    vertex_face: (V,) int32, the face whose TOP surface a vertex belongs to, -1 for bottom,
        walls and bend.
    collision_pieces: tuple of (Ki, 3) float64 point sets (part frame) whose convex hulls
        make up the dynamic collision shape (see ``spawn``).
    """

    name: str
    kind: str
    faces: tuple
    thickness: float
    areal_density: float
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    rgba: tuple
    specular: tuple
    vertices: np.ndarray
    normals: np.ndarray
    indices: np.ndarray
    vertex_face: np.ndarray
    collision_pieces: tuple


# --------------------------------------------------------------------------------------------
# Planar polygon helpers (face-local, metres)

def _signed_area(ring) -> float:
    x, y = np.asarray(ring, dtype=float).T
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _oriented(ring, ccw: bool) -> np.ndarray:
    ring = np.asarray(ring, dtype=float)
    return ring if (_signed_area(ring) > 0) == ccw else ring[::-1].copy()


def _arc(centre, radius, a0, a1) -> np.ndarray:
    """Points on a circular arc from angle a0 to a1 (rad), both ends included."""
    n = max(2, int(np.ceil(abs(a1 - a0) * radius / _CHORD)))
    a = np.linspace(a0, a1, n + 1)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])


def _circle(centre, radius) -> np.ndarray:
    n = int(np.clip(np.ceil(2 * np.pi * radius / _CHORD), 16, 64))
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])


def _slot(centre, length, width, angle) -> np.ndarray:
    """A stadium of overall length ``length`` and width ``width``, turned by ``angle``."""
    r, h = width / 2, (length - width) / 2
    ring = np.vstack([_arc((h, 0.0), r, -np.pi / 2, np.pi / 2)[:-1],
                      _arc((-h, 0.0), r, np.pi / 2, 3 * np.pi / 2)[:-1]])
    c, s = np.cos(angle), np.sin(angle)
    return ring @ np.array([[c, s], [-s, c]]) + np.asarray(centre, dtype=float)


def _corner(corner, prev_dir, next_dir, style, size) -> np.ndarray:
    """Replace a convex 90-degree corner by itself, a chamfer or a round of ``size`` m."""
    corner, u, v = (np.asarray(a, dtype=float) for a in (corner, prev_dir, next_dir))
    if style == 'sharp' or size <= 0:
        return corner[None]
    if style == 'chamfer':
        return np.array([corner - u * size, corner + v * size])
    centre = corner - u * size + v * size
    a0 = np.arctan2(*(corner - u * size - centre)[::-1])
    return _arc(centre, size, a0, a0 + np.pi / 2)


def _rectangle(x0, x1, y0, y1, styles, size) -> np.ndarray:
    """Counter-clockwise rectangle; ``styles`` for the corners (x1,y0), (x1,y1), (x0,y1),
    (x0,y0) in that order."""
    corners = [(x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    dirs = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    parts = [_corner(c, dirs[i], dirs[(i + 1) % 4], styles[i], size)
             for i, c in enumerate(corners)]
    return np.vstack(parts)


def _segments(rings):
    """Start and end points, (E, 2) each, of all edges of ``rings``."""
    a = np.vstack(rings)
    b = np.vstack([np.roll(r, -1, axis=0) for r in rings])
    return a, b


def _odd_crossings(xy, a, b) -> np.ndarray:
    """(N,) bool: a ray from each point towards +x crosses the edges an odd number of times."""
    out = np.empty(len(xy), dtype=bool)
    dy = b[:, 1] - a[:, 1]
    safe = np.where(dy == 0.0, 1.0, dy)
    for s in range(0, len(xy), _CHUNK):
        px, py = xy[s:s + _CHUNK, :1], xy[s:s + _CHUNK, 1:]
        straddle = (a[:, 1] > py) != (b[:, 1] > py)
        x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / safe
        out[s:s + _CHUNK] = np.count_nonzero(straddle & (px < x_cross), axis=1) % 2 == 1
    return out


def _segment_distance(xy, a, b) -> np.ndarray:
    """(N,) distance from each point to the nearest of the segments a -> b."""
    out = np.empty(len(xy))
    d = b - a
    length2 = np.maximum(np.einsum('ij,ij->i', d, d), 1e-30)
    for s in range(0, len(xy), _CHUNK):
        rx = xy[s:s + _CHUNK, None, 0] - a[:, 0]
        ry = xy[s:s + _CHUNK, None, 1] - a[:, 1]
        t = np.clip((rx * d[:, 0] + ry * d[:, 1]) / length2, 0.0, 1.0)
        out[s:s + _CHUNK] = np.sqrt(np.min((rx - t * d[:, 0]) ** 2 + (ry - t * d[:, 1]) ** 2,
                                           axis=1))
    return out


def _is_simple(ring) -> bool:
    """True when no two non-adjacent edges of the ring touch or cross."""
    a, b = _segments([ring])
    n = len(a)

    def orient(p0, p1, q):
        return ((p1[..., 0] - p0[..., 0]) * (q[..., 1] - p0[..., 1])
                - (p1[..., 1] - p0[..., 1]) * (q[..., 0] - p0[..., 0]))

    def point_segment(q, p0, p1):
        d = p1 - p0
        t = np.clip(np.einsum('ij,ij->i', q - p0, d) / np.einsum('ij,ij->i', d, d), 0.0, 1.0)
        return np.linalg.norm(q - p0 - t[:, None] * d, axis=1)

    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))
    i, j = i[keep], j[keep]
    crossing = ((orient(a[i], b[i], a[j]) * orient(a[i], b[i], b[j]) < 0)
                & (orient(a[j], b[j], a[i]) * orient(a[j], b[j], b[i]) < 0))
    gap = np.min([point_segment(a[j], a[i], b[i]), point_segment(b[j], a[i], b[i]),
                  point_segment(a[i], a[j], b[j]), point_segment(b[i], a[j], b[j])], axis=0)
    return not np.any(crossing | (gap < 1e-9))


def _checked_face(wp, face_index) -> Face:
    if not isinstance(wp, Workpiece):
        raise ValueError('expected a Workpiece')
    if not 0 <= int(face_index) < len(wp.faces):
        raise ValueError(f'face_index {face_index} out of range for {len(wp.faces)} faces')
    return wp.faces[int(face_index)]


def _checked_xy(xy) -> np.ndarray:
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f'xy must be (N, 2), got {xy.shape}')
    return xy


def _seats(face, radius, step) -> np.ndarray:
    """Grid points (step m) of ``face`` where a disc of ``radius`` m lies on the sheet."""
    lo, hi = face.outline.min(axis=0) + radius, face.outline.max(axis=0) - radius
    if np.any(hi < lo):
        return np.empty((0, 2))
    gx, gy = (np.arange(lo[k], hi[k] + 1e-12, step) for k in range(2))
    xy = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    a, b = _segments([face.outline, *face.holes])
    ok = _odd_crossings(xy, a, b)
    ok[ok] = _segment_distance(xy[ok], a, b) > radius
    return xy[ok]


def on_material(wp, face_index, xy) -> np.ndarray:
    """(N,) bool: which face-local points ``xy`` ((N, 2) m) of face ``face_index`` lie on the
    sheet, i.e. inside the outline and outside every hole."""
    face = _checked_face(wp, face_index)
    return _odd_crossings(_checked_xy(xy), *_segments([face.outline, *face.holes]))


def edge_distance(wp, face_index, xy) -> np.ndarray:
    """(N,) float64 m: unsigned distance from face-local points ``xy`` ((N, 2) m) to the
    nearest edge of face ``face_index``: its outline (a bend edge included) or a hole."""
    face = _checked_face(wp, face_index)
    return _segment_distance(_checked_xy(xy), *_segments([face.outline, *face.holes]))


def cup_positions(wp, face_index, radius=CUP_RADIUS, step=_CUP_STEP) -> np.ndarray:
    """(M, 2) face-local points (m) on a ``step`` grid where a disc of ``radius`` m lies on
    the sheet of face ``face_index`` without touching an edge or a hole; empty if none."""
    if radius <= 0 or step <= 0:
        raise ValueError('radius and step must be positive')
    return _seats(_checked_face(wp, face_index), radius, step)


# --------------------------------------------------------------------------------------------
# Random features

def _valid_hole(hole, outline, holes, margin) -> bool:
    """The hole lies on the sheet at least ``margin`` m from every existing edge and holds no
    vertex of the outline or the other holes."""
    rings = [outline, *holes]
    a, b = _segments(rings)
    if not np.all(_odd_crossings(hole, a, b)):
        return False
    if np.min(_segment_distance(hole, a, b)) < margin:
        return False
    ha, hb = _segments([hole])
    return not np.any(_odd_crossings(np.vstack(rings), ha, hb))


def _random_hole(rng, lo, hi) -> np.ndarray:
    """A clockwise round hole (6 to 40 mm) or slot (15 to 40 mm by 6 to 14 mm) centred in
    the box lo..hi."""
    centre = rng.uniform(lo, hi)
    if rng.random() < 0.65:
        return _circle(centre, rng.uniform(0.003, 0.020))[::-1].copy()
    width = rng.uniform(0.006, 0.014)
    ring = _slot(centre, rng.uniform(max(0.015, width + 0.004), 0.040), width,
                 rng.uniform(0, np.pi))
    return _oriented(ring, ccw=False)


def _face_admits_cup(outline, holes) -> bool:
    """A seat for the cup (1 mm to spare) exists on the sheet."""
    return len(_seats(Face(outline, tuple(holes), np.eye(4)), CUP_RADIUS + 0.001,
                      _CUP_STEP)) > 0


def _add_holes(rng, outline, count, margin, keep_cup, hard=False) -> list:
    """Up to ``count`` random holes on ``outline``, ``margin`` m from every edge. ``hard``
    puts the first one (20 to 40 mm) near the centre of the outline's bounding box;
    ``keep_cup`` rejects holes that would leave no seat for the cup."""
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    holes = []
    if hard:
        for _ in range(_MAX_TRIES):
            c = 0.5 * (lo + hi) + rng.uniform(-0.006, 0.006, 2)
            hole = _circle(c, rng.uniform(0.010, 0.020))[::-1].copy()
            if _valid_hole(hole, outline, holes, margin) and (
                    not keep_cup or _face_admits_cup(outline, holes + [hole])):
                holes.append(hole)
                break
    for _ in range(_MAX_TRIES):
        if len(holes) >= count:
            break
        hole = _random_hole(rng, lo + margin, hi - margin)
        if _valid_hole(hole, outline, holes, margin) and (
                not keep_cup or _face_admits_cup(outline, holes + [hole])):
            holes.append(hole)
    return holes


def _random_colour(rng):
    """Metal-like (rgba, specular): steel greys, zinc (bluish), brass, dark mill scale."""
    family = rng.choice(['steel', 'zinc', 'brass', 'scale'], p=[0.4, 0.3, 0.15, 0.15])
    base = {'steel': (0.62, 0.63, 0.64), 'zinc': (0.60, 0.66, 0.74),
            'brass': (0.76, 0.62, 0.33), 'scale': (0.33, 0.34, 0.36)}[family]
    rgb = np.clip(np.asarray(base) * rng.uniform(0.85, 1.12) + rng.normal(0, 0.015, 3), 0, 1)
    shine = rng.uniform(0.35, 0.95) * (0.5 if family == 'scale' else 1.0)
    spec = np.clip(shine * (0.6 + 0.4 * rgb / rgb.max()) if family == 'brass'
                   else np.full(3, shine), 0, 1)
    return tuple(float(c) for c in rgb) + (1.0,), tuple(float(c) for c in spec)


# --------------------------------------------------------------------------------------------
# Meshes and mass properties

def _orient_triangles(verts, tris, normals) -> np.ndarray:
    """Flip triangles whose winding disagrees with the wanted (F, 3) outward normals."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    flip = np.einsum('ij,ij->i', np.cross(b - a, c - a), normals) < 0
    tris = tris.copy()
    tris[flip] = tris[flip][:, ::-1]
    return tris


def _face_mesh(face, thickness):
    """Top, bottom and walls of one flange in the part frame: (verts, normals, tris, top)."""
    rings = [face.outline, *face.holes]
    flat = np.vstack(rings)
    ends = np.cumsum([len(r) for r in rings]).astype(np.uint32)
    tri = mapbox_earcut.triangulate_float64(flat, ends).reshape(-1, 3).astype(np.int64)
    n = len(flat)
    top = np.column_stack([flat, np.zeros(n)])
    bottom = np.column_stack([flat, np.full(n, -thickness)])
    up = np.tile([0.0, 0.0, 1.0], (len(tri), 1))
    verts, norms, tris = [top, bottom], [np.tile(up[0], (n, 1)), np.tile(-up[0], (n, 1))], []
    tris.append(_orient_triangles(top, tri, up))
    tris.append(_orient_triangles(bottom, tri, -up) + n)
    offset = 2 * n
    for k, ring in enumerate(rings):
        p0, p1 = ring, np.roll(ring, -1, axis=0)
        keep = np.ones(len(ring), dtype=bool)
        if k == 0:
            keep[list(face.bend_edges)] = False
        p0, p1 = p0[keep], p1[keep]
        d = p1 - p0
        wall_n = np.column_stack([d[:, 1], -d[:, 0], np.zeros(len(d))])
        wall_n /= np.linalg.norm(wall_n, axis=1, keepdims=True)
        z0, zt = np.zeros((len(d), 1)), np.full((len(d), 1), -thickness)
        quad = np.stack([np.hstack([p0, z0]), np.hstack([p1, z0]),
                         np.hstack([p1, zt]), np.hstack([p0, zt])], axis=1).reshape(-1, 3)
        base = offset + 4 * np.arange(len(d))[:, None]
        qt = np.vstack([base + [0, 3, 1], base + [1, 3, 2]])
        verts.append(quad)
        norms.append(np.repeat(wall_n, 4, axis=0))
        tris.append(qt)
        offset += len(quad)
    verts, norms, tris = np.vstack(verts), np.vstack(norms), np.vstack(tris)
    R, t = face.T_part_face[:3, :3], face.T_part_face[:3, 3]
    verts, norms = verts @ R.T + t, norms @ R.T
    is_top = np.zeros(len(verts), dtype=bool)
    is_top[:n] = True
    return verts, norms, tris, is_top


def _mass_properties(verts, tris, density):
    """Mass (kg), com (3,) and inertia about the com (3, 3) of a closed, outward-wound mesh."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    vol = np.einsum('ij,ij->i', a, np.cross(b, c)) / 6.0
    volume = vol.sum()
    if volume <= 0:
        raise ValueError('mesh is not closed or not wound outward')
    com = (vol[:, None] * (a + b + c)).sum(axis=0) / (4.0 * volume)
    s = a + b + c
    cov = (vol[:, None, None] / 20.0 * (np.einsum('ni,nj->nij', a, a)
                                        + np.einsum('ni,nj->nij', b, b)
                                        + np.einsum('ni,nj->nij', c, c)
                                        + np.einsum('ni,nj->nij', s, s))).sum(axis=0)
    cov = density * (cov - volume * np.outer(com, com))
    inertia = np.trace(cov) * np.eye(3) - cov
    return density * volume, com, 0.5 * (inertia + inertia.T)


def _convex_partition(ring):
    """Hertel-Mehlhorn: cut a CCW simple polygon into convex polygons (index lists) by
    merging ear-cut triangles across diagonals while the union stays convex."""
    ring = np.asarray(ring, dtype=float)
    tri = mapbox_earcut.triangulate_float64(ring, np.array([len(ring)], np.uint32))
    tri = _orient_triangles(np.column_stack([ring, np.zeros(len(ring))]),
                            tri.reshape(-1, 3).astype(np.int64),
                            np.tile([0.0, 0.0, 1.0], (len(tri) // 3, 1)))
    polys = {k: [int(v) for v in t] for k, t in enumerate(tri)}
    owner = {}
    for k, poly in polys.items():
        for i in range(3):
            owner[(poly[i], poly[(i + 1) % 3])] = k
    for (u, v) in sorted(owner):
        if u > v or (v, u) not in owner:
            continue
        pk, qk = owner[(u, v)], owner[(v, u)]
        if pk == qk:
            continue
        pp, qq = polys[pk], polys[qk]
        i, j = pp.index(v), qq.index(u)
        merged = pp[i:] + pp[:i] + (qq[j:] + qq[:j])[1:-1]
        pts = ring[merged]
        e0 = np.roll(pts, -1, axis=0) - pts
        e1 = np.roll(e0, -1, axis=0)
        if np.any(e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0] < -1e-12):
            continue
        polys[pk] = merged
        del polys[qk]
        for m in range(len(merged)):
            owner[(merged[m], merged[(m + 1) % len(merged)])] = pk
    return [np.asarray(poly) for _, poly in sorted(polys.items())]


def _simplified(ring, tolerance) -> np.ndarray:
    """Douglas-Peucker on a closed ring: keep the vertices needed to stay within
    ``tolerance`` m of it; the ring itself if the result would not be a simple polygon."""
    ring = np.asarray(ring, dtype=float)
    far = int(np.argmax(np.linalg.norm(ring - ring[0], axis=1)))
    keep = np.zeros(len(ring), dtype=bool)
    keep[[0, far]] = True
    spans = [(0, far), (far, len(ring))]
    while spans:
        i, j = spans.pop()
        if j - i < 2:
            continue
        p0, p1 = ring[i], ring[j % len(ring)]
        d = p1 - p0
        rel = ring[i + 1:j] - p0
        dist = np.abs(d[0] * rel[:, 1] - d[1] * rel[:, 0]) / max(np.linalg.norm(d), 1e-12)
        k = int(np.argmax(dist))
        if dist[k] > tolerance:
            keep[i + 1 + k] = True
            spans += [(i, i + 1 + k), (i + 1 + k, j)]
    simple = ring[keep]
    return simple if _is_simple(simple) else ring


def _face_collision_pieces(face, thickness):
    """Point sets (part frame) of the convex prisms that cover the face's outline, simplified
    to within 1 mm so that curved notches and arches do not cost one piece per vertex."""
    outline = _simplified(face.outline, 0.001)
    pieces = []
    for poly in _convex_partition(outline):
        pts = outline[poly]
        prism = np.vstack([np.column_stack([pts, np.zeros(len(pts))]),
                           np.column_stack([pts, np.full(len(pts), -thickness)])])
        pieces.append(prism @ face.T_part_face[:3, :3].T + face.T_part_face[:3, 3])
    return pieces


def _assemble(rng, kind, faces, thickness, extra=None) -> Workpiece:
    """A Workpiece with a random name and colour (see ``_build``)."""
    rgba, specular = _random_colour(rng)
    name = f'{kind}_{int(rng.integers(0, 16 ** 6)):06x}'
    return _build(name, kind, faces, thickness, rgba, specular, extra)


def _build(name, kind, faces, thickness, rgba, specular, extra=None) -> Workpiece:
    """Mesh, mass properties and collision pieces of ``faces`` (plus ``extra`` = (verts,
    normals, tris, pieces) of the bend), moved so the footprint is centred on the origin."""
    verts, norms, tris, vface, pieces, offset = [], [], [], [], [], 0
    for k, face in enumerate(faces):
        v, n, t, top = _face_mesh(face, thickness)
        verts.append(v)
        norms.append(n)
        tris.append(t + offset)
        vface.append(np.where(top, k, -1))
        pieces += _face_collision_pieces(face, thickness)
        offset += len(v)
    if extra is not None:
        v, n, t, extra_pieces = extra
        verts.append(v)
        norms.append(n)
        tris.append(t + offset)
        vface.append(np.full(len(v), -1))
        pieces += extra_pieces
    verts, norms, tris = np.vstack(verts), np.vstack(norms), np.vstack(tris)
    shift = np.zeros(3)
    shift[:2] = -0.5 * (verts[:, :2].min(axis=0) + verts[:, :2].max(axis=0))
    shift[2] = -verts[:, 2].min()
    verts = verts + shift
    S = make_transform(t=shift)
    faces = tuple(Face(f.outline, f.holes, S @ f.T_part_face, f.bend_edges) for f in faces)
    mass, com, inertia = _mass_properties(verts, tris, STEEL_DENSITY)
    return Workpiece(name, kind, faces, float(thickness), STEEL_DENSITY * thickness, mass, com,
                     inertia, tuple(rgba), tuple(specular), verts, norms, tris.astype(np.int32),
                     np.concatenate(vface).astype(np.int32),
                     tuple(pc + shift for pc in pieces))


def plate_from_outline(outline, holes=(), thickness=0.002, name='plate', kind='plate',
                       rgba=(0.62, 0.63, 0.64, 1.0), specular=(0.6, 0.6, 0.6)) -> Workpiece:
    """A flat part of a given shape: ``outline`` (K, 2) m and ``holes`` (Kh, 2) m rings in
    any orientation (holes inside the outline, disjoint), ``thickness`` m. Raises ValueError
    on a self-intersecting outline, a hole off the sheet or a bad thickness or kind."""
    if not 0.0005 <= thickness <= 0.01:
        raise ValueError(f'thickness must be 0.5 to 10 mm, got {thickness} m')
    if kind not in ('plate', 'outline'):
        raise ValueError(f"kind must be 'plate' or 'outline' for a flat part, got {kind!r}")
    outline = np.asarray(outline, dtype=float)
    if outline.ndim != 2 or outline.shape[1] != 2 or len(outline) < 3:
        raise ValueError(f'outline must be (K >= 3, 2), got {outline.shape}')
    outline = _oriented(outline, ccw=True)
    if not _is_simple(outline):
        raise ValueError('outline intersects itself')
    rings = []
    for hole in holes:
        hole = np.asarray(hole, dtype=float)
        if hole.ndim != 2 or hole.shape[1] != 2 or len(hole) < 3:
            raise ValueError(f'a hole must be (Kh >= 3, 2), got {hole.shape}')
        hole = _oriented(hole, ccw=False)
        if not _valid_hole(hole, outline, rings, 0.0):
            raise ValueError('every hole must lie inside the outline, apart from the others')
        rings.append(hole)
    face = Face(outline, tuple(rings), make_transform(t=[0.0, 0.0, thickness]))
    return _build(name, kind, (face,), float(thickness), rgba, specular)


# --------------------------------------------------------------------------------------------
# The three families

def _corner_styles(rng, count):
    return [str(s) for s in rng.choice(['sharp', 'round', 'chamfer'], size=count,
                                       p=[0.3, 0.4, 0.3])]


def make_plate(rng, size=None) -> Workpiece:
    """A flat plate (80 to 220 mm a side, or ``size`` = (w, h) m in that range) with sharp,
    rounded or chamfered corners and 1 to 4 round holes or slots (6 to 40 mm); about a third
    have a 20 to 40 mm hole at the centre, so that the naive centre grasp fails."""
    if size is None:
        size = rng.uniform(0.08, 0.22, 2)
    size = np.asarray(size, dtype=float)
    if size.shape != (2,) or np.any(size < 0.08 - 1e-9) or np.any(size > 0.22 + 1e-9):
        raise ValueError(f'size must be (w, h) with both in [0.08, 0.22] m, got {size}')
    thickness = float(rng.choice(THICKNESSES))
    w, h = size
    style = str(rng.choice(['sharp', 'round', 'chamfer']))
    outline = _rectangle(-w / 2, w / 2, -h / 2, h / 2, [style] * 4,
                         rng.uniform(0.003, min(0.025, min(w, h) / 4)))
    holes = _add_holes(rng, outline, int(rng.integers(1, 5)), 0.003 + thickness,
                       keep_cup=True, hard=rng.random() < 0.35)
    face = Face(outline, tuple(holes), make_transform(t=[0.0, 0.0, thickness]))
    return _assemble(rng, 'plate', (face,), thickness)


def _bend_wedge(width, thickness, angle):
    """The bend between flange A (top at z = t, x < 0) and flange B (rising at ``angle`` rad
    from the line x = 0, z = t): a sector of radius t about that line, y in [-w/2, w/2]."""
    n = max(2, int(np.ceil(np.degrees(angle) / 10.0)))
    phi = np.linspace(0.0, angle, n + 1)
    arc = np.column_stack([thickness * np.sin(phi), thickness * (1 - np.cos(phi))])   # x, z
    y0, y1 = -width / 2, width / 2
    verts, norms, tris = [], [], []
    for j in range(n):
        mid = 0.5 * (phi[j] + phi[j + 1])
        quad = np.array([[arc[j, 0], y0, arc[j, 1]], [arc[j + 1, 0], y0, arc[j + 1, 1]],
                         [arc[j + 1, 0], y1, arc[j + 1, 1]], [arc[j, 0], y1, arc[j, 1]]])
        normal = np.array([np.sin(mid), 0.0, -np.cos(mid)])
        k = 4 * j
        verts.append(quad)
        norms.append(np.tile(normal, (4, 1)))
        tris.append(_orient_triangles(quad, np.array([[0, 1, 2], [0, 2, 3]]),
                                      np.tile(normal, (2, 1))) + k)
    k = 4 * n
    for y, sign in ((y0, -1.0), (y1, 1.0)):
        cap = np.vstack([[0.0, y, thickness], np.column_stack([arc[:, 0], np.full(n + 1, y),
                                                               arc[:, 1]])])
        fan = np.column_stack([np.zeros(n, int), np.arange(1, n + 1), np.arange(2, n + 2)])
        normal = np.array([0.0, sign, 0.0])
        verts.append(cap)
        norms.append(np.tile(normal, (len(cap), 1)))
        tris.append(_orient_triangles(cap, fan, np.tile(normal, (n, 1))) + k)
        k += len(cap)
    piece = np.vstack([np.column_stack([arc[:, 0], np.full(n + 1, y), arc[:, 1]])
                       for y in (y0, y1)] + [[[0.0, y0, thickness], [0.0, y1, thickness]]])
    return np.vstack(verts), np.vstack(norms), np.vstack(tris), [piece]


def make_bent(rng) -> Workpiece:
    """A bent sheet part like the paper's ``mul01``: flange A (70 to 130 mm long) lies on the
    table, flange B (40 mm up to A's length, at most 220 mm unfolded) rises at a 20 to 70
    degree bend; both are 80 to 200 mm wide, with shaped free ends and optional holes."""
    thickness = float(rng.choice(THICKNESSES))
    angle = np.radians(rng.uniform(20.0, 70.0))
    width = rng.uniform(0.08, 0.20)
    for _ in range(_MAX_TRIES):
        len_a = rng.uniform(0.07, 0.13)
        len_b = rng.uniform(0.04, min(len_a, 0.22 - len_a))
        margin = 0.003 + thickness
        size_a = rng.uniform(0.003, 0.02)
        # Flange A: x in [-len_a, 0]; its bend edge (0, -w/2) -> (0, w/2) is edge 0.
        out_a = _rectangle(-len_a, 0.0, -width / 2, width / 2,
                           ['sharp', 'sharp'] + _corner_styles(rng, 2), size_a)
        taper = rng.uniform(0.0, 0.25) * width if rng.random() < 0.4 else 0.0
        # Flange B: x in [0, len_b]; its bend edge (0, w/2) -> (0, -w/2) is the last edge.
        out_b = np.array([[0.0, -width / 2], [len_b, -width / 2 + taper],
                          [len_b, width / 2 - taper], [0.0, width / 2]])
        holes_a = _add_holes(rng, out_a, int(rng.integers(0, 4)), margin, keep_cup=True,
                             hard=rng.random() < 0.3)
        holes_b = _add_holes(rng, out_b, int(rng.integers(0, 3)), margin, keep_cup=False)
        R_b = np.array([[np.cos(angle), 0, -np.sin(angle)], [0, 1, 0],
                        [np.sin(angle), 0, np.cos(angle)]])
        face_a = Face(out_a, tuple(holes_a), make_transform(t=[0, 0, thickness]), (0,))
        face_b = Face(out_b, tuple(holes_b), make_transform(R_b, [0, 0, thickness]),
                      (len(out_b) - 1,))
        wp = _assemble(rng, 'bent', (face_a, face_b), thickness,
                       _bend_wedge(width, thickness, angle))
        if face_b.area > face_a.area and len(cup_positions(wp, 1)) == 0:
            continue
        # Stable on flange A: the com must project well inside A's footprint.
        a, b = _segments([out_a + wp.faces[0].T_part_face[:2, 3]])   # A is only shifted
        com_xy = wp.com[None, :2]
        if _odd_crossings(com_xy, a, b)[0] and _segment_distance(com_xy, a, b)[0] > 0.01:
            return wp
    raise RuntimeError('make_bent: no stable part found')


def _bridge_outline(rng, w, h):
    """A CCW bridge outline: 1 or 2 arches cut into the bottom between legs, notches in the
    top and the sides, styled top corners."""
    n_arch = int(rng.integers(1, 3))
    leg = rng.uniform(0.022, 0.04)
    span = (w - (n_arch + 1) * leg) / n_arch
    band = rng.uniform(0.048, max(0.05, h - 0.03))
    top_y, bottom_y = h / 2, -h / 2
    pts = [[-w / 2, bottom_y]]
    for k in range(n_arch):
        xa = -w / 2 + leg + k * (span + leg)
        a = span / 2
        rise = min(a, h - band) * rng.uniform(0.5, 1.0)
        spring = (h - band) - rise
        pts += [[xa, bottom_y]]
        if spring > 1e-4:
            pts += [[xa, bottom_y + spring]]
        # Half an ellipse (semi-axes a and rise), over the top from left to right.
        n = max(4, int(np.ceil(np.pi * np.sqrt(0.5 * (a * a + rise * rise)) / _CHORD)))
        phi = np.linspace(np.pi, 0.0, n + 1)[1:-1]
        pts += np.column_stack([xa + a + a * np.cos(phi),
                                bottom_y + spring + rise * np.sin(phi)]).tolist()
        if spring > 1e-4:
            pts += [[xa + span, bottom_y + spring]]
        pts += [[xa + span, bottom_y]]
    pts += [[w / 2, bottom_y]]
    if rng.random() < 0.6:          # a notch in the right side, in the band
        c, half, depth = top_y - band / 2, rng.uniform(0.004, 0.010), rng.uniform(0.005, 0.012)
        pts += [[w / 2, c - half], [w / 2 - depth, c - half * 0.5],
                [w / 2 - depth, c + half * 0.5], [w / 2, c + half]]
    styles = _corner_styles(rng, 2)
    size = rng.uniform(0.004, 0.018)
    pts += _corner([w / 2, top_y], (0, 1), (-1, 0), styles[0], size).tolist()
    top = []                            # rectangular or V notches in the top
    for k in range(int(rng.integers(0, 3))):
        xc = rng.uniform(-w / 2 + 0.03, w / 2 - 0.03)
        half, depth = rng.uniform(0.004, 0.010), rng.uniform(0.004, 0.010)
        top.append((xc, half, depth, bool(rng.random() < 0.5)))
    top.sort(key=lambda n: -n[0])
    last = np.inf
    for xc, half, depth, vee in top:
        if xc + half > last - 0.008:
            continue
        if vee:
            pts += [[xc + half, top_y], [xc, top_y - depth], [xc - half, top_y]]
        else:
            pts += [[xc + half, top_y], [xc + half, top_y - depth], [xc - half, top_y - depth],
                    [xc - half, top_y]]
        last = xc - half
    pts += _corner([-w / 2, top_y], (-1, 0), (0, -1), styles[1], size).tolist()
    return np.asarray(pts, dtype=float)


def make_outline(rng) -> Workpiece:
    """A flat part with a complicated outline like the paper's ``bridge01``: 140 to 220 mm by
    80 to 130 mm, arches between legs, notches in the top and side, 0 to 3 holes."""
    thickness = float(rng.choice(THICKNESSES))
    for _ in range(_MAX_TRIES):
        w, h = rng.uniform(0.14, 0.22), rng.uniform(0.08, 0.13)
        outline = _bridge_outline(rng, w, h)
        if not _is_simple(outline) or not _face_admits_cup(outline, []):
            continue
        holes = _add_holes(rng, outline, int(rng.integers(0, 4)), 0.003 + thickness,
                           keep_cup=True, hard=rng.random() < 0.3)
        face = Face(outline, tuple(holes), make_transform(t=[0.0, 0.0, thickness]))
        return _assemble(rng, 'outline', (face,), thickness)
    raise RuntimeError('make_outline: no valid outline found')


def random_workpiece(rng, kind=None) -> Workpiece:
    """A part of ``kind`` ('plate', 'bent' or 'outline'), or of a random kind if None."""
    if kind is None:
        kind = str(rng.choice(KINDS))
    makers = {'plate': make_plate, 'bent': make_bent, 'outline': make_outline}
    if kind not in makers:
        raise ValueError(f'kind must be one of {KINDS}, got {kind!r}')
    return makers[kind](rng)


# --------------------------------------------------------------------------------------------
# Poses and planes

def resting_transform(wp, x, y, yaw) -> np.ndarray:
    """(4, 4) T_world_part of a stable resting pose on the table top (z = 0): the part frame
    origin (the footprint's centre) at (x, y, 0) m, turned by ``yaw`` rad about world z.
    Plates and outline parts lie flat; bent parts lie on flange A (their com is at least
    10 mm inside its footprint), flange B rising."""
    if not isinstance(wp, Workpiece):
        raise ValueError('expected a Workpiece')
    values = np.array([x, y, yaw], dtype=float)
    if not np.all(np.isfinite(values)):
        raise ValueError('x, y and yaw must be finite')
    c, s = np.cos(values[2]), np.sin(values[2])
    return make_transform(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]),
                          [values[0], values[1], 0.0])


def top_planes(wp, T_world_part) -> list:
    """One plane per face, in the world frame: ``[{'normal': (3,), 'offset': d}]`` with
    n . x = d (metres) for the face's TOP surface and n its outward (camera-facing) normal."""
    T = np.asarray(T_world_part, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f'T_world_part must be 4 x 4, got {T.shape}')
    planes = []
    for face in wp.faces:
        T_wf = T @ face.T_part_face
        normal = T_wf[:3, 2] / np.linalg.norm(T_wf[:3, 2])
        planes.append({'normal': normal, 'offset': float(normal @ T_wf[:3, 3])})
    return planes


def footprint(wp) -> np.ndarray:
    """(K, 2) float64 m: the convex hull of the part seen from above, part frame, CCW."""
    xy = wp.vertices[:, :2]
    return xy[ConvexHull(xy).vertices]


# --------------------------------------------------------------------------------------------
# PyBullet

def _write_pieces_obj(path, pieces):
    """An OBJ with one object per convex piece; PyBullet loads it as a compound of hulls."""
    lines, base = [], 1
    for k, pts in enumerate(pieces):
        hull = ConvexHull(pts)
        lines.append(f'o piece{k}')
        lines += [f'v {x:.9f} {y:.9f} {z:.9f}' for x, y, z in pts]
        lines += [f'f {a + base} {b + base} {c + base}' for a, b, c in hull.simplices]
        base += len(pts)
    with open(path, 'w', encoding='ascii') as stream:
        stream.write('\n'.join(lines) + '\n')


def spawn(client_id, wp, T_world_part, static=False) -> int:
    """Create the part as a PyBullet body at ``T_world_part`` (4 x 4) and return its id.

    Visual: the exact flat-shaded mesh (holes included) with the part's colour and specular.
    Collision, dynamic body: a compound of convex hulls, one per convex piece of each face's
    outline (Hertel-Mehlhorn partition of the ear-cut outline, extruded through the thickness)
    plus one for the bend; holes are left out of the collision shape (the part rests on its
    sheet, and the vacuum model works on ``on_material``, not on contacts). Collision, static
    body: the exact mesh as a concave triangle mesh. Mass, com and the principal inertia come
    from the mesh; the collision margin is 0.1 mm so thin sheets rest flat on the table.
    PyBullet reports the pose of the inertial frame: use ``part_pose`` to read T_world_part."""
    T = np.asarray(T_world_part, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f'T_world_part must be 4 x 4, got {T.shape}')
    visual = p.createVisualShape(p.GEOM_MESH, vertices=wp.vertices.tolist(),
                                 indices=wp.indices.ravel().tolist(),
                                 normals=wp.normals.tolist(), rgbaColor=list(wp.rgba),
                                 specularColor=list(wp.specular), physicsClientId=client_id)
    if static:
        collision = p.createCollisionShape(p.GEOM_MESH, vertices=wp.vertices.tolist(),
                                           indices=wp.indices.ravel().tolist(),
                                           flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
                                           physicsClientId=client_id)
    else:
        # PyBullet caches mesh files by path: every file gets a name never used before.
        folder = tempfile.mkdtemp(prefix='workpiece_')
        path = os.path.join(folder, f'{wp.name}_{os.getpid()}_{next(_OBJ_COUNTER)}.obj')
        try:
            _write_pieces_obj(path, wp.collision_pieces)
            collision = p.createCollisionShape(p.GEOM_MESH, fileName=path,
                                               physicsClientId=client_id)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
    principal, axes = np.linalg.eigh(wp.inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    body = p.createMultiBody(baseMass=0.0 if static else wp.mass,
                             baseCollisionShapeIndex=collision, baseVisualShapeIndex=visual,
                             basePosition=T[:3, 3].tolist(),
                             baseOrientation=quat_from_matrix(T[:3, :3]).tolist(),
                             baseInertialFramePosition=wp.com.tolist(),
                             baseInertialFrameOrientation=quat_from_matrix(axes).tolist(),
                             physicsClientId=client_id)
    if body < 0:
        raise RuntimeError(f'PyBullet could not create workpiece {wp.name}')
    p.changeDynamics(body, -1, collisionMargin=COLLISION_MARGIN, physicsClientId=client_id)
    if not static:
        p.changeDynamics(body, -1, localInertiaDiagonal=principal.tolist(),
                         physicsClientId=client_id)
    return body


def part_pose(client_id, body) -> np.ndarray:
    """(4, 4) T_world_part of a body made by ``spawn`` (PyBullet reports its com frame)."""
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client_id)
    info = p.getDynamicsInfo(body, -1, physicsClientId=client_id)
    T_world_com = make_transform(np.asarray(orn), pos)
    T_part_com = make_transform(np.asarray(info[4]), info[3])
    return T_world_com @ invert_transform(T_part_com)
