"""Push-relabel grid cut: the same mask as Boykov-Kolmogorov (the minimal sink side), for
fresh solves (continued ones: test_segmentation's K-sequence test), and every bad-input
path."""
import numpy as np
import pytest

from workpiece_grasp.core.grid_flow import GridFlow
from workpiece_grasp.core.segmentation import min_cut


@pytest.mark.parametrize('directions', [2, 4])
@pytest.mark.parametrize('case', range(6))
def test_same_mask_as_boykov_kolmogorov(directions, case):
    rng = np.random.default_rng(40 + case)
    h, w = rng.integers(5, 40, 2)
    u1, u0 = rng.random((h, w)), rng.random((h, w))
    # Smooth regions and sharp edges: long paths and ties between equal weights.
    pw = np.where(rng.random((directions, h, w)) < 0.2, 0.05, 1.0) * rng.integers(1, 4)
    hard = rng.random((h, w)) < 0.1
    hard[0, :] = True
    for scale in (0.05, 0.5, 3.0):
        flow = GridFlow(pw, hard)
        flow.add_terminals(scale * u0, scale * u1)
        mask = flow.min_cut()
        expected = min_cut(scale * u1, scale * u0, pw, hard)
        assert np.array_equal(mask, expected)
        assert not mask[hard].any()


def test_no_flow_wraps_around_a_row():
    # The kernels find a neighbour by its flat index: the arc from a row's last pixel
    # rightwards would land on the next row's first. Source capacity on the right column, sink
    # capacity on the left one: a wrapped arc would let the flow bypass the grid. Every column
    # boundary cuts the same weight (exact in binary fractions): the minimal sink side is the
    # left column alone, as BK finds.
    h, w = 12, 9
    pw = np.full((4, h, w), 0.25)
    source, sink = np.zeros((h, w)), np.zeros((h, w))
    source[:, -1], sink[:, 0] = 4.0, 4.0
    flow = GridFlow(pw)
    flow.add_terminals(source, sink)
    mask = flow.min_cut()
    assert np.array_equal(mask, min_cut(sink, source, pw, np.zeros((h, w), bool)))
    assert mask[:, 1:].all() and not mask[:, 0].any()


def _flat_square(size):
    # A flat size x size grid (all n-links 1, 8-neighbourhood) with a hard background border
    # and a source capacity of 0.01 everywhere: the whole of it must cross the grid to the
    # border. Returns (GridFlow, hard).
    pw = np.ones((4, size, size))
    hard = np.zeros((size, size), bool)
    hard[[0, -1], :] = hard[:, [0, -1]] = True
    flow = GridFlow(pw, hard)
    flow.add_terminals(np.full((size, size), 0.01), np.zeros((size, size)))
    return flow, hard


def test_a_degenerate_cut_sends_everything_to_the_edge():
    # A flat square whose unaries barely favour the object: with strong n-links the whole
    # source capacity must cross the grid to the hard border (the slow case for BK).
    flow, hard = _flat_square(60)
    assert not flow.min_cut().any()
    flow.add_terminals(np.full(hard.shape, 10.0), np.zeros(hard.shape))
    assert np.array_equal(flow.min_cut(), ~hard)


def test_bad_inputs():
    with pytest.raises(ValueError, match='2 or 4'):
        GridFlow(np.ones((3, 4, 4)))
    with pytest.raises(ValueError, match='non-negative'):
        GridFlow(-np.ones((2, 4, 4)))
    with pytest.raises(ValueError, match='hard background'):
        GridFlow(np.ones((2, 4, 4)), np.zeros((3, 4), bool))
    flow = GridFlow(np.ones((2, 4, 4)))
    with pytest.raises(ValueError, match='terminal'):
        flow.add_terminals(np.ones((4, 3)), np.ones((4, 3)))
    with pytest.raises(ValueError, match='non-negative'):
        flow.add_terminals(-np.ones((4, 4)), np.ones((4, 4)))
    with pytest.raises(ValueError, match='non-negative'):
        flow.add_terminals(np.full((4, 4), np.nan), np.ones((4, 4)))


def test_a_cut_from_scratch_equals_the_continued_one():
    # The sink side does not depend on the flow that reaches it: solving at the final
    # capacities from scratch gives the mask of the solve continued through smaller ones.
    rng = np.random.default_rng(9)
    h, w = 30, 36
    u1, u0 = rng.random((h, w)), rng.random((h, w))
    pw = rng.random((4, h, w))
    hard = np.zeros((h, w), bool)
    hard[[0, -1], :] = True
    continued = GridFlow(pw, hard)
    scales = (2.0, 4.0, 8.0, 30.0)
    masks = []
    for low, high in zip((0.0,) + scales, scales):
        continued.add_terminals((high - low) * u0, (high - low) * u1)
        masks.append(continued.min_cut())
        fresh = GridFlow(pw, hard)
        fresh.add_terminals(high * u0, high * u1)
        assert np.array_equal(fresh.min_cut(), masks[-1])
    assert len({m.tobytes() for m in masks}) == 4


def test_a_cancelled_solve_returns_none_and_leaves_a_preflow():
    flow, _ = _flat_square(40)
    excess = flow.excess.sum() + flow.sink.sum()
    flow.cancel()
    assert flow.min_cut() is None
    # Nothing was pushed: the source capacity is all still there, none sent to the sink.
    assert flow.excess.sum() + flow.sink.sum() == pytest.approx(excess)
    assert (flow.res >= 0).all() and (flow.excess >= 0).all()
