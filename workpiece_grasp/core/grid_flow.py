"""Minimum s-t cut of a pixel grid by push-relabel (the coarse rfc cut's solver).

The graph: one node per free pixel, an undirected n-link of capacity ``pair_weights[k, y, x]``
from (y, x) to (y, x) + FORWARD_OFFSETS[k] (2 or 4 directions), terminal links added by
``GridFlow.add_terminals``. Pixels that are not free are tied to the sink (hard background):
they are left out of the graph and each n-link to them becomes sink capacity of its free end
(exact: the cut pays that weight exactly when the free end is on the source side).

Why not Boykov-Kolmogorov **(ours)**: on the coarse rfc graph with a large Potts K nearly all
the object's source capacity may have to travel to the polygon's edge, and BK then finds tens
of thousands of augmenting paths a hundred pixels long (PyMaxflow, the K = 4 cut of the
slowest sim scenes, 50k to 80k nodes: 155 to 345 ms). Push-relabel (FIFO, a global
relabelling by breadth-first search from the sink every n / 4 relabels) moves the excess of
many pixels in one push: 15 to 30 ms on the same graphs. Before each solve every node's excess
first goes to its own sink link, so the first search starts from the unsaturated sink links
only (the residual graph's exact distances). With that and the relabelling every n / 4
relabels rather than n, the three K of the 29 push-relabel scenes of the 80 take 0.66 of the
time (1645 -> 1092 ms, the same masks; the first alone 0.84; with it every n / 2, n / 3, n / 6,
n / 8, n / 16, 2 n relabels: 0.72, 0.69, 0.68, 0.73, 0.90, 1.13; the queue after a search
nearest to the sink first rather than farthest: 0.92 against 0.84). The kernels' loops over a
constant number of arcs (unrolled), the search's neighbours by flat offsets without a division
and queue membership read from the excess (the same pushes in the same order): 0.82 of the
time on the 37 push-relabel graphs of the 50 tuning scenes (best of 5, interleaved: 1107 ->
904 ms; the 7 slowest scenes 476 -> 390 ms). Tried and dropped: highest-label selection with
bucket lists (29 x the time; with a gap test in O(1) from per-level counts, the node relabelled
out of an emptied level sent to n: 2.0 x), that gap test in FIFO (0.94 against 0.90 without
it), a relabelled node sent to the queue's end rather than discharged on (0.95 against 0.90).
Where the cut follows the unaries the paths are short and BK is the faster (segmentation's
``_smoothness_dominates`` chooses).

Exactness: the returned cut is the one whose sink side is the set of nodes that can still
reach the sink in the residual graph. At the end of push-relabel's first phase (no active
node can reach the sink) that set is the sink side of every minimum cut's intersection, the
same for every maximum flow, and it is what BK's sink tree holds when BK stops: both solvers
give the same mask (bit-identical on the 80 sim scenes). Capacities may be added to the
terminal links between solves; the preflow stays valid and the next solve continues from it.
The same holds for a solve from scratch at the final capacities: the sink side does not
depend on the flow that reaches it (from scratch and continued: the same masks on the 29
push-relabel scenes of the 80). The kernels run without the GIL, so a second graph can be
solved on another thread, and ``cancel`` (from any thread) ends a solve early.
"""
import numba
import numpy as np

from workpiece_grasp.core.fuzzy_connectedness import FORWARD_OFFSETS

__all__ = ['GridFlow']


# Arcs per node: the 4 forward directions and their reverses (2 directions are padded with
# zero weights to 4, which adds no arc and no sink capacity). A constant, so that numba unrolls
# the arc loops: with it 0.97 of the kernels' time on the push-relabel graphs of the 50.
ARCS = 2 * len(FORWARD_OFFSETS)


@numba.njit(cache=True, nogil=True)
def _sink_distances(res, sink, h, w, offsets, label, order):
    # Breadth-first search backwards from the sink over arcs with residual capacity: label[i]
    # is the length of i's shortest residual path to the sink, n where there is none.
    # Returns how many nodes were reached (their order in ``order``). An arc j -> i between
    # grid neighbours has j = i + the flat offset of i's arc k and is j's arc k + ARCS / 2
    # (mod ARCS); where that wraps to another row the arc leaves the grid and has no residual
    # capacity, so only the flat index's range is tested (no division: 0.89 of the kernels'
    # time with the ``queued`` array's removal in _push_relabel, the same flows).
    n = h * w
    step = offsets[:, 0] * w + offsets[:, 1]
    label[:] = n
    m = 0
    for i in range(n):
        if sink[i] > 0:
            label[i] = 1
            order[m] = i
            m += 1
    head = 0
    while head < m:
        i = order[head]
        head += 1
        there = label[i] + 1
        for k in range(ARCS):
            j = i + step[k]
            if j < 0 or j >= n:
                continue
            if label[j] == n and res[j, (k + ARCS // 2) % ARCS] > 0:
                label[j] = there
                order[m] = j
                m += 1
    return m


@numba.njit(cache=True, nogil=True)
def _push_relabel(res, excess, sink, h, w, offsets, label, cancelled):
    # FIFO push-relabel on the residual arrays (changed in place) until no node with excess
    # can reach the sink; then ``label`` holds the final sink distances (n: cannot reach).
    # Returns True; or False, the preflow still valid but the labels not final, once
    # ``cancelled[0]`` is set (checked before each breadth-first search and discharge).
    # An arc with residual capacity joins two grid neighbours, so its far end is the node
    # index plus the arc's flat offset (no bounds test); the queue wraps without a division.
    # A node that can reach the sink (label < n) is in the queue exactly when it has excess
    # (or is the one being discharged): a push enqueues its target when that had none.
    n = h * w
    step = offsets[:, 0] * w + offsets[:, 1]
    order = np.empty(n, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    if cancelled[0]:
        return False
    # A node's own sink capacity takes its excess first: then the search below starts only
    # from the sink links left unsaturated, and its labels are the residual graph's distances.
    for i in range(n):
        if excess[i] > 0 and sink[i] > 0:
            d = min(excess[i], sink[i])
            sink[i] -= d
            excess[i] -= d
    while True:
        if cancelled[0]:
            return False
        reached = _sink_distances(res, sink, h, w, offsets, label, order)
        head = 0
        count = 0
        for t in range(reached - 1, -1, -1):   # farthest from the sink first
            i = order[t]
            if excess[i] > 0:
                queue[count] = i
                count += 1
        if count == 0:
            return True
        relabels = 0
        while count > 0 and relabels < n // 4:
            if cancelled[0]:
                return False
            i = queue[head]
            head += 1
            if head == n:
                head = 0
            count -= 1
            e = excess[i]
            if sink[i] > 0:
                d = min(e, sink[i])
                sink[i] -= d
                e -= d
            while e > 0 and label[i] < n:
                here = label[i]
                low = n
                for k in range(ARCS):
                    if res[i, k] <= 0:
                        continue
                    j = i + step[k]
                    there = label[j]
                    if there == here - 1:
                        d = min(e, res[i, k])
                        res[i, k] -= d
                        res[j, (k + ARCS // 2) % ARCS] += d
                        e -= d
                        if excess[j] == 0:
                            tail = head + count
                            queue[tail - n if tail >= n else tail] = j
                            count += 1
                        excess[j] += d
                        if e <= 0:
                            break
                    elif there + 1 < low:
                        low = there + 1
                if e > 0:
                    label[i] = min(low, n)
                    relabels += 1
            excess[i] = e


@numba.njit(cache=True, nogil=True)
def _grid_arcs(pair_weights, free, offsets):
    # The residual capacities (H, W, 2 D: the forward arcs, then their reverses) of the
    # n-links between free pixels, and each free pixel's sink capacity: the sum of its
    # n-links to pixels that are not free, added direction by direction, for each direction
    # the links forward from the pixel first, then those back to it.
    d, h, w = pair_weights.shape
    res = np.zeros((h, w, 2 * d))
    sink = np.zeros((h, w))
    for k in range(d):
        dy, dx = offsets[k, 0], offsets[k, 1]
        x_start, x_stop = max(0, -dx), w - max(0, dx)
        for y in range(h - dy):
            for x in range(x_start, x_stop):
                if free[y, x] and free[y + dy, x + dx]:
                    res[y, x, k] = pair_weights[k, y, x]
                    res[y + dy, x + dx, k + d] = pair_weights[k, y, x]
                elif free[y, x]:
                    sink[y, x] += pair_weights[k, y, x]
        for y in range(h - dy):
            for x in range(x_start, x_stop):
                if free[y + dy, x + dx] and not free[y, x]:
                    sink[y + dy, x + dx] += pair_weights[k, y, x]
    return res, sink


class GridFlow:
    """Residual graph of a grid cut; terminal capacities may grow between ``min_cut`` calls.

    pair_weights: (D, H, W) non-negative n-link capacities (D = 2 or 4, FORWARD_OFFSETS;
    entries whose neighbour lies outside the grid are ignored). hard_background: optional
    H x W bool, pixels tied to the sink.
    """

    def __init__(self, pair_weights, hard_background=None):
        pw = np.asarray(pair_weights, dtype=float)
        if pw.ndim != 3 or pw.shape[0] not in (2, 4):
            raise ValueError(f'pair weights must be (2 or 4, H, W), got shape {pw.shape}')
        if not (pw >= 0).all() or not np.isfinite(pw).all():
            raise ValueError('pair weights must be non-negative numbers')
        d, h, w = pw.shape
        if d < len(FORWARD_OFFSETS):
            pw = np.concatenate([pw, np.zeros((len(FORWARD_OFFSETS) - d, h, w))])
        free = np.ones((h, w), dtype=bool) if hard_background is None \
            else ~np.asarray(hard_background, dtype=bool)
        if free.shape != (h, w):
            raise ValueError(f'hard background must be {h} x {w}, got {free.shape}')
        res, sink = _grid_arcs(pw, free, FORWARD_OFFSETS)
        self.shape, self.free = (h, w), free
        self.res = res.reshape(h * w, ARCS)
        self.sink = sink.ravel()
        self.excess = np.zeros(h * w)
        self.cancelled = np.zeros(1, dtype=bool)
        self.offsets = np.ascontiguousarray(np.concatenate([FORWARD_OFFSETS, -FORWARD_OFFSETS]))

    def add_terminals(self, source, sink):
        """Add H x W non-negative capacities from the source and to the sink (free pixels)."""
        src, snk = np.asarray(source, dtype=float), np.asarray(sink, dtype=float)
        if src.shape != self.shape or snk.shape != self.shape:
            raise ValueError(f'terminal capacities must be {self.shape}')
        if not (src >= 0).all() or not (snk >= 0).all():
            raise ValueError('terminal capacities must be non-negative numbers')
        self.excess += np.where(self.free, src, 0.0).ravel()
        self.sink += np.where(self.free, snk, 0.0).ravel()

    def min_cut(self):
        """Solve (continuing the flow); H x W bool, True on the source side (the free pixels
        that cannot reach the sink in the residual graph), or None once ``cancel`` was
        called (before or during the solve)."""
        label = np.empty(self.res.shape[0], dtype=np.int64)
        if not _push_relabel(self.res, self.excess, self.sink, self.shape[0], self.shape[1],
                             self.offsets, label, self.cancelled):
            return None
        return (label == self.res.shape[0]).reshape(self.shape) & self.free

    def cancel(self):
        """End the solve under way on another thread, and any later one, early (``min_cut``
        then returns None); the flow is left a valid preflow."""
        self.cancelled[0] = True
