"""Sticker images (SPEC §1 step 1): the colour mask, blobs, sub-pixel centres and shapes.

Frames are (H, W, 3) uint8 RGB. Image space (SPEC §2): pixels, origin at the centre of the
top-left pixel, x right, y down, so pixel (row i, column j) is the point (j, i). A sticker's
image is an ellipse, given by its second moments (2, 2) px² (a uniform disc of radius r has
r²/4 · I). Pure functions over numpy arrays; the per-pixel loops are compiled with numba
(fused loops over each sticker's pixels instead of numpy's passes over whole windows, ~10
times faster; compiled once per install, cached in ``__pycache__``).
"""

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np

from lipanim.config import TrackConfig

# Hue (degrees) of each marker colour's centre.
HUES = {"red": 0.0, "yellow": 60.0, "green": 120.0, "cyan": 180.0, "blue": 240.0,
        "magenta": 300.0}
OVERLAP_STEP = 1.4  # over-relaxation of the centroid step of overlapping stickers


@dataclass(frozen=True)
class Blobs:
    """Candidate markers in one frame: ``centres`` (N, 2) px, ``areas`` (N,) px²."""

    centres: np.ndarray
    areas: np.ndarray


# --------------------------------------------------------------------------------------------
# Colour


def warm_up() -> None:
    """Run every kernel once, on two touching discs in a small frame: the first use after an
    install compiles them (6-55 s), later ones load them from numba's cache on disk."""
    ys, xs = np.mgrid[:32, :48]
    frame = np.full((32, 48, 3), (222, 171, 143), dtype=np.uint8)
    centres = np.array([[18.0, 16.0], [29.0, 16.0]])
    for x, y in centres:
        frame[(xs - x) ** 2 + (ys - y) ** 2 <= 36] = (16, 224, 48)
    cfg = TrackConfig()
    weights = colour_weights(cfg.marker_colour)
    shapes = circle_shapes(np.full(2, 6.0))
    detect_blobs(frame, cfg, roi=(0, 0, 48, 32), stride=2)
    detect_blobs_whole(frame, cfg)
    refine_centres(frame, centres, shapes, weights=weights)
    refine_centres(frame, centres, shapes, weights=weights, lopsided=np.zeros(2))
    fit_overlapping_pair(frame, centres, shapes, weights=weights, iterations=2)
    fit_outlines(frame, centres, shapes, weights=weights, which=np.ones(2, dtype=bool),
                 present=np.ones(2, dtype=bool))


def colour_weights(colour: str) -> np.ndarray:
    """(3,) float32: RGB projection whose value grows linearly with the sticker's coverage.

    The pure colour of the hue minus its grey level: for green (-1/3, 2/3, -1/3). A pixel that
    mixes sticker and skin by coverage a projects to a·w_sticker + (1 − a)·w_skin.
    """
    h = HUES[colour] / 60.0
    rgb = np.array([_hue_channel(h, 5.0), _hue_channel(h, 3.0), _hue_channel(h, 1.0)])
    return (rgb - rgb.mean()).astype(np.float32)


def _hue_channel(h: float, shift: float) -> float:
    k = (shift + h) % 6.0
    return 1.0 - max(0.0, min(k, 4.0 - k, 1.0))


def _hue_ranges(colour: str, tolerance: float) -> list[tuple[int, int]]:
    """OpenCV hue ranges (0 … 179) covering HUES[colour] ± ``tolerance`` degrees."""
    lo = (HUES[colour] - tolerance) / 2.0
    hi = (HUES[colour] + tolerance) / 2.0
    if tolerance >= 90:
        return [(0, 179)]
    if lo < 0:
        return [(0, int(hi)), (int(math.ceil(lo + 180)), 179)]
    if hi > 179:
        return [(int(math.ceil(lo)), 179), (0, int(hi - 180))]
    return [(int(math.ceil(lo)), int(hi))]


@functools.cache
def _hue_table(colour: str, tolerance: float) -> np.ndarray:
    """(180,) bool: the OpenCV hues of :func:`_hue_ranges` (made once: shared, not to be
    written)."""
    hues = np.zeros(180, dtype=np.bool_)
    for lo, hi in _hue_ranges(colour, tolerance):
        hues[lo:hi + 1] = True
    return hues


def colour_mask(image: np.ndarray, cfg: TrackConfig, *, roi=None, stride: int = 1) -> np.ndarray:
    """(H', W') uint8 mask (255 = marker colour) of every ``stride``-th pixel of an (H, W, 3)
    uint8 RGB image (in ``roi`` (x0, y0, x1, y1) px if given): OpenCV's 8-bit HSV (hue
    0 … 179) within the colour's hue ranges, saturation and value at least
    ``min_saturation`` and ``min_value`` (× 255)."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = (0, 0, w, h) if roi is None else roi
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), max(min(x1, w), x0), max(min(y1, h), y0)
    return _hsv_mask(np.ascontiguousarray(image), x0, y0, x1, y1, stride,
                     _hue_table(cfg.marker_colour, cfg.hue_tolerance),
                     int(round(cfg.min_saturation * 255)), int(round(cfg.min_value * 255)))


# OpenCV's fixed-point tables for 8-bit RGB → HSV (imgproc color_hsv: hsv_shift = 12)
_SATURATION_DIVISION = np.array([0] + [round((255 << 12) / i) for i in range(1, 256)],
                                dtype=np.int64)
_HUE_DIVISION = np.array([0] + [round((180 << 12) / (6.0 * i)) for i in range(1, 256)],
                         dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def _hsv_mask(image, x0, y0, x1, y1, stride, hues, min_saturation, min_value):
    """cv2.inRange over cv2.cvtColor(…, COLOR_RGB2HSV) of the sampled pixels, in one pass
    (bit-exact: OpenCV's integer arithmetic)."""
    rows, columns = (y1 - y0 + stride - 1) // stride, (x1 - x0 + stride - 1) // stride
    mask = np.zeros((rows, columns), dtype=np.uint8)
    # the hues each channel's being the largest gives (red -30 … 30, green 30 … 90, blue
    # 90 … 150): a pixel whose largest channel gives none in range is passed over at once
    red, green, blue = hues[:31].any() or hues[150:].any(), hues[30:91].any(), hues[90:151].any()
    for i in range(rows):
        for j in range(columns):
            y, x = y0 + i * stride, x0 + j * stride
            r, g, b = np.int64(image[y, x, 0]), np.int64(image[y, x, 1]), np.int64(image[y, x, 2])
            v = max(r, g, b)
            if not (red if v == r else green if v == g else blue):
                continue
            diff = v - min(r, g, b)
            if v < min_value or (diff * _SATURATION_DIVISION[v] + 2048) >> 12 < min_saturation:
                continue
            sixths = g - b if v == r else b - r + 2 * diff if v == g else r - g + 4 * diff
            h = (sixths * _HUE_DIVISION[diff] + 2048) >> 12
            if hues[h + 180 if h < 0 else h]:
                mask[i, j] = 255
    return mask


def detect_blobs(frame: np.ndarray, cfg: TrackConfig, *, roi=None, stride: int = 1) -> Blobs:
    """Blobs of the marker colour in ``frame`` (H, W, 3) uint8: coarse centres in full px.

    ``roi`` (x0, y0, x1, y1) px limits the search; ``stride`` samples every n-th pixel (the
    areas are scaled back to full-resolution px²). Blobs outside [min_area, max_area] are
    dropped.
    """
    h, w = frame.shape[:2]
    x0, y0, x1, y1 = (0, 0, w, h) if roi is None else roi
    mask = colour_mask(frame, cfg, roi=(x0, y0, x1, y1), stride=stride)
    return Blobs(*_sized(*blob_stats(mask), int(stride), int(x0), int(y0), float(cfg.min_area),
                         float(cfg.max_area)))


def detect_blobs_whole(frame: np.ndarray, cfg: TrackConfig) -> Blobs:
    """:func:`detect_blobs` over the whole ``frame`` at full resolution, about 3 times faster
    when the colour shows in a part of it (the mouth): the colour is tested at every other
    pixel first, then at every pixel of the box round those that show it, grown by 2 px. A
    blob reaching that box's edge has more outside it: then the whole frame is searched. The
    same blobs, to the last bit, but for any without a pixel at an even x and y: lines 1 px
    thin, which no sticker is."""
    h, w = frame.shape[:2]
    coarse = colour_mask(frame, cfg, stride=2)
    ys, xs = np.flatnonzero(coarse.any(axis=1)), np.flatnonzero(coarse.any(axis=0))
    if len(xs) == 0:
        return Blobs(np.zeros((0, 2)), np.zeros(0))
    x0, y0 = max(2 * int(xs[0]) - 2, 0), max(2 * int(ys[0]) - 2, 0)
    x1, y1 = min(2 * int(xs[-1]) + 3, w), min(2 * int(ys[-1]) + 3, h)
    mask = colour_mask(frame, cfg, roi=(x0, y0, x1, y1))
    if ((x0 > 0 and mask[:, 0].any()) or (x1 < w and mask[:, -1].any())
            or (y0 > 0 and mask[0].any()) or (y1 < h and mask[-1].any())):
        return detect_blobs(frame, cfg)
    return Blobs(*_sized(*blob_stats(mask, x0, y0), 1, 0, 0, float(cfg.min_area),
                         float(cfg.max_area)))


@numba.njit(cache=True, nogil=True)
def _sized(areas: np.ndarray, centroids: np.ndarray, stride: int, x0: int, y0: int,
           least: float, most: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, 2) px and areas (M,) px² of the blobs of :func:`blob_stats` (``areas``
    (N,) and ``centroids`` (N, 2) in a mask of every ``stride``-th pixel from (x0, y0))
    whose areas in full-resolution px² lie in [``least``, ``most``]."""
    scaled = areas * (stride * stride)
    keep = np.flatnonzero((scaled >= least) & (scaled <= most))
    centres = np.zeros((len(keep), 2))
    for n in range(len(keep)):
        centres[n, 0] = centroids[keep[n], 0] * stride + x0
        centres[n, 1] = centroids[keep[n], 1] * stride + y0
    return centres, scaled[keep]


@numba.njit(cache=True, nogil=True)
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True)
def blob_stats(mask: np.ndarray, x0: int = 0, y0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The 8-connected components of ``mask`` != 0 (H, W): areas (N,) px and centroids
    (N, 2) x, y px (of an image whose pixel (x0, y0) is the mask's first), in the raster
    order of their first pixels (cv2's statistics, without its label image: runs of set
    pixels joined with those touching them in the row above).
    """
    h, w = mask.shape
    shows = np.zeros(h, dtype=np.bool_)  # rows with a set pixel (a pass that vectorises)
    for y in range(h):
        any_set = np.uint8(0)
        for x in range(w):
            any_set |= mask[y, x]
        shows[y] = any_set != 0
    n = 0  # runs of set pixels in the rows
    for y in range(h):
        if not shows[y]:
            continue
        for x in range(w):
            if mask[y, x] != 0 and (x == 0 or mask[y, x - 1] == 0):
                n += 1
    row = np.zeros(n, dtype=np.int64)
    start = np.zeros(n, dtype=np.int64)
    stop = np.zeros(n, dtype=np.int64)
    parent = np.arange(n)
    k = 0
    above = 0  # the first run of the row above
    for y in range(h):
        first = k
        x = 0 if shows[y] else w
        while x < w:
            if mask[y, x] == 0:
                x += 1
                continue
            row[k], start[k] = y0 + y, x0 + x
            while x < w and mask[y, x] != 0:
                x += 1
            stop[k] = x0 + x
            for j in range(above, first):  # runs above within one pixel: 8-connected
                if row[j] == y0 + y - 1 and start[j] <= x0 + x and stop[j] >= start[k]:
                    a, b = _root(parent, j), _root(parent, k)
                    parent[max(a, b)] = min(a, b)
            k += 1
        above = first
    label = np.full(n, -1)
    count = 0
    for i in range(n):
        root = _root(parent, i)
        if label[root] < 0:
            label[root] = count
            count += 1
        label[i] = label[root]
    areas = np.zeros(count)
    centroids = np.zeros((count, 2))
    for i in range(n):
        length = stop[i] - start[i]
        areas[label[i]] += length
        centroids[label[i], 0] += length * (start[i] + stop[i] - 1) / 2.0
        centroids[label[i], 1] += length * row[i]
    for c in range(count):
        centroids[c] /= areas[c]
    return areas, centroids


def circle_shapes(radii: np.ndarray) -> np.ndarray:
    """(M, 2, 2) px²: the second moments of uniform discs of ``radii`` (M,) px (r²/4 · I)."""
    return (np.asarray(radii, dtype=np.float64) ** 2 / 4.0)[:, None, None] * np.eye(2)


@numba.njit(cache=True, nogil=True)
def ellipse_frames(shapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For uniform ellipses of second moments ``shapes`` (M, 2, 2) px², at least 1 px wide:
    (M, 2, 2) the matrices that map each onto the unit disc ((2 · shape^½)⁻¹) and (M,) px
    their semi-major axes (2 · √ of the larger eigenvalue), in closed form."""
    m = shapes.shape[0]
    unit, semi = np.zeros((m, 2, 2)), np.zeros(m)
    for i in range(m):
        a, b, d = shapes[i, 0, 0], 0.5 * (shapes[i, 0, 1] + shapes[i, 1, 0]), shapes[i, 1, 1]
        angle = 0.5 * math.atan2(2.0 * b, a - d)  # of the major axis
        co, si = math.cos(angle), math.sin(angle)
        major = max(a * co * co + 2.0 * b * si * co + d * si * si, 0.25)
        minor = max(a * si * si - 2.0 * b * si * co + d * co * co, 0.25)
        r1, r2 = 0.5 / math.sqrt(major), 0.5 / math.sqrt(minor)
        unit[i, 0, 0] = r1 * co * co + r2 * si * si
        unit[i, 1, 1] = r1 * si * si + r2 * co * co
        unit[i, 0, 1] = unit[i, 1, 0] = (r1 - r2) * si * co
        semi[i] = 2.0 * math.sqrt(max(major, minor))
    return unit, semi


def refine_centres(
    frame: np.ndarray, centres: np.ndarray, shapes: np.ndarray, *, weights: np.ndarray,
    active: np.ndarray | None = None, iterations: int = 4, reach: float = 3.0,
    caps: np.ndarray | None = None, lopsided: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel centres (M, 2) px of stickers near ``centres`` whose images are ellipses of
    second moments ``shapes`` (M, 2, 2) px² (:func:`circle_shapes` for discs).

    Each sticker's weight is the colour projection (``weights``, see :func:`colour_weights`)
    minus its window border's median and 3 robust standard deviations of that border (skin
    texture, noise), clipped at 0: linear in the sticker's coverage of each pixel. Its
    centre is the weight's centroid over its ellipse grown by 1 px (``reach`` px on the
    first iteration) about the current centre. Stickers are one colour, so where two
    overlap each is seen whole and the union shows: a pixel that an ``active`` (M,)
    neighbour's ellipse covers more than this one's counts by this one's share (its
    predicted coverage over the neighbour's), so a pixel of both counts fully to each and
    one of the neighbour's alone not at all; there its weight is capped at ``caps`` (M,)
    (its own contrast when whole: the sticker in front may be lit brighter, and would pull
    the centre towards itself). Iterated ``iterations`` times, all stickers at
    once, in windows about the starting ``centres``; overlapping ones step
    :data:`OVERLAP_STEP` times their centroid's move (they pull each other along).

    Returns centres (M, 2) px, visible areas (M,) px² (weight sum over its peak), peaks (M,)
    (the weight's top values: the sticker's contrast), the measured second moments
    (M, 2, 2) px² of what was counted, and the area (M,) px² it shares with its neighbours'
    ellipses (0: apart, the moments are its own). Where ``lopsided`` (M,) is given it is
    filled with |E[|e|² e]| / E[|e|²] px, e a counted pixel's offset from the centroid: 0
    for any shape symmetric about its centre, which the centroid is; a sticker partly
    hidden or with a highlight off its middle is lopsided (:func:`fit_outlines`).
    """
    c = np.ascontiguousarray(centres, dtype=np.float64)  # the kernel copies it
    shapes = np.asarray(shapes, dtype=np.float64)
    m = len(c)
    if m == 0:
        return c, np.zeros(0), np.zeros(0), np.zeros((0, 2, 2)), np.zeros(0)
    active = np.ones(m, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    return _refine(np.ascontiguousarray(frame), np.asarray(weights, dtype=np.float64), c,
                   shapes, active, iterations, float(reach), OVERLAP_STEP,
                   np.full(m, np.inf) if caps is None else np.asarray(caps, dtype=np.float64),
                   lopsided)


@numba.njit(cache=True, nogil=True)
def _outside(x, y, cx, cy, u00, u01, u10, u11):
    """px: how far pixel (x, y) lies outside the ellipse of centre (cx, cy) that the matrix
    U = [[u00, u01], [u10, u11]] maps onto the unit disc (negative inside): the first-order
    distance (ρ − 1) / |∇ρ|, ρ = |U (p − c)|."""
    dx, dy = x - cx, y - cy
    return _outside_z(u00 * dx + u01 * dy, u10 * dx + u11 * dy, u00, u01, u10, u11)


@numba.njit(cache=True, nogil=True)
def _soft(outside):
    """A pixel's soft coverage clip(½ − ``outside``, 0, 1) by an ellipse it lies ``outside``
    px outside of (:func:`_outside`)."""
    return min(max(0.5 - outside, 0.0), 1.0)


@numba.njit(cache=True, nogil=True)
def _outside_z(z1, z2, u00, u01, u10, u11):
    """:func:`_outside` of the pixel whose image on the unit disc is z = U (p − c)."""
    rho = math.sqrt(z1 * z1 + z2 * z2) + 1e-6
    g1 = u00 * z1 + u10 * z2  # Uᵀ z = ρ ∇ρ
    g2 = u01 * z1 + u11 * z2
    return (rho - 1.0) * rho / max(math.sqrt(g1 * g1 + g2 * g2), 1e-6)


@numba.njit(cache=True, nogil=True)
def _select(values, k):
    """The k-th smallest of ``values`` (N,) (reordered in place): quickselect with a
    median-of-three pivot and three-way partitions (skin gives many equal values) that do
    not branch on the values (a branch on them mispredicts half the time: the median and
    spread of a sticker window's 136-value border take 1.4 µs, 2.0 with Hoare's)."""
    lo, hi = 0, len(values)  # k lies in [lo, hi)
    while hi - lo > 1:
        a, b, c = values[lo], values[(lo + hi) // 2], values[hi - 1]
        pivot = max(min(a, b), min(max(a, b), c))
        less = lo  # those under the pivot to the front, then those equal to it
        for i in range(lo, hi):
            v = values[i]
            values[i] = values[less]
            values[less] = v
            less += v < pivot
        if k < less:
            hi = less
            continue
        equal = less
        for i in range(less, hi):
            v = values[i]
            values[i] = values[equal]
            values[equal] = v
            equal += v == pivot
        if k < equal or equal == lo:  # (none at or under it: a NaN pivot)
            return pivot
        lo = equal
    return values[lo]


@numba.njit(cache=True, nogil=True)
def _colour(frame, y, x, weights):
    return frame[y, x, 0] * weights[0] + frame[y, x, 1] * weights[1] \
        + frame[y, x, 2] * weights[2]


@numba.njit(cache=True, nogil=True)
def _thresholds(frame, starts, half, weights):
    """(M,): the median plus 3 robust standard deviations of the colour projection on the
    border of the (2 half + 1)² window about each of ``starts`` (M, 2) int px (clamped to
    the image): skin, texture and noise."""
    h, w = frame.shape[0], frame.shape[1]
    out = np.zeros(len(starts))
    border = np.zeros(8 * half)
    for i in range(len(starts)):
        sx, sy = starts[i, 0], starts[i, 1]
        top, bottom = min(max(sy - half, 0), h - 1), min(max(sy + half, 0), h - 1)
        left, right = min(max(sx - half, 0), w - 1), min(max(sx + half, 0), w - 1)
        for k in range(2 * half):  # clockwise from the top-left corner: top, right, bottom, left
            border[k] = _colour(frame, top, min(max(sx - half + k, 0), w - 1), weights)
            border[k + 2 * half] = _colour(frame, min(max(sy - half + k, 0), h - 1), right,
                                           weights)
            border[k + 4 * half] = _colour(frame, bottom, min(max(sx + half - k, 0), w - 1),
                                           weights)
            border[k + 6 * half] = _colour(frame, min(max(sy + half - k, 0), h - 1), left,
                                           weights)
        background = _select(border, 4 * half)
        for n in range(8 * half):
            border[n] = abs(border[n] - background)
        out[i] = background + 3.0 * 1.4826 * _select(border, 4 * half)
    return out


@numba.njit(cache=True, nogil=True)
def _refine(frame, weights, centres, shapes, active, iterations, reach, overlap_step, caps,
            lopsided):
    """:func:`refine_centres` (see there), compiled: the centres, visible areas, peaks,
    second moments and shared areas; ``lopsided`` (M,) is filled unless None (a type of
    its own: numba compiles that version without the third moments)."""
    h, w = frame.shape[0], frame.shape[1]
    m = centres.shape[0]
    c = centres.copy()
    unit, semi = ellipse_frames(shapes)  # each ellipse onto the unit disc; semi-major axes
    # one window per sticker about where it starts, holding every disc it is weighed over
    half = int(math.ceil(semi.max() + reach + 1.5)) + 2
    start = np.rint(centres).astype(np.int64)
    thresh = _thresholds(frame, start, half, weights)
    total, peak, shared = np.zeros(m), np.zeros(m), np.zeros(m)
    moments = np.zeros((m, 2, 2))
    top = np.zeros(3)  # the three largest weights, ascending
    near = np.zeros(m, dtype=np.int64)
    # The eigenvalues of the symmetric U are 1 / the semi-axes: its largest |U| and its
    # smallest λ. A pixel with ρ = |U (p − c)| > 1 + g |U| lies more than g px outside, one
    # with ρ < 1 − ½ |U| over ½ px inside (covered whole), one with ρ < 1 + g λ less than
    # g px outside: each known without a sqrt.
    norm, least = np.zeros(m), np.zeros(m)
    covering, inside = np.zeros(m), np.zeros(m)
    for i in range(m):
        a, b, d = unit[i, 0, 0], unit[i, 0, 1], unit[i, 1, 1]
        middle, spread = abs(0.5 * (a + d)), math.sqrt(0.25 * (a - d) ** 2 + b * b)
        norm[i], least[i] = middle + spread, max(middle - spread, 0.0)
        covering[i] = (1.0 + 0.5 * norm[i] + 1e-3) ** 2  # ρ² beyond which it covers none
        inside[i] = max(1.0 - 0.5 * norm[i] - 1e-3, 0.0) ** 2  # below which it covers all
    for it in range(iterations):
        grow = reach if it == 0 else 1.0
        last = it == iterations - 1
        new = c.copy()
        for i in range(m):
            k = 0  # the active neighbours whose ellipses may reach this one's
            for j in range(m):
                if j != i and active[j] and math.hypot(c[i, 0] - c[j, 0], c[i, 1] - c[j, 1]) \
                        < semi[i] + semi[j] + grow + 1.0:
                    near[k] = j
                    k += 1
            s0 = sx = sy = sxx = syy = sxy = tx = ty = cut = 0.0
            top[:] = 0.0
            r = semi[i] + grow + 2.0
            x0 = max(int(math.floor(c[i, 0] - r)), start[i, 0] - half, 0)
            x1 = min(int(math.ceil(c[i, 0] + r)), start[i, 0] + half, w - 1)
            y0 = max(int(math.floor(c[i, 1] - r)), start[i, 1] - half, 0)
            y1 = min(int(math.ceil(c[i, 1] + r)), start[i, 1] + half, h - 1)
            u00, u01, u10, u11 = unit[i, 0, 0], unit[i, 0, 1], unit[i, 1, 0], unit[i, 1, 1]
            reached = (1.0 + grow * norm[i] + 1e-3) ** 2
            # alone (no neighbour near), its coverage of a pixel is not needed, only whether
            # the pixel lies within grow px: sure below this ρ²
            sure = max(1.0 + 0.999 * grow * least[i] - 1e-3, 0.0) ** 2 if k == 0 else 0.0
            # |z|² = dᵀ UᵀU d <= reached: each row's span of x, a pixel wider each side
            a00, a01, a11 = u00 * u00 + u10 * u10, u00 * u01 + u10 * u11, u01 * u01 + u11 * u11
            for y in range(y0, y1 + 1):
                dy = y - c[i, 1]
                disc = (a01 * dy) ** 2 - a00 * (a11 * dy * dy - reached)
                if disc < 0.0:
                    continue
                root = math.sqrt(disc)
                xa = max(x0, int(math.floor(c[i, 0] + (-a01 * dy - root) / a00)) - 1)
                xb = min(x1, int(math.ceil(c[i, 0] + (-a01 * dy + root) / a00)) + 1)
                for x in range(xa, xb + 1):
                    dx = x - c[i, 0]
                    z1, z2 = u00 * dx + u01 * dy, u10 * dx + u11 * dy
                    squared = z1 * z1 + z2 * z2
                    if squared > reached:
                        continue
                    own = 1.0  # its predicted coverage of the pixel
                    if squared >= inside[i] and squared >= sure:
                        out = _outside_z(z1, z2, u00, u01, u10, u11)
                        if out > grow:
                            continue
                        own = _soft(out)
                    others = 0.0  # the most any neighbour covers it
                    for q in range(k):
                        j = near[q]
                        uj = unit[j]
                        ex, ey = x - c[j, 0], y - c[j, 1]
                        w1, w2 = uj[0, 0] * ex + uj[0, 1] * ey, uj[1, 0] * ex + uj[1, 1] * ey
                        squared = w1 * w1 + w2 * w2
                        if squared > covering[j]:
                            continue  # over ½ px outside its ellipse: it covers none
                        if squared < inside[j]:
                            others = 1.0
                            break
                        theirs = 0.5 - _outside_z(w1, w2, uj[0, 0], uj[0, 1], uj[1, 0], uj[1, 1])
                        others = max(others, min(theirs, 1.0))
                    cut += min(own, others)
                    value = _colour(frame, y, x, weights) - thresh[i]
                    if others > 0.0:
                        value = min(value, caps[i])
                    if value <= 0.0:
                        continue
                    v = value * (own / max(others, 1e-6) if others > own else 1.0)
                    s0 += v
                    sx += v * dx
                    sy += v * dy
                    if not last:  # the moments and peak are the last iteration's
                        continue
                    sxx += v * dx * dx
                    syy += v * dy * dy
                    sxy += v * dx * dy
                    if lopsided is not None:  # Σ v |d|² d: the third moments' first harmonic
                        spread = v * (dx * dx + dy * dy)
                        tx += spread * dx
                        ty += spread * dy
                    if v > top[0]:
                        top[0] = v
                        if top[0] > top[1]:
                            top[0], top[1] = top[1], top[0]
                            if top[1] > top[2]:
                                top[1], top[2] = top[2], top[1]
            if s0 > 0.0:
                mx, my = sx / s0, sy / s0  # the centroid's offset from the current centre
                step = overlap_step if k > 0 else 1.0
                new[i, 0], new[i, 1] = c[i, 0] + step * mx, c[i, 1] + step * my
            if last:
                total[i], peak[i], shared[i] = s0, (top[0] + top[1] + top[2]) / 3.0, cut
                if lopsided is not None and s0 > 0.0:
                    # E[|e|² e], e = d − m, from the moments of d about the current centre:
                    # E[|d|² d] − E[|d|²] m − 2 E[d dᵀ] m + 2 |m|² m
                    xx, yy, xy, mm = sxx / s0, syy / s0, sxy / s0, mx * mx + my * my
                    ex = tx / s0 - (xx + yy - 2.0 * mm) * mx - 2.0 * (xx * mx + xy * my)
                    ey = ty / s0 - (xx + yy - 2.0 * mm) * my - 2.0 * (xy * mx + yy * my)
                    lopsided[i] = math.hypot(ex, ey) / max(xx + yy - mm, 1e-6)
                elif lopsided is not None:
                    lopsided[i] = 0.0
                if s0 > 0.0:  # about the centroid, less a pixel's own spread
                    moments[i, 0, 0] = sxx / s0 - mx * mx - 1.0 / 12.0
                    moments[i, 1, 1] = syy / s0 - my * my - 1.0 / 12.0
                    moments[i, 0, 1] = moments[i, 1, 0] = sxy / s0 - mx * my
                else:
                    moments[i, 0, 0] = moments[i, 1, 1] = -1.0 / 12.0
        c = new
    area = np.zeros(m)
    for i in range(m):
        if peak[i] > 0:
            area[i] = total[i] / peak[i]
    return c, area, peak, moments, shared


def fit_overlapping_pair(frame: np.ndarray, centres: np.ndarray, shapes: np.ndarray, *,
                         weights: np.ndarray, iterations: int = 30):
    """Centres (2, 2) px and shapes (2, 2, 2) px² of two overlapping stickers fitted to the
    outline of their union, and the RMS residual of the fit (fraction of full coverage).

    Where two stickers overlap their shapes cannot be measured apart, and without them the
    shared refinement is off by px (the template's left corner pair: 2.3 px with round
    shapes, 0.16 px with these). The colour weight over a box round both (less its border's
    median and 3 robust standard deviations, as in :func:`refine_centres`; over its 90th
    percentile: coverage, :func:`_pair_pixels`) is fitted by Levenberg–Marquardt with the
    larger of the two ellipses' soft coverages (clip(½ − distance outside, 0, 1)), each
    ellipse 5 parameters (centre and the Cholesky factor of its quadratic form), from
    ``centres`` (2, 2) and ``shapes`` (2, 2, 2). Pixels more than 3 px outside both starting
    ellipses are left out (other stickers)."""
    return _fit_pair(np.ascontiguousarray(frame), np.asarray(centres, dtype=np.float64),
                     np.asarray(shapes, dtype=np.float64), np.asarray(weights, dtype=np.float64),
                     iterations)


@numba.njit(cache=True, nogil=True)
def _fit_pair(frame, centres, shapes, weights, iterations):
    """:func:`fit_overlapping_pair` (see there), compiled: its pixels, the fit and back."""
    h, w = frame.shape[0], frame.shape[1]
    reach = ellipse_frames(shapes)[1].max() + 4
    x0 = max(int(math.floor(min(centres[0, 0], centres[1, 0]) - reach)), 0)
    y0 = max(int(math.floor(min(centres[0, 1], centres[1, 1]) - reach)), 0)
    x1 = int(min(math.ceil(max(centres[0, 0], centres[1, 0]) + reach) + 1, w))
    y1 = int(min(math.ceil(max(centres[0, 1], centres[1, 1]) + reach) + 1, h))
    theta = np.concatenate((_ellipse_parameters(centres[0], shapes[0]),
                            _ellipse_parameters(centres[1], shapes[1])))
    if x1 - x0 < 3 or y1 - y0 < 3 or not np.isfinite(theta).all():  # off the image
        return centres.copy(), shapes.copy(), np.inf
    px, py, observed = _pair_pixels(frame, x0, y0, x1, y1, weights, theta)
    if len(observed) == 0:
        return centres.copy(), shapes.copy(), np.inf
    theta, error = _fit_union(px, py, observed, theta, iterations)
    found = np.zeros((2, 2))
    found[0], found[1] = theta[:2], theta[5:7]
    fitted = np.zeros((2, 2, 2))
    fitted[0], fitted[1] = _ellipse_shape(theta[:5]), _ellipse_shape(theta[5:])
    return found, fitted, math.sqrt(error / len(observed))


@numba.njit(cache=True, nogil=True)
def _pair_pixels(frame, x0, y0, x1, y1, weights, theta):
    """The pixels of the box [x0, x1) × [y0, y1) less than 3.5 px outside either ellipse of
    ``theta`` (10,) (3 px beyond its soft edge): their x, y (N,) px and coverage (N,): the
    colour projection less the box border's median and 3 robust standard deviations,
    clipped at 0, over the 90th percentile of its positive values (none: N = 0)."""
    nx, ny = x1 - x0, y1 - y0
    border = np.zeros(2 * nx + 2 * (ny - 2))
    k = 0
    for x in range(x0, x1):
        border[k], border[k + 1] = _colour(frame, y0, x, weights), _colour(frame, y1 - 1, x,
                                                                            weights)
        k += 2
    for y in range(y0 + 1, y1 - 1):
        border[k], border[k + 1] = _colour(frame, y, x0, weights), _colour(frame, y, x1 - 1,
                                                                            weights)
        k += 2
    middle = len(border) // 2
    background = _select(border, middle)
    for n in range(len(border)):
        border[n] = abs(border[n] - background)
    threshold = background + 3.0 * 1.4826 * _select(border, middle)
    px, py, observed = np.zeros(nx * ny), np.zeros(nx * ny), np.zeros(nx * ny)
    count = positive = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if not (_outside(x, y, theta[0], theta[1], theta[2], theta[3], 0.0, theta[4]) < 3.5
                    or _outside(x, y, theta[5], theta[6], theta[7], theta[8], 0.0, theta[9])
                    < 3.5):
                continue
            px[count], py[count] = x, y
            observed[count] = max(_colour(frame, y, x, weights) - threshold, 0.0)
            positive += observed[count] > 0
            count += 1
    if positive == 0:
        return px[:0], py[:0], observed[:0]
    px, py, observed = px[:count], py[:count], observed[:count]
    values = observed[observed > 0].copy()
    rank = 0.9 * (len(values) - 1)  # np.percentile's linear interpolation
    low = int(math.floor(rank))
    below = _select(values, low)
    above = _select(values, min(low + 1, len(values) - 1)) if rank > low else below
    top = below + (rank - low) * (above - below)
    return px, py, np.minimum(observed / top, 1.0)


@numba.njit(cache=True, nogil=True)
def _union_model(px, py, observed, theta):
    """The model of :func:`_fit_union` at the pixels ``px``, ``py`` (N,) px for ``theta``
    (10,): each ellipse's soft coverage clip(½ − distance outside, 0, 1) (N,) and those
    distances (N,) px (:func:`_outside`, kept for the Jacobian: :func:`_normal_equations`),
    their larger (N,) and its squared error against ``observed`` (N,), in one pass."""
    n = len(px)
    own0, far0, own1, far1 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    model, squared = np.zeros(n), np.zeros(n)
    for i in range(n):
        d0 = _outside(px[i], py[i], theta[0], theta[1], theta[2], theta[3], 0.0, theta[4])
        d1 = _outside(px[i], py[i], theta[5], theta[6], theta[7], theta[8], 0.0, theta[9])
        c0, c1 = _soft(d0), _soft(d1)
        far0[i], far1[i], own0[i], own1[i] = d0, d1, c0, c1
        m = max(c0, c1)
        model[i] = m
        r = m - observed[i]
        squared[i] = r * r
    return own0, far0, own1, far1, model, squared.sum()


@numba.njit(cache=True, nogil=True)
def _fit_union(px, py, observed, theta, iterations):
    """Levenberg–Marquardt of the larger of the two ellipses' coverages (:func:`_union_model`)
    to ``observed`` (N,) coverage from ``theta`` (10,), forward-difference Jacobian (a
    parameter moves its own ellipse's coverage only), at most ``iterations`` steps (stops
    when a step gains under 0.01 %): the fitted parameters and the squared error."""
    steps = np.zeros(10)
    for p in range(10):
        steps[p] = 0.05 if p % 5 < 2 else abs(theta[p]) * 1e-3 + 1e-6
    own0, far0, own1, far1, model, error = _union_model(px, py, observed, theta)
    damping = 1e-3
    for _ in range(iterations):
        before = error
        normal, gradient = _normal_equations(px, py, theta, steps, own0, own1, far0, far1,
                                             model, observed)
        for _ in range(5):
            damped = normal.copy()
            for p in range(10):
                damped[p, p] += damping * (normal[p, p] + 1e-9)
            trial = theta + np.linalg.solve(damped, gradient)
            if trial[2] > 0 and trial[4] > 0 and trial[7] > 0 and trial[9] > 0:
                mine0, out0, mine1, out1, fitted, trial_error = _union_model(px, py, observed,
                                                                             trial)
                if trial_error < error:
                    theta, model, error = trial, fitted, trial_error
                    own0, own1, far0, far1 = mine0, mine1, out0, out1
                    damping = max(damping / 3.0, 1e-6)
                    break
            damping *= 10.0
        if error > (1.0 - 1e-4) * before:
            break  # converged, or no step down
    return theta, error


@numba.njit(cache=True, nogil=True)
def _moved_rows(x, y, theta, first, steps, other, model, row):
    """Fill ``row[first:first + 5]`` with the forward differences, over the five parameters
    of the ellipse at ``theta[first:]`` moved by ``steps[first:]``, of the model at pixel
    (x, y), given the other ellipse's coverage ``other`` and the ``model`` there (the five
    moved ellipses written out: independent, they run side by side)."""
    cx, cy, l11, l21, l22 = theta[first], theta[first + 1], theta[first + 2], \
        theta[first + 3], theta[first + 4]
    s0, s1, s2, s3, s4 = steps[first], steps[first + 1], steps[first + 2], \
        steps[first + 3], steps[first + 4]
    d0 = _outside(x, y, cx + s0, cy, l11, l21, 0.0, l22)
    d1 = _outside(x, y, cx, cy + s1, l11, l21, 0.0, l22)
    d2 = _outside(x, y, cx, cy, l11 + s2, l21, 0.0, l22)
    d3 = _outside(x, y, cx, cy, l11, l21 + s3, 0.0, l22)
    d4 = _outside(x, y, cx, cy, l11, l21, 0.0, l22 + s4)
    row[first] = (max(_soft(d0), other) - model) / s0
    row[first + 1] = (max(_soft(d1), other) - model) / s1
    row[first + 2] = (max(_soft(d2), other) - model) / s2
    row[first + 3] = (max(_soft(d3), other) - model) / s3
    row[first + 4] = (max(_soft(d4), other) - model) / s4


@numba.njit(cache=True, nogil=True)
def _normal_equations(px, py, theta, steps, own0, own1, far0, far1, model, observed):
    """Jᵀ J (10, 10) and Jᵀ (observed − model) (10,) of the forward differences J (N, 10)
    of the model of :func:`_fit_union` (the ``model`` (N,), the larger of the ellipses'
    coverages ``own0``, ``own1`` (N,), from their distances outside ``far0``, ``far1`` (N,)
    px) over the parameters ``theta`` (10,) moved by ``steps`` (10,). A pixel more than ¼ px
    beyond an ellipse's soft edge (its coverage 0 or 1 and staying so over steps that move
    the edge by hundredths of a px) has zero differences for that ellipse's parameters: only
    about one pixel in ten adds to the sums."""
    normal, gradient = np.zeros((10, 10)), np.zeros(10)
    row = np.zeros(10)
    for n in range(len(px)):
        near0, near1 = -0.75 <= far0[n] <= 0.75, -0.75 <= far1[n] <= 0.75
        if not (near0 or near1):
            continue
        lo, hi = (0 if near0 else 5), (10 if near1 else 5)
        if near0:
            _moved_rows(px[n], py[n], theta, 0, steps, own1[n], model[n], row)
        if near1:
            _moved_rows(px[n], py[n], theta, 5, steps, own0[n], model[n], row)
        residual = observed[n] - model[n]
        for p in range(lo, hi):
            gradient[p] += row[p] * residual
            for q in range(lo, hi):
                normal[p, q] += row[p] * row[q]
    return normal, gradient


@numba.njit(cache=True, nogil=True)
def _ellipse_parameters(centre: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """(5,): centre x, y and the Cholesky factor (l11, l21, l22) of Q, the ellipse being
    {p : (p − c)ᵀ Q (p − c) <= 1}, Q = (4 · shape)⁻¹ (NaN where ``shape`` (2, 2) px² is not
    positive definite)."""
    a, b, d = shape[0, 0], shape[1, 0], shape[1, 1]
    det = 4.0 * (a * d - b * b)
    q00, q10, q11 = d / det, -b / det, a / det
    l11 = math.sqrt(q00) if q00 > 0 and det > 0 else np.nan
    l21 = q10 / l11
    rest = q11 - l21 * l21
    return np.array([centre[0], centre[1], l11, l21, math.sqrt(rest) if rest > 0 else np.nan])


@numba.njit(cache=True, nogil=True)
def _ellipse_shape(parameters: np.ndarray) -> np.ndarray:
    """(2, 2) px²: the second moments of the ellipse of :func:`_ellipse_parameters`."""
    l11, l21, l22 = parameters[2], parameters[3], parameters[4]
    p00, p10, p11 = l11 * l11, l11 * l21, l21 * l21 + l22 * l22  # L Lᵀ = Q
    det = 4.0 * (p00 * p11 - p10 * p10)
    return np.array([[p11 / det, -p10 / det], [-p10 / det, p00 / det]])


# --------------------------------------------------------------------------------------------
# Outlines: the centre of a sticker that does not show whole

OUTLINE_RAYS = 24  # rays cast onto each sticker's edge
OUTLINE_TRIM = (-0.75, 1.0)  # px: edge points this far inside / outside the fit are left out


def fit_outlines(frame: np.ndarray, centres: np.ndarray, shapes: np.ndarray, *,
                 weights: np.ndarray, which: np.ndarray, present: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centres (M, 2) px of the ellipses fitted to the outer edges of the stickers ``which``
    (M,) near ``centres`` (M, 2) px whose images are about ``shapes`` (M, 2, 2) px².

    A sticker that does not show whole — part of it behind the other lip, a finger or the
    mouth's dark opening, a gloss highlight on it — has the centroid of what shows off its
    centre, but the rest of its edge still shows the whole ellipse. :data:`OUTLINE_RAYS`
    rays from the centre come in from outside its ellipse and stop where the colour first
    crosses halfway between the window border's median (skin) and the upper quartile of the
    ellipse's middle (sticker): edge points, past any hole or band inside. An ellipse is
    fitted to them by least squares (:func:`_robust_conic`: a cut edge is left out), and
    where its centre lies over ⅓ px away the rays are cast again from there.

    Returns centres (M, 2) px, semi-axes (M, 2) px (major, minor), the kept edge points'
    RMS distance (M,) px from the ellipse and their number (M,); NaN (and 0) for those not
    ``which``, those at the image's edge, those that no plausible ellipse fits, those a
    ``present`` (M,) neighbour's sticker (its ellipse grown 1.5 px) touches (a ray that
    starts on green is left out).
    """
    c = np.ascontiguousarray(centres, dtype=np.float64)
    return _outlines(np.ascontiguousarray(frame), np.asarray(weights, dtype=np.float64), c,
                     np.asarray(shapes, dtype=np.float64), np.asarray(which, dtype=bool),
                     np.asarray(present, dtype=bool), OUTLINE_RAYS, OUTLINE_TRIM[0],
                     OUTLINE_TRIM[1])


@numba.njit(cache=True, nogil=True)
def _bilinear(frame, x, y, weights):
    """The colour projection at the sub-pixel point (x, y), inside the image."""
    i, j = int(math.floor(y)), int(math.floor(x))
    fy, fx = y - i, x - j
    top = (1.0 - fx) * _colour(frame, i, j, weights) + fx * _colour(frame, i, j + 1, weights)
    bottom = (1.0 - fx) * _colour(frame, i + 1, j, weights) \
        + fx * _colour(frame, i + 1, j + 1, weights)
    return (1.0 - fy) * top + fy * bottom


@numba.njit(cache=True, nogil=True)
def solve_small(a: np.ndarray, b: np.ndarray, tiny: float = -1.0) -> np.ndarray:
    """x (n,) with ``a`` (n, n) x = ``b`` (n,), by Gaussian elimination with partial pivoting
    (a few unknowns: numba compiles this in a fraction of np.linalg.solve's time); NaN where
    a pivot is no larger than ``tiny`` (singular)."""
    n = len(b)
    m, x = a.copy(), b.copy()
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(m[row, col]) > abs(m[pivot, col]):
                pivot = row
        if abs(m[pivot, col]) <= tiny:
            return np.full(n, np.nan)
        if pivot != col:
            for j in range(n):
                m[col, j], m[pivot, j] = m[pivot, j], m[col, j]
            x[col], x[pivot] = x[pivot], x[col]
        for row in range(col + 1, n):
            factor = m[row, col] / m[col, col]
            for j in range(col, n):
                m[row, j] -= factor * m[col, j]
            x[row] -= factor * x[col]
    for row in range(n - 1, -1, -1):
        for j in range(row + 1, n):
            x[row] -= m[row, j] * x[j]
        x[row] /= m[row, row]
    return x


@numba.njit(cache=True, nogil=True)
def _add_point(sums, x, y):
    """Add the point (x, y)'s terms of the normal equations of the conic
    a x² + b xy + (1 − a) y² + d x + e y + f = 0 to ``sums`` (31,): the 5 × 5 matrix, the
    right-hand side, the count."""
    r0, r1, yy = x * x - y * y, x * y, y * y
    # the rows' terms, in the order (x² − y², xy, x, y, 1)
    t00, t01, t02, t03 = r0 * r0, r0 * r1, r0 * x, r0 * y
    t11, t12, t13 = r1 * r1, r1 * x, r1 * y
    t22, t23, t33 = x * x, x * y, yy
    sums[0] += t00
    sums[1] += t01
    sums[2] += t02
    sums[3] += t03
    sums[4] += r0
    sums[6] += t11
    sums[7] += t12
    sums[8] += t13
    sums[9] += r1
    sums[12] += t22
    sums[13] += t23
    sums[14] += x
    sums[18] += t33
    sums[19] += y
    sums[24] += 1.0
    sums[25] -= r0 * yy
    sums[26] -= r1 * yy
    sums[27] -= x * yy
    sums[28] -= y * yy
    sums[29] -= yy
    sums[30] += 1.0


@numba.njit(cache=True, nogil=True)
def _solved_sums(sums, a, b, x):
    """The conic x (5,) of the normal equations in ``sums`` (31,: their upper triangle)
    (``a``, ``b``: work); NaN where they are singular."""
    for r in range(5):
        for q in range(r, 5):
            a[r, q] = a[q, r] = sums[5 * r + q]
        b[r] = sums[25 + r]
    x[:] = solve_small(a, b, 1e-12)


@numba.njit(cache=True, nogil=True)
def _conic_distance(k, x, y):
    """Signed first-order distance of (x, y) from the conic k (negative inside)."""
    a, b, c, d, e, f = k[0], k[1], 1.0 - k[0], k[2], k[3], k[4]
    value = a * x * x + b * x * y + c * y * y + d * x + e * y + f
    gx, gy = 2.0 * a * x + b * y + d, b * x + 2.0 * c * y + e
    return value / max(math.sqrt(gx * gx + gy * gy), 1e-12)


@numba.njit(cache=True, nogil=True)
def _explained(conic, qx, qy, valid, scale, within):
    """How many ``valid`` points the conic explains — those ``within`` px of it (its edge)
    and those further inside (where something hides the sticker's edge) — and the squared
    gaps of the first."""
    count, total = 0, 0.0
    for r in range(len(qx)):
        if valid[r]:
            gap = scale * _conic_distance(conic, qx[r], qy[r])
            if gap <= within:
                count += 1
            if abs(gap) <= within:
                total += gap * gap
    return count, total


@numba.njit(cache=True, nogil=True)
def _ellipse_of(conic):
    """(centre x, y, semi-major, semi-minor) of the conic (a, b, d, e, f) (a + c = 1) in its
    own units; NaN where it is not an ellipse."""
    a, b, c = conic[0], conic[1], 1.0 - conic[0]
    det = 4.0 * a * c - b * b
    if not det > 0.0:
        return np.nan, np.nan, np.nan, np.nan
    ex = (b * conic[3] - 2.0 * c * conic[2]) / det
    ey = (b * conic[2] - 2.0 * a * conic[3]) / det
    value = -(a * ex * ex + b * ex * ey + c * ey * ey + conic[2] * ex + conic[3] * ey
              + conic[4])  # (q − e)ᵀ M (q − e) = value on the ellipse
    spread = math.sqrt(0.25 * (a - c) ** 2 + 0.25 * b * b)
    small, large = 0.5 * (a + c) - spread, 0.5 * (a + c) + spread
    if value <= 0.0 or small <= 0.0:
        return np.nan, np.nan, np.nan, np.nan
    return ex, ey, math.sqrt(value / small), math.sqrt(value / large)


@numba.njit(cache=True, nogil=True)
def _plausible_ellipse(conic):
    """Whether the conic, in units of the sticker's usual semi-major axis about where the
    rays start, is an ellipse that sticker could be: centred within 0.6, its semi-axes
    0.4 to 1.6."""
    e = _ellipse_of(conic)
    return e[0] * e[0] + e[1] * e[1] < 0.36 and 0.4 < e[3] and e[2] < 1.6


@numba.njit(cache=True, nogil=True)
def _robust_conic(qx, qy, valid, keep, scale, inside, outside):
    """The conic fitted to the edge points (qx, qy) (N,) (units of ``scale`` px) that the
    sticker's own edge gives. Of the fits to all ``valid`` points and to those outside each
    11/24 of the circle, every 3 rays round (where a cut edge may lie, seen from the
    centroid of what shows), the plausible one (:func:`_plausible_ellipse`) that
    explains most points (:func:`_explained`), refitted to those ``inside`` .. ``outside``
    px of it. Returns the conic (NaN where none fits) and how many points it kept
    (``keep`` (N,) is overwritten)."""
    rays = len(qx)
    a, b, conic, best = np.zeros((5, 5)), np.zeros(5), np.zeros(5), np.full(5, np.nan)
    prefix = np.zeros((rays + 1, 31))  # the normal equations' sums over the rays before
    for r in range(rays):
        for n in range(31):
            prefix[r + 1, n] = prefix[r, n]
        if valid[r]:
            _add_point(prefix[r + 1], qx[r], qy[r])
    sums = np.zeros(31)
    most, least = -1, np.inf
    left = (11 * rays) // 24
    for skip in range(-3, rays, 3):  # -3: all of them
        end = skip + left
        for n in range(31):
            sums[n] = prefix[rays, n]
            if skip >= 0:  # less the points of rays skip .. skip + left − 1 (round)
                sums[n] -= prefix[min(end, rays), n] - prefix[skip, n]
                if end > rays:
                    sums[n] -= prefix[end - rays, n]
        if sums[30] < rays // 2:
            continue
        _solved_sums(sums, a, b, conic)
        if not _plausible_ellipse(conic):
            continue
        n, total = _explained(conic, qx, qy, valid, scale, 0.5)
        if n > most or (n == most and total < least):
            best[:] = conic
            most, least = n, total
    if most < 0:
        return best, 0
    conic[:] = best
    count = 0
    for _ in range(3):
        for n in range(31):
            sums[n] = 0.0
        for r in range(rays):
            keep[r] = valid[r] and inside <= scale * _conic_distance(conic, qx[r], qy[r]) \
                <= outside
            if keep[r]:
                _add_point(sums, qx[r], qy[r])
        count = int(sums[30])
        if count < rays // 2:
            return np.full(5, np.nan), count
        _solved_sums(sums, a, b, conic)
    return conic, count


@numba.njit(cache=True, nogil=True)
def _outlines(frame, weights, centres, shapes, which, present, rays, inside, outside):
    """:func:`fit_outlines` (see there), compiled: centres, semi-axes, RMS, points kept."""
    h, w = frame.shape[0], frame.shape[1]
    m = centres.shape[0]
    unit, semi = ellipse_frames(shapes)
    found = np.full((m, 2), np.nan)
    axes = np.full((m, 2), np.nan)
    rms = np.full(m, np.nan)
    kept = np.zeros(m, dtype=np.int64)
    half = int(math.ceil(1.5 * semi.max() + 4.0))
    border = np.zeros(8 * half)
    middle = np.zeros((2 * half + 1) ** 2)
    out = np.zeros(6)
    for i in range(m):
        cx, cy = centres[i, 0], centres[i, 1]
        if not which[i] or not (cx == cx and cy == cy):
            continue
        sx, sy = int(round(cx)), int(round(cy))
        if sx - half < 0 or sy - half < 0 or sx + half > w - 1 or sy + half > h - 1:
            continue  # at the image's edge: its centroid stands
        for k in range(2 * half):  # the window's border: skin
            border[k] = _colour(frame, sy - half, sx - half + k, weights)
            border[k + 2 * half] = _colour(frame, sy - half + k, sx + half, weights)
            border[k + 4 * half] = _colour(frame, sy + half, sx + half - k, weights)
            border[k + 6 * half] = _colour(frame, sy + half - k, sx - half, weights)
        skin = _select(border, 4 * half)
        u00, u01, u10, u11 = unit[i, 0, 0], unit[i, 0, 1], unit[i, 1, 0], unit[i, 1, 1]
        n = 0  # the ellipse's middle (ρ < 0.6): sticker
        reach = int(math.ceil(0.6 * semi[i]))
        for y in range(sy - reach, sy + reach + 1):
            for x in range(sx - reach, sx + reach + 1):
                dx, dy = x - cx, y - cy
                z1, z2 = u00 * dx + u01 * dy, u10 * dx + u11 * dy
                if z1 * z1 + z2 * z2 < 0.36:
                    middle[n] = _colour(frame, y, x, weights)
                    n += 1
        if n < 3:
            continue
        level = 0.5 * (skin + _select(middle[:n], (3 * n) // 4))
        if level <= skin + 1.0:
            continue
        if not _outline(frame, weights, cx, cy, i, centres, unit, semi, present, level, skin,
                        rays, inside, outside, out):
            continue
        if math.hypot(out[0] - cx, out[1] - cy) > 1.0 / 3.0:
            if not _outline(frame, weights, out[0], out[1], i, centres, unit, semi, present,
                            level, skin, rays, inside, outside, out):
                continue
        found[i, 0], found[i, 1] = out[0], out[1]
        axes[i, 0], axes[i, 1], rms[i], kept[i] = out[2], out[3], out[4], out[5]
    return found, axes, rms, kept


@numba.njit(cache=True, nogil=True)
def _outline(frame, weights, cx, cy, i, centres, unit, semi, present, level, skin, rays,
             inside, outside, out):
    """:func:`fit_outlines` of sticker ``i`` with the rays cast from (cx, cy) px: whether an
    ellipse fits; its centre (2), semi-axes (2), RMS and points kept in ``out`` (6,)."""
    h, w = frame.shape[0], frame.shape[1]
    qx, qy = np.zeros(rays), np.zeros(rays)
    valid, keep = np.zeros(rays, dtype=np.bool_), np.zeros(rays, dtype=np.bool_)
    u00, u01, u10, u11 = unit[i, 0, 0], unit[i, 0, 1], unit[i, 1, 0], unit[i, 1, 1]
    scale = semi[i]
    near = np.zeros(len(centres), dtype=np.int64)  # the neighbours a ray may reach
    k = 0
    for j in range(len(centres)):
        if j != i and present[j] and math.hypot(centres[j, 0] - cx, centres[j, 1] - cy) \
                <= 1.5 * scale + semi[j] + 4.0:
            near[k] = j
            k += 1
    for r in range(rays):
        angle = 2.0 * math.pi * r / rays
        ux, uy = math.cos(angle), math.sin(angle)
        z1, z2 = u00 * ux + u01 * uy, u10 * ux + u11 * uy
        along = 1.0 / max(math.sqrt(z1 * z1 + z2 * z2), 1e-6)  # the ellipse's radius
        start = 1.5 * along + 2.0
        valid[r] = False
        for q in range(k):  # start short of a neighbour's sticker
            j = near[q]
            uj = unit[j]
            ax = uj[0, 0] * (cx - centres[j, 0]) + uj[0, 1] * (cy - centres[j, 1])
            ay = uj[1, 0] * (cx - centres[j, 0]) + uj[1, 1] * (cy - centres[j, 1])
            bx, by = uj[0, 0] * ux + uj[0, 1] * uy, uj[1, 0] * ux + uj[1, 1] * uy
            grown = (1.0 + 1.5 / max(semi[j], 1.0)) ** 2  # ρ² of its ellipse grown 1.5 px
            qa, qb, qc = bx * bx + by * by, ax * bx + ay * by, ax * ax + ay * ay - grown
            disc = qb * qb - qa * qc
            if disc <= 0.0:
                continue
            first = (-qb - math.sqrt(disc)) / qa
            if first + 2.0 * math.sqrt(disc) / qa > 0.0:  # it meets the ray ahead
                start = min(start, first - 0.25)
        if start < 0.75 * along:
            return False  # a neighbour's sticker touches it: it may hide this one's edge
        px, py = cx + start * ux, cy + start * uy
        if px < 0 or py < 0 or px >= w - 1 or py >= h - 1:
            continue
        before = _bilinear(frame, px, py, weights)
        if before >= level:
            continue  # it starts on green: a smear, or a sticker merged with this one
        t = start - 0.5
        while t > 0.25 * along:
            now = _bilinear(frame, cx + t * ux, cy + t * uy, weights)
            if now >= level:
                edge = t + 0.5 * (now - level) / (now - before)
                qx[r], qy[r] = edge * ux / scale, edge * uy / scale
                valid[r] = True
                break
            before = now
            t -= 0.5
    conic, count = _robust_conic(qx, qy, valid, keep, scale, inside, outside)
    if count < rays // 2 or not conic[0] == conic[0]:
        return False
    e = _ellipse_of(conic)
    if not e[0] == e[0]:
        return False
    total = 0.0
    for r in range(rays):
        if keep[r]:
            total += (scale * _conic_distance(conic, qx[r], qy[r])) ** 2
    out[0], out[1] = cx + scale * e[0], cy + scale * e[1]
    out[2], out[3] = scale * e[2], scale * e[3]
    out[4], out[5] = math.sqrt(total / count), count
    return True
