"""Stripe extraction and identification on synthetic stripe images with known geometry.

``render_scene`` draws the projector model of sim/assets/cell.yaml (planes through the
projector's origin, Gaussian cross-profile in angle) onto a part plane with a hole in front of
a table, through a distorted pinhole camera, with sensor noise on both images. Pixels are
computed from their exact (undistorted) rays, so the truth is known per pixel. The camera is a
half-size copy of the cell's (640 x 512, f = 700 px) to keep the tests fast; the stripe's
angular width is doubled to keep it about 1.5 px wide.
"""
from types import SimpleNamespace

import numpy as np
import pytest

from workpiece_grasp.core.calibration import nominal_light_planes
from workpiece_grasp.core.stripes import (BracketPolicy, ExposureError, StripeOptions,
                                          colour_feature, exposure_ratio, extract_stripes,
                                          identify_stripes, merge_exposures, saturated_share,
                                          stripe_cloud)
from workpiece_grasp.core.triangulation import triangulate_stripe_pixels

W, H = 640, 512
K = np.array([[700.0, 0.0, (W - 1) / 2], [0.0, 700.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
D = np.array([0.035, -0.02, 0.0004, -0.0003, 0.0])
PLANES = nominal_light_planes(0.10, 0.40, 9, np.radians(4.6))
PROJECTOR_ORIGIN = np.array([0.10, 0.0, 0.0])
COLOUR = np.array([1.0, 0.12, 0.10])
SIGMA_RAD = 0.0022


def part_plane(depth, tilt_deg=0.0):
    """[a, b, c, d] of a part plane at ``depth`` on the optical axis, tilted about x."""
    t = np.radians(tilt_deg)
    n = np.array([0.0, np.sin(t), -np.cos(t)])
    return np.r_[n, n @ [0.0, 0.0, depth]]


def _pixel_rays(K_, D_, width, height):
    import cv2
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-9)
    return cv2.undistortPoints(pts, K_, D_, criteria=crit).reshape(height, width, 2)


_RAYS = {}


def render_scene(part=None, half_size=(0.15, 0.09), hole=(0.0, 0.0, 0.0), table_depth=0.47,
                 seed=0, amplitude=170.0, noise=2.0, K_=K, D_=D, size=(W, H), glare=0.0,
                 glare_rows=0, exposure=1.0):
    """Render a part in front of a table; returns a namespace of ``stripes``, ``ambient``
    (uint8 RGB), ``mask`` (the part, uint8 0/255), ``points`` (every pixel's true 3-D point,
    H x W x 3), ``angle`` (its angle to each light plane, H x W x 9, radians) and ``index``
    (the light plane nearest to it in angle, H x W).

    part: [a, b, c, d] of the part's plane (camera frame); its outline is a rectangle of
    ``half_size`` (x, y metres, measured in the camera's x and y) centred on the optical axis
    with a round hole ``(x, y, radius)``. ``glare`` (linear grey levels, white) is added to
    the first ``glare_rows`` image rows; ``exposure`` scales all light (a bracket's frame).
    """
    part = part_plane(0.40) if part is None else np.asarray(part, float)
    key = (K_.tobytes(), D_.tobytes(), size)
    if key not in _RAYS:
        _RAYS[key] = _pixel_rays(K_, D_, *size)
    rays = _RAYS[key]
    ray3 = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=2)
    z_part = part[3] / (ray3 @ part[:3])
    points = ray3 * z_part[..., None]
    on_part = ((np.abs(points[..., 0]) <= half_size[0]) & (np.abs(points[..., 1]) <= half_size[1])
               & ((points[..., 0] - hole[0]) ** 2 + (points[..., 1] - hole[1]) ** 2
                  > hole[2] ** 2) & (z_part > 0))
    table = ray3 * table_depth
    points = np.where(on_part[..., None], points, table)
    rel = points - PROJECTOR_ORIGIN
    rel /= np.linalg.norm(rel, axis=2, keepdims=True)
    angle = np.arcsin(np.clip(rel @ PLANES[:, :3].T, -1, 1))
    index = np.argmin(np.abs(angle), axis=2)
    intensity = amplitude * np.exp(-angle ** 2 / (2 * SIGMA_RAD ** 2)).sum(axis=2)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size[1], 0:size[0]]
    texture = 70 + 25 * np.sin(xx / 17.0) * np.cos(yy / 23.0) + 30 * on_part
    base = np.repeat(texture[..., None], 3, axis=2) * [1.0, 0.9, 0.8]
    base[:glare_rows] += glare
    ambient = exposure * base + rng.normal(0, noise, base.shape)
    lit = exposure * (base + COLOUR * intensity[..., None]) + rng.normal(0, noise, base.shape)

    def to_u8(linear):   # the sensor's gamma 2.2 encoding, as the sim's
        return np.round(255 * (np.clip(linear, 0, 255) / 255) ** (1 / 2.2)).astype(np.uint8)

    return SimpleNamespace(stripes=to_u8(lit), ambient=to_u8(ambient),
                           mask=(on_part * 255).astype(np.uint8), points=points, angle=angle,
                           index=index)


def _truth_at(peaks, scene):
    uv = np.round(peaks.pixels).astype(int)
    return scene.points[uv[:, 1], uv[:, 0]], scene.index[uv[:, 1], uv[:, 0]]


def _true_centre_rows(scene, i, margin=4):
    """Rows where stripe i's centre (sign change of its angle) lies on the part, at least
    ``margin`` pixels from the part's outline: the stripe length a perfect extractor finds."""
    a = scene.angle[..., i]
    cross = (a[:, :-1] <= 0) & (a[:, 1:] > 0)
    inside = scene.mask > 0
    for shift in range(-margin, margin + 1):
        inside = inside & np.roll(scene.mask > 0, shift, axis=1) \
            & np.roll(scene.mask > 0, shift, axis=0)
    return np.unique(np.nonzero(cross & inside[:, :-1])[0])


def test_feature_is_the_colour_projection_of_the_difference():
    stripes = np.zeros((2, 2, 3), np.uint8)
    ambient = np.zeros((2, 2, 3), np.uint8)
    stripes[0, 0] = (110, 22, 20)
    ambient[0, 0] = (10, 10, 10)
    stripes[1, 0] = (255, 250, 250)
    ambient[0, 1] = (255, 200, 200)   # glare: the camera cannot see a red stripe here
    f, weight, headroom = colour_feature(stripes, ambient, (1.0, 0.12, 0.10), gamma=1.0)
    c = np.array([1.0, 0.12, 0.10])
    assert headroom[0, 0] == pytest.approx(245.0) and weight[0, 1] == 0.0
    assert f[0, 0] == pytest.approx(np.array([100, 12, 10]) @ c / (c @ c), rel=1e-6)
    assert f[1, 1] == 0.0 and weight[0, 0] == 1.0
    # Saturated red: green and blue carry the estimate, bounded below by red's headroom.
    assert f[1, 0] == pytest.approx(max(255.0, (250 * 0.12 + 250 * 0.10) / (0.12 ** 2 + 0.1 ** 2)))
    assert 0 < weight[1, 0] < 0.1
    f, _, _ = colour_feature(stripes, ambient, (1.0, 0.12, 0.10), gamma=2.2)
    assert f[0, 0] == pytest.approx(((110 / 255) ** 2.2 - (10 / 255) ** 2.2) * 255 / 1.0244,
                                    rel=0.02)


def test_stripes_on_a_plane_are_found_and_identified_with_a_hole_breaking_one():
    # The hole sits on stripe 4 (the optical axis at the converge distance).
    scene = render_scene(hole=(0.0, 0.0, 0.012))
    peaks = extract_stripes(scene.stripes, scene.ambient, scene.mask)
    labels = identify_stripes(peaks, PLANES, K, D)
    assert labels.reference_depth == pytest.approx(0.40, abs=0.002)
    true_points, true_index = _truth_at(peaks, scene)
    assert np.all(labels.stripe == true_index)
    on_part = [i for i in range(9) if _true_centre_rows(scene, i).size]
    assert len(on_part) >= 7
    assert set(labels.stripe.tolist()) == set(on_part)
    # Stripe 4 is broken by the hole into two segments, each labelled 4.
    assert np.count_nonzero(labels.segment_stripe == 4) == 2
    cloud = triangulate_stripe_pixels(peaks.pixels, labels.stripe, PLANES, K, D)
    assert np.sqrt(np.mean((cloud.points_camera[:, 2] - 0.40) ** 2)) < 0.1e-3
    assert np.linalg.norm(cloud.points_camera - true_points, axis=1).max() < 1.5e-3
    for i in on_part:
        truth = _true_centre_rows(scene, i)
        got = np.unique(np.round(peaks.pixels[labels.stripe == i, 1]).astype(int))
        assert np.isin(truth, got).mean() > 0.97, i


def test_clipped_stripes_are_centred_from_their_saturation_edges():
    # Stripes ten times brighter than full scale: every top is clipped over several pixels.
    scene = render_scene(amplitude=1700.0, seed=5)
    f, weight, _ = colour_feature(scene.stripes, scene.ambient)
    peaks = extract_stripes(scene.stripes, scene.ambient, scene.mask)
    labels = identify_stripes(peaks, PLANES, K, D)
    uv = np.round(peaks.pixels).astype(int)
    assert np.mean(weight[uv[:, 1], uv[:, 0]] < 1.0) > 0.9
    true_points, true_index = _truth_at(peaks, scene)
    assert np.all(labels.stripe == true_index)
    cloud = triangulate_stripe_pixels(peaks.pixels, labels.stripe, PLANES, K, D)
    assert np.sqrt(np.mean((cloud.points_camera[:, 2] - 0.40) ** 2)) < 0.3e-3
    for i in range(9):
        truth = _true_centre_rows(scene, i)
        if truth.size:
            got = np.unique(np.round(peaks.pixels[labels.stripe == i, 1]).astype(int))
            assert np.isin(truth, got).mean() > 0.97, i


def test_identification_follows_a_tilted_part_far_from_the_working_distance():
    scene = render_scene(part=part_plane(0.445, tilt_deg=20.0), seed=3)
    peaks = extract_stripes(scene.stripes, scene.ambient, scene.mask)
    labels = identify_stripes(peaks, PLANES, K, D)
    _, true_index = _truth_at(peaks, scene)
    assert peaks.segment_count >= 7
    assert np.all(labels.stripe == true_index)
    assert labels.reference_depth == pytest.approx(0.445, abs=0.02)


def test_nothing_outside_the_mask_and_no_stripes_without_the_projector():
    scene = render_scene(half_size=(0.05, 0.05))
    left = np.zeros_like(scene.mask)
    left[:, :100] = 255   # table only: stripes there, but no part
    none = extract_stripes(scene.stripes, scene.ambient, np.zeros_like(scene.mask))
    assert none.pixels.shape == (0, 2)
    peaks = extract_stripes(scene.stripes, scene.ambient, left)
    assert peaks.segment_count >= 1
    assert np.all(peaks.pixels[:, 0] < 100 + 2)
    dark = extract_stripes(scene.ambient, scene.ambient, scene.mask)
    assert dark.pixels.shape[0] == 0


def test_segments_off_the_reference_depth_are_dropped():
    # The mask also takes in a band of table 25 mm behind the part: with a 15 mm window
    # the table's stripes go, the part's stay.
    scene = render_scene(half_size=(0.08, 0.09), table_depth=0.425)
    mask = scene.mask.copy()
    mask[:, :60] = 255
    peaks = extract_stripes(scene.stripes, scene.ambient, mask)
    labels = identify_stripes(peaks, PLANES, K, D, StripeOptions(depth_window=0.015))
    on_table = peaks.pixels[:, 0] < 60
    assert on_table.any() and (~on_table).any()
    assert np.all(labels.stripe[on_table] == -1)
    assert np.all(labels.stripe[~on_table] == _truth_at(peaks, scene)[1][~on_table])


def test_bad_inputs_raise():
    scene = render_scene()
    stripes, ambient, mask = scene.stripes, scene.ambient, scene.mask
    with pytest.raises(ValueError, match='mask'):
        extract_stripes(stripes, ambient, mask[:-1])
    with pytest.raises(ValueError, match='ambient'):
        extract_stripes(stripes, ambient[:, :-1], mask)
    with pytest.raises(ValueError, match='uint8'):
        extract_stripes(stripes.astype(float), ambient, mask)
    with pytest.raises(ValueError):
        StripeOptions(min_sigma=3.0, max_sigma=2.0)
    with pytest.raises(ValueError, match='P x 4'):
        identify_stripes(extract_stripes(stripes, ambient, mask), PLANES[:, :3], K, D)


# An exposure bracket: glare (white, far over full scale) on the upper 200 rows, the part's
# top half; the short pair at a quarter of the exposure, with its own noise. Elsewhere no
# stripe clips.
GLARE = dict(glare=400.0, glare_rows=200, amplitude=100.0)


@pytest.fixture(scope='module')
def bracket():
    return (render_scene(seed=11, **GLARE),
            render_scene(seed=12, exposure=0.25, **GLARE))


def test_the_short_exposure_fills_in_the_glare(bracket):
    long_, short = bracket
    assert saturated_share(long_.stripes) > 0.3 and saturated_share(short.stripes) == 0.0
    assert BracketPolicy().wanted(long_.stripes) and not BracketPolicy().wanted(short.stripes)
    assert exposure_ratio(long_.ambient, short.ambient) == pytest.approx(0.25, rel=0.02)
    alone = extract_stripes(long_.stripes, long_.ambient, long_.mask)
    merged = extract_stripes(long_.stripes, long_.ambient, long_.mask,
                             short=(short.stripes, short.ambient))
    assert alone.short_samples == 0 and merged.short_samples > 10000
    glare = lambda peaks: peaks.pixels[:, 1] < GLARE['glare_rows']  # noqa: E731
    assert not glare(alone).any()   # blind there
    # As many centres per row of the part in the glare as below it.
    rows = np.unique(np.nonzero(long_.mask)[0])
    per_row = [np.count_nonzero(g) / np.count_nonzero(r)
               for g, r in ((glare(merged), rows < GLARE['glare_rows']),
                            (~glare(merged), rows >= GLARE['glare_rows']))]
    assert per_row[0] > 0.95 * per_row[1], per_row
    labels = identify_stripes(merged, PLANES, K, D)
    true_points, true_index = _truth_at(merged, long_)
    assert np.all(labels.stripe == true_index)
    cloud = triangulate_stripe_pixels(merged.pixels, labels.stripe, PLANES, K, D)
    assert np.linalg.norm(cloud.points_camera - true_points, axis=1).max() < 1.5e-3
    in_glare = glare(merged)
    # A quarter of the stripe's signal on a bright background (coarse 8-bit steps there) and
    # the same noise: 0.41 mm RMS in the glare against 0.09 mm below it.
    rms = [np.sqrt(np.mean((cloud.points_camera[sel, 2] - 0.40) ** 2))
           for sel in (in_glare, ~in_glare)]
    assert rms[0] < 0.5e-3 and rms[1] < 0.15e-3, rms
    # Rows without a saturated sample keep their centres exactly.
    rows = GLARE['glare_rows'] + 8
    below = lambda peaks: peaks.pixels[peaks.pixels[:, 1] >= rows]  # noqa: E731
    assert np.array_equal(np.sort(below(alone), axis=0), np.sort(below(merged), axis=0))
    # The whole pipeline takes the pair too.
    whole = stripe_cloud(long_.stripes, long_.ambient, long_.mask, K, D, PLANES,
                         short=(short.stripes, short.ambient))
    assert whole.short_samples == merged.short_samples
    # The part's 314 rows against the 212 below the glare.
    assert whole.stripe.size > 1.4 * stripe_cloud(long_.stripes, long_.ambient, long_.mask,
                                                  K, D, PLANES).stripe.size


def test_a_short_pair_changes_nothing_where_nothing_saturates():
    long_ = render_scene(seed=13, amplitude=100.0)
    short = render_scene(seed=14, amplitude=100.0, exposure=0.25)
    assert saturated_share(long_.stripes) == 0.0 and not BracketPolicy().wanted(long_.stripes)
    feature = colour_feature(long_.stripes, long_.ambient)
    assert np.all(feature[1] == 1.0)
    f, weight, headroom, taken = merge_exposures(
        feature, colour_feature(short.stripes, short.ambient), 0.25)
    assert not taken.any()
    for a, b in zip((f, weight, headroom), feature):
        assert np.array_equal(a, b)
    alone = extract_stripes(long_.stripes, long_.ambient, long_.mask)
    merged = extract_stripes(long_.stripes, long_.ambient, long_.mask,
                             short=(short.stripes, short.ambient))
    assert alone.pixels.shape[0] > 1000 and merged.short_samples == 0
    assert np.array_equal(alone.pixels, merged.pixels)
    assert np.array_equal(alone.segment, merged.segment)


def test_merge_takes_the_short_sample_only_where_the_long_one_is_blind():
    f = np.array([[10.0, 300.0, 300.0]], np.float32)
    # Intact; blind (glare); a clipped stripe top, which keeps its clipped-centre fit.
    weight = np.array([[1.0, 0.0, 0.05]], np.float32)
    headroom = np.full((1, 3), 200.0, np.float32)
    fs = np.array([[2.0, 100.0, 70.0]], np.float32)
    ws = np.array([[1.0, 1.0, 1.0]], np.float32)
    out, w, h, taken = merge_exposures((f, weight, headroom), (fs, ws, headroom / 4), 0.25)
    assert taken.tolist() == [[False, True, False]]
    assert out.tolist() == [[10.0, 400.0, 300.0]] and np.array_equal(w, [[1.0, 1.0, weight[0, 2]]])
    assert h.tolist() == [[200.0, 200.0, 200.0]]
    with pytest.raises(ValueError, match='ratio'):
        merge_exposures((f, weight, headroom), (fs, ws, headroom), 1.0)
    with pytest.raises(ValueError, match='shape'):
        merge_exposures((f, weight, headroom), (fs[:, :2], ws[:, :2], headroom[:, :2]), 0.5)


def test_saturation_share_and_bad_short_pairs():
    image = np.zeros((4, 5, 3), np.uint8)
    image[0] = 255
    image[1, 0, :2] = 255   # two channels of three: not glare
    assert saturated_share(image) == pytest.approx(5 / 20)
    assert saturated_share(np.full((2, 2), 65535, np.uint16)) == 1.0
    with pytest.raises(ValueError):
        saturated_share(image.astype(float))
    with pytest.raises(ValueError):
        BracketPolicy(exposure=1.0)
    assert not BracketPolicy(share=1.0).wanted(np.full((2, 2, 3), 255, np.uint8))
    scene = render_scene(seed=15)
    with pytest.raises(ExposureError, match='not shorter'):
        exposure_ratio(scene.ambient, scene.ambient)
    with pytest.raises(ExposureError, match='pixels'):
        exposure_ratio(scene.ambient, np.zeros_like(scene.ambient))
    with pytest.raises(ExposureError, match='short exposure'):
        extract_stripes(scene.stripes, scene.ambient, scene.mask,
                        short=(scene.stripes[:-1], scene.ambient[:-1]))
