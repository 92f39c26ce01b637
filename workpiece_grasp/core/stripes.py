"""Stripe extraction and identification: from a stripe image and its ambient twin to sub-pixel
stripe centres that each know their light plane (METHOD.md section 2).

The paper's steps, as done here:

1. **Raw stripe by its RGB feature**: the stripe image minus the ambient image (projector
   off), projected on the projector's colour, ``f = (S - A) . c / |c|^2`` (float32, grey
   levels of stripe intensity). The matched projection keeps the colour's signal and averages
   the other channels' noise; texture, glare and shadows cancel in the difference.
2. **Thinning**: every light plane contains the projector's y axis, which is parallel to the
   camera's y axis, so stripes run down the image. A stripe is thinned to one point per image
   row: a local maximum of ``f`` along the row over a window of ``2 h + 1`` pixels **(ours:
   row-wise ridge detection in place of morphological thinning; exact for any stripe that is
   not close to horizontal, and compiled)**.
3. **Sub-pixel centre across the stripe**: a Gaussian fit of the cross-profile, the weighted
   least-squares parabola through ``ln f`` with weights ``f^2`` (Guo's closed form) over the
   window. On a tilted ridge the row section is still a Gaussian, so the centre is exact.
   A stripe bright enough to clip the colour's main channel has a flat top with no shape;
   its centre is midway between the two saturation edges, each placed to sub-pixel from the
   last unsaturated flank sample, the headroom left there and the Gaussian flank of the
   stripe's known width (``stripe_sigma``) **(ours)**. Where the ambient light alone
   saturates the main channel (glare) the camera is blind to the stripe: no centre.
4. **Noise deletion**: a peak's whole window must lie in the mask (a profile straddling
   the outline is pulled off the stripe by what lies beyond), and it needs contrast
   ``>= max(min_contrast, noise_factor * sigma_n)`` (``sigma_n`` a robust noise estimate of
   ``f``) and a fitted width within
   ``[min_sigma, max_sigma]`` pixels (rejecting speckle and broad glare changes).
5. **Stripe fitting**: peaks are linked row to row into segments, predicting each next centre
   from the segment's running slope; a jump larger than ``link_px`` (a depth step: the
   part's edge onto the table, a hole, an occluder) starts a new segment. Segments shorter
   than ``min_length`` rows are noise and go; ``trim`` rows at each end (profiles cut by an
   edge) go too. After identification, a segment's end rows that leave the straight line in
   space of the rows inward (the stripe turning over the sheet's cut edge onto a side face,
   which is the part but not its top surface) go as well **(ours)**.
6. **Identification** (which light plane each segment is) **(ours)**: the depth of a stripe
   pixel on plane i is ``z_i = d_i / (n_i . ray)``; the planes fan out, so in a window of about
   one stripe period (~120 mm at 0.4 m) around any reference depth exactly one plane fits.
   Each segment takes the plane whose median depth is nearest a reference: first the working
   distance, then the length-weighted median depth of the segments so labelled (so a part
   well off the working distance is still labelled right). Segments are judged one by one, so
   a stripe broken by a hole or an occluder is labelled right on both sides, and counting
   stripes (which fails at every gap) is never needed. Segments farther than
   ``depth_window`` from the reference are dropped.

**Exposure bracket** **(ours)**: where glare saturates the frame, the camera is blind to the
stripe at the normal exposure. A capture then adds a shorter-exposed pair (stripe and
ambient frames, ``BracketPolicy``); each sample of the colour feature where the long
exposure is blind (its ambient frame saturates the colour's main channel: weight 0) and the
short one is intact takes the short pair's feature divided by the exposure ratio (measured
on the two ambient frames, so a camera that rounds its exposure time needs no extra
bookkeeping); steps 2 to 6 then run unchanged. A stripe that only clips its own top keeps
the clipped-centre fit of the long exposure: taking the short samples there too put 4 more
false points on 731's flange (precision 0.9920 -> 0.9893) and did not help elsewhere.
Without a short pair, or where the long exposure is not blind, nothing changes.
"""
import time
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from workpiece_grasp.core.triangulation import (intersect_rays_with_planes,
                                                triangulate_stripe_pixels, undistort_pixels)

__all__ = ['StripeOptions', 'StripePeaks', 'colour_feature', 'extract_stripes',
           'identify_stripes', 'StripeLabels', 'StripeCloud', 'stripe_cloud', 'BracketPolicy',
           'ExposureError', 'saturated_share', 'exposure_ratio', 'merge_exposures']


@dataclass(frozen=True)
class StripeOptions:
    """Tuning of stripe extraction (pixels and grey levels) and identification (metres).

    colour: projector colour (RGB, 0..1). gamma: the camera's encoding gamma (2.2 for the
    sim's sRGB-like sensor, 1.0 for a linear one). min_contrast: least stripe intensity of a
    peak, linear grey levels. noise_factor: a peak must also exceed this many robust noise sigmas.
    half_window: h, the cross-profile window is 2 h + 1 pixels. max_clip: longest saturated
    run either side of a clipped maximum, pixels. min_sigma, max_sigma: accepted fitted
    1-sigma stripe width, pixels. stripe_sigma: the stripe's 1-sigma width along the row,
    pixels, taken as known where its top is clipped. link_px: largest deviation of a centre
    from its segment's prediction, pixels per row of gap. max_gap: rows a segment may skip.
    min_length: fewest rows in a kept segment. trim: rows dropped at each segment end.
    mask_dilation: pixels the target mask grows by before stripes are searched in it.
    end_rows, end_tolerance: each segment's end rows farther than end_tolerance (metres) from
    the line of the next end_rows rows inward go (the stripe turning onto a side face).
    working_distance: expected depth of the target, metres. depth_window: largest distance
    of a segment's depth from the reference depth, metres.
    """

    colour: tuple = (1.0, 0.12, 0.10)
    gamma: float = 2.2
    min_contrast: float = 12.0
    noise_factor: float = 4.0
    half_window: int = 3
    max_clip: int = 12
    min_sigma: float = 0.6
    max_sigma: float = 4.0
    stripe_sigma: float = 1.8
    link_px: float = 1.0
    max_gap: int = 2
    min_length: int = 12
    trim: int = 0
    mask_dilation: int = 0
    end_rows: int = 12
    end_tolerance: float = 0.0005
    working_distance: float = 0.40
    depth_window: float = 0.065

    @classmethod
    def from_mapping(cls, values) -> 'StripeOptions':
        """Options from a flat mapping of field names (node parameters, a YAML file); other
        names are ignored, missing ones keep their defaults. Raises ValueError."""
        defaults = cls()
        kwargs = {}
        for name in cls.__dataclass_fields__:
            if name in values:
                kind = type(getattr(defaults, name))
                kwargs[name] = tuple(float(v) for v in values[name]) if kind is tuple \
                    else kind(values[name])
        return cls(**kwargs)

    def __post_init__(self):
        c = np.asarray(self.colour, dtype=float)
        if c.shape != (3,) or np.any(c < 0) or not np.any(c > 0):
            raise ValueError(f'colour must be 3 non-negative numbers, not all 0: {self.colour}')
        if self.gamma <= 0 or self.max_clip < 0:
            raise ValueError('need gamma > 0 and max_clip >= 0')
        if self.half_window < 1 or self.max_gap < 0 or self.min_length < 1 or self.trim < 0:
            raise ValueError('half_window >= 1, max_gap >= 0, min_length >= 1, trim >= 0')
        if not 0 < self.min_sigma <= self.stripe_sigma <= self.max_sigma or self.link_px <= 0:
            raise ValueError('need 0 < min_sigma <= stripe_sigma <= max_sigma and link_px > 0')
        if self.min_contrast <= 0 or self.noise_factor < 0 or self.mask_dilation < 0:
            raise ValueError('need min_contrast > 0, noise_factor >= 0, mask_dilation >= 0')
        if self.end_rows < 2 or self.end_tolerance <= 0:
            raise ValueError('need end_rows >= 2 and end_tolerance > 0 (metres)')
        if self.working_distance <= 0 or self.depth_window <= 0:
            raise ValueError('working_distance and depth_window must be > 0 (metres)')


@dataclass
class StripePeaks:
    """Stripe centres, one per image row and segment, in row order within each segment.

    pixels: N x 2 float64 sub-pixel centres (u, v) in the (distorted) image.
    amplitude: N float32 fitted peak intensity, grey levels. sigma: N float32 fitted 1-sigma
    width along the row, pixels. segment: N int32 segment label 0..S-1.
    threshold: the contrast threshold used (grey levels). short_samples: feature samples in
    the mask taken from the short exposure (0 without one).
    """

    pixels: np.ndarray
    amplitude: np.ndarray
    sigma: np.ndarray
    segment: np.ndarray
    threshold: float
    short_samples: int = 0

    @property
    def segment_count(self) -> int:
        """Number of segments S."""
        return int(self.segment.max()) + 1 if self.segment.size else 0


@dataclass
class StripeLabels:
    """Light-plane index of every peak (N int32, -1 where the segment was dropped), one per
    segment (S int32, -1 dropped), and the reference depth used (metres)."""

    stripe: np.ndarray
    segment_stripe: np.ndarray
    reference_depth: float


class ExposureError(ValueError):
    """A short-exposure pair that cannot be merged with the long one; the text says why."""


@dataclass(frozen=True)
class BracketPolicy:
    """When a capture adds a short-exposure pair, and how short it is.

    share: the bracket is taken when more than this share (0..1) of the stripe frame's
    pixels is saturated in every channel (``saturated_share``; 1.0: never). exposure: the
    short pair's exposure relative to the normal one (0..1).
    """

    share: float = 0.001
    exposure: float = 0.25

    def __post_init__(self):
        if not 0.0 <= self.share <= 1.0 or not 0.0 < self.exposure < 1.0:
            raise ValueError(f'need 0 <= share <= 1 and 0 < exposure < 1, got {self}')

    def wanted(self, stripes) -> bool:
        """Whether a stripe frame (H x W x C unsigned integers) calls for the short pair."""
        return self.share < 1.0 and saturated_share(stripes) > self.share


def saturated_share(image) -> float:
    """Share (0..1) of the pixels of an H x W x C or H x W unsigned-integer image whose every
    channel is at the dtype's full scale (255 for uint8): glare, where the camera is blind to
    the stripe. A stripe that clips only its colour's main channel does not count (its
    centre is fitted from the saturation edges). Raises ValueError for other dtypes or an
    empty image."""
    image = np.asarray(image)
    if image.dtype.kind != 'u' or image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f'need a non-empty H x W [x C] unsigned-integer image, got '
                         f'{image.shape} {image.dtype}')
    pixels = image.reshape(image.shape[0] * image.shape[1], -1)
    return _full_pixels(pixels, np.iinfo(image.dtype).max) / pixels.shape[0]


@njit(cache=True)
def _full_pixels(pixels, full):
    # One pass, no temporaries: the capture runs it on every stripe frame.
    count = 0
    for i in range(pixels.shape[0]):
        k = 0
        while k < pixels.shape[1] and pixels[i, k] == full:
            k += 1
        count += k == pixels.shape[1]
    return count


def exposure_ratio(ambient, ambient_short, gamma=2.2) -> float:
    """Exposure of the short frame relative to the long one (0..1), from the two ambient
    frames of one view (H x W x 3 uint8 RGB, encoding ``gamma``): the median ratio of their
    linear sums over pixels well exposed in both (every long channel 64..250, every short
    one >= 8; every 4th row and column). Raises ExposureError when fewer than 100 such
    pixels exist or the short frame is not shorter."""
    long_, short = (np.asarray(a) for a in (ambient, ambient_short))
    if long_.shape != short.shape or long_.dtype != np.uint8 or short.dtype != np.uint8 \
            or long_.ndim != 3:
        raise ExposureError(f'ambient frames of {long_.shape} {long_.dtype} and '
                            f'{short.shape} {short.dtype}: need two H x W x 3 uint8')
    a, b = long_[::4, ::4], short[::4, ::4]
    ok = np.all((a >= 64) & (a <= 250), axis=2) & np.all(b >= 8, axis=2)
    if np.count_nonzero(ok) < 100:
        raise ExposureError(f'only {np.count_nonzero(ok)} pixels exposed well in both '
                            'ambient frames: the exposure ratio is unknown')
    lut = _linear_lut(gamma)
    ratio = float(np.median(lut[b[ok]].sum(axis=1) / lut[a[ok]].sum(axis=1)))
    if not 0.0 < ratio < 0.95:
        raise ExposureError(f'the short frame is exposed {ratio:.3f} x the long one: '
                            'not shorter')
    return ratio


def merge_exposures(feature, short_feature, ratio):
    """HDR merge of two ``colour_feature`` results ``(f, weight, headroom)`` of one view and
    crop (float32, same shapes): every sample where the long exposure is blind (weight 0:
    its ambient frame saturates the main channel) and the short one intact (weight 1) takes
    the short feature divided by ``ratio`` (the short exposure relative to the long one,
    0..1), weight 1. Returns ``(f, weight, headroom, taken)``: the merged float32 arrays and
    the bool map of samples taken from the short exposure. Where the long exposure is not
    blind, the result is ``feature``.
    Raises ValueError on shapes that differ or a ratio outside (0, 1)."""
    f, weight, headroom = (np.asarray(a, np.float32) for a in feature)
    fs, ws, hs = (np.asarray(a, np.float32) for a in short_feature)
    if not f.shape == weight.shape == headroom.shape == fs.shape == ws.shape == hs.shape:
        raise ValueError('the two features must have one shape')
    if not 0.0 < ratio < 1.0:
        raise ValueError(f'ratio must be in (0, 1), not {ratio}')
    taken = (weight == 0.0) & (ws == 1.0)
    scale = np.float32(1.0 / ratio)
    return (np.where(taken, fs * scale, f), np.where(taken, np.float32(1.0), weight),
            np.where(taken, hs * scale, headroom), taken)


def _check_images(stripes, ambient, mask):
    stripes, ambient = np.asarray(stripes), np.asarray(ambient)
    if stripes.ndim != 3 or stripes.shape[2] != 3 or stripes.dtype != np.uint8:
        raise ValueError(f'stripe image must be H x W x 3 uint8 RGB, got {stripes.shape} '
                         f'{stripes.dtype}')
    if ambient.shape != stripes.shape or ambient.dtype != np.uint8:
        raise ValueError(f'ambient image {ambient.shape} {ambient.dtype} does not match the '
                         f'stripe image {stripes.shape} uint8')
    mask = np.asarray(mask)
    if mask.shape != stripes.shape[:2]:
        raise ValueError(f'mask of {mask.shape[1]} x {mask.shape[0]} does not match the '
                         f'image of {stripes.shape[1]} x {stripes.shape[0]}')
    return (np.ascontiguousarray(stripes), np.ascontiguousarray(ambient),
            np.ascontiguousarray(mask != 0))


@njit(cache=True)
def _feature(stripes, ambient, lut, colour, r0, r1, c0, c1):
    # Linear stripe intensity from the channels that did not saturate, the weight its sample
    # deserves in the fit (1 when the colour's main channel is intact, 0 when the ambient
    # light alone saturates it: the camera is blind to the stripe there) and the headroom:
    # the stripe intensity that would saturate the main channel.
    out = np.empty((r1 - r0, c1 - c0), dtype=np.float32)
    weight = np.empty((r1 - r0, c1 - c0), dtype=np.float32)
    headroom = np.empty((r1 - r0, c1 - c0), dtype=np.float32)
    total = 0.0
    for k in range(3):
        total += colour[k] * colour[k]
    main = np.argmax(colour)
    for r in range(r0, r1):
        for c in range(c0, c1):
            num = 0.0
            den = 0.0
            bound = 0.0
            for k in range(3):
                if colour[k] <= 0.0:
                    continue
                if stripes[r, c, k] == 255:
                    # Saturated: the stripe added at least what was left to full scale.
                    bound = max(bound, (lut[255] - lut[ambient[r, c, k]]) / colour[k])
                else:
                    num += colour[k] * (lut[stripes[r, c, k]] - lut[ambient[r, c, k]])
                    den += colour[k] * colour[k]
            headroom[r - r0, c - c0] = (lut[255] - lut[ambient[r, c, main]]) / colour[main]
            if stripes[r, c, main] != 255:
                out[r - r0, c - c0] = num / den
                weight[r - r0, c - c0] = 1.0
            elif den > 0.0:
                out[r - r0, c - c0] = max(num / den, bound)
                weight[r - r0, c - c0] = den / total
            else:
                out[r - r0, c - c0] = bound
                weight[r - r0, c - c0] = 0.01
            if ambient[r, c, main] == 255:
                weight[r - r0, c - c0] = 0.0
    return out, weight, headroom


@njit(cache=True)
def _gauss_fit(f, weight, r, lo, hi, centre):
    # Weighted least squares of ln f = a + b x + q x^2 over columns lo..hi, x = u - centre,
    # weights f^2 (Guo) times the sample's weight (a saturated neighbour carries little
    # shape). Returns (ok, offset, sigma, amplitude).
    s0 = s1 = s2 = s3 = s4 = t0 = t1 = t2 = 0.0
    for u in range(lo, hi + 1):
        y = f[r, u]
        if y <= 0.0:
            continue
        wgt = y * y * weight[r, u]
        ly = np.log(y)
        x = float(u - centre)
        s0 += wgt
        s1 += wgt * x
        s2 += wgt * x * x
        s3 += wgt * x * x * x
        s4 += wgt * x * x * x * x
        t0 += wgt * ly
        t1 += wgt * x * ly
        t2 += wgt * x * x * ly
    det = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s2 * s3) + s2 * (s1 * s3 - s2 * s2)
    if s0 <= 0.0 or det <= 1e-12 * s0 * s0 * s0:
        return False, 0.0, 0.0, 0.0
    a = (t0 * (s2 * s4 - s3 * s3) - s1 * (t1 * s4 - s3 * t2) + s2 * (t1 * s3 - s2 * t2)) / det
    b = (s0 * (t1 * s4 - s3 * t2) - t0 * (s1 * s4 - s2 * s3) + s2 * (s1 * t2 - t1 * s2)) / det
    q = (s0 * (s2 * t2 - t1 * s3) - s1 * (s1 * t2 - t1 * s2) + t0 * (s1 * s3 - s2 * s2)) / det
    if q >= 0.0:
        return False, 0.0, 0.0, 0.0
    return True, -b / (2.0 * q), np.sqrt(-1.0 / (2.0 * q)), np.exp(a - b * b / (4.0 * q))


@njit(cache=True)
def _clipped_centre(f, headroom, r, left, right, sigma):
    # A clipped stripe's top carries no shape; where it leaves saturation does. The main
    # channel saturates between the last unsaturated sample u and its saturated neighbour, where
    # the stripe reaches the headroom s; the Gaussian flank of width sigma puts that edge
    # sigma^2 ln(s / f(u)) / (c - u) beyond u. The centre is midway between both edges,
    # the edges placed again from the new centre (three passes).
    centre = 0.5 * (left + right)
    for _ in range(3):
        edges = np.array([left - 0.5, right + 0.5])
        for side in range(2):
            u = left - 1 if side == 0 else right + 1
            step = 1.0 if side == 0 else -1.0
            g, s = f[r, u], headroom[r, u]
            d = step * (centre - u)
            if 0.0 < g < s and d > 0.5:
                edges[side] = u + step * min(1.0, sigma * sigma * np.log(s / g) / d)
        centre = 0.5 * (edges[0] + edges[1])
    return centre


@njit(cache=True)
def _inside(roi, r, lo, hi):
    # Whether the whole cross-profile window lies in the mask: a profile that straddles the
    # outline is part target, part something else, and its centre is pulled off the stripe.
    for u in range(max(lo, 0), min(hi + 1, roi.shape[1])):
        if not roi[r, u]:
            return False
    return lo >= 0 and hi < roi.shape[1]


@njit(cache=True)
def _row_peaks(f, weight, headroom, roi, threshold, half, min_sigma, max_sigma, max_clip,
               sigma_clip):
    # One centre per local maximum of each row: the Gaussian fit where the maximum is intact,
    # the saturation edges of its run (flanks of width sigma_clip) where it is clipped.
    rows, cols = f.shape
    cap = rows * (cols // (half + 1) + 1)
    pu = np.empty(cap, dtype=np.float64)
    pv = np.empty(cap, dtype=np.int32)
    amp = np.empty(cap, dtype=np.float32)
    sig = np.empty(cap, dtype=np.float32)
    n = 0
    for r in range(rows):
        c = half
        while c < cols - half:
            fc = f[r, c]
            if not roi[r, c] or fc < threshold:
                c += 1
                continue
            is_max = True
            for k in range(-half, half + 1):
                if k != 0 and (f[r, c + k] > fc or (k < 0 and f[r, c + k] == fc)):
                    is_max = False
                    break
            if not is_max:
                c += 1
                continue
            left, right = c, c
            if weight[r, c] < 1.0:
                # Clipped: the saturated run, which must end in unsaturated flanks and hold
                # no pixel the ambient light saturated already (blind, weight 0).
                while left > 0 and 0.0 < weight[r, left - 1] < 1.0 and c - left < max_clip:
                    left -= 1
                while right < cols - 1 and 0.0 < weight[r, right + 1] < 1.0 \
                        and right - c < max_clip:
                    right += 1
                if left > 0 and right < cols - 1 and weight[r, left - 1] == 1.0 \
                        and weight[r, right + 1] == 1.0 and weight[r, c] > 0.0:
                    u = _clipped_centre(f, headroom, r, left, right, sigma_clip)
                    if _inside(roi, r, left - 1, right + 1):
                        pu[n] = u
                        pv[n] = r
                        amp[n] = fc
                        sig[n] = sigma_clip
                        n += 1
                c = right + half + 1
                continue
            ok, offset, sigma, peak = False, 0.0, 0.0, 0.0
            centre = c
            # The maximum sample may sit off the centre: re-centre on the fit, twice at most.
            for _ in range(3):
                if centre - half < 0 or centre + half >= cols:
                    ok = False
                    break
                ok, offset, sigma, peak = _gauss_fit(f, weight, r, centre - half,
                                                     centre + half, centre)
                step = int(np.round(offset)) if ok else 0
                if step == 0 or abs(step) > half:
                    break
                centre += step
            if ok and abs(offset) <= 0.5 and min_sigma <= sigma <= max_sigma \
                    and _inside(roi, r, centre - half, centre + half):
                pu[n] = centre + offset
                pv[n] = r
                amp[n] = peak
                sig[n] = sigma
                n += 1
            c = max(c, centre) + half + 1
    return pu[:n], pv[:n], amp[:n], sig[:n]


@njit(cache=True)
def _link(pu, pv, link_px, max_gap, min_length, trim):
    n = pu.shape[0]
    label = np.full(n, -1, dtype=np.int64)
    slope = np.zeros(n)
    has_slope = np.zeros(n, dtype=np.bool_)
    resid = np.zeros(n)
    succ = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return label
    v0 = pv[0]
    nrows = pv[n - 1] - v0 + 1
    start = np.full(nrows + 1, n, dtype=np.int64)
    for j in range(n - 1, -1, -1):
        start[pv[j] - v0] = j
    for r in range(nrows - 1, -1, -1):
        if start[r] == n or start[r] > start[r + 1]:
            start[r] = start[r + 1]
    next_label = 0
    for j in range(n):
        r = pv[j] - v0
        best, best_res, best_gap = -1, 0.0, 0
        for g in range(1, max_gap + 2):
            rp = r - g
            if rp < 0:
                break
            for i in range(start[rp], start[rp + 1]):
                pred = pu[i] + slope[i] * g
                # Without a slope yet the stripe's tilt is unknown: allow more.
                tol = link_px * g if has_slope[i] else 2.5 * link_px * g
                res = abs(pu[j] - pred)
                if res <= tol and (best < 0 or res < best_res):
                    best, best_res, best_gap = i, res, g
            if best >= 0:
                break
        # A peak already continued takes a closer rival from the same row only.
        if best >= 0 and succ[best] >= 0 and (pv[succ[best]] != pv[j]
                                              or resid[succ[best]] <= best_res):
            best = -1
        if best >= 0:
            if succ[best] >= 0:
                label[succ[best]] = next_label
                has_slope[succ[best]] = False
                slope[succ[best]] = 0.0
                next_label += 1
            succ[best] = j
            label[j] = label[best]
            resid[j] = best_res
            step = (pu[j] - pu[best]) / best_gap
            slope[j] = slope[best] + 0.25 * (step - slope[best]) if has_slope[best] else step
            has_slope[j] = True
        else:
            label[j] = next_label
            next_label += 1
    count = np.zeros(next_label, dtype=np.int64)
    for j in range(n):
        count[label[j]] += 1
    rank = np.zeros(next_label, dtype=np.int64)
    new_id = np.full(next_label, -1, dtype=np.int64)
    kept = 0
    for s in range(next_label):
        if count[s] >= min_length + 2 * trim:
            new_id[s] = kept
            kept += 1
    out = np.full(n, -1, dtype=np.int64)
    for j in range(n):
        s = label[j]
        k = rank[s]
        rank[s] += 1
        if new_id[s] >= 0 and trim <= k < count[s] - trim:
            out[j] = new_id[s]
    return out


def _linear_lut(gamma) -> np.ndarray:
    return (255.0 * (np.arange(256) / 255.0) ** float(gamma)).astype(np.float32)


def colour_feature(stripes, ambient, colour=(1.0, 0.12, 0.10), gamma=2.2, rows=None,
                   cols=None):
    """Linear stripe intensity per pixel, the weight of each sample and its headroom.

    stripes, ambient: H x W x 3 uint8 RGB. colour: the projector's RGB colour (0..1).
    gamma: the camera's encoding gamma (8-bit value = 255 (linear / 255)^(1 / gamma); 1.0 for
    a linear sensor). rows, cols: optional ``(start, stop)`` to compute a crop only.
    Returns ``(f, weight, headroom)``, float32 of the (cropped) image's shape: ``f`` is
    ``(S - A) . c / |c|^2`` in linear grey levels over the channels that did not saturate
    (on a saturated main channel, at least what was left to full scale); ``weight`` 1 where
    the colour's main channel is intact, less where ``f`` rests on weaker channels and 0 where
    the ambient image saturates the main channel already (the stripe cannot be seen there);
    ``headroom`` the stripe intensity (same units as ``f``) that saturates the main channel.
    """
    stripes, ambient, _ = _check_images(stripes, ambient, np.ones(np.shape(stripes)[:2]))
    r0, r1 = rows or (0, stripes.shape[0])
    c0, c1 = cols or (0, stripes.shape[1])
    return _feature(stripes, ambient, _linear_lut(gamma), np.asarray(colour, np.float32),
                    int(r0), int(r1), int(c0), int(c1))


def extract_stripes(stripes, ambient, mask, options: StripeOptions = StripeOptions(),
                    short=None) -> StripePeaks:
    """Sub-pixel stripe centres inside the (dilated) mask, linked into segments.

    stripes: H x W x 3 uint8 RGB image with the projector on; ambient: the same, projector
    off. mask: H x W, nonzero on the target (segmentation). short: optional
    ``(stripes_short, ambient_short)``, the same view at a shorter exposure (an exposure
    bracket, merged by ``merge_exposures``). Returns StripePeaks (possibly empty). Raises
    ValueError when the images or the mask do not fit together (ExposureError when only the
    short pair is unusable).
    """
    stripes, ambient, roi = _check_images(stripes, ambient, mask)
    if short is not None:
        try:
            stripes_short, ambient_short, _ = _check_images(short[0], short[1], mask)
        except ValueError as exc:
            raise ExposureError(f'short exposure: {exc}') from exc
        ratio = exposure_ratio(ambient, ambient_short, options.gamma)
    if options.mask_dilation:
        size = 2 * options.mask_dilation + 1
        roi = cv2.dilate(roi.view(np.uint8), np.ones((size, size), np.uint8)).view(bool)
    empty = StripePeaks(np.empty((0, 2)), np.empty(0, np.float32), np.empty(0, np.float32),
                        np.empty(0, np.int32), float(options.min_contrast))
    rows = np.flatnonzero(roi.any(axis=1))
    if rows.size == 0:
        return empty
    cols = np.flatnonzero(roi.any(axis=0))
    h = options.half_window
    margin = h + options.max_clip
    r0, r1 = int(rows[0]), int(rows[-1]) + 1
    c0, c1 = max(int(cols[0]) - margin, 0), min(int(cols[-1]) + 1 + margin, stripes.shape[1])
    f, weight, headroom = colour_feature(stripes, ambient, options.colour, options.gamma,
                                         (r0, r1), (c0, c1))
    sub = f[::3, ::3]
    noise = 1.4826 * float(np.median(np.abs(sub - np.median(sub)))) if sub.size else 0.0
    threshold = max(float(options.min_contrast), options.noise_factor * noise)
    short_samples = 0
    if short is not None:
        f, weight, headroom, taken = merge_exposures(
            (f, weight, headroom), colour_feature(stripes_short, ambient_short, options.colour,
                                                  options.gamma, (r0, r1), (c0, c1)), ratio)
        short_samples = int(np.count_nonzero(taken & roi[r0:r1, c0:c1]))
    pu, pv, amp, sig = _row_peaks(f, weight, headroom,
                                  np.ascontiguousarray(roi[r0:r1, c0:c1]),
                                  np.float32(threshold), h, options.min_sigma,
                                  options.max_sigma, options.max_clip, options.stripe_sigma)
    seg = _link(pu, pv, float(options.link_px), options.max_gap, options.min_length,
                options.trim)
    keep = seg >= 0
    return StripePeaks(pixels=np.column_stack([pu[keep] + c0, pv[keep] + r0]).astype(float),
                       amplitude=amp[keep], sigma=sig[keep],
                       segment=seg[keep].astype(np.int32), threshold=threshold,
                       short_samples=short_samples)


def _weighted_median(values, weights):
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, 0.5 * cum[-1])])


def identify_stripes(peaks: StripePeaks, light_planes, K, D,
                     options: StripeOptions = StripeOptions()) -> StripeLabels:
    """Which light plane each segment of ``peaks`` is (see the module docstring, step 6).

    light_planes: P x 4 ``[a, b, c, d]`` in the camera optical frame (metres), in index order.
    K: 3 x 3 intrinsics, D: distortion (plumb_bob). Uses options.working_distance and
    options.depth_window (metres). Returns StripeLabels.
    """
    planes = np.asarray(light_planes, dtype=float)
    if planes.ndim != 2 or planes.shape[1] != 4 or planes.shape[0] == 0:
        raise ValueError(f'light_planes must be P x 4, got shape {planes.shape}')
    n_seg = peaks.segment_count
    if n_seg == 0:
        return StripeLabels(np.full(peaks.segment.shape, -1, np.int32),
                            np.empty(0, np.int32), float(options.working_distance))
    rays = undistort_pixels(peaks.pixels, K, D)
    denom = rays @ planes[:, :2].T + planes[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        depth = np.where(np.abs(denom) > 1e-9, planes[:, 3] / denom, np.inf)
    depth[~(depth > 0)] = np.inf   # behind the camera: no depth on that plane
    # Median depth of every segment on every plane (S x P): sort by segment once.
    order = np.argsort(peaks.segment, kind='stable')
    bounds = np.searchsorted(peaks.segment[order], np.arange(n_seg + 1))
    seg_depth = np.array([np.median(depth[order[a:b]], axis=0)
                          for a, b in zip(bounds[:-1], bounds[1:])])
    lengths = np.diff(bounds).astype(float)
    rows = np.arange(n_seg)
    reference = float(options.working_distance)
    for update in range(3):
        gap = np.abs(seg_depth - reference)
        choice = np.argmin(gap, axis=1)
        near = gap[rows, choice] <= options.depth_window
        if update == 2 or not near.any():
            break
        reference = _weighted_median(seg_depth[rows, choice][near], lengths[near])
    choice[~near] = -1
    segment_stripe = choice.astype(np.int32)
    return StripeLabels(stripe=segment_stripe[peaks.segment], segment_stripe=segment_stripe,
                        reference_depth=reference)


def _straight_ends(pixels, stripe, segment, light_planes, K, D, options):
    """Which points of each segment survive the end check (N bool, N as ``pixels``).

    A stripe on one face is a straight line in space (its light plane cut with the face).
    Where it runs over the sheet's cut edge onto the side face it bends away from that line:
    those points are the part, but not its top surface, and they sit within the sheet's
    thickness of the outline. So each segment's end rows (``end_rows``) are checked against
    the line through the next ``end_rows`` rows inward; the end points farther than
    ``end_tolerance`` (m) from it, up to the last one that is, go.
    """
    n = options.end_rows
    points = intersect_rays_with_planes(undistort_pixels(pixels, K, D),
                                        light_planes[stripe.astype(np.intp)])
    keep = np.isfinite(points[:, 2])
    order = np.argsort(segment, kind='stable')
    bounds = np.searchsorted(segment[order], np.arange(segment.max() + 2 if segment.size else 1))
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a < 3 * n:
            continue
        idx = order[a:b]
        for end, inner in ((idx[:n], idx[n:2 * n]), (idx[::-1][:n], idx[::-1][n:2 * n])):
            line = points[inner]
            if not np.all(np.isfinite(line)):
                continue
            centre = line.mean(axis=0)
            direction = np.linalg.svd(line - centre, full_matrices=False)[2][0]
            rel = points[end] - centre
            off = np.linalg.norm(rel - np.outer(rel @ direction, direction), axis=1)
            bad = np.flatnonzero(~(off <= options.end_tolerance))
            if bad.size:
                keep[end[:bad.max() + 1]] = False
    return keep


@dataclass
class StripeCloud:
    """The target's cloud from one stripe/ambient pair.

    points_world: N x 3 float64, metres, `world` (camera frame if no transform was given).
    points_camera: N x 3 float64, metres, camera optical frame. stripe: N int32 light-plane
    index. pixels: N x 2 float64 sub-pixel centres (u, v). mask_pixels: pixels in the mask.
    segments: stripe segments kept. stripes: distinct light planes seen. reference_depth:
    identification's reference (metres). seconds: {'extract', 'identify', 'triangulate'}.
    short_samples: feature samples in the mask taken from the short exposure.
    """

    points_world: np.ndarray
    points_camera: np.ndarray
    stripe: np.ndarray
    pixels: np.ndarray
    mask_pixels: int
    segments: int
    stripes: int
    reference_depth: float
    seconds: dict
    short_samples: int = 0


def stripe_cloud(stripes, ambient, mask, K, D, light_planes, T_world_camera=None,
                 options: StripeOptions = StripeOptions(), short=None) -> StripeCloud:
    """Stripe image, ambient image and target mask to the target's points (METHOD.md 2).

    stripes, ambient: H x W x 3 uint8 RGB; mask: H x W, nonzero on the target. K: 3 x 3,
    D: plumb_bob (5,), light_planes: P x 4 (camera frame, metres) from the calibration file.
    T_world_camera: 4 x 4, `world` <- camera optical frame at capture time. short: optional
    ``(stripes_short, ambient_short)`` of an exposure bracket (``extract_stripes``). Peaks
    whose segment matched no plane are dropped. Raises ValueError on inputs that do not fit
    (ExposureError when only the short pair is unusable).
    """
    t0 = time.perf_counter()
    peaks = extract_stripes(stripes, ambient, mask, options, short)
    t1 = time.perf_counter()
    labels = identify_stripes(peaks, light_planes, K, D, options)
    keep = labels.stripe >= 0
    keep[keep] = _straight_ends(peaks.pixels[keep], labels.stripe[keep], peaks.segment[keep],
                                np.asarray(light_planes, float), K, D, options)
    t2 = time.perf_counter()
    tri = triangulate_stripe_pixels(peaks.pixels[keep], labels.stripe[keep], light_planes, K,
                                    D, T_world_camera)
    t3 = time.perf_counter()
    return StripeCloud(points_world=tri.points_world, points_camera=tri.points_camera,
                       stripe=tri.stripe, pixels=tri.pixels,
                       mask_pixels=int(np.count_nonzero(mask)),
                       segments=int(np.count_nonzero(labels.segment_stripe >= 0)),
                       stripes=int(np.unique(tri.stripe).size),
                       reference_depth=labels.reference_depth,
                       seconds={'extract': t1 - t0, 'identify': t2 - t1, 'triangulate': t3 - t2},
                       short_samples=peaks.short_samples)
