"""Planes of a workpiece cloud by region growing (METHOD.md section 3, steps S1 to S9).

Two kinds of input, one algorithm:

* **stripe clouds** (each point carries the index of the light stripe it came from): the
  unit of growing is a *stripe line*, a straight piece of one stripe. Every point of one
  stripe on one face lies on one line, so a whole line joins a plane or none (S6).
* **unorganised clouds** (no stripe index, for example from another 3-D camera): the unit is
  the point itself, its local normal taken from its nearest neighbours (KD-tree).

Steps as this module implements them (choices marked *(ours)* in METHOD.md's sense):

* S1: each stripe is ordered along its main direction, cut where consecutive points are more
  than ``gap`` apart, and points further than ``line_threshold`` from a running median of
  their neighbours are dropped as wrong data; the rest is split into straight lines where the
  polyline bends by more than ``split_threshold`` (split-and-merge on the chord) *(ours)*.
* S2: the seed is the available point nearest to the centroid of the available points, with
  its M (``seed_neighbours``) nearest available points (one query per seed, so a partial
  sort of the distances rather than a KD-tree; the local normals of S5 use a KD-tree).
* S3, S4: the local plane is the least-squares plane of the seed points and every point of
  the lines they lie on; when that set is one straight line (a stripe cloud) the seed line's
  own local normal is used instead.
* S5: local normals of all elements: a stripe line's normal is that of the best plane through
  it and one nearby line of another stripe (*(ours)*: a single line has no normal); a point's
  is the PCA normal of its ``knn`` nearest neighbours. Normals within ``normal_angle_deg`` of
  each other form one of the T candidate directions (greedy clustering, largest first).
* S6: an element joins the plane when all its points lie within ``distance_threshold`` of it
  and its local normal (if it has one) agrees within ``normal_angle_deg``; the plane is refit
  to its members and S6 repeated until the membership settles (at most 4 times).
* S7: a plane is grown from each of the other T - 1 directions, seeded at its element
  nearest the centre; S8: the remaining elements are seeded again (S2 to S6), which finds
  planes parallel to earlier ones, until no seed gives a plane.
* S9: the fitting error is the sum of the Euclidean distances of a plane's points to it.

Every plane's normal points outward: towards ``viewpoint`` (the camera) when given, else
along ``up`` (the world's +z: parts lie on a table under the camera). Units: metres. The
result is deterministic (no random numbers; stable sorts).
"""
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

__all__ = ['PlaneParams', 'Plane', 'PlaneSegmentation', 'segment_planes', 'fit_plane',
           'ransac_planes', 'format_planes_table']


@dataclass(frozen=True)
class PlaneParams:
    """Thresholds of S1 to S9 (metres, degrees, counts)."""

    line_threshold: float = 0.001     # S1: a point this far from its stripe's line is dropped
    split_threshold: float = 0.0015   # S1: a stripe bending more than this is split in two
    gap: float = 0.006                # S1: consecutive stripe points further apart: new line
    min_line_points: int = 8          # S1: shorter stripe lines are dropped
    seed_neighbours: int = 30         # S2: M
    distance_threshold: float = 0.001  # S6: th
    normal_angle_deg: float = 8.0     # S5, S6: normals closer than this are the same direction
    knn: int = 16                     # S5 for unorganised clouds: neighbours of a local normal
    min_points: int = 40              # a plane needs this many points
    min_lines: int = 2                # ... and, in a stripe cloud, lines of two stripes
    min_width: float = 0.004          # m: ... and this RMS spread across its longest axis
    max_planes: int = 8

    def validate(self):
        """Raise ValueError when a threshold is out of range."""
        for name in ('line_threshold', 'split_threshold', 'gap', 'distance_threshold',
                     'min_width'):
            if not getattr(self, name) > 0:
                raise ValueError(f'PlaneParams.{name} must be > 0')
        if not 0 < self.normal_angle_deg < 90:
            raise ValueError('PlaneParams.normal_angle_deg must be in (0, 90)')
        if self.seed_neighbours < 3 or self.knn < 3 or self.min_line_points < 3:
            raise ValueError('PlaneParams: seed_neighbours, knn and min_line_points must be >= 3')
        if self.min_points < 3 or self.min_lines < 1 or self.max_planes < 1:
            raise ValueError('PlaneParams: min_points >= 3, min_lines >= 1, max_planes >= 1')


@dataclass
class Plane:
    """One plane: ``normal . x = offset`` (unit outward normal, metres)."""

    normal: np.ndarray        # (3,) float64, unit, outward
    offset: float             # m
    indices: np.ndarray       # (n,) int64, indices of its points in the input cloud
    centroid: np.ndarray      # (3,) m
    rms: float                # m, root mean square distance of its points
    error: float              # m, S9: sum of the distances of its points
    lines: int = 0            # stripe lines in it (0 for an unorganised cloud)
    stripes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def size(self) -> int:
        """Number of points of the plane."""
        return int(self.indices.size)


@dataclass
class PlaneSegmentation:
    """Result of :func:`segment_planes`."""

    planes: list              # [Plane], most points first
    labels: np.ndarray        # (N,) int64: plane index per point, -1 none
    dropped: np.ndarray       # (N,) bool: removed as wrong data (S1) or not finite
    mode: str                 # 'stripe' or 'unorganised'
    directions: int           # T, the number of distinct local normal directions (S5)


def fit_plane(points):
    """Least-squares plane of ``points`` (N x 3, N >= 3, metres).

    Returns ``(normal (3,), centroid (3,), sigmas (3,))``: the unit normal (sign arbitrary),
    the centroid and the standard deviations along the principal axes, largest first (the
    last is the RMS distance to the plane). Raises ValueError for fewer than 3 points.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 3:
        raise ValueError(f'fit_plane needs N >= 3 points of shape N x 3, got {points.shape}')
    centroid = points.mean(axis=0)
    q = points - centroid
    w, v = np.linalg.eigh(q.T @ q / points.shape[0])
    return v[:, 0].copy(), centroid, np.sqrt(np.maximum(w[::-1], 0.0))


def _batch_normals(groups):
    """PCA over a batch of point sets (B x K x 3): normals (B x 3), sigmas (B x 3, largest
    first)."""
    q = groups - groups.mean(axis=1, keepdims=True)
    cov = np.einsum('bki,bkj->bij', q, q) / groups.shape[1]
    w, v = np.linalg.eigh(cov)
    return v[:, :, 0], np.sqrt(np.maximum(w[:, ::-1], 0.0))


def _running_median(x, half):
    """Median over a window of 2 * half + 1 rows (edge rows repeated) of x (n x 3)."""
    padded = np.concatenate([np.repeat(x[:1], half, 0), x, np.repeat(x[-1:], half, 0)])
    win = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1, axis=0)
    return np.partition(win, half, axis=2)[:, :, half]


def _split_polyline(smooth, threshold, min_points):
    """Split an ordered polyline (n x 3) where it leaves the chord by more than threshold;
    returns [(start, stop)] ranges, in order."""
    pieces, stack = [], [(0, smooth.shape[0])]
    while stack:
        a, b = stack.pop()
        chord = smooth[b - 1] - smooth[a]
        length = np.linalg.norm(chord)
        if b - a >= 2 * min_points and length > 0:
            rel = smooth[a:b] - smooth[a]
            dist = np.linalg.norm(np.cross(rel, chord / length), axis=1)
            k = int(np.argmax(dist))
            if dist[k] > threshold and min_points <= k <= b - a - min_points:
                stack += [(a + k, b), (a, a + k)]  # left piece popped first: order kept
                continue
        pieces.append((a, b))
    return pieces


def _line_distances(q, line_pts):
    """Distances of points q (n x 3) to the PCA line of line_pts (m x 3)."""
    c = line_pts.mean(0)
    _, v = np.linalg.eigh(np.cov((line_pts - c).T))
    rel = q - c
    return np.linalg.norm(rel - np.outer(rel @ v[:, -1], v[:, -1]), axis=1)


def _refine_splits(q, pieces):
    """Move each split of an ordered polyline q (n x 3) to where the two neighbouring pieces'
    lines explain the points best (least squares over the two pieces), so that a bend's
    points go to the face they lie on; returns the refined [(start, stop)] ranges."""
    cuts = [a for a, _ in pieces[1:]]
    for i, cut in enumerate(cuts):
        a = cuts[i - 1] if i else 0
        b = cuts[i + 1] if i + 1 < len(cuts) else q.shape[0]
        d0 = _line_distances(q[a:b], q[a:cut]) ** 2
        d1 = _line_distances(q[a:b], q[cut:b]) ** 2
        cost = np.concatenate([[0.0], np.cumsum(d0)]) + \
            np.concatenate([np.cumsum(d1[::-1])[::-1], [0.0]])
        lo = min(cut - a, 3)
        cuts[i] = a + lo + int(np.argmin(cost[lo:b - a - lo + 1]))
    bounds = [0] + cuts + [q.shape[0]]
    return [(bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1)
            if bounds[i + 1] > bounds[i]]


def _stripe_lines(points, stripe, valid, params):
    """S1: cut every stripe into straight lines and drop wrong points.

    Returns ``(line_of_point (N,) int64 with -1 for none, dropped (N,) bool, lines)`` with
    lines a list of index arrays ordered along the line."""
    n = points.shape[0]
    line_of = np.full(n, -1, np.int64)
    dropped = ~valid
    lines = []
    idx_valid = np.flatnonzero(valid)
    order = idx_valid[np.argsort(stripe[idx_valid], kind='stable')]
    bounds = np.flatnonzero(np.diff(stripe[order])) + 1
    for members in np.split(order, bounds):
        if members.size < params.min_line_points:
            dropped[members] = True
            continue
        p = points[members]
        _, v = np.linalg.eigh(np.cov((p - p.mean(0)).T))
        srt = np.argsort((p - p.mean(0)) @ v[:, -1], kind='stable')
        members, p = members[srt], p[srt]
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        for chunk in np.split(np.arange(members.size), np.flatnonzero(steps > params.gap) + 1):
            if chunk.size < params.min_line_points:
                dropped[members[chunk]] = True
                continue
            q = p[chunk]
            med = _running_median(q, 4)
            bad = np.linalg.norm(q - med, axis=1) > params.line_threshold
            dropped[members[chunk[bad]]] = True
            keep = chunk[~bad]
            if keep.size < params.min_line_points:
                dropped[members[keep]] = True
                continue
            pieces = _split_polyline(med[~bad], params.split_threshold, params.min_line_points)
            for a, b in _refine_splits(points[members[keep]], pieces):
                piece = members[keep[a:b]]
                q = points[piece]
                far = _line_distances(q, q) > params.line_threshold
                dropped[piece[far]] = True
                piece = piece[~far]
                if piece.size < params.min_line_points:
                    dropped[piece] = True
                    continue
                line_of[piece] = len(lines)
                lines.append(piece)
    return line_of, dropped, lines


def _line_normals(points, lines, line_stripe, params):
    """S5 for stripe lines: the normal of the best plane through each line and one of its
    three nearest lines of another stripe. Returns ``(normals (L x 3), valid (L,))``."""
    n_lines = len(lines)
    normals = np.zeros((n_lines, 3))
    valid = np.zeros(n_lines, bool)
    if n_lines < 2:
        return normals, valid
    per = int(np.clip(2400 // n_lines, 4, 16))  # samples per line: bounded pairwise matrix
    samples = np.stack([points[ln[np.linspace(0, ln.size - 1, per).round().astype(int)]]
                        for ln in lines])
    flat = samples.reshape(-1, 3)
    d2 = ((flat[:, None, :] - flat[None, :, :]) ** 2).sum(-1).reshape(n_lines, per, n_lines, per)
    dist = d2.min(axis=(1, 3))
    dist[line_stripe[:, None] == line_stripe[None, :]] = np.inf  # collinear: no normal
    k = min(3, n_lines - 1)
    partners = np.argsort(dist, axis=1, kind='stable')[:, :k]
    finite = np.isfinite(np.take_along_axis(dist, partners, axis=1))
    own = np.repeat(np.arange(n_lines), k)
    pairs = np.concatenate([samples[own], samples[partners.ravel()]], axis=1)
    pair_normals, sigmas = _batch_normals(pairs)
    rms = sigmas[:, 2].reshape(n_lines, k)
    spread = sigmas[:, 1].reshape(n_lines, k)
    ok = finite & (rms <= params.distance_threshold / 2) & (spread > 4 * rms) & \
        (spread > params.gap / 2)
    rms = np.where(ok, rms, np.inf)
    best = np.argmin(rms, axis=1)
    valid = ok[np.arange(n_lines), best]
    normals = pair_normals.reshape(n_lines, k, 3)[np.arange(n_lines), best]
    return normals, valid


def _point_normals(tree, points, params):
    """S5 for an unorganised cloud: PCA normals of each point's ``knn`` nearest neighbours
    (KD-tree). Returns ``(normals (N x 3), valid (N,))``."""
    k = min(params.knn, points.shape[0])
    _, nn = tree.query(points, k=k)
    normals, sigmas = _batch_normals(points[nn.reshape(points.shape[0], k)])
    valid = (sigmas[:, 2] <= params.distance_threshold / 2) & (sigmas[:, 1] > 3 * sigmas[:, 2])
    return normals, valid


def _directions(normals, valid, weights, cos_th, limit=64):
    """S5: greedy clustering of unit normals (sign ignored), heaviest seed first.

    Returns the cluster label per element (-1 none) and the number T of clusters; labels
    are ordered by total weight, heaviest first."""
    label = np.full(normals.shape[0], -1, np.int64)
    left = valid.copy()
    found = 0
    while left.any() and found < limit:
        cand = np.flatnonzero(left)
        m = normals[cand[np.argmax(weights[cand])]]
        for _ in range(3):
            dots = normals @ m
            member = left & (np.abs(dots) >= cos_th)
            mean = (normals[member] * (np.sign(dots[member]) * weights[member])[:, None]).sum(0)
            m = mean / np.linalg.norm(mean)
        member = left & (np.abs(normals @ m) >= cos_th)
        member[cand[np.argmax(weights[cand])]] = True
        label[member] = found
        left &= ~member
        found += 1
    if found:
        totals = np.bincount(label[label >= 0], weights=weights[label >= 0], minlength=found)
        rank = np.empty(found, np.int64)
        rank[np.argsort(-totals, kind='stable')] = np.arange(found)
        label[label >= 0] = rank[label[label >= 0]]
    return label, found


def _orient(normal, centroid, viewpoint, up):
    """Flip ``normal`` to point towards the viewpoint (or along ``up``)."""
    toward = (np.asarray(viewpoint, float) - centroid) if viewpoint is not None else \
        np.asarray(up, float)
    return -normal if float(normal @ toward) < 0 else normal


class _Grower:
    """S2 to S8 over elements (stripe lines or single points) of the kept points."""

    def __init__(self, points, elem_of, normals, nvalid, params, stripe=None):
        self.p = params
        self.points = points
        self.kept = np.flatnonzero(elem_of >= 0)
        self.elem_of = elem_of
        self.normals, self.nvalid = normals, nvalid
        n_elem = normals.shape[0]
        self.avail = np.ones(n_elem, bool)
        self.tried = np.zeros(n_elem, bool)
        self.perm = self.kept[np.argsort(elem_of[self.kept], kind='stable')]
        self.starts = np.searchsorted(elem_of[self.perm], np.arange(n_elem))
        self.stripe = stripe
        self.cos_th = np.cos(np.radians(params.normal_angle_deg))
        self.members = []  # (point indices, element indices, normal, centroid) per plane

    def available_points(self):
        """Kept points whose element is not on a plane yet."""
        return self.kept[self.avail[self.elem_of[self.kept]]]

    def seed_point(self, elem_mask):
        """S2: the available point of a seedable element nearest the available centroid."""
        pts = self.available_points()
        if pts.size == 0:
            return None
        centre = self.points[pts].mean(0)
        ok = elem_mask[self.elem_of[pts]] & self.avail[self.elem_of[pts]] & \
            ~self.tried[self.elem_of[pts]] & self.nvalid[self.elem_of[pts]]
        cand = pts[ok]
        if cand.size == 0:
            return None
        return int(cand[np.argmin(((self.points[cand] - centre) ** 2).sum(1))])

    def grow(self, seed):
        """S3, S4, S6 from one seed point; True when a plane came out."""
        # One query per seed: a vectorised partial sort beats building a KD-tree for it.
        pool = self.available_points()
        m = min(self.p.seed_neighbours + 1, pool.size)
        d2 = ((self.points[pool] - self.points[seed]) ** 2).sum(1)
        near = pool[np.argpartition(d2, m - 1)[:m]]
        seed_elems = np.unique(self.elem_of[near])
        in_seed = np.isin(self.elem_of, seed_elems)
        if in_seed.sum() < 3:
            self.tried[seed_elems] = True
            return False
        normal, centre, sig = fit_plane(self.points[in_seed])
        if sig[1] < max(3 * sig[2], self.p.min_width):  # one line: S3 from its local normal
            normal = self.normals[self.elem_of[seed]]
        ok = np.zeros(self.avail.size, bool)
        ok[seed_elems] = True
        for _ in range(4):
            dist = np.abs((self.points[self.perm] - centre) @ normal)
            emax = np.maximum.reduceat(dist, self.starts) if dist.size else dist
            agree = ~self.nvalid | (np.abs(self.normals @ normal) >= self.cos_th)
            new = self.avail & (emax <= self.p.distance_threshold) & agree
            if np.array_equal(new, ok) or not new.any():
                ok = new
                break
            ok = new
            sel = ok[self.elem_of[self.kept]]
            if sel.sum() < 3:
                break
            normal, centre, sig = fit_plane(self.points[self.kept[sel]])
        idx = self.kept[ok[self.elem_of[self.kept]]]
        good = idx.size >= max(3, self.p.min_points)
        if good:
            sig = fit_plane(self.points[idx])[2]
            # A plane, not one line nor a sliver along a bend.
            good = sig[1] > max(3 * sig[2], self.p.min_width)
        if good and self.stripe is not None:
            good = np.unique(self.stripe[idx]).size >= self.p.min_lines
        if not good:
            self.tried[self.elem_of[seed]] = True
            if self.stripe is None:
                self.tried[seed_elems] = True
            return False
        self.avail[ok] = False
        normal, centre, _ = fit_plane(self.points[idx])
        for k, (other, elems, n_k, c_k) in enumerate(self.members):
            # A plane that coincides with an earlier one (its leftovers, whose local normals
            # were blurred at an edge) joins it rather than counting twice.
            if abs(normal @ n_k) >= self.cos_th and \
                    abs((centre - c_k) @ n_k) <= self.p.distance_threshold:
                both = np.concatenate([other, idx])
                self.members[k] = (both, np.concatenate([elems, np.flatnonzero(ok)]),
                                   *fit_plane(self.points[both])[:2])
                return True
        self.members.append((idx, np.flatnonzero(ok), normal, centre))
        return True


def segment_planes(points, stripe=None, params=PlaneParams(), viewpoint=None,
                   up=(0.0, 0.0, 1.0)) -> PlaneSegmentation:
    """Planes of a workpiece cloud by region growing (S1 to S9, module docstring).

    ``points``: N x 3 (metres, any frame; non-finite rows are ignored). ``stripe``: (N,)
    integer stripe index per point, or None for an unorganised cloud. ``viewpoint``: (3,)
    camera position in the cloud's frame, towards which normals point; without it normals
    point along ``up``. Returns a PlaneSegmentation (planes most points first; an empty or
    planeless cloud gives no planes). Raises ValueError for inconsistent shapes or params.
    """
    params.validate()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'points must be N x 3, got shape {points.shape}')
    n = points.shape[0]
    if stripe is not None:
        stripe = np.asarray(stripe).astype(np.int64).ravel()
        if stripe.shape[0] != n:
            raise ValueError(f'{stripe.shape[0]} stripe indices for {n} points')
    valid = np.isfinite(points).all(axis=1)
    labels = np.full(n, -1, np.int64)
    if stripe is not None:
        elem_of, dropped, lines = _stripe_lines(points, stripe, valid, params)
        line_stripe = np.array([stripe[ln[0]] for ln in lines], np.int64)
        normals, nvalid = _line_normals(points, lines, line_stripe, params)
        weights = np.array([ln.size for ln in lines], float)
        mode = 'stripe'
    else:
        dropped = ~valid
        elem_of = np.full(n, -1, np.int64)
        elem_of[valid] = np.arange(int(valid.sum()))
        normals, nvalid = np.zeros((0, 3)), np.zeros(0, bool)
        if valid.sum() >= 3:
            clean = points[valid]
            normals, nvalid = _point_normals(cKDTree(clean), clean, params)
        weights = np.ones(normals.shape[0])
        mode = 'unorganised'
    if normals.shape[0] == 0 or not nvalid.any():
        return PlaneSegmentation([], labels, dropped, mode, 0)
    direction, t_dirs = _directions(normals, nvalid, weights,
                                    np.cos(np.radians(params.normal_angle_deg)))
    grower = _Grower(points, elem_of, normals, nvalid, params,
                     stripe if stripe is not None else None)
    everything = np.ones(normals.shape[0], bool)
    seed = grower.seed_point(everything)       # S2 to S6: the centre seed
    attempts = 0
    while seed is not None and attempts < 4 and not grower.grow(seed):
        attempts += 1
        seed = grower.seed_point(everything)
    for t in range(t_dirs):                    # S7: one plane per other direction
        if len(grower.members) >= params.max_planes:
            break
        for _ in range(4):
            seed = grower.seed_point(direction == t)
            if seed is None or grower.grow(seed):
                break
    attempts = 0                               # S8: parallel planes from what is left
    while len(grower.members) < params.max_planes and attempts < 4 * params.max_planes:
        seed = grower.seed_point(everything)
        if seed is None:
            break
        attempts += 0 if grower.grow(seed) else 1
    planes = _finish(points, grower.members, labels, stripe, viewpoint, up)
    if stripe is None and planes:
        _absorb_leftovers(points, valid, labels, planes, params)
        planes = _finish(points, [(np.flatnonzero(labels == i), None, None, None)
                                  for i in range(len(planes))], labels, stripe, viewpoint, up)
    return PlaneSegmentation(planes, labels, dropped, mode, t_dirs)


def _absorb_leftovers(points, valid, labels, planes, params):
    """Unorganised clouds: a point whose local normal was blurred (near a bend or an edge)
    joins the nearest plane within the distance threshold."""
    left = np.flatnonzero(valid & (labels < 0))
    if left.size == 0:
        return
    dist = np.abs(points[left] @ np.stack([p.normal for p in planes]).T -
                  np.array([p.offset for p in planes]))
    best = np.argmin(dist, axis=1)
    near = dist[np.arange(left.size), best] <= params.distance_threshold
    labels[left[near]] = best[near]


def _finish(points, members, labels, stripe, viewpoint, up):
    """S9 and the Plane records, most points first; writes labels in place."""
    members = sorted(members, key=lambda m: (-m[0].size, int(m[0].min())))
    labels[:] = -1
    planes = []
    for i, (idx, elems, _, _) in enumerate(members):
        idx = np.sort(idx)
        normal, centroid, _ = fit_plane(points[idx])
        normal = _orient(normal, centroid, viewpoint, up)
        dist = np.abs((points[idx] - centroid) @ normal)
        stripes = np.unique(stripe[idx]) if stripe is not None else np.zeros(0, np.int64)
        planes.append(Plane(normal=normal, offset=float(normal @ centroid), indices=idx,
                            centroid=centroid, rms=float(np.sqrt((dist ** 2).mean())),
                            error=float(dist.sum()),
                            lines=int(elems.size) if stripe is not None else 0,
                            stripes=stripes))
        labels[idx] = i
    return planes


def ransac_planes(points, threshold=0.001, min_points=40, max_planes=8, hypotheses=256,
                  seed=0):
    """Baseline: sequential RANSAC planes (numpy), a plane at a time, largest first.

    ``points`` N x 3 (metres; non-finite rows ignored); ``threshold`` the inlier distance
    (m); each round draws ``hypotheses`` random triples at once and keeps the one with most
    inliers, refits it by least squares and removes its inliers; it stops when the best has
    fewer than ``min_points``. Deterministic for a given ``seed``. Returns a list of
    ``(normal (3,), offset, indices)`` with ``normal . x = offset`` (normal sign: +z side).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'points must be N x 3, got shape {points.shape}')
    if threshold <= 0 or hypotheses < 1:
        raise ValueError('ransac_planes: threshold > 0 and hypotheses >= 1 needed')
    rng = np.random.default_rng(seed)
    left = np.flatnonzero(np.isfinite(points).all(axis=1))
    out = []
    while left.size >= max(3, min_points) and len(out) < max_planes:
        tri = points[left[rng.integers(0, left.size, size=(hypotheses, 3))]]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(nrm, axis=1)
        good = length > 1e-12
        if not good.any():
            break
        nrm = nrm[good] / length[good, None]
        off = (nrm * tri[good, 0]).sum(1)
        counts = (np.abs(points[left] @ nrm.T - off) <= threshold).sum(0)
        best = int(np.argmax(counts))
        inl = left[np.abs(points[left] @ nrm[best] - off[best]) <= threshold]
        if inl.size < max(3, min_points):
            break
        normal, centroid, _ = fit_plane(points[inl])
        inl = left[np.abs((points[left] - centroid) @ normal) <= threshold]
        normal = _orient(normal, centroid, None, (0.0, 0.0, 1.0))
        out.append((normal, float(normal @ centroid), inl))
        left = np.setdiff1d(left, inl, assume_unique=True)
    return out


def format_planes_table(planes) -> str:
    """Planes as the paper's Table II: plane function (scaled so that z's coefficient is -1
    where it can be, like the paper), unit normal for grasping, S9 fitting error and RMS."""
    rows = ['plane  points  plane function                           normal for grasping'
            '              S9 error (m)  rms (mm)']
    for i, p in enumerate(planes):
        a, b, c = p.normal
        d = -p.offset
        s = -1.0 / c if abs(c) > 0.1 else 1.0
        func = f'{a * s:+.4f}x {b * s:+.4f}y {c * s:+.4f}z {d * s:+.5f} = 0'
        nrm = '[' + ', '.join(f'{v:+.4f}' for v in p.normal) + ']'
        rows.append(f'{i:5d}  {p.size:6d}  {func:39s}  {nrm:31s}  {p.error:12.5f}  '
                    f'{p.rms * 1e3:8.3f}')
    return '\n'.join(rows)
