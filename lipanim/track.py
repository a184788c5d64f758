"""Marker tracking (SPEC §1 step 1): 16 coloured lip stickers in video frames → 2D tracks.

Frames are (H, W, 3) uint8 RGB. Image space (SPEC §2): pixels, origin at the centre of the
top-left pixel, x right, y down, so pixel (row i, column j) is the point (j, i). Tracks are
(T, 16, 2) float64 px in SPEC marker order, NaN where a marker is lost, with a confidence
(T, 16) in [0, 1] (0 where lost).

Per frame:

1. **Detect** blobs of the marker colour (HSV range) in a box around the predicted markers,
   on a strided image (every 2nd pixel when stickers are large enough); in the whole frame
   while fewer than 4 markers are tracked (the mouth covered: it may come back anywhere).
2. If exactly 16 sticker-sized blobs show and none is two stickers touching, **label** them
   from the geometry (:func:`label_markers`), as in the first frame: identities are
   re-anchored whenever the mouth shows every marker apart (checked against the predictions
   unless the mouth was lost). While fewer than :data:`RELABEL_BELOW` markers are found
   (after an occluder, the lips pressed shut), also from blobs of which as many as are
   missing are two stickers merged (:func:`_split_merged_pairs`, tried every other frame
   while it fails): the predictions are where the mouth was, and it may not show 16 apart
   for seconds.
3. Else **predict** every marker: constant velocity from its last two positions (one found
   again: its part of the lips' velocity); a lost one from the others (a linear shape model
   of the mouth learned online from frames that showed all 16, else the motion of its own
   lip since it was last seen); lips that would pass through each other stopped where they
   meet (:func:`_lips_apart`); then **align** all the
   predictions to the blobs by iterated closest points (optimal assignment within a gate:
   scipy's ``linear_sum_assignment`` compiled, :func:`_assignment`; then a robust affine
   fit; all in :func:`_aligned`), which absorbs the
   accelerations constant velocity misses (the jaw snapping open), then, where it matches
   the blobs better, the shape model fitted to them (the jaw and the inner lips moving
   apart from the rest, which one affine map cannot follow).
4. **Refine** every marker at full resolution (:func:`refine_centres`: centroid of the
   background-subtracted colour weight, linear in the sticker's pixel coverage, over its
   image ellipse — a sticker seen at a slant is one, of the second moments measured
   whenever it shows whole and apart — where a neighbour's ellipse covers a pixel more,
   only this sticker's share of it), jointly, twice: once from the predictions, once with
   only the stickers found sharing.
5. **Validate**: a marker is reported lost rather than misplaced when it shows under
   ``min_area_ratio`` of its usual area (partly hidden), lost its contrast, moved more than
   the gate from its aligned prediction, is nearer another marker's prediction than its own,
   breaks the contour's order (an upper-lip marker below its lower-lip partner, an inner
   corner outside its outer one; up and left in the mouth's axes, its corners level when
   labelled, so a camera rolled about its axis tracks as an upright one), sits within 1.3
   radii of another found marker (one sticker mostly over the other: which is which cannot
   be told), moves with the other lip,
   overlaps where a lost marker should be, comes back from a loss while its partner in
   the other layer of its lip is missing or far from (or to the side of) where it was from
   that partner (not seen with it then: from where the lip's other columns have theirs now;
   the partner missing is fine for an upper outer marker held by its row:
   :meth:`_held_by_its_row`), sits on a blob over twice its size while a partner it touches
   is lost (it may have taken the partner's sticker), is one of a row that may sit on the
   next row's stickers (its own show one layer back, that row lost), or is on a lower lip
   that slid along the mouth against the upper one by half the marker spacing in a frame
   (matched a column over: the jaw hardly slides sideways).
   A marker whose sticker an edge cuts across (the other lip, a crease, an occluder:
   :func:`_cut_short`) is followed on but reported lost: the centre of what shows is off.
   A lost marker whose partner (corner pair, column pair) is found next to an unclaimed
   blob takes that blob, the two ordered as the contour orders them; one merged into its
   partner's blob is fitted out of it (:func:`fit_overlapping_pair`), and so are both of a
   pair lost while their stickers show as one blob where they are predicted.
6. **Shapes**: a sticker seen whole and apart updates its ellipse; in every frame where the
   two of a pair overlap, both are fitted to their union.

The first frame with 16 apart and the mouth still (within ``start_frames``; else the first
still one with merged pairs split by :func:`fit_overlapping_pair`, the first with 16 apart,
the first whose missing blobs are pairs merged into doubles; else the first still one with
16 apart later on) is labelled; frames before it are tracked backwards from it (up to
``start_frames`` of them; earlier ones are reported lost), once :data:`BACKWARD_AFTER`
frames after it have shown the mouth's shapes (the model that predicts lost markers).
"""

import itertools
import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import NamedTuple

import cv2
import numba
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.signal import savgol_filter

from lipanim.config import TrackConfig
from lipanim.errors import in_file
from lipanim.formats import Tracks
from lipanim.markers import (
    CORNERS_ON_CONTOUR,
    MARKER_NAMES,
    N_MARKERS,
    N_PER_CONTOUR,
)
from lipanim.progress import counting
from lipanim.progress import progress as progress_bar
from lipanim.stickers import (
    Blobs,
    circle_shapes,
    colour_weights,
    detect_blobs,
    detect_blobs_whole,
    ellipse_frames,
    fit_outlines,
    fit_overlapping_pair,
    refine_centres,
    solve_small,
    warm_up,
)

_FAR = 1e12
LOPSIDED = 0.25  # px: a sticker's lopsidedness (refine_centres) beyond which its edge is fitted
# ... and one that shows under this × its usual area is reported lost: just over half of it
# shows, its centroid is some 0.4 radii off, and half its edge cut does not fix the ellipse
# (fit_outlines). The hard sample played for a minute: 5 hidden marker-frames reported 4-5
# px off; the 56 sessions: 33 marker-frames dropped, 3 hidden, 17 visible 1-5 px off, 13
# within 1 px, hidden reported 440 → 436; the fourth generator's 12: 71, 57 over 1 px off.
LOPSIDED_AREA = 0.55
# A disc's image keeps its diameter across any tilt: a pair fit's ellipse is kept no longer
# (semi-major axis) than this × the sticker's usual one or the stickers' median, whichever
# is larger (_disc_limits), ...
LONGEST = 1.2
# ... and a refit may move a centre this far (px) where the pair's shape is over LONG_SHAPE ×
# that (it mends a stale, long shape), REFIT_MOVE otherwise (_Tracker._refit_overlapping)
REFIT_MOVE, REFIT_MOVE_LONG, LONG_SHAPE = 3.0, 5.0, 1.1
OUTLINE_KEPT = 14  # an outline is trusted on this many of its 24 edge points, at least,
OUTLINE_RMS = 0.35  # px: lying this close to its ellipse (RMS), at most,
OUTLINE_MINOR = 4.0  # px: on a sticker with a semi-minor axis this long, at least
OVERLAP_FRACTION = 0.8  # found and lost stickers nearer than this × their semi-axes: unsure
STILL_RADII = 2.0  # the labelled frame's stickers moved under this × their radius a frame
MERGED_AREA = 1.5  # a blob of this times a sticker's usual area is two stickers merged
SLIVER = 0.15  # a blob under this × the median area is a sliver (a sticker's edge, a fragment)
BIG_BLOB = 2.0  # a found marker whose partner is lost, on a blob of this × its area: unsure
CUT_MAJOR = 0.85  # a sticker whose image's long axis is shorter than this × its own: cut off
CUT_AREA = 0.9  # ... and that shows under this × its usual area (with CUT_MAJOR: partly hidden)
# a marker found again whose offset from its layer partner changed by more than both of
# these (× the radius, × the offset when last seen) since it was lost took another's sticker
PARTNER_RADII, PARTNER_SHARE = 3.0, 0.8
RELABEL_BELOW = 10  # fewer found: labelled afresh from blobs with merged pairs split too
PARTIAL_AGREE = 2  # tracked markers at least that must agree with a relabelling from 12-15
DOUBLE_AREA = 0.7  # a blob under this × the median area is one sticker, not two merged
ROW_HOLD = (2.0, 0.15)  # an outer upper marker's offset from a tracked neighbour kept: radii, share
LEVEL_DEG = 1.0  # corners level within this (degrees): the image's axes are the mouth's
_LEVEL_SLOPE = float(np.tan(np.radians(LEVEL_DEG)))
_IDENTITY = np.eye(2)
_IDENTITY.flags.writeable = False
PRESSED_SKIP = 30  # frames a lost pair fitted too close to tell apart is left unfitted
PRESSED_AREA = 0.7  # inner pairs pressed together: each showing this × its usual area
# the outer contour in a partial view, × the mouth's width: a Cupid's bow puts the upper
# middle marker up to OUTER_DENT inside the line through its neighbours; the others between
# a corner and a middle lie beyond it by OUTER_BULGE at least (upper lip, lower lip)
OUTER_DENT, OUTER_BULGE = 0.06, (0.04, 0.015)
UPSIDE_DOWN = 0.02  # bow_depth under minus this: the mouth looks upside down (a warning)
BACKWARD_AFTER = 60  # frames tracked forward before the ones before the first good frame
DEFAULTS = TrackConfig()
log = logging.getLogger("lipanim")


class TrackingError(ValueError):
    """The video cannot be tracked (no frames, markers not found); the message has a hint.
    ``most``: the most blobs seen in a frame (0 when not counted)."""

    def __init__(self, message: str, most: int = 0):
        super().__init__(message)
        self.most = most



# --------------------------------------------------------------------------------------------
# Identities


def label_markers(centres: np.ndarray) -> np.ndarray:
    """(16,) indices into ``centres`` (16, 2) px giving the SPEC order (§2).

    In the mouth's own axes (:func:`_levelled`: its corners level, for a rolled camera).
    Outer contour: the points on the convex hull, completed to 8 by the points farthest above
    or below the centroid (a Cupid's bow puts the upper middle marker inside the hull), or cut
    to 8 by dropping the hull points nearest the centroid in coordinates scaled by the points'
    spread; the rest are inner. On each contour the leftmost and rightmost points are the
    corners 0 and 4; the other six pair up by x into columns, the upper of each (smaller y
    in the image) on the upper lip (1, 2, 3 from left to right), the lower on the lower lip
    (7, 6, 5).
    """
    centres = np.asarray(centres, dtype=np.float64)
    if centres.shape != (N_MARKERS, 2):
        raise ValueError(f"label_markers needs (16, 2) centres, got {centres.shape}")
    centres = _levelled(centres)
    outer = _outer_contour(centres)
    return np.concatenate([_contour_order(centres, outer),
                           _contour_order(centres, _others(N_MARKERS, outer))])


def _others(count: int, members: np.ndarray) -> np.ndarray:
    """The indices 0 … ``count`` − 1 not among ``members`` (ascending; np.setdiff1d, without
    its sorting)."""
    rest = np.ones(count, dtype=bool)
    rest[members] = False
    return np.flatnonzero(rest)


def _outer_contour(levelled: np.ndarray) -> np.ndarray:
    """(8,) sorted indices of the outer contour's markers among ``levelled`` (N, 2) px, N ≥ 8
    (see :func:`label_markers`)."""
    spread = np.maximum(levelled.max(axis=0) - levelled.min(axis=0), 1e-9)  # np.ptp
    q = (levelled - levelled.sum(axis=0) / len(levelled)) / spread  # np.mean, as fast
    hull = cv2.convexHull(levelled.astype(np.float32), returnPoints=False).ravel().tolist()
    rest = [i for i in np.argsort(-np.abs(q[:, 1])).tolist() if i not in hull]
    while len(hull) < N_PER_CONTOUR:
        hull.append(rest.pop(0))
    if len(hull) > N_PER_CONTOUR:
        radius = np.hypot(q[hull, 0], q[hull, 1])
        hull = [hull[i] for i in np.argsort(-radius)[:N_PER_CONTOUR]]
    return np.array(sorted(hull))


def label_partial(centres: np.ndarray, radius: float) -> tuple | None:
    """(order, places): (16,) indices into ``centres`` (K, 2) px, 12 <= K < 16, in SPEC
    order, -1 for the markers not among them, and (16, 2) px where each is (the missing
    ones: where they are expected); None where the points do not read unambiguously as a
    whole outer contour and part of the inner one.

    For videos that never show all 16: lips curled in or pressed hide inner stickers
    throughout (the other face in extreme speech shows at most 14: its inner corners and
    upper inner markers hidden). The outer contour is taken whole, as :func:`label_markers`
    finds it (an outer sticker hidden throughout cannot be told from the inner one beside
    it, which takes its place). The inner points go to the places they are nearest in x
    (optimal assignment): a corner a tenth of the mouth's width inside its outer one, a
    column at its outer pair's x (two there: the upper one on the upper lip). One alone in
    its column is on the lip on whose side of the line where the lips meet it lies (that
    line through the inner corners and the middles of full columns found; with none, the
    middle of its outer pair); refused within ``radius`` px of it. Refused too where an
    outer point lies inside the line through its neighbours on the contour: an inner one,
    the outer one missing. The upper middle may lie :data:`OUTER_DENT` of the mouth's width
    inside (a Cupid's bow; on the samples', stress and held-out sessions' truth 1 in 10 of
    the real ones is deeper, up to 0.16); the others between a corner and a middle must lie
    :data:`OUTER_BULGE` beyond it (the truth: 0.068 at least on the upper lip, 0.027 on the
    lower). With one outer marker other than a corner dropped from that truth, 0-0.5 % of
    the frames are labelled (wrongly; 2-63 % before this rule). Refused as well where the
    points with the missing ones put in their places do not label back the same
    (:func:`label_markers`) or read as two lip contours (:func:`_plausible`)."""
    centres = np.asarray(centres, dtype=np.float64)
    k = len(centres)
    if not N_MARKERS - 4 <= k < N_MARKERS or centres.shape != (k, 2):
        raise ValueError(f"label_partial needs (12..15, 2) centres, got {centres.shape}")
    mean, (points, turn) = centres.mean(axis=0), _levelled_turn(centres)
    outer = _contour_order(points, _outer_contour(points))
    inner = _others(k, outer)
    o = points[outer]  # (8, 2) the outer contour in SPEC order
    width = o[4, 0] - o[0, 0]
    columns = ((1, 7), (2, 6), (3, 5))  # on a contour: upper and lower of each, left to right
    upper, lower = OUTER_BULGE
    deepest = np.array([0.0, -upper, OUTER_DENT, -upper, 0.0, -lower, OUTER_DENT, -lower])
    if (_depths_inside(o) > deepest * width).any():
        return None  # an inner marker, the outer one missing
    # places: the two corners, then each column twice; x where each is expected
    place_x = np.r_[o[0, 0] + 0.1 * width, o[4, 0] - 0.1 * width,
                    np.repeat([0.5 * (o[u, 0] + o[lo, 0]) for u, lo in columns], 2)]
    p = points[inner]
    cost = (p[:, None, 0] - place_x[None]) ** 2
    cost[:, :2] += (p[:, None, 1] - o[[0, 4], 1][None]) ** 2  # corners: level with their own
    rows, places = linear_sum_assignment(cost)
    order = np.full(N_MARKERS, -1)
    order[:N_PER_CONTOUR] = outer
    for corner, place in ((0, 0), (4, 1)):
        if place in places:
            order[N_PER_CONTOUR + corner] = inner[rows[places == place][0]]
    meeting_x, meeting_y, alone = [], [], []
    for c in CORNERS_ON_CONTOUR:
        if order[N_PER_CONTOUR + c] >= 0:
            meeting_x.append(points[order[N_PER_CONTOUR + c], 0])
            meeting_y.append(points[order[N_PER_CONTOUR + c], 1])
    for c, (upper, lower) in enumerate(columns):
        mine = inner[rows[(places - 2) // 2 == c]]
        mine = mine[np.argsort(points[mine, 1])]  # upper first
        if len(mine) == 2:
            order[N_PER_CONTOUR + upper], order[N_PER_CONTOUR + lower] = mine
            meeting_x.append(points[mine, 0].mean())
            meeting_y.append(points[mine, 1].mean())
        elif len(mine) == 1:
            alone.append((mine[0], upper, lower))
    for j, upper, lower in alone:
        if meeting_x:
            by_x = np.argsort(meeting_x)
            line = np.interp(points[j, 0], np.array(meeting_x)[by_x], np.array(meeting_y)[by_x])
        else:
            line = 0.5 * (o[upper, 1] + o[lower, 1])
        if abs(points[j, 1] - line) < radius:
            return None  # upper or lower: which cannot be told
        order[N_PER_CONTOUR + (upper if points[j, 1] < line else lower)] = j
    found = order >= 0
    filled = np.zeros((N_MARKERS, 2))
    filled[found] = points[order[found]]
    for c in CORNERS_ON_CONTOUR:  # the missing ones in their places
        filled[N_PER_CONTOUR + c] = (filled[N_PER_CONTOUR + c] if found[N_PER_CONTOUR + c]
                                     else [place_x[c // 4], o[c, 1]])
    for upper, lower in columns:
        up, low = N_PER_CONTOUR + upper, N_PER_CONTOUR + lower
        top = filled[up, 1] if found[up] else o[upper, 1]
        bottom = filled[low, 1] if found[low] else o[lower, 1]
        for j, share in ((up, 1 / 3), (low, 2 / 3)):
            if not found[j]:  # between the found neighbours above and below
                filled[j] = [0.5 * (o[upper, 0] + o[lower, 0]), top + share * (bottom - top)]
    if (label_markers(filled) != np.arange(N_MARKERS)).any():
        return None
    level = filled @ _levelling(filled[0], filled[4])
    if not _plausible(level, found, level, radius)[found].all():
        return None
    places = filled @ turn.T + mean
    places[found] = centres[order[found]]
    return order, places


def _depths_inside(outer: np.ndarray) -> np.ndarray:
    """(8,) px: how far each marker of the outer contour ``outer`` (8, 2) px (SPEC order, in
    the mouth's own axes) lies inside the line through its two neighbours on it (negative:
    beyond it); 0 for the corners."""
    p = outer.tolist()  # Python's floats: np.interp on two points, as it computes them
    depth = np.zeros(N_PER_CONTOUR)
    for j in (1, 2, 3, 5, 6, 7):
        (x0, y0), (x1, y1) = p[j - 1], p[(j + 1) % N_PER_CONTOUR]
        if x1 < x0:
            (x0, y0), (x1, y1) = (x1, y1), (x0, y0)
        x = p[j][0]
        line = y1 if x >= x1 else y0 if x <= x0 else (y1 - y0) / (x1 - x0) * (x - x0) + y0
        depth[j] = (1.0 if j < 4 else -1.0) * (p[j][1] - line)
    return depth


def bow_depth(points: np.ndarray) -> float | None:
    """How much deeper inside its neighbours' line the upper lip's middle marker lies than
    the lower lip's, × the mouth's width: the median over up to 300 of the frames of
    ``points`` (T, 16, 2) px that show the outer 8; None with under 10 such frames.

    Positive for an upright mouth, by its Cupid's bow (on the truth of 89 sessions, both
    faces: above 0 in all of 14,005 frames, every session's median 0.027 or more);
    negative for one upside down, whose lips the labelling swaps (a camera mounted upside
    down: clean turned 180°, every marker labelled wrongly)."""
    full = points[np.isfinite(points[:, :N_PER_CONTOUR]).all(axis=(1, 2)), :N_PER_CONTOUR]
    if len(full) < 10:
        return None
    values = []
    for outer in full[np.linspace(0, len(full) - 1, min(len(full), 300)).astype(int)]:
        level = outer @ _levelling(outer[0], outer[4])
        depth = _depths_inside(level)
        values.append((depth[2] - depth[6]) / (level[4, 0] - level[0, 0]))
    return float(np.median(values))


def warn_if_upside_down(points: np.ndarray, where) -> None:
    """A warning naming ``where`` (the video) when the tracks ``points`` (T, 16, 2) px read
    as a mouth upside down (:func:`bow_depth` under minus :data:`UPSIDE_DOWN`)."""
    bow = bow_depth(points)
    if bow is not None and bow < -UPSIDE_DOWN:
        log.warning("%s: the mouth looks upside down (the upper lip's middle marker bulges "
                    "out, the lower's dips in: %.3f of its width), and its identities are "
                    "read for an upright one; turn the camera or the video (a file: ffmpeg "
                    "-display_rotation 180 -i VIDEO -c copy TURNED.mp4)", where, bow)


def _levelling(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """(2, 2): ``points @`` it turns (N, 2) px about the origin so that the line from
    ``left`` to ``right`` (2,) px (the mouth's corners) is level, pointing right; the identity
    within :data:`LEVEL_DEG` (a mouth's own asymmetry: upright video is tracked in the
    image's axes, as the checks were tuned)."""
    dx, dy = right - left
    length = np.hypot(dx, dy)
    if not length > 1e-9 or (dx > 0 and abs(dy) <= _LEVEL_SLOPE * dx):
        return _IDENTITY
    c, s = dx / length, dy / length
    return np.array([[c, -s], [s, c]])


def _levelled(centres: np.ndarray) -> np.ndarray:
    """``centres`` (N, 2) px turned about their mean until the line through the leftmost and
    the rightmost (the mouth's corners) is level, twice: a camera rolled about its axis
    (mounted askew, a head tilted) labels as an upright one. The image's x order alone
    mislabels the rendered sessions from 20° of roll; levelled, every frame of clean and
    noisy labels as upright to 30° (beyond, the leftmost point of an open mouth may be a
    lip's, not a corner: 90 % at 40°)."""
    return _levelled_turn(centres)[0]


def _levelled_turn(centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`_levelled` ``centres`` (N, 2) px, the (2, 2) turn it applied to them less
    their mean)."""
    turn = _IDENTITY
    turned = centres - centres.sum(axis=0) / len(centres)  # np.mean, as fast
    for _ in range(2):
        step = _levelling(turned[turned[:, 0].argmin()], turned[turned[:, 0].argmax()])
        if step is _IDENTITY:  # level already
            break
        turned, turn = turned @ step, turn @ step
    return turned, turn


def _contour_order(centres: np.ndarray, members: np.ndarray) -> np.ndarray:
    """The 8 ``members`` in SPEC order: the leftmost and rightmost are the corners (0, 4); the
    other 6, sorted by x, pair up into left, middle and right columns, the upper (smaller y)
    of each pair on the upper lip (1, 2, 3), the other on the lower lip (7, 6, 5)."""
    p = centres[members].tolist()  # Python's floats: eight points, a dozen steps
    by_x = sorted(range(len(p)), key=lambda k: p[k][0])  # stable
    upper, lower = [], []
    for a, b in zip(by_x[1:-1:2], by_x[2:-1:2], strict=True):  # the columns, left to right
        upper.append(a if p[a][1] <= p[b][1] else b)
        lower.append(b if p[a][1] <= p[b][1] else a)
    return members[[by_x[0], *upper, by_x[-1], *lower[::-1]]]


# --------------------------------------------------------------------------------------------
# Tracking


@numba.njit(cache=True, nogil=True)
def _map_point(src: np.ndarray, dst: np.ndarray, weights: np.ndarray,
               point: np.ndarray) -> np.ndarray:
    """``point`` (2,) moved by the weighted least-squares affine map taking src → dst (N, 2);
    a similarity when fewer than 3 points or they are collinear."""
    w = weights / weights.sum()
    if len(src) >= 3:
        linear, shift, determined = _weighted_affine(src, dst, w)
        if determined:
            return np.array([point[0] * linear[0, 0] + point[1] * linear[1, 0] + shift[0],
                             point[0] * linear[0, 1] + point[1] * linear[1, 1] + shift[1]])
    zs = src[:, 0] + 1j * src[:, 1]
    zd = dst[:, 0] + 1j * dst[:, 1]
    ms, md = (w * zs).sum(), (w * zd).sum()
    den = (w * np.abs(zs - ms) ** 2).sum()
    scale = (w * np.conj(zs - ms) * (zd - md)).sum() / den if den > 1e-12 else 1.0 + 0j
    z = scale * (point[0] + 1j * point[1] - ms) + md
    return np.array([z.real, z.imag])


@numba.njit(cache=True, nogil=True)
def _shape_filled(pred: np.ndarray, seen: np.ndarray, mean: np.ndarray,
                  basis: np.ndarray) -> np.ndarray:
    """``pred`` (16, 2) px with the markers not ``seen`` (16,) where the mouth's shape model
    (``mean`` (32,) px, ``basis`` (32, k)) fitted to the seen ones (:func:`_shape_solved`,
    unweighted, not shifted) puts them."""
    observed = np.flatnonzero(np.repeat(seen, 2))
    x = _shape_solved(mean, basis, observed, pred.ravel()[observed],
                      np.ones(len(observed)), False)
    full = _shape_points(mean, basis, x)
    out = pred.copy()
    for j in range(N_MARKERS):
        if not seen[j]:
            out[j] = full[j]
    return out


@numba.njit(cache=True, nogil=True)
def _from_anchors(pred: np.ndarray, seen: np.ndarray, anchors: np.ndarray,
                  same_part: np.ndarray, sigma: float) -> np.ndarray:
    """``pred`` (16, 2) px with each marker not ``seen`` (16,) moved from where it was last
    seen as the markers seen now moved since then (``anchors`` (16, 16, 2) px: row j, every
    marker where it was when j was last seen): as its own part of the lips (``same_part``
    (16, 16) bool) did, its median; else by the affine map of the others, weighted by their
    nearness then (Gaussian, ``sigma`` px; :func:`_map_point`); else where it was."""
    out = pred.copy()
    for j in range(N_MARKERS):
        if seen[j]:
            continue
        anchor = anchors[j]
        both = seen & np.isfinite(anchor[:, 0])
        both[j] = False
        group = np.flatnonzero(both & same_part[j])
        others = np.flatnonzero(both)
        if len(group) > 0:  # moved as the markers of its own part of the lips moved
            for axis in range(2):
                out[j, axis] = anchor[j, axis] + _median(pred[group, axis]
                                                            - anchor[group, axis])
        elif len(others) >= 2:
            d2 = ((anchor[others] - anchor[j]) ** 2).sum(axis=1)
            weights = np.exp(-d2 / (2 * sigma ** 2)) + 1e-6
            out[j] = _map_point(anchor[others], pred[others], weights, anchor[j])
        else:
            out[j] = anchor[j]
    return out


class _Tracker:
    """Frame-to-frame state: positions, velocities, anchors for lost markers, areas."""

    def __init__(self, frame_shape, start: "_Start", cfg: TrackConfig):
        """From the labelled frame's ``start``; markers not ``found`` there are lost from the
        first frame on, expected at their ``centres``, the size of the median found one."""
        centres, found = start.centres, start.found
        self.cfg = cfg
        self.shapes = start.shapes.copy()  # (16, 2, 2) px²: each sticker's image ellipse
        self.shapes[~found] = np.median(self.shapes[found], axis=0)
        self.long = ellipse_frames(self.shapes)[1]  # (16,) px: each one's usual semi-major axis
        self.h, self.w = frame_shape[:2]
        self.pos = np.where(found[:, None], centres, np.nan)
        self.absent = ~found  # not seen since the labelled frame: its place a guess
        self.prev = np.full_like(centres, np.nan)
        self.anchor = np.broadcast_to(centres, (N_MARKERS, N_MARKERS, 2)).copy()
        areas = np.where(found, start.areas, _median(start.areas[found]))
        self.ref_area = areas
        self.ref_peak = np.where(found, start.peaks, _median(start.peaks[found]))
        self.radii = np.sqrt(areas / np.pi)
        self.radius = float(_median(self.radii))  # px: a typical sticker's
        spacing = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
        np.fill_diagonal(spacing, np.inf)
        self.spacing = float(_median(spacing.min(axis=1)))
        self.gate = cfg.gate * self.spacing
        self.reacquire = cfg.reacquire_gate * self.spacing
        self.stride = cfg.stride or (2 if self.radius >= 3.5 else 1)
        self.sigma = float(np.ptp(centres[:, 0])) / 3.0 + 1e-9
        self.weights = colour_weights(cfg.marker_colour)
        # image → the mouth's own axes (its corners level): the checks of which marker lies
        # above or left of which hold in those, for a camera rolled about its axis too
        self.level = _levelling(centres[0], centres[4])
        self.upright = self.level is _IDENTITY  # the mouth's axes are the image's
        self.history = deque([centres.ravel()] if found.all() else [], maxlen=300)
        self._model, self._model_age = None, 0
        self._split_skip = False  # the last try at labelling with merged pairs split failed
        self._pressed = {}  # pairs fitted too close to tell apart: frames left to skip them

    def predict(self) -> np.ndarray:
        """(16, 2) px: where each marker should be in the next frame.

        Tracked markers: constant velocity (one found again after a loss: its part of the
        lips' median velocity). Lost ones: from the tracked markers' predictions
        through a linear shape model of the mouth learned from the frames so far that showed
        all 16 (mean + 4 principal modes, ridge fit), or, with too little history, a weighted
        affine map of the configuration when the marker was last seen. Then the lips are
        kept from passing through each other (:func:`_lips_apart`)."""
        apart = _lips_apart(self._in_mouth(self._extrapolate()),
                            self._in_mouth(self.pos - self.prev), 2.0 * self.radius)
        return apart if self.upright else apart @ self.level.T

    def _in_mouth(self, points: np.ndarray) -> np.ndarray:
        """``points`` (N, 2) px in the mouth's own axes (``@ self.level``; themselves where
        those are the image's)."""
        return points if self.upright else points @ self.level

    def _extrapolate(self) -> np.ndarray:
        """Each marker's prediction on its own (see :meth:`predict`)."""
        pred = _moved_on(self.pos, self.prev, _SAME_PART)
        seen = np.isfinite(self.pos[:, 0])
        if seen.all():
            return pred
        model = self._shape_model() if seen.sum() >= 4 else None
        if model is not None:
            return _shape_filled(pred, seen, *model)
        return _from_anchors(pred, seen, self.anchor, _SAME_PART, self.sigma)

    def _plausible(self, est: np.ndarray, ok: np.ndarray, pred: np.ndarray,
                   area: np.ndarray, fitted: list = ()) -> np.ndarray:
        """:func:`_plausible` in the mouth's own axes. The lips' inner markers of a column
        (:data:`_ACROSS_PAIRS`) may lie pressed together (their stickers' shapes decide)
        where both were found in the last frame (tracked as the lips closed), or both were
        lost in it and are predicted (``pred`` (16, 2) px) within 2 radii of each other (a
        closure that lost them at first: they come back together), or were just ``fitted``
        to their merged blob; and each shows :data:`PRESSED_AREA` of its usual ``area``
        (px², (16,)). Not where one comes back onto the other's sticker while that one was
        tracked, or while the two are predicted apart (fast speech: an upper inner marker
        found again 15 px off, on its lower partner's, the two truly 21 px apart), nor
        where one is pulled halfway onto it (a repeated frame: 7 px off, at 0.6 of its area).
        Both lost and predicted together: on 56 sessions detection 0.8576 → 0.8611 with the
        same 14 swaps; `make perturb` hard 17 → 15 swaps; 96 perturbed noisy, stress and
        held-out sessions 62 → 56.

        Before, a closed mouth lost those four to six markers for as long as it stayed
        closed: on 56 sessions, 2 in 3 of the visible markers missed while all 16 were
        visible were such pairs. With this, on the 56 detection 0.8394 → 0.8570 (the newly
        found: median 0.27 px off, 1 in 54 over 2 px), identity swaps 12 → 14; on 19
        held-out sessions 0.777 → 0.786 with the same 5 swaps; the clean sample 0.943 →
        0.961 at 0.121 → 0.130 px."""
        pressed = _pressed_pairs(np.isfinite(self.pos[:, 0]), pred, self.radius,
                                 np.array(fitted, dtype=np.int64).reshape(-1, 2),
                                 area >= PRESSED_AREA * self.ref_area)
        shapes = self.shapes if self.upright else self.level.T @ self.shapes @ self.level
        return _plausible_kernel(self._in_mouth(est), ok, self._in_mouth(pred), self.radius,
                                 shapes, _ORDERS, pressed)

    def _shape_model(self):
        """(mean (32,), basis (32, k)) from the recent full frames, or None if too few."""
        if len(self.history) < 20:
            return None
        if self._model is None or self._model_age >= 30:
            h = np.array(self.history)
            mean = h.mean(axis=0)
            _, sv, vt = np.linalg.svd(h - mean, full_matrices=False)
            k = min(4, len(h) - 1)
            self._model = (mean, np.ascontiguousarray(vt[:k].T * (sv[:k] / np.sqrt(len(h)))))
            self._model_age = 0
        self._model_age += 1
        return self._model

    def step(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Track one frame: (16, 2) px positions (NaN where lost) and (16,) confidence."""
        cfg = self.cfg
        pred = self.predict()
        seen = np.isfinite(self.pos[:, 0])
        x0, y0, x1, y1 = _search_box(pred, self.reacquire + 2 * self.radii.max() + 4, self.w,
                                     self.h)
        # the mouth was lost (covered): it may come back anywhere, to be labelled afresh
        lost = np.count_nonzero(seen) < N_MARKERS // 4
        if lost:
            x0, y0, x1, y1 = 0, 0, self.w, self.h
        blobs = Blobs(np.zeros((0, 2)), np.zeros(0))
        if x1 - x0 > 0 and y1 - y0 > 0:
            blobs = detect_blobs(frame, cfg, roi=(x0, y0, x1, y1), stride=self.stride)
        gates = np.where(seen, self.gate, self.reacquire)
        clean = clean_blobs(blobs)
        few = np.count_nonzero(seen) < RELABEL_BELOW  # tracked: labelled afresh where it can
        lopsidedness = np.zeros(N_MARKERS)  # px: how far each sticker's image is from symmetric
        if clean is None and few:  # every other frame while it fails
            if self._split_skip:  # (its fits take a millisecond)
                self._split_skip = False
            else:
                clean = _split_merged_pairs(frame, blobs, cfg)
                self._split_skip = clean is None
        if clean is not None:  # all 16 apart: identities from the geometry, as at the start
            order = label_markers(clean.centres)
            est, area, peak, shape, shared = refine_centres(
                frame, clean.centres[order], self.shapes, weights=self.weights, reach=1.5,
                iterations=3, caps=self.ref_peak, lopsided=lopsidedness)
            moved = np.linalg.norm(est - pred, axis=1)
            ok = area >= cfg.min_area_ratio * self.ref_area
            everyone = np.ones(N_MARKERS, dtype=bool)
            if (not _plausible(self._in_mouth(est), everyone, self._in_mouth(est),
                               self.radius).all()
                    or (label_markers(est) != np.arange(N_MARKERS)).any()):
                clean = None  # the geometry does not read as two lip contours: track
            elif lost:
                pred = est  # labelled afresh: the predictions are where the mouth was
        partial = None  # 12-15 apart labelled from the geometry, the tracked ones agreeing
        if clean is None and few:
            partial = self._labelled_partly(blobs, pred, seen)
        if clean is None:
            pred = self._align(pred, seen, blobs) if partial is None else partial
            est, area, peak, shape, shared = refine_centres(  # a guessed place takes no pixel
                frame, pred, self.shapes, weights=self.weights, reach=4.0, iterations=3,
                caps=self.ref_peak, active=~self.absent)
            moved = np.linalg.norm(est - pred, axis=1)
            ok = ((area >= cfg.min_area_ratio * self.ref_area)
                  & (peak >= 0.5 * self.ref_peak) & (moved <= gates))
            # a sticker that is there but not trusted still fences off its pixels
            there = ok | ((peak >= 0.5 * self.ref_peak) & (area >= 0.25 * self.ref_area))
            est, area, peak, shape, shared = refine_centres(
                frame, est, self.shapes, weights=self.weights, active=there & ~self.absent,
                iterations=1, reach=1.5, caps=self.ref_peak, lopsided=lopsidedness)
            ok &= (area >= cfg.min_area_ratio * self.ref_area) & (peak >= 0.5 * self.ref_peak)
            ok &= _moves_with_its_lip(est - self.pos, ok)
        # each marker nearest its own prediction (else it took a neighbour's sticker)
        ok &= _nearest_its_own(est, pred)
        ok = self._plausible(est, ok, pred, area)
        if clean is None:
            alone = _alone_in_its_column(ok, seen, self.absent)
            if alone.any():
                ok &= ~(alone & ~self._held_by_its_row(est, ok, seen))
            ok &= ~self._off_its_partner(est, ok, seen)
            ok &= ~self._over_a_lost_one(est, pred, ok)
            ok &= ~self._shifted_a_row(est, ok, blobs)
            ok &= ~self._corner_on_its_partners(est, ok, blobs)
            ok &= ~self._on_a_partners_blob(est, ok, blobs)
            ok &= ~self._lower_lip_slid(est, ok, seen)
        cut = ok & _cut_short(shape, self.shapes, shared, area < CUT_AREA * self.ref_area)
        if clean is None and not ok.all():
            est, area, peak, ok = self._complete_pairs(frame, blobs, pred, est, area, peak,
                                                       ok)
            est, area, peak, ok = self._split_lost_pairs(frame, blobs, pred, est, area, peak,
                                                         ok)
        if clean is None and not ok.all():
            cut |= self._corner_unsure(est, ok, seen, blobs)
        new = np.where(ok[:, None], est, np.nan)
        whole = ok & (shared <= 0) & (area >= 0.9 * self.ref_area)  # seen whole and apart
        _learn_shapes(self.shapes, self.long, shape, whole)
        new = self._refit_overlapping(frame, new, ok, shared)
        outline = _to_outline(ok, lopsidedness)
        cut |= outline & (area < LOPSIDED_AREA * self.ref_area)  # its centre is not known
        conf = _confidence(ok & ~cut, area / self.ref_area, moved / gates)
        self.prev, self.pos = self.pos, new
        self.absent &= ~ok
        if ok.all():
            self.history.append(new.ravel())
        if ok.any():
            self.anchor[ok] = new
            # a pressed pair shows what one sticker leaves of the other, not its usual size
            usual = ok & ~_pressed_together(new, ok, 1.3 * self.radius)
            self.radius = _usual_sizes(self.ref_area, self.ref_peak, usual, area, peak,
                                       self.radii)
        self._pressed = {pair: left - 1 for pair, left in self._pressed.items()
                         if left > 1 and not ok[list(pair)].any()}
        reported = self._outlined(frame, new, outline & ~cut, pred)
        return np.where(cut[:, None], np.nan, reported), conf

    def _outlined(self, frame: np.ndarray, points: np.ndarray, lopsided: np.ndarray,
                  pred: np.ndarray) -> np.ndarray:
        """``points`` (16, 2) px (NaN: lost) with the centre of each sticker that shows
        ``lopsided`` (16,) (a part hidden, a highlight: its centroid is off) moved to that of
        the ellipse its edge fits, where one fits well (:func:`_trusted_outlines`). The lost
        markers' stickers, where ``pred`` (16, 2) px puts them, are kept clear of too: one
        may be there, merged with a found one."""
        if not lopsided.any():
            return points
        there = np.where(np.isnan(points), pred, points)
        centres, axes, rms, kept = fit_outlines(frame, there, self.shapes, weights=self.weights,
                                                which=lopsided,
                                                present=np.isfinite(there[:, 0]))
        usual = ellipse_frames(self.shapes)[1]
        return np.where(_trusted_outlines(points, centres, axes, rms, kept, usual)[:, None],
                        centres, points)

    def _labelled_partly(self, blobs: Blobs, pred: np.ndarray, seen: np.ndarray):
        """(16, 2) px: where 12-15 clean blobs (:func:`_clean_of`) put each marker, read by
        :func:`label_partial` (the missing ones where it expects them), to track from there;
        None where they do not read so, where one of a pair (:data:`_PAIRS`) is found on a
        blob over :data:`BIG_BLOB` times its usual area while the other is missing (two
        stickers merged: a corner pair, its outer marker taken for both), or unless every
        marker tracked in the last frame (``seen`` (16,), at least :data:`PARTIAL_AGREE`) is
        found within its gate of its prediction ``pred`` (16, 2) px.

        An occluder that hid most of the mouth while it moved leaves the tracker's
        predictions of the hidden markers from the few it kept, often tens of px off; where
        the mouth then never shows 16 apart (lips curled in: the other face shows at most
        14), they were lost until it did (`lipanim synth --model data/models/mediapipe.ply
        --fps 25 --duration 4 --seed 7002 --fast --occlusion --noise`: 14 in view, 2 found,
        for 15 frames). With this, that session's detection 0.50 → 0.70; on the 56
        sessions 0.9031 → 0.9044, identity swaps 9 → 8, hidden markers reported 400 → 394.
        Without the merged-pair refusal a corner pair merged into one blob was labelled as
        one marker, the other lost (stress blur05: detection −0.8 points); taking the rest
        then, and leaving the pair to the tracker, cost one swap (stress b1)."""
        tracked = np.flatnonzero(seen)
        sized = _clean_of(blobs, N_MARKERS - 4)
        if sized is None or len(sized.areas) >= N_MARKERS or len(tracked) < PARTIAL_AGREE:
            return None
        gaps = np.linalg.norm(sized.centres[None] - pred[tracked][:, None], axis=-1)
        if (gaps.min(axis=1) > self.gate).any():
            return None  # a tracked one with no blob within its gate cannot agree
        read = label_partial(sized.centres, self.radius)
        if read is None:
            return None
        order, places = read
        found = order >= 0
        if (_without_its_partner(found) & (sized.areas[order] > BIG_BLOB * self.ref_area)).any():
            return None
        if ((order[tracked] < 0).any()
                or (np.linalg.norm(places[tracked] - pred[tracked], axis=1) > self.gate).any()):
            return None
        return places

    def _refit_overlapping(self, frame, points, ok, shared) -> np.ndarray:
        """Fit the shapes of found pairs whose stickers overlap (the two layers of a corner
        or a column) from their union's outline (:func:`fit_overlapping_pair`), kept if the
        fit is close and plausible. Every frame: the lips turn the stickers and change their
        shapes, and the shared refinement with stale ones settles up to px off (the template's
        left corner sticker: 0.70 → 0.54 px RMSE on the clean session, 0.52 → 0.30 px with
        lossless H.264). The lips' inner pairs too (:data:`_ACROSS_PAIRS`, touching as the
        mouth closes); pressed closer than 1.3 radii, their fitted centres are taken as well:
        one sticker is partly behind the other, and the refinement settles on what shows of
        it (clean: 0.35 px RMS refined, 0.24 fitted). The fitted shapes are kept as discs
        (:func:`_disc_limits`); a fit that moves a centre over :data:`REFIT_MOVE` px is not
        taken, unless it mends a shape over :data:`LONG_SHAPE` times the usual (then up to
        :data:`REFIT_MOVE_LONG`: the hard sample played for a minute, its left outer corner
        4 px off for 8 frames, the refits that would mend it moving it 3.0-4.3 px). Returns
        ``points`` (16, 2) px, those centres changed in place."""
        both = (ok & (shared > 0)).tolist()
        for a, b in _LAYER_PAIRS + _ACROSS_PAIRS:
            if not (both[a] and both[b]):
                continue
            pressed = (a, b) in _ACROSS_PAIRS
            if pressed and np.linalg.norm(points[a] - points[b]) >= 1.3 * self.radius:
                continue
            pair = [a, b]
            centres, shapes, residual = fit_overlapping_pair(
                frame, points[pair], self.shapes[pair], weights=self.weights)
            areas = np.pi * 4.0 * np.sqrt(np.abs(shapes[:, 0, 0] * shapes[:, 1, 1]
                                                 - shapes[:, 0, 1] * shapes[:, 1, 0]))
            limits, long = _disc_limits(self.shapes, self.long, a, b)
            reach = REFIT_MOVE_LONG if long else REFIT_MOVE
            if (residual < 0.3 and np.all(np.linalg.norm(centres - points[pair], axis=1) < reach)
                    and np.all((areas > 0.6 * self.ref_area[pair])
                               & (areas < 1.6 * self.ref_area[pair]))):
                self.shapes[pair] = _no_longer_than(shapes, limits)
                if pressed:
                    points[pair] = centres
        return points

    def _held_by_its_row(self, est: np.ndarray, ok: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """(16,) bool: the upper lip's outer markers (:data:`_OUTER_UPPER`) found now whose
        offset from a neighbour on the outer contour, tracked (seen and found), is what it
        was when they were last seen, within :data:`ROW_HOLD` (radii, share of the offset):
        these come back without their layer partners (:func:`_alone_in_its_column`). The
        upper lip's inner row hides under the lip for seconds (a wide mouth, the lips rolled
        in) while its outer row shows, and would never come back; the jaw carries the lower
        lip and the corners far while they are lost, the upper lip's outer row hardly moves
        from its neighbours. On 42 sessions: detection +0.7 points, identity swaps 3 → 1,
        hidden markers reported 555 → 543. Letting them back without a tracked neighbour
        brings column shifts (one on its neighbour's sticker, 62 px off), and so does 30 %
        of the offset after a long loss (the other face puckering: 95 px off, 5 swaps);
        letting the lower lip's and the corners back too, a lip's thickness shifts (5-11
        swaps)."""
        held = np.zeros(N_MARKERS, dtype=bool)
        radii, share = ROW_HOLD
        for mine in _OUTER_UPPER:
            if not ok[mine]:
                continue
            for other in (mine - 1, mine + 1):
                if not (ok[other] and seen[other]):
                    continue
                before, change = _offset_change(self.anchor, est, mine, other)
                if before is not None:
                    held[mine] |= np.linalg.norm(change) < max(radii * self.radius,
                                                               share * np.linalg.norm(before))
        return held

    def _off_its_partner(self, est: np.ndarray, ok: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """(16,) bool: markers found again (``ok`` now, not ``seen`` in the last frame) whose
        offset from their partner in the other layer of the lip (found now) differs from the
        offset when they were last seen by over :data:`PARTNER_RADII` radii and
        :data:`PARTNER_SHARE` of it: the lip is a few mm thick, so a marker coming back
        there took another's sticker (the other face in fast speech: the alignment stretched
        the mouth and both upper inner markers, hidden, came back on the merged mouth
        corners, 60-70 px off, for 4 frames). Tighter (2 radii, 40 %) it drops good
        reacquisitions and the tracker loses its way: 18 swaps on 30 sessions. The lip
        thickens and thins, but its layers do not slide sideways: across the old offset the
        change may be no more than the radii (a short session in fast speech with motion
        blur: an upper inner marker came back 41 px to the side, on the merged mouth corner,
        and two upper-lip markers then took their neighbours' stickers for 35 frames).
        Where the partner was lost too when this one was last seen, the offset of the same
        layers in the lip's other columns now stands in (:func:`_neighbours_offset`; hard at
        15 fps: an upper inner marker back after 20 frames on its lower partner's sticker,
        75 px off, 3 swaps → 1; on 56 sessions the same swaps, detection 0.8331 → 0.8329)."""
        off = np.zeros(N_MARKERS, dtype=bool)
        if seen[ok].all():
            return off
        ok, seen = ok.tolist(), seen.tolist()
        for a, b in _LAYER_PAIRS:
            for mine, other in ((a, b), (b, a)):
                if not (ok[mine] and not seen[mine] and ok[other]):
                    continue
                before, change = _offset_change(self.anchor, est, mine, other)
                if before is None:  # not seen together then: as the next columns' are now
                    before = _neighbours_offset(est, ok, mine, other)
                    if before is None:
                        continue
                    change = est[mine] - est[other] - before
                length = np.linalg.norm(before)
                across = abs(change[0] * before[1] - change[1] * before[0]) / max(length, 1e-9)
                off[mine] = (np.linalg.norm(change) > max(PARTNER_RADII * self.radius,
                                                          PARTNER_SHARE * length)
                             or across > PARTNER_RADII * self.radius)
        return off

    def _over_a_lost_one(self, est: np.ndarray, pred: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """(16,) bool: found markers whose sticker overlaps where a lost one should be (their
        ellipses, at ``est`` and ``pred`` (16, 2) px, overlap by more than a fifth of their
        sizes): one colour, the two show as one blob, and the found one's centre is pulled
        towards the other (the corner pairs, closed lips)."""
        if ok.all():
            return np.zeros(N_MARKERS, dtype=bool)
        return _overlapping(est, pred, ok, ellipse_frames(self.shapes)[1])

    def _on_a_partners_blob(self, est: np.ndarray, ok: np.ndarray, blobs: Blobs) -> np.ndarray:
        """(16,) bool: found markers whose pair partner (:data:`_PAIRS`) is lost and whose blob
        (the one nearest, within a radius) is over :data:`BIG_BLOB` times their usual area:
        they may sit on the partner's sticker (an inner corner's sliver, its outer sticker
        beside it three times its size, in fast speech), or on both merged (the centre pulled
        to the other). With the stiller labelled frame (:func:`_first_good`) and the row
        check's tolerance (:meth:`_shifted_a_row`) this takes the identity swaps on 30
        sessions (samples, stress, other face, real motion) from 15 to none (docs/tracking.md)."""
        if len(blobs.centres) == 0 or ok.all():
            return np.zeros(N_MARKERS, dtype=bool)
        d = _gaps(est, blobs.centres)  # (16, N)
        nearest = d.argmin(axis=1)
        big = (d[np.arange(N_MARKERS), nearest] < self.radius) \
            & (blobs.areas[nearest] > BIG_BLOB * self.ref_area)
        return _without_its_partner(ok) & big

    def _shifted_a_row(self, est: np.ndarray, ok: np.ndarray, blobs: Blobs) -> np.ndarray:
        """(16,) bool: found markers of a row that may have taken the next row's stickers.

        Rows, top to bottom in each of the three columns: outer upper, inner upper, inner
        lower, outer lower. Where a found marker's neighbour in the next row is lost, it
        may sit on that neighbour's sticker (a lip moving more than half its thickness in a
        frame against its prediction: a jaw snapping shut, fast speech with blur): then its
        own sticker shows one layer back (the two's offset when last seen both, give or take
        1.5 radii or 40 % of it: the lip has thickened or thinned since; at 30 % the real lip
        motion's lower lip, jumping 100 px in a frame, was 0.8 px past it in one column, and
        its inner markers took the outer stickers: 3 swaps), unclaimed or merged into the
        blob of the row beyond. Where that holds in two columns or all three, those markers
        are reported lost; or in one, when it is the only column that can tell and no column
        shows the two rows in place (an occluder over the others: at 25 fps in fast speech an
        inner lower marker took its outer sticker three times; on 48 sessions swaps 13 → 9),
        or when its motion since the last frame differs by over half the layers' offset from
        that of every other column's marker of its row that shows (rows move together: an
        occluder over the rest, the lower lip snapping up a lip's thickness, one inner marker
        on its outer sticker while its neighbour followed the lip; on 12 held-out sessions
        swaps 7 → 5, the 56 sessions and `make perturb` the same swaps). Where instead it
        moved as those others did, none shows the two rows in place and the step is to its
        own lip's other layer, they went with it and all are reported lost (a microphone
        over the lower lip reversing in fast speech at 25 fps: outer_5 and outer_6 on the
        inner stickers, only outer_5's own sticker showing; the third generator's 9
        realistic sessions 1 swap → 0; the 56 sessions' swaps and `make perturb` the same;
        not for the two lips' inner rows, which part and press together: `make perturb`
        hard panned 300 px lost the upper inner row and 6 swaps followed)."""
        drop = np.zeros(N_MARKERS, dtype=bool)
        c, areas = blobs.centres, blobs.areas
        if len(c) == 0 or ok[_ROWS].all() or not ok[_ROWS].any():
            return drop
        owner = _holders(c, est, ok, 1.5 * self.radius)
        ok = ok.tolist()  # Python's bools: read a hundred times
        for row in range(4):
            for step in (1, -1):
                if not 0 <= row + step < 4:
                    continue
                suspects, asked, against, clear = [], 0, 0, []
                for column in _COLUMNS:
                    mine, theirs = column[row], column[row + step]
                    beyond = column[row - step] if 0 <= row - step < 4 else -1
                    if ok[mine] and ok[theirs]:  # this column shows the two rows in place
                        against += 1
                        clear.append(mine)
                    if not ok[mine] or ok[theirs]:
                        continue
                    j, thickness = _own_sticker_back(self.anchor, self.radius, mine, theirs,
                                                     est, c, -1.0)
                    if np.isnan(thickness):
                        continue
                    asked += 1  # a column that can tell
                    if j < 0:  # in place, or its own sticker hidden
                        clear.append(mine)
                        continue
                    if owner[j] == -1 or (owner[j] == beyond and beyond >= 0 and areas[j]
                                          >= MERGED_AREA * self.ref_area[beyond]):
                        suspects.append((mine, thickness))
                    else:
                        clear.append(mine)
                if len(suspects) >= 2 or (len(suspects) == 1 and asked == 1 and not against):
                    drop[[m for m, _ in suspects]] = True
                elif len(suspects) == 1 and clear:  # alone: if it left its row's motion
                    mine, thickness = suspects[0]
                    motion = est[mine] - self.pos[mine]
                    others = est[clear] - self.pos[clear]
                    if not (np.isfinite(motion).all() and np.isfinite(others).all()):
                        continue
                    along = np.linalg.norm(others - motion, axis=1) <= 0.5 * thickness
                    if not along.any():
                        drop[mine] = True
                    elif not against and {row, row + step} != {1, 2}:  # within a lip
                        # it moved as the others, none in place: they went too
                        drop[mine] = True
                        drop[np.array(clear)[along]] = True
        return drop

    def _corner_on_its_partners(self, est: np.ndarray, ok: np.ndarray,
                                blobs: Blobs) -> np.ndarray:
        """(16,) bool: found mouth corner markers that may sit on their lost layer partner's
        sticker: an unclaimed blob shows one layer beyond it (the pair's offset when last
        seen both, give or take 1.5 radii or 40 % of it, as for :meth:`_shifted_a_row`'s
        rows). A grin or a pucker starting fast from rest: the outer corner, predicted where
        it stood, takes the inner corner's sticker beside it (or the inner the outer's) and
        its own shows a pair's width away (session 15: clean under σ 8 px camera shake 1
        identity swap → 0; a held-out grin from rest 2 → 0; the samples' and the 24 stress
        sessions' tracks the same to the bit)."""
        drop = np.zeros(N_MARKERS, dtype=bool)
        c = blobs.centres
        if len(c) == 0:
            return drop
        corners = [(m, t) for m, t in _CORNERS if ok[m] and not ok[t]]
        if not corners:
            return drop
        owner = _holders(c, est, ok, 1.5 * self.radius)
        for mine, theirs in corners:
            j, _ = _own_sticker_back(self.anchor, self.radius, mine, theirs, est, c, -1.0)
            drop[mine] = j >= 0 and owner[j] == -1
        return drop

    def _corner_unsure(self, est: np.ndarray, ok: np.ndarray, seen: np.ndarray,
                       blobs: Blobs) -> np.ndarray:
        """(16,) bool: found mouth corner markers whose layer partner, tracked in the last
        frame (``seen`` (16,)), is lost now, where no blob shows where the partner's sticker
        would be if this one is right (the two's offset when last seen both, give or take as
        for :meth:`_corner_on_its_partners`): this one may sit on the partner's sticker, its
        own hidden in the corner's crease. Reported lost for the frame, tracked on (dropped
        from the tracking, a right one stays lost for frames: hard's detection −2 points);
        asked once the lost pairs are completed. The hard sample played for a minute: the
        left outer corner, hidden as the mouth stretched 43 px in a frame, took the inner
        one's sticker 24 px off in two passes; the 56 sessions: 20 marker-frames dropped, 1
        hidden (28 px off) and 4 visible 2-7 px off, 15 within 1 px; the fourth independent
        generator's 12 sessions: 2, within 1 px."""
        unsure = np.zeros(N_MARKERS, dtype=bool)
        for mine, theirs in _CORNERS:
            if ok[mine] and seen[mine] and seen[theirs] and not ok[theirs]:
                j, thickness = _own_sticker_back(self.anchor, self.radius, mine, theirs, est,
                                                 blobs.centres, 1.0)
                unsure[mine] = j < 0 and np.isfinite(thickness)
        return unsure

    def _lower_lip_slid(self, est: np.ndarray, ok: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """(16,) bool: the lower lip's found markers when, since the last frame, they moved
        along the mouth (its corners' axis) by over half the marker spacing more than the
        upper lip's did (medians of each lip's tracked markers): the jaw hardly slides
        sideways, so the lower lip was matched a column over (clean under σ 8 px random
        camera shake, the backward pass: 3 swaps → 1; hard panned half out of view 10 → 7;
        on 56 sessions the same swaps, detection 0.8329 → 0.8336)."""
        drop = np.zeros(N_MARKERS, dtype=bool)
        moved = (est - self.pos) @ self.level  # NaN where not seen
        tracked = ok & seen
        up, low = tracked[_UPPER], tracked[_LOWER]
        if np.count_nonzero(up) < 2 or np.count_nonzero(low) < 2:
            return drop
        slide = _median(moved[_LOWER[low], 0]) - _median(moved[_UPPER[up], 0])
        if abs(slide) > 0.5 * self.spacing:
            drop[_LOWER] = ok[_LOWER]
        return drop

    def _complete_pairs(self, frame, blobs: Blobs, pred, est, area, peak, ok):
        """Give a lost marker the unclaimed sticker beside its found partner (the outer and
        inner marker of a corner or a column, the two inner markers of a column: pairs
        that touch when the mouth closes), the two ordered as the contour orders them; for
        the two lips' inner markers only where the lost one is predicted within 2.5 radii and
        its gate of that sticker (a laugh with heavy blur on the fourth independent
        generator: inner_1 found on a smear above its own sticker, and inner_7, predicted
        across the open mouth, given that sticker 113 px off, for two frames).
        Where there is none but the partner's blob is a double (one colour: the two
        stickers merged), both are fitted to its outline (:func:`fit_overlapping_pair`),
        from where the lost one was relative to the partner when last seen (not for the two
        lips' inner markers predicted apart now: a sticker smeared by motion blur, not two
        touching); if that fails, the partner is lost too (its centre would be pulled towards
        the other)."""
        radius = self.radius
        sized = blobs.areas >= SLIVER * _median(self.ref_area)
        centres, areas = blobs.centres[sized], blobs.areas[sized]
        free = centres[_holders(centres, est, ok, 1.5 * radius) < 0]
        est, area, peak, ok = est.copy(), area.copy(), peak.copy(), ok.copy()
        fitted = []
        for first, second, axis in _PAIRS:
            if ok[first] == ok[second]:
                continue
            have, lost = (first, second) if ok[first] else (second, first)
            pair = [first, second]
            count, nearest = _within(free, est[have], 2.5 * radius)
            if count == 1 and self._lips_apart_at(first, second, pred[lost], free[nearest]):
                continue  # not the lost one's sticker
            if count == 1:
                two = np.stack([est[have], free[nearest]])
                two = two[np.argsort((two @ self.level)[:, axis])]
                c, a, pk, _, _ = refine_centres(frame, two, self.shapes[pair],
                                                weights=self.weights, iterations=3, reach=1.5)
                if ((a >= self.cfg.min_area_ratio * self.ref_area[pair]).all()
                        and (pk >= 0.5 * self.ref_peak[pair]).all()):
                    est[pair], area[pair], peak[pair], ok[pair] = c, a, pk, True
                    free = np.delete(free, nearest, axis=0)
                continue
            count, mine = _within(centres, est[have], 1.5 * radius)
            if count != 1 or areas[mine] < MERGED_AREA * self.ref_area[have]:
                continue
            offset = self.anchor[lost][lost] - self.anchor[lost][have]
            if not np.isfinite(offset).all():
                offset = pred[lost] - pred[have]
            if np.linalg.norm(offset) > 2.5 * radius:
                continue  # they were apart when last seen: the blob may be another's
            if self._lips_apart_at(first, second, pred[lost], centres[mine]):
                continue  # a blurred sticker, not two touching
            middle = centres[mine]
            two = np.stack([middle - 0.5 * offset, middle + 0.5 * offset])
            if lost == first:
                two = two[::-1]
            two = two[np.argsort((two @ self.level)[:, axis])]
            fit = self._fitted_pair(frame, two, pair, axis, offset)
            if fit is None:
                ok[have] = False
            else:
                est[pair], area[pair], peak[pair], ok[pair] = *fit, True
                fitted.append((first, second))
        ok = self._plausible(est, ok, pred, area, fitted)
        return est, area, peak, ok

    def _lips_apart_at(self, first: int, second: int, lost: np.ndarray,
                       sticker: np.ndarray) -> bool:
        """Whether the pair ``(first, second)`` are the two lips' inner markers of a column
        (:data:`_ACROSS_PAIRS`) with the lost one predicted at ``lost`` (2,) px more than 2.5
        radii and its gate from ``sticker`` (2,) px: the lips apart."""
        return ((first, second) in _ACROSS_PAIRS
                and np.linalg.norm(lost - sticker) > 2.5 * self.radius + self.gate)

    def _fitted_pair(self, frame, two: np.ndarray, pair: list, axis: int, offset: np.ndarray):
        """Centres (2, 2) px, areas and peaks (2,) of the touching ``pair`` fitted to the
        outline of their merged blob (:func:`fit_overlapping_pair`) from ``two`` (2, 2) px
        (ordered along ``axis`` as the pair is), then refined with the fitted shapes,
        which are kept cut to a disc's length (:func:`_disc_limits`; refined with the cut
        ones, noisy 0.314 → 0.306 px but the fourth generator's laugh a swap more). None
        where the fit is not close, out of order, nearer together than 0.3 of their
        ``offset`` (2,) px when last seen, or of other sizes than theirs."""
        fitted, shapes, residual = fit_overlapping_pair(frame, two, self.shapes[pair],
                                                        weights=self.weights)
        sizes = np.pi * 4.0 * np.sqrt(np.abs(np.linalg.det(shapes)))
        levelled = fitted @ self.level
        if not (residual < 0.3 and levelled[0, axis] < levelled[1, axis]
                and np.linalg.norm(fitted[1] - fitted[0]) > 0.3 * np.linalg.norm(offset)
                and np.all((sizes > 0.6 * self.ref_area[pair])
                           & (sizes < 1.6 * self.ref_area[pair]))):
            return None
        self.shapes[pair] = _no_longer_than(shapes, _disc_limits(self.shapes, self.long,
                                                                 *pair)[0])
        c, a, pk, _, _ = refine_centres(frame, fitted, shapes, weights=self.weights,
                                        iterations=3, reach=1.0)
        return c, a, pk

    def _split_lost_pairs(self, frame, blobs: Blobs, pred, est, area, peak, ok):
        """Both markers of a touching pair (:data:`_PAIRS`) lost while their stickers show
        as one blob: a blob of at least :data:`MERGED_AREA` times their usual area that no
        found marker holds, the only one within the reacquisition gate of the pair's
        predicted middle, the two touching when last seen (within 2.5 radii). Both are
        fitted to its outline from their offset then (:meth:`_fitted_pair`). Not where
        another free sticker lies within 2.5 radii and the gate of either prediction: the
        two may be apart, the blob one sticker smeared by motion (a short session in fast
        speech: an upper inner marker 34 px off, on its lower partner's smeared sticker).
        A pair fitted closer than :func:`_plausible` can tell apart (lips pressed together)
        is not fitted again while both stay lost, for up to :data:`PRESSED_SKIP` frames: 9
        in 10 of the fits on the samples were such, and cost hard 15 % of its speed.

        Nothing else brings such a pair back: each marker waits for the other, until the
        mouth shows all 16 apart. On 56 sessions 490 of 538 sampled frames where both
        markers of the left corner were visible yet lost showed them as one blob. With
        this: on the 56, detection 0.8336 → 0.8395, identity swaps 14 → 12; `make perturb`
        hard swaps 17 → 12; 11 held-out sessions the same 7 swaps, detection 0.727 →
        0.735; hard re-encoded as Motion JPEG (OpenCV's writer), which lost its left
        corner pair for 70 frames, detection 0.778 → 0.816 and 1 swap → 0."""
        pairs = [(a, b, axis) for a, b, axis in _PAIRS if not ok[a] and not ok[b]]
        big = blobs.areas >= MERGED_AREA * self.ref_area.min()
        if not pairs or not big.any():
            return est, area, peak, ok
        radius = self.radius
        free = _holders(blobs.centres, est, ok, 1.5 * radius) < 0
        if not (free & big).any():
            return est, area, peak, ok
        est, area, peak, ok = est.copy(), area.copy(), peak.copy(), ok.copy()
        fitted = []
        for first, second, axis in pairs:
            if ok[first] or ok[second] or self._pressed.get((first, second), 0) > 0:
                continue
            k = _merged_blob(blobs.centres, blobs.areas, free, pred, first, second,
                             self.ref_area, self.reacquire, 2.5 * radius + self.gate)
            if k < 0:
                continue
            pair = [first, second]
            offset = self.anchor[first][second] - self.anchor[first][first]
            if not np.isfinite(offset).all():
                offset = pred[second] - pred[first]
            if np.linalg.norm(offset) > 2.5 * radius:
                continue
            two = np.stack([blobs.centres[k] - 0.5 * offset, blobs.centres[k] + 0.5 * offset])
            fit = self._fitted_pair(frame, two, pair, axis, offset)
            if fit is not None:
                est[pair], area[pair], peak[pair], ok[pair] = *fit, True
                free[k] = False
                fitted.append((first, second))
        ok = self._plausible(est, ok, pred, area, fitted)
        for pair in fitted:  # too close to tell apart: not fitted again for PRESSED_SKIP frames
            if not ok[list(pair)].all():
                self._pressed[pair] = PRESSED_SKIP + 1
        return est, area, peak, ok

    def _align(self, pred: np.ndarray, seen: np.ndarray, blobs: Blobs) -> np.ndarray:
        """Predictions moved by the affine map that best takes them onto this frame's blobs,
        then, where it fits those better, the mouth's shape model (:func:`_aligned`)."""
        if len(blobs.centres) < 4:
            return pred
        model = self._shape_model()
        mean, basis = model if model is not None else (np.zeros(0), np.zeros((0, 0)))
        return _aligned(pred, seen, blobs.centres, self.spacing, self.gate, mean, basis)


@numba.njit(cache=True, nogil=True)
def _aligned(pred: np.ndarray, seen: np.ndarray, centres: np.ndarray, spacing: float,
             gate: float, mean: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """(16, 2) px: the predictions ``pred`` (16, 2) px (``seen`` (16,) the markers tracked in
    the last frame) moved onto the blob ``centres`` (N, 2) px, N >= 4.

    Iterated closest points: optimal assignment (squared distance, gated) of predicted
    markers to blob centres, then a robust (Cauchy-weighted) least-squares affine fit of
    the matched predictions onto their blobs, three times. This absorbs what constant
    velocity misses (the jaw starting to open, the head shaking the helmet). Then, given the
    mouth's shape model (``mean`` (32,) px and ``basis`` (32, k): :meth:`_Tracker._shape_model`),
    the model shifted and fitted to the blobs the markers match (optimal assignment within
    half the marker spacing ``spacing`` px, robust ridge fit, twice) when that fits the
    matched blobs better (median distance): the jaw and the inner lips move apart from the
    rest, which the model learned from the full views holds and one affine map does not.
    With no model yet (``mean`` empty), each row of the lips shifted on its own instead
    (:func:`_rows_shifted`). ``gate`` px: how far a tracked marker may move."""
    current = pred
    scale = max(0.25 * spacing, 1.0)
    for _ in range(3):
        rows, cols, residual = _matches(current, centres, 2.0 * spacing + gate)
        if len(rows) < 4:
            return current
        w = 1.0 / (1.0 + (residual / scale) ** 2)
        for n in range(len(rows)):
            if not seen[rows[n]]:
                w[n] *= 0.3
        linear, shift, determined = _weighted_affine(pred[rows], centres[cols], w)
        if not determined:
            return current
        current = np.zeros_like(pred)
        for n in range(len(pred)):
            for j in range(2):
                current[n, j] = pred[n, 0] * linear[0, j] + pred[n, 1] * linear[1, j] + shift[j]
    if len(mean) == 0:
        return _rows_shifted(current, centres, 0.5 * spacing, scale)
    radius = 0.5 * spacing
    rows, cols, residual = _matches(current, centres, radius)
    if len(rows) < 8:
        return current
    before = _median(residual)
    fitted = current
    for _ in range(2):
        fitted = _shape_fit(mean, basis, rows, centres[cols],
                            1.0 / (1.0 + (residual / scale) ** 2))
        rows, cols, residual = _matches(fitted, centres, radius)
        if len(rows) < 8:
            return current
    return fitted if _median(residual) < before else current


@numba.njit(cache=True, nogil=True)
def _rows_shifted(current: np.ndarray, centres: np.ndarray, radius: float,
                  scale: float) -> np.ndarray:
    """(16, 2) px: ``current`` (16, 2) px with each part of the lips (:data:`_LIP_PART`: the
    four rows of three, the two corner pairs) moved by its own shift onto the blob
    ``centres`` (N, 2) px its markers match (optimal assignment within ``radius`` px;
    Cauchy-weighted mean of the offsets, ``scale`` px; a part with two matched at least),
    twice, where that fits the matched blobs better (median distance) and 12 markers match
    (the mouth in view: panned half out of it, the parts followed too few stickers, and
    `make perturb`'s pans lost their identities). As the mouth opens the inner rows part
    from the outer ones and the lower lip from the upper, which one affine map cannot
    follow; without a shape model yet this stands in for it (session 24: on the 56
    sessions detection 0.9103 → 0.9139, swaps 9 → 10; `make perturb`'s hard 21 → 9)."""
    rows, cols, residual = _matches(current, centres, radius)
    if len(rows) < 12:
        return current
    before = _median(residual)
    shifted = current.copy()
    for _ in range(2):
        offset, weight = np.zeros((6, 2)), np.zeros(6)
        count = np.zeros(6, dtype=np.int64)
        for n in range(len(rows)):
            part = _LIP_PART[rows[n]]
            w = 1.0 / (1.0 + (residual[n] / scale) ** 2)
            for j in range(2):
                offset[part, j] += w * (centres[cols[n], j] - shifted[rows[n], j])
            weight[part] += w
            count[part] += 1
        for m in range(N_MARKERS):
            part = _LIP_PART[m]
            if count[part] >= 2:
                for j in range(2):
                    shifted[m, j] += offset[part, j] / weight[part]
        rows, cols, residual = _matches(shifted, centres, radius)
        if len(rows) < 12:
            return current
    return shifted if _median(residual) < before else current


@numba.njit(cache=True, nogil=True)
def _median(values: np.ndarray) -> float:
    """The median of ``values`` (N,) (np.median's value, several times faster for the
    tracker's few values; NaN for none)."""
    ordered = np.sort(values)
    n = len(ordered)
    if n == 0:
        return np.nan
    return 0.5 * (ordered[(n - 1) // 2] + ordered[n // 2])


@numba.njit(cache=True, nogil=True)
def _shape_fit(mean: np.ndarray, basis: np.ndarray, rows: np.ndarray, blobs: np.ndarray,
               w: np.ndarray) -> np.ndarray:
    """(16, 2) px: the shape model (``mean`` (32,) px, ``basis`` (32, k) px per unit of its k
    modes), shifted, fitted (:func:`_shape_solved`, weighted ``w`` (R,)) to take markers
    ``rows`` (R,) to the ``blobs`` (R, 2) px they match."""
    observed = np.zeros(2 * len(rows), dtype=np.int64)
    for n in range(len(rows)):
        observed[2 * n], observed[2 * n + 1] = 2 * rows[n], 2 * rows[n] + 1
    return _shape_points(mean, basis, _shape_solved(mean, basis, observed, blobs.ravel(),
                                                    np.repeat(w, 2), True))


@numba.njit(cache=True, nogil=True)
def _shape_solved(mean: np.ndarray, basis: np.ndarray, observed: np.ndarray,
                  targets: np.ndarray, weights: np.ndarray, shifted: bool) -> np.ndarray:
    """The shape model's coefficients (k,), then its shift (x, y px) if ``shifted``: the
    weighted (``weights`` (O,)) ridge least squares (a unit penalty on the coefficients only)
    taking its coordinates ``observed`` (O,) (2 · marker + axis, into ``mean`` (32,) px and
    ``basis`` (32, k)) to ``targets`` (O,) px."""
    k = basis.shape[1]
    size = k + 2 if shifted else k
    normal, rhs, column = np.zeros((size, size)), np.zeros(size), np.zeros(size)
    for n in range(len(observed)):
        o = observed[n]
        column[:k] = basis[o]
        if shifted:
            column[k], column[k + 1] = 1.0 - o % 2, float(o % 2)
        target = targets[n] - mean[o]
        for i in range(size):
            rhs[i] += weights[n] * column[i] * target
            for j in range(size):
                normal[i, j] += weights[n] * column[i] * column[j]
    for i in range(k):
        normal[i, i] += 1.0
    return solve_small(normal, rhs)


@numba.njit(cache=True, nogil=True)
def _shape_points(mean: np.ndarray, basis: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(16, 2) px: the shape model (``mean`` (32,) px, ``basis`` (32, k)) at coefficients
    ``x[:k]``, shifted by ``x[k:]`` (x, y px) where given."""
    k = basis.shape[1]
    points = np.zeros((N_MARKERS, 2))
    for o in range(2 * N_MARKERS):
        value = mean[o]
        for i in range(k):
            value += basis[o, i] * x[i]
        points[o // 2, o % 2] = value + x[k + o % 2] if len(x) > k else value
    return points


# Pairs (a, b) of marker indices where a must lie above b (smaller y) and (c, d) where c must
# lie left of d: upper lip over lower lip, outer contour outside the inner one, each contour
# in order from its left corner to its right one.
_ABOVE = [(1, 9), (2, 10), (3, 11), (9, 15), (10, 14), (11, 13), (15, 7), (14, 6), (13, 5)]
_LEFT = [(0, 8), (12, 4)] + [(a + k, b + k) for k in (0, 8) for a, b in (
    (0, 1), (1, 2), (2, 3), (3, 4), (0, 7), (7, 6), (6, 5), (5, 4))]


_ORDERS = np.array([(a, b, 1) for a, b in _ABOVE] + [(c, d, 0) for c, d in _LEFT])


def _plausible(points: np.ndarray, found: np.ndarray, guess: np.ndarray,
               radius: float, shapes: np.ndarray | None = None,
               pressed: np.ndarray | None = None) -> np.ndarray:
    """(16,) bool: which of the ``found`` markers at ``points`` (16, 2) px to keep.

    ``points``, ``guess`` and ``shapes`` are in the mouth's own axes (its corners level:
    :func:`_levelling`), in which up and left mean the same whatever the camera's roll.

    Dropped: both markers of a pair in the wrong order (an upper-lip marker below its
    lower-lip partner, an inner corner outside its outer one; a partner that is not found
    stands at its ``guess``, the prediction) and markers closer than 1.3 ``radius`` to
    another found one (one sticker mostly over the other, or one blob taken twice: which is
    which cannot be told). Pairs marked in ``pressed`` (16, 16) bool, given with the
    stickers' ``shapes`` (16, 2, 2) px² (second moments), are too close only where they are
    also nearer than 0.65 × the sum of their half-widths along the line between them (for
    discs, the same 1.3 radii): an inner sticker is seen edge-on, a few px thick, and with the
    lips pressed together it lies beside its partner at well under 1.3 radii (the clean
    sample's closure: 5.9 px apart at radius 7, the two fitted to 0.1-0.4 px)."""
    if shapes is None or pressed is None:
        shapes, pressed = np.zeros((N_MARKERS, 2, 2)), np.zeros((N_MARKERS, N_MARKERS), bool)
    return _plausible_kernel(np.ascontiguousarray(points, dtype=np.float64),
                             np.asarray(found, dtype=np.bool_),
                             np.ascontiguousarray(guess, dtype=np.float64), float(radius),
                             np.ascontiguousarray(shapes, dtype=np.float64), _ORDERS,
                             np.asarray(pressed, dtype=np.bool_))


@numba.njit(cache=True, nogil=True)
def _pressed_pairs(seen: np.ndarray, pred: np.ndarray, radius: float, fitted: np.ndarray,
                   whole: np.ndarray) -> np.ndarray:
    """(16, 16) bool: the lips' inner pairs of a column (:data:`_MAY_PRESS`) that may lie
    pressed together (see :meth:`_Tracker._plausible`): both ``seen`` (16,) in the last
    frame, or both lost and predicted (``pred`` (16, 2) px) within 2 ``radius`` px of each
    other, or ``fitted`` (F, 2) to their merged blob; and both showing ``whole`` (16,)."""
    pressed = np.zeros((N_MARKERS, N_MARKERS), dtype=np.bool_)
    for a in range(N_MARKERS):
        for b in range(N_MARKERS):
            if _MAY_PRESS[a, b] and whole[a] and whole[b]:
                pressed[a, b] = (seen[a] and seen[b]) or (
                    not (seen[a] or seen[b])
                    and math.hypot(pred[a, 0] - pred[b, 0], pred[a, 1] - pred[b, 1]) < 2 * radius)
    for f in range(len(fitted)):
        a, b = fitted[f, 0], fitted[f, 1]
        if _MAY_PRESS[a, b] and whole[a] and whole[b]:
            pressed[a, b] = pressed[b, a] = True
    return pressed


@numba.njit(cache=True, nogil=True)
def _plausible_kernel(points, found, guess, radius, shapes, orders, pressed):
    """:func:`_plausible`, compiled; ``orders`` (P, 3) int: first, second and the axis along
    which the first lies before the second."""
    ok = found.copy()
    for q in range(orders.shape[0]):
        a, b, axis = orders[q, 0], orders[q, 1], orders[q, 2]
        if not (found[a] or found[b]):
            continue
        first = points[a, axis] if found[a] else guess[a, axis]
        second = points[b, axis] if found[b] else guess[b, axis]
        if first >= second:
            ok[a] = ok[b] = False
    for i in range(len(found)):
        for j in range(len(found)):
            if not (found[i] and found[j]) or j == i:
                continue
            dx, dy = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]
            d = math.hypot(dx, dy)
            if d >= 1.3 * radius:
                continue
            if d > 0.0 and pressed[i, j]:
                ux, uy = dx / d, dy / d
                width = 0.0
                for k in (i, j):  # half-width along the line: 2 √(uᵀ S u)
                    s = shapes[k]
                    width += 2.0 * math.sqrt(max(ux * ux * s[0, 0] + 2.0 * ux * uy * s[0, 1]
                                                 + uy * uy * s[1, 1], 0.0))
                if d >= 0.65 * width:
                    continue
            ok[i] = False
    return ok


# Neighbouring markers that touch when the mouth closes: (first, second, axis) with first
# the smaller coordinate along axis (0 = x, 1 = y).
_PAIRS = [(0, 8, 0), (12, 4, 0), (1, 9, 1), (2, 10, 1), (3, 11, 1), (9, 15, 1), (10, 14, 1),
          (11, 13, 1), (15, 7, 1), (14, 6, 1), (13, 5, 1)]
# The pairs within one lip: its outer and inner marker of a corner or a column (the others
# are the two lips' inner markers of a column).
_LAYER_PAIRS = [(a, b) for a, b, _ in _PAIRS if (a < 8) != (b < 8)]
_LAYERS = np.array(_LAYER_PAIRS)
_ACROSS_PAIRS = [(a, b) for a, b, _ in _PAIRS if a >= 8 and b >= 8]  # the lips' inner markers
_ACROSS = np.array(_ACROSS_PAIRS)
_CORNERS = ((0, 8), (8, 0), (4, 12), (12, 4))  # each mouth corner marker and its layer partner
_PARTNERS = np.zeros((N_MARKERS, N_MARKERS), dtype=bool)  # _PAIRS, both ways
for _a, _b, _ in _PAIRS:
    _PARTNERS[_a, _b] = _PARTNERS[_b, _a] = True
_MAY_PRESS = np.zeros((N_MARKERS, N_MARKERS), dtype=np.bool_)  # _ACROSS_PAIRS, both ways
for _a, _b in _ACROSS_PAIRS:
    _MAY_PRESS[_a, _b] = _MAY_PRESS[_b, _a] = True
_COLUMNS = [(1, 9, 15, 7), (2, 10, 14, 6), (3, 11, 13, 5)]  # top to bottom
_ROWS = np.array(_COLUMNS).T.ravel()  # the 12 markers in them
_LIP_PART = np.zeros(N_MARKERS, dtype=np.int64)  # each marker's part for _rows_shifted:
_LIP_PART[_ROWS] = np.repeat(np.arange(4), 3)  # the rows 0-3, top to bottom,
_LIP_PART[[0, 8]], _LIP_PART[[4, 12]] = 4, 5  # and the two corner pairs
_UPPER_LAYERS = [(1, 9), (2, 10), (3, 11)]  # each column's outer and inner upper-lip marker
_LOWER_LAYERS = [(7, 15), (6, 14), (5, 13)]
_UPPER = np.array([1, 2, 3, 9, 10, 11])
_OUTER_UPPER = np.array([1, 2, 3])
_LOWER = np.array([5, 6, 7, 13, 14, 15])
_INNER_UPPER, _INNER_LOWER = np.array([9, 10, 11]), np.array([15, 14, 13])  # column pairs
# For each marker, the markers that move with it: its lip, or for a corner its corner pair
# and the lip markers next to it.
_SAME_PART = np.zeros((N_MARKERS, N_MARKERS), dtype=bool)
for _lip in (_UPPER, _LOWER):
    _SAME_PART[np.ix_(_lip, _lip)] = True
for _corners, _near in (([0, 8], [0, 8, 1, 7, 9, 15]), ([4, 12], [4, 12, 3, 5, 11, 13])):
    _SAME_PART[np.ix_(_corners, _near)] = True


def _without_its_partner(found: np.ndarray) -> np.ndarray:
    """(16,) bool: the ``found`` (16,) markers whose partner in a pair (:data:`_PAIRS`) is
    not."""
    return found & (_PARTNERS & ~found).any(axis=1)


@numba.njit(cache=True, nogil=True)
def _pressed_together(points: np.ndarray, found: np.ndarray, within: float) -> np.ndarray:
    """(16,) bool: the found lips' inner markers of a column (:data:`_ACROSS_PAIRS`) at
    ``points`` (16, 2) px nearer to each other than ``within`` px (pressed together).

    Their areas and peaks are kept out of the markers' usual ones: on the clean sample the
    shrunken areas of its closures moved the tracker's radius and its left corner ended up
    to 2.8 px off (RMSE 0.146 → 0.135 px without them; the 56 sessions as before)."""
    out = np.zeros(N_MARKERS, dtype=np.bool_)
    for k in range(len(_ACROSS)):
        a, b = _ACROSS[k, 0], _ACROSS[k, 1]
        if found[a] and found[b] and math.hypot(points[a, 0] - points[b, 0],
                                                points[a, 1] - points[b, 1]) < within:
            out[a] = out[b] = True
    return out


@numba.njit(cache=True, nogil=True)
def _confidence(found: np.ndarray, area_ratio: np.ndarray, moved_ratio: np.ndarray):
    """(16,) in [0, 1]: each ``found`` (16,) marker's confidence, its visible area over its
    usual one ``area_ratio`` (16,) (at most 1) less half the square of how far it moved from
    its prediction over its gate ``moved_ratio`` (16,) (at most 1); 0 for the lost."""
    out = np.zeros(N_MARKERS)
    for i in range(N_MARKERS):
        if found[i]:
            moved = min(max(moved_ratio[i], 0.0), 1.0)
            out[i] = min(max(area_ratio[i], 0.0), 1.0) * (1.0 - 0.5 * (moved * moved))
    return out


def _to_outline(ok: np.ndarray, lopsidedness: np.ndarray) -> np.ndarray:
    """(16,) bool: the found (``ok`` (16,)) markers whose sticker's edge is fitted: those
    more ``lopsidedness`` (16,) px than :data:`LOPSIDED`, but not one of the lips' inner
    pair of a column while the other is lost (pressed together, the lost one may be under
    it, and the outline would be of both)."""
    fit = ok & (lopsidedness > LOPSIDED)
    fit[_ACROSS] &= ok[_ACROSS[:, ::-1]]
    return fit


@numba.njit(cache=True, nogil=True)
def _trusted_outlines(points: np.ndarray, centres: np.ndarray, axes: np.ndarray,
                      rms: np.ndarray, kept: np.ndarray, usual: np.ndarray) -> np.ndarray:
    """(M,) bool: which outline ``centres`` (M, 2) px (:func:`fit_outlines`; semi-axes
    ``axes`` (M, 2) px, edge points' ``rms`` (M,) px and ``kept`` (M,)) to report instead of
    the centroids ``points`` (M, 2) px: those fitted to most of the edge, closely, on a
    sticker wide enough for its edge to fix its centre and no longer than 1.3 times its
    ``usual`` (M,) semi-major axis px (else two stickers merged), moved over 0.3 px (less is
    within the centroid's own error) but less than 0.35 of the semi-major axis."""
    out = np.zeros(len(points), dtype=np.bool_)
    for i in range(len(points)):
        moved = math.hypot(centres[i, 0] - points[i, 0], centres[i, 1] - points[i, 1])
        out[i] = (kept[i] >= OUTLINE_KEPT and rms[i] < OUTLINE_RMS  # (NaN compares False)
                  and axes[i, 1] >= OUTLINE_MINOR and axes[i, 0] <= 1.3 * usual[i]
                  and 0.3 < moved < 0.35 * axes[i, 0])
    return out


@numba.njit(cache=True, nogil=True)
def _learn_shapes(shapes: np.ndarray, long: np.ndarray, measured: np.ndarray,
                  whole: np.ndarray) -> None:
    """Move the ``whole`` (16,) stickers' shapes (16, 2, 2) px² halfway to their
    ``measured`` second moments (16, 2, 2) px² (a sticker seen whole and apart shows its
    shape; the lip turns it: it changes), and their usual semi-major axes ``long`` (16,) px
    5 % of the way to the measured ones, in place."""
    semi = ellipse_frames(measured)[1]
    for i in range(len(whole)):
        if whole[i]:
            for a in range(2):
                for b in range(2):
                    shapes[i, a, b] = 0.5 * shapes[i, a, b] + 0.5 * measured[i, a, b]
            long[i] = 0.95 * long[i] + 0.05 * semi[i]


@numba.njit(cache=True, nogil=True)
def _disc_limits(shapes: np.ndarray, long: np.ndarray, a: int, b: int) -> tuple:
    """((2,) px, bool) for the stickers ``a`` and ``b``: the longest semi-major axes their
    fitted ellipses are kept at, :data:`LONGEST` times the length of a disc's image (it
    keeps its diameter across any tilt: a longer one is a smear or two stickers taken for
    one), and whether either of their ``shapes`` (16, 2, 2) px² is now over
    :data:`LONG_SHAPE` times that length. The length: the sticker's usual semi-major axis
    (``long`` (16,) px), or the stickers' median where that is longer (one seen turned from
    the camera so far, or never whole). Kept, a longer shape holds the refinement on the
    other sticker's pixels: the hard sample played for a minute, a pair fit gave its left
    outer corner a 12 px semi-major axis (8.8 before) and held it 5 px off for 6 frames."""
    median = _median(long)
    usual = np.array([max(long[a], median), max(long[b], median)])
    semi = ellipse_frames(shapes[np.array([a, b])])[1]
    return LONGEST * usual, bool(semi[0] > LONG_SHAPE * usual[0]
                                 or semi[1] > LONG_SHAPE * usual[1])


@numba.njit(cache=True, nogil=True)
def _no_longer_than(shapes: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """(M, 2, 2) px²: the ellipses of second moments ``shapes`` (M, 2, 2) px² with each
    semi-axis over its ``limits`` (M,) px cut to it, their axes' directions kept."""
    out = shapes.copy()
    for i in range(len(shapes)):
        a, b, d = shapes[i, 0, 0], 0.5 * (shapes[i, 0, 1] + shapes[i, 1, 0]), shapes[i, 1, 1]
        middle, spread = 0.5 * (a + d), math.sqrt(0.25 * (a - d) ** 2 + b * b)
        top = 0.25 * limits[i] * limits[i]  # the largest second moment: (semi-axis / 2)²
        if middle + spread <= top:
            continue
        angle = 0.5 * math.atan2(2.0 * b, a - d)  # of the major axis
        co, si = math.cos(angle), math.sin(angle)
        major, minor = top, min(middle - spread, top)
        out[i, 0, 0] = major * co * co + minor * si * si
        out[i, 1, 1] = major * si * si + minor * co * co
        out[i, 0, 1] = out[i, 1, 0] = (major - minor) * si * co
    return out


@numba.njit(cache=True, nogil=True)
def _usual_sizes(ref_area: np.ndarray, ref_peak: np.ndarray, usual: np.ndarray,
                 area: np.ndarray, peak: np.ndarray, radii: np.ndarray) -> float:
    """Move the ``usual`` (16,) markers' usual areas ``ref_area`` (16,) px² and peaks
    ``ref_peak`` (16,) 5 % towards this frame's ``area`` (at most 1.5 times the usual) and
    ``peak`` (16,), in place, with the equal-area ``radii`` (16,) px: the median radius, px."""
    for i in range(N_MARKERS):
        if usual[i]:
            ref_area[i] = 0.95 * ref_area[i] + 0.05 * min(area[i], 1.5 * ref_area[i])
            ref_peak[i] = 0.95 * ref_peak[i] + 0.05 * peak[i]
        radii[i] = math.sqrt(ref_area[i] / math.pi)
    ordered = np.sort(radii)
    return 0.5 * (ordered[(N_MARKERS - 1) // 2] + ordered[N_MARKERS // 2])


@numba.njit(cache=True, nogil=True)
def _nearest_its_own(est: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """(16,) bool: the markers at ``est`` (16, 2) px nearer their own prediction ``pred``
    (16, 2) px than any other's (else one took a neighbour's sticker)."""
    own = np.zeros(N_MARKERS, dtype=np.bool_)
    for i in range(N_MARKERS):
        nearest, best = 0, np.inf
        for j in range(N_MARKERS):
            d = math.hypot(est[i, 0] - pred[j, 0], est[i, 1] - pred[j, 1])
            if d < best:
                nearest, best = j, d
        own[i] = nearest == i
    return own


@numba.njit(cache=True, nogil=True)
def _cut_short(measured: np.ndarray, usual: np.ndarray, shared: np.ndarray,
               small: np.ndarray) -> np.ndarray:
    """(16,) bool: stickers partly hidden, so their centres are off (reported lost).

    A disc seen at a slant keeps its diameter across the tilt: its image's long axis stays
    its own while the area shrinks. An edge (the other lip, a crease, an occluder) that cuts
    it also cuts the long axis. So: apart from the others (``shared`` (16,) <= 0), ``small``
    (16,) bool (under :data:`CUT_AREA` of its usual area) and with the long semi-axis of
    its ``measured`` moments (16, 2, 2) px² under :data:`CUT_MAJOR` of its ``usual`` shape's.
    On 16 sessions (the samples, the other face, stress) this drops 135 reported hidden
    markers (112 more than 2 px off) and 91 visible ones (80 more than 2 px off, none
    within 0.5 px). :data:`CUT_MAJOR` 0.88 → 0.9 in session 8: with the upper outer
    markers back alone (:meth:`_Tracker._held_by_its_row`) hard reported an occluded one at
    0.53 of its area and 0.894 of its long axis. 0.9 → 0.85 in session 18: on the
    curved lips of a third independent generator (3D, in perspective) whole stickers show
    their long axes 10–15 % short, and half of the visible markers it missed with their
    areas and contrasts whole were dropped here, 99 % of them over 90 % visible and within
    0.2 px; with 0.85 its 12 sessions' detection 0.882 → 0.902, session 15's two sets'
    0.958 → 0.961 and 0.831 → 0.850, with the same swaps and the same hidden markers
    reported on all three (one more on the new set); on lipanim's own synthetic sessions
    with MediaPipe's face its inner corners in the creases are reported hidden more (the
    56 sessions 394 → 440, 2.2 px off), and `make perturb` hard scaled by 2 has a swap
    more (outer_0 on inner_0's sticker for two frames)."""
    semi_major, usual_semi_major = ellipse_frames(measured)[1], ellipse_frames(usual)[1]
    cut = np.zeros(len(shared), dtype=np.bool_)
    for i in range(len(shared)):
        cut[i] = shared[i] <= 0 and small[i] and semi_major[i] < CUT_MAJOR * usual_semi_major[i]
    return cut


@numba.njit(cache=True, nogil=True)
def _own_sticker_back(anchor: np.ndarray, radius: float, mine: int, theirs: int,
                      est: np.ndarray, centres: np.ndarray, side: float) -> tuple[int, float]:
    """Where marker ``mine``'s own sticker would show if it took its layer partner
    ``theirs``'s (``side`` -1), or where the partner's shows if it did not (``side`` 1): the
    index of the blob (``centres`` (N, 2) px) at ``est[mine]`` plus ``side`` times
    the two's offset when last seen both (``anchor`` (16, 16, 2) px: every marker where
    each was last found), within 1.5 ``radius`` or 40 % of that offset (the lip has
    thickened or thinned since), else (or with no blobs) -1; and the offset's length, px
    (NaN when never seen together)."""
    ox = anchor[theirs, theirs, 0] - anchor[theirs, mine, 0]
    oy = anchor[theirs, theirs, 1] - anchor[theirs, mine, 1]
    if not (np.isfinite(ox) and np.isfinite(oy)):
        return -1, np.nan
    bx, by = est[mine, 0] + side * ox, est[mine, 1] + side * oy
    j, best = 0, np.inf
    for n in range(len(centres)):
        gap = math.hypot(centres[n, 0] - bx, centres[n, 1] - by)
        if gap < best:
            j, best = n, gap
    thickness = math.hypot(ox, oy)
    return (j if best <= max(1.5 * radius, 0.4 * thickness) else -1), thickness


@numba.njit(cache=True, nogil=True)
def _gaps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) px: the distances between points ``a`` (A, 2) and ``b`` (B, 2) px; inf where
    either is NaN (lost)."""
    out = np.zeros((len(a), len(b)))
    for i in range(len(a)):
        for j in range(len(b)):
            d = math.hypot(a[i, 0] - b[j, 0], a[i, 1] - b[j, 1])
            out[i, j] = d if np.isfinite(d) else np.inf
    return out


@numba.njit(cache=True, nogil=True)
def _search_box(pred: np.ndarray, reach: float, width: int, height: int):
    """(x0, y0, x1, y1) px, clipped to the image: the box round the predictions ``pred``
    (16, 2) px grown by ``reach`` px and by the thickest predicted lip (its outer and inner
    marker's distance, :data:`_LAYERS`): a lip that jumps that far must still show both of
    its layers, or its inner markers are matched to its outer stickers."""
    thickness = 0.0
    for k in range(len(_LAYERS)):
        dx = pred[_LAYERS[k, 0], 0] - pred[_LAYERS[k, 1], 0]
        dy = pred[_LAYERS[k, 0], 1] - pred[_LAYERS[k, 1], 1]
        thickness = max(thickness, math.sqrt(dx * dx + dy * dy))
    margin = reach + thickness
    return (max(int(pred[:, 0].min() - margin), 0), max(int(pred[:, 1].min() - margin), 0),
            min(int(pred[:, 0].max() + margin) + 1, width),
            min(int(pred[:, 1].max() + margin) + 1, height))


@numba.njit(cache=True, nogil=True)
def _overlapping(est: np.ndarray, pred: np.ndarray, ok: np.ndarray, semi: np.ndarray):
    """(16,) bool: the found (``ok`` (16,)) markers at ``est`` (16, 2) px whose ellipses
    (semi-major axes ``semi`` (16,) px) overlap those of lost ones at ``pred`` (16, 2) px:
    centres nearer than :data:`OVERLAP_FRACTION` of the two's semi-axes summed."""
    over = np.zeros(N_MARKERS, dtype=np.bool_)
    for j in range(N_MARKERS):
        for k in range(N_MARKERS):
            if ok[j] and not ok[k] and math.hypot(est[j, 0] - pred[k, 0], est[j, 1] - pred[k, 1]) \
                    < OVERLAP_FRACTION * (semi[j] + semi[k]):
                over[j] = True
    return over


@numba.njit(cache=True, nogil=True)
def _within(points: np.ndarray, centre: np.ndarray, reach: float) -> tuple[int, int]:
    """How many of ``points`` (N, 2) px lie nearer than ``reach`` px to ``centre`` (2,) px,
    and the first of them (-1: none)."""
    count, first = 0, -1
    for n in range(len(points)):
        if math.hypot(points[n, 0] - centre[0], points[n, 1] - centre[1]) < reach:
            count += 1
            first = n if first < 0 else first
    return count, first


@numba.njit(cache=True, nogil=True)
def _merged_blob(centres: np.ndarray, areas: np.ndarray, free: np.ndarray, pred: np.ndarray,
                 first: int, second: int, ref_area: np.ndarray, gate: float,
                 reach: float) -> int:
    """For :meth:`_Tracker._split_lost_pairs`: the blob (``centres`` (N, 2) px, ``areas``
    (N,) px², ``free`` (N,) bool: unclaimed) that may be the merged stickers of markers
    ``first`` and ``second`` (predicted at ``pred`` (16, 2) px, usual areas ``ref_area``
    (16,) px²): the only free one within ``gate`` px of their predictions' middle and of at
    least :data:`MERGED_AREA` times their mean usual area. -1 where there is not exactly
    one, or another free blob of at least half the smaller usual area lies within ``reach``
    px of either prediction (the two may be apart, the blob one sticker smeared)."""
    mx, my = 0.5 * (pred[first, 0] + pred[second, 0]), 0.5 * (pred[first, 1] + pred[second, 1])
    merged = MERGED_AREA * ((ref_area[first] + ref_area[second]) / 2.0)
    count, k = 0, -1
    for n in range(len(centres)):
        if (free[n] and math.hypot(centres[n, 0] - mx, centres[n, 1] - my) < gate
                and areas[n] >= merged):
            count += 1
            k = n
    if count != 1:
        return -1
    least = 0.5 * min(ref_area[first], ref_area[second])
    for n in range(len(centres)):
        if n == k or not free[n] or not areas[n] >= least:
            continue
        for i in (first, second):
            if math.hypot(centres[n, 0] - pred[i, 0], centres[n, 1] - pred[i, 1]) < reach:
                return -1
    return k


@numba.njit(cache=True, nogil=True)
def _holders(centres: np.ndarray, est: np.ndarray, ok: np.ndarray, reach: float) -> np.ndarray:
    """(N,) int: for each blob centre (N, 2) px, the nearest found (``ok`` (16,)) marker at
    ``est`` (16, 2) px within ``reach`` px, else -1 (the blob is unclaimed)."""
    owner = np.full(len(centres), -1)
    for n in range(len(centres)):
        best = np.inf
        for i in range(len(est)):
            if ok[i]:
                d = math.hypot(centres[n, 0] - est[i, 0], centres[n, 1] - est[i, 1])
                if d < best:
                    owner[n], best = i, d
        if not best < reach:
            owner[n] = -1
    return owner


@numba.njit(cache=True, nogil=True)
def _matches(points: np.ndarray, centres: np.ndarray, radius: float):
    """Optimal assignment of ``points`` (P, 2) to blob ``centres`` (N, 2) px by squared
    distance, pairs farther than ``radius`` px left out: (rows, cols, distances px)."""
    d, cost = _gated_distances(points, centres, radius)
    rows, cols = _assignment(cost)
    good = np.zeros(len(rows), dtype=np.bool_)
    for k in range(len(rows)):
        good[k] = cost[rows[k], cols[k]] < _FAR
    rows, cols = rows[good], cols[good]
    distances = np.zeros(len(rows))
    for k in range(len(rows)):
        distances[k] = d[rows[k], cols[k]]
    return rows, cols, distances


@numba.njit(cache=True, nogil=True)
def _assignment(cost):
    """Rows, cols of the minimum-cost assignment of the rows or columns of ``cost`` (R, C)
    (whichever are fewer, each to one of the others): the shortest augmenting path
    algorithm (Crouse 2016) as scipy.optimize.linear_sum_assignment runs it, with its
    tie-breaking, so the same pairs; rows ascending."""
    nr, nc = cost.shape
    transpose = nc < nr
    c = np.ascontiguousarray(cost.T) if transpose else cost
    if transpose:
        nr, nc = nc, nr
    u, v = np.zeros(nr), np.zeros(nc)
    shortest = np.full(nc, np.inf)
    path, row4col = np.full(nc, -1), np.full(nc, -1)
    col4row = np.full(nr, -1)
    seen_rows, seen_cols = np.zeros(nr, dtype=np.bool_), np.zeros(nc, dtype=np.bool_)
    remaining = np.zeros(nc, dtype=np.int64)
    for current in range(nr):
        low = 0.0
        left = nc
        for it in range(nc):
            remaining[it] = nc - it - 1
        seen_rows[:] = False
        seen_cols[:] = False
        shortest[:] = np.inf
        sink, i = -1, current
        while sink == -1:
            index, lowest = -1, np.inf
            seen_rows[i] = True
            for it in range(left):
                j = remaining[it]
                r = low + c[i, j] - u[i] - v[j]
                if r < shortest[j]:
                    path[j] = i
                    shortest[j] = r
                if shortest[j] < lowest or (shortest[j] == lowest and row4col[j] == -1):
                    lowest = shortest[j]
                    index = it
            low = lowest
            if low == np.inf:
                return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            seen_cols[j] = True
            left -= 1
            remaining[index] = remaining[left]
        u[current] += low
        for i in range(nr):
            if seen_rows[i] and i != current:
                u[i] += low - shortest[col4row[i]]
        for j in range(nc):
            if seen_cols[j]:
                v[j] -= low - shortest[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == current:
                break
    if transpose:
        order = np.argsort(col4row)
        return col4row[order], order
    return np.arange(nr), col4row


@numba.njit(cache=True, nogil=True)
def _gated_distances(points: np.ndarray, centres: np.ndarray, radius: float):
    """(P, N) px: the distances from ``points`` (P, 2) to ``centres`` (N, 2), and the cost of
    matching them: the squared distance, :data:`_FAR` beyond ``radius`` px."""
    d, cost = np.zeros((len(points), len(centres))), np.zeros((len(points), len(centres)))
    for i in range(len(points)):
        for j in range(len(centres)):
            d[i, j] = math.hypot(points[i, 0] - centres[j, 0], points[i, 1] - centres[j, 1])
            cost[i, j] = d[i, j] * d[i, j] if d[i, j] <= radius else _FAR
    return d, cost


@numba.njit(cache=True, nogil=True)
def _weighted_affine(src: np.ndarray, dst: np.ndarray, w: np.ndarray):
    """The affine map p ↦ p @ linear + shift ((2, 2), (2,)) closest to taking ``src`` onto
    ``dst`` (N, 2) px in weighted (``w`` (N,)) least squares, about the weighted centroids
    (well conditioned), and whether it is determined (the points not all on one line)."""
    total = w.sum()
    ms, md = np.zeros(2), np.zeros(2)
    for n in range(len(src)):
        for i in range(2):
            ms[i] += w[n] * src[n, i] / total
            md[i] += w[n] * dst[n, i] / total
    spread, cross = np.zeros((2, 2)), np.zeros((2, 2))
    for n in range(len(src)):
        for i in range(2):
            for j in range(2):
                spread[i, j] += w[n] * (src[n, i] - ms[i]) * (src[n, j] - ms[j])
                cross[i, j] += w[n] * (src[n, i] - ms[i]) * (dst[n, j] - md[j])
    det = spread[0, 0] * spread[1, 1] - spread[0, 1] * spread[1, 0]
    linear = np.zeros((2, 2))
    if not det > 1e-12 * (spread[0, 0] + spread[1, 1]) ** 2:
        return linear, md, False
    for j in range(2):
        linear[0, j] = (spread[1, 1] * cross[0, j] - spread[0, 1] * cross[1, j]) / det
        linear[1, j] = (spread[0, 0] * cross[1, j] - spread[1, 0] * cross[0, j]) / det
    shift = md - ms @ linear
    return linear, shift, True


@numba.njit(cache=True, nogil=True)
def _moved_on(pos: np.ndarray, prev: np.ndarray, same_part: np.ndarray) -> np.ndarray:
    """(16, 2) px: the markers at ``pos`` (16, 2) px (NaN: lost) moved on at constant velocity
    since ``prev`` (16, 2) px; one found again (no ``prev``) by the median velocity of the
    markers of its part of the lips (``same_part`` (16, 16) bool) that have one; NaN where
    lost."""
    seen = np.isfinite(pos[:, 0])
    moving = seen & np.isfinite(prev[:, 0])
    pred = pos.copy()
    for j in range(N_MARKERS):
        if moving[j]:
            pred[j] += pos[j] - prev[j]
    for j in range(N_MARKERS):
        if seen[j] and not moving[j]:
            group = np.flatnonzero(moving & same_part[j])
            if len(group) > 0:
                for axis in range(2):
                    pred[j, axis] += _median(pos[group, axis] - prev[group, axis])
    return pred


@numba.njit(cache=True, nogil=True)
def _lips_apart(pred: np.ndarray, velocity: np.ndarray, slack: float) -> np.ndarray:
    """``pred`` (16, 2) px with the lips moved apart until they touch where their inner
    contours cross by more than ``slack`` px (an inner lower marker above its inner upper
    partner, median of the three columns; pressed lips' stickers cross a little). Lips that
    snap shut stop at each other, but constant velocity carries them on through: tens of
    px, enough to match each lip's inner markers to its outer stickers. Each lip goes back
    by its share of the closing speed (``velocity`` (16, 2) px/frame, NaN where unknown)."""
    overlap = _median(pred[_INNER_UPPER, 1] - pred[_INNER_LOWER, 1])  # > 0: crossed
    if not overlap > slack:
        return pred
    upper_speed, lower_speed = velocity[_UPPER, 1], velocity[_LOWER, 1]
    upper_known, lower_known = np.isfinite(upper_speed), np.isfinite(lower_speed)
    down = _median(upper_speed[upper_known]) if upper_known.any() else 0.0
    up = -_median(lower_speed[lower_known]) if lower_known.any() else 0.0
    upper, lower = max(down, 0.0), max(up, 0.0)
    if upper + lower <= 0:
        upper = lower = 1.0
    out = pred.copy()
    out[_UPPER, 1] -= overlap * upper / (upper + lower)
    out[_LOWER, 1] += overlap * lower / (upper + lower)
    return out


def _offset_change(anchor: np.ndarray, est: np.ndarray, mine: int, other: int):
    """(offset (2,) px of marker ``mine`` from ``other`` when ``mine`` was last seen (its
    ``anchor`` row, (16, 16, 2) px), its change (2,) px to ``est`` (16, 2) px now), or
    (None, None) where ``other`` was not seen then."""
    before = anchor[mine][mine] - anchor[mine][other]
    if not np.isfinite(before).all():
        return None, None
    return before, est[mine] - est[other] - before


def _neighbours_offset(est: np.ndarray, ok: np.ndarray, mine: int, other: int):
    """(2,) px: the mean offset now (``est`` (16, 2) px, ``ok`` found) of the layer pairs in
    the other columns of the lip of the layer pair (``mine``, ``other``) in a column, mine
    from other as there; None for a corner pair or where no other column's pair is found."""
    for lip in (_UPPER_LAYERS, _LOWER_LAYERS):
        for k, pair in enumerate(lip):
            if set(pair) == {mine, other}:
                side = pair.index(mine)
                offsets = [est[p[side]] - est[p[1 - side]] for i, p in enumerate(lip)
                           if i != k and ok[p[0]] and ok[p[1]]]
                return np.mean(offsets, axis=0) if offsets else None
    return None


def _alone_in_its_column(found: np.ndarray, seen: np.ndarray,
                         absent: np.ndarray) -> np.ndarray:
    """(16,) bool: markers ``found`` now but not ``seen`` in the last frame whose partner in
    the other layer of the same lip (outer and inner marker of a column or a corner) is not
    found now, nor ``absent`` (not seen since the labelled frame: it may never come; clean
    rendered without its inner corners found its outer ones in 11 % of the frames, 73 %
    with this). Coming back from a loss (an occluder passing), a marker is predicted only
    from the others, and the two layers' stickers lie a lip's thickness apart: alone, it
    may take its partner's sticker; the two come back together, ordered by the contour."""
    alone = np.zeros(N_MARKERS, dtype=bool)
    for a, b in _LAYER_PAIRS:
        for mine, other in ((a, b), (b, a)):
            if found[mine] and not seen[mine] and not (found[other] or absent[other]):
                alone[mine] = True
    return alone


@numba.njit(cache=True, nogil=True)
def _moves_with_its_lip(motion: np.ndarray, ok: np.ndarray, apart: float = 3.0):
    """(16,) bool: False for a lip marker whose frame-to-frame ``motion`` (16, 2) px (NaN if
    unknown) is nearer the other lip's median motion than its own lip's, by ``apart`` px or
    more, while the lips move apart or together (a marker stuck to the wrong lip)."""
    keep = np.ones(N_MARKERS, dtype=np.bool_)
    known = ok & np.isfinite(motion[:, 0])
    if known[_UPPER].sum() < 2 or known[_LOWER].sum() < 2:
        return keep
    up, down = np.zeros(2), np.zeros(2)
    for axis in range(2):
        up[axis] = _median(motion[_UPPER[known[_UPPER]], axis])
        down[axis] = _median(motion[_LOWER[known[_LOWER]], axis])
    if math.hypot(up[0] - down[0], up[1] - down[1]) < 2 * apart:
        return keep
    for lip, own, other in ((_UPPER, up, down), (_LOWER, down, up)):
        for j in lip:
            to_own = math.hypot(motion[j, 0] - own[0], motion[j, 1] - own[1])
            to_other = math.hypot(motion[j, 0] - other[0], motion[j, 1] - other[1])
            keep[j] = not (known[j] and to_other + apart < to_own)
    return keep


def _slivers(areas: np.ndarray) -> np.ndarray:
    """(N,) bool: the blobs of ``areas`` (N,) px² under :data:`SLIVER` of their median."""
    return areas < SLIVER * _median(areas)


def _without_slivers(blobs: Blobs) -> Blobs:
    """``blobs`` without their slivers (:func:`_slivers`: a sticker's edge showing past a
    lip)."""
    if len(blobs.areas) == 0:
        return blobs
    keep = ~_slivers(blobs.areas)
    return Blobs(centres=blobs.centres[keep], areas=blobs.areas[keep])


def _slivers_at_corners(blobs: Blobs) -> bool:
    """Whether the 16 ``blobs``' slivers (:func:`_slivers`), if any, are all labelled mouth
    corners (:func:`label_markers`): stickers there turn edge-on."""
    small = np.flatnonzero(_slivers(blobs.areas))
    at = np.argsort(label_markers(blobs.centres))  # each blob's marker index
    return bool(np.isin(at[small], (0, 4, 8, 12)).all())


def clean_blobs(blobs: Blobs, count: int = N_MARKERS) -> Blobs | None:
    """``blobs`` without slivers (:func:`_without_slivers`) if exactly ``count`` remain, none is
    2.3 times their median (two stickers touching) and none under 0.15 of it (a fragment of
    a sticker that blocking broke: MPEG-4 Part 2 at FFmpeg's default bitrate made 16 of a
    fragment, a sticker's rest and two merged, labelled wrongly: 13 identity swaps on clean
    re-encoded so, 1 with this; turned-away corner stickers show 0.21 on the other face);
    else None."""
    if len(blobs.areas) < count:
        return None
    sized = _without_slivers(blobs)
    if len(sized.areas) != count:
        return None
    typical = _median(sized.areas)
    if sized.areas.max() > 2.3 * typical or sized.areas.min() < SLIVER * typical:
        return None
    return sized


def _without_strays(blobs: Blobs) -> Blobs:
    """``blobs`` without those farther from every other than 3 times the median distance of
    blobs to their nearest one (something green elsewhere in view), when more than 16
    show."""
    if len(blobs.areas) <= N_MARKERS:
        return blobs
    c = blobs.centres
    d = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    near = nearest <= 3.0 * _median(nearest)
    return Blobs(centres=c[near], areas=blobs.areas[near])


def _labels_plausibly(blobs: Blobs) -> bool:
    """Whether 16 blobs labelled by :func:`label_markers` read as two lip contours (12-15:
    whether :func:`label_partial` reads them)."""
    radius = _blob_radius(blobs)
    if len(blobs.areas) < N_MARKERS:
        return label_partial(blobs.centres, radius) is not None
    labelled = blobs.centres[label_markers(blobs.centres)]
    labelled = labelled @ _levelling(labelled[0], labelled[4])
    return bool(_plausible(labelled, np.ones(N_MARKERS, dtype=bool), labelled, radius).all())


def _blob_radius(blobs: Blobs) -> float:
    """px: the radius of a disc of the ``blobs``' median area."""
    return float(np.sqrt(_median(blobs.areas) / np.pi))


def _split_merged_pairs(frame: np.ndarray, blobs: Blobs, cfg: TrackConfig) -> Blobs | None:
    """16 blobs from fewer of which as many as are missing are two stickers merged (slivers
    under 15 % of the median area ignored), or None. Each elongated blob (the larger of its
    second moments twice the smaller, the area at least :data:`DOUBLE_AREA` of the median:
    smaller, it is one sticker at a slant) is split along its longer axis (two equal discs whose
    centres lie s apart spread s²/4 more along it) and fitted to its outline
    (:func:`fit_overlapping_pair`); the ones whose two fitted stickers lie farthest apart, at
    least a radius, are taken as the merged ones (sizes do not tell them: stickers facing the
    camera show up to three times the area of those turned away at the corners), and the two
    must be labelled as a pair that touches (:data:`_PAIRS`). Stickers placed close at a
    corner, or lips closed throughout the start, may touch in every frame of it; the lips
    pressed shut when an occluder has passed, in every frame until they open."""
    sized = _without_slivers(blobs)
    missing = N_MARKERS - len(sized.areas)
    if not 1 <= missing <= 4 or (sized.areas > 2.6 * _median(sized.areas)).any():
        return None
    centres, areas = sized.centres, sized.areas
    weights = colour_weights(cfg.marker_colour)
    _, _, _, moments, _ = refine_centres(frame, centres, circle_shapes(np.sqrt(areas / np.pi)),
                                         weights=weights, reach=1.5)
    typical = _median(areas)
    elongated = []  # (blob, its moments' eigenvalues and eigenvectors)
    for j in np.flatnonzero(areas >= DOUBLE_AREA * typical):  # smaller: one at a slant
        value, vector = np.linalg.eigh(moments[j])
        if value[1] >= 2.0 * value[0]:  # round: one sticker (a large one nearer the camera)
            elongated.append((j, value, vector))
    if len(elongated) < missing:
        return None  # too few to split, before fitting any
    fitted = {}  # blob index: (its two stickers' centres (2, 2) px, their distance / radius)
    for j, value, vector in elongated:
        radius = np.sqrt(areas[j] / 2.0 / np.pi)
        apart = 2.0 * np.sqrt(max(value[1] - radius ** 2 / 4.0, 0.0))
        start = centres[j] + np.outer([-0.5, 0.5], apart * vector[:, 1])
        pair, _, residual = fit_overlapping_pair(frame, start, circle_shapes(np.full(2, radius)),
                                                 weights=weights)
        distance = np.linalg.norm(pair[1] - pair[0]) / radius
        if residual < 0.3 and distance >= 1.0:
            fitted[j] = (pair, distance)
    if len(fitted) < missing:
        return None
    doubles = sorted(fitted, key=lambda j: -fitted[j][1])[:missing]
    single = _others(len(areas), doubles)
    split = Blobs(centres=np.vstack([centres[single], *(fitted[j][0] for j in doubles)]),
                  areas=np.r_[areas[single], np.repeat(areas[doubles] / 2.0, 2)])
    labels = np.argsort(label_markers(split.centres))[len(single):].reshape(-1, 2)
    touching = {tuple(sorted(p[:2])) for p in _PAIRS}
    if any(tuple(sorted(pair)) not in touching for pair in labels):
        return None  # stickers that touch are neighbours on the contours
    return split


def _still(blobs: Blobs, before: Blobs) -> bool:
    """Whether every one of ``blobs`` lies within :data:`STILL_RADII` sticker radii (of their
    median area) of one of the blobs ``before`` (the frame before)."""
    if len(before.areas) == 0:
        return False
    radius = np.sqrt(_median(blobs.areas) / np.pi)
    d = np.linalg.norm(blobs.centres[:, None] - before.centres[None], axis=-1)
    return bool((d.min(axis=1) < STILL_RADII * radius).all())


def _first_good(frames, cfg: TrackConfig, fewest: int = N_MARKERS):
    """Scan up to cfg.start_frames frames for one with exactly 16 blobs, none of them
    twice the usual size (two stickers touching) — slivers under 15 % of it and strays far
    from the rest ignored — and the mouth still (:func:`_still`, every sticker within a
    diameter of where one was the frame before): tracking starts from it both ways with no
    velocities, and a mouth corner moving 20 px a frame there is predicted standing and takes
    the inner corner's sticker beside it (the hard session, with two diameters allowed:
    hidden markers reported over 2 px off 6 → 1, identity swaps on the stress sessions
    3 → 0). A sticker moving faster is smeared over its own size at a half-frame exposure,
    and the pieces of such streaks pass for markers, labelled wrongly. Failing that, the
    first still frame where two stickers touch, split (:func:`_split_merged_pairs`): fast
    speech with extreme shapes may show 16 apart only mid-motion (seed 9016: in one frame of
    150, the lower lip moving 64 px a frame, labelled there 6.7 px off and 7 identity swaps;
    labelled at a still frame with a pair split, 0.5 px off and 2 swaps). Failing that, the
    first frame with 16 apart, moving or not; with none, the first whose missing blobs are
    pairs merged, split (stickers that touch in every frame: close at a corner, lips shut);
    failing that, the first still frame of exactly 16 blobs whose slivers all label as mouth
    corners (:func:`_slivers_at_corners`: a head turned from the camera shows the far
    corner's stickers edge-on, 11-12 px² against ~100; session 18's yawed session was
    labelled at frame 198 of 240, now at frame 1: 0.62 → 0.78 of its visible markers
    found). A sliver elsewhere is taken for a fragment: outer_0 painted over on clean
    labelled so had 4 swaps.

    None of those in the first ``cfg.start_frames``: the search goes on through the video
    for a still frame with 16 apart (the markers out of view while the helmet is put on, a
    long rest with some of them hidden), keeping the ``cfg.start_frames`` frames before it
    to track backwards; the ones before those are ``skipped``.

    With ``fewest`` under 16, the good frame shows from that many to 15 markers apart, read
    by :func:`label_partial` (no pairs split): in the first ``cfg.start_frames``, the still
    one that shows the most (the first of those).

    Returns (buffered frames, index of the good frame in them, its blobs, skipped); raises
    TrackingError (with a hint and the most blobs a frame showed) when there is none in the
    whole video.
    """
    frames = iter(frames)
    whole = fewest == N_MARKERS
    buffered, scanned, moving, best = [], [], None, None
    for frame in frames:
        _check_frame(frame)
        buffered.append(frame)
        blobs = _without_strays(detect_blobs_whole(frame, cfg))
        clean = _clean_of(blobs, fewest)
        if clean is not None and _labels_plausibly(clean):
            if scanned and _still(clean, scanned[-1]):
                if whole:
                    return buffered, len(buffered) - 1, clean, 0
                if best is None or len(clean.areas) > len(best[1].areas):
                    best = len(buffered) - 1, clean
            if moving is None:
                moving = len(buffered) - 1, clean
        scanned.append(blobs)
        if len(buffered) >= cfg.start_frames:
            break
    if best is not None:
        return buffered, *best, 0
    if moving is not None and whole:  # none still with 16 apart: still, merged pairs split
        for index in range(1, len(buffered)):
            split = _split_merged_pairs(buffered[index], scanned[index], cfg)
            if (split is not None and _labels_plausibly(split)
                    and _still(split, scanned[index - 1])):
                return buffered, index, split, 0
    if moving is not None:
        return buffered, *moving, 0
    if not buffered:
        raise TrackingError("the video has no frames")
    for index, (frame, blobs) in enumerate(zip(buffered, scanned, strict=True) if whole else ()):
        split = _split_merged_pairs(frame, blobs, cfg)  # two touch in every frame
        if split is not None and _labels_plausibly(split):
            return buffered, index, split, 0
    for index in range(1, len(scanned) if whole else 0):  # slivers too: corners edge-on
        blobs = scanned[index]
        if (len(blobs.areas) == N_MARKERS and _labels_plausibly(blobs)
                and _still(blobs, scanned[index - 1]) and _slivers_at_corners(blobs)):
            return buffered, index, blobs, 0
    counts = [len(_without_slivers(blobs).areas) for blobs in scanned]
    window = deque(zip(buffered, scanned, strict=True), maxlen=cfg.start_frames + 1)
    skipped = 0
    for frame in frames:  # on through the video, the last start_frames kept
        _check_frame(frame)
        blobs = _without_strays(detect_blobs_whole(frame, cfg))
        counts.append(len(_without_slivers(blobs).areas))
        found = _clean_of(blobs, fewest)
        skipped += len(window) == window.maxlen
        before = window[-1][1]
        window.append((frame, blobs))
        if found is not None and _labels_plausibly(found) and _still(found, before):
            return [f for f, _ in window], len(window) - 1, found, skipped
    colour, most, least = cfg.marker_colour, max(counts), min(counts)
    where = f"in the first {len(counts)} frame{'s' * (len(counts) > 1)}"
    if most == 0:
        message = (f"found 0 {colour} blobs {where}; check track.marker_colour (and "
                   "track.hue_tolerance, track.min_saturation, track.min_area)")
    elif not whole:
        message = (f"found at most {most} {colour} blobs {where}, and no still frame with "
                   f"{fewest} to 15 apart that read as the 8 outer markers and some inner ones; "
                   "need all 16 in view in one frame, or the outer 8 and 4 or more inner, to "
                   "label them; check track.min_area or track.min_saturation")
    elif most < N_MARKERS:
        message = (f"found at most {most} {colour} blobs {where}, need all 16 markers in view "
                   "in one frame to label them; check track.min_area or track.min_saturation")
    elif least > N_MARKERS:
        message = (f"found at least {least} {colour} blobs {where}, more than the 16 markers; "
                   "narrow track.hue_tolerance or raise track.min_area / track.min_saturation")
    else:
        message = (f"no frame {where} shows 16 {colour} blobs that read as the 16 markers "
                   f"with the mouth still ({least} to {most} a frame: a sticker fallen off, "
                   f"broken in two or turned away, or something else {colour} in view?); "
                   "check track.min_area or track.hue_tolerance")
    raise TrackingError(message, most)


def _clean_of(blobs: Blobs, fewest: int) -> Blobs | None:
    """:func:`clean_blobs` of 16, or with ``fewest`` under 16 of as many (that many to 15)
    as ``blobs`` hold besides slivers."""
    if fewest == N_MARKERS:
        return clean_blobs(blobs)
    count = len(_without_slivers(blobs).areas)
    return clean_blobs(blobs, count) if fewest <= count < N_MARKERS else None


def _check_frame(frame: np.ndarray) -> None:
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise TrackingError(f"frames must be (H, W, 3) uint8 RGB, got {frame.shape} "
                            f"{frame.dtype}")


def track(
    frames: Iterable[np.ndarray], *, config: TrackConfig = DEFAULTS,
    on_frame: Callable[[], None] | None = None, fewest: int = N_MARKERS,
) -> tuple[np.ndarray, np.ndarray]:
    """Track the 16 markers through ``frames`` (iterable of (H, W, 3) uint8 RGB).

    Returns points (T, 16, 2) float64 px (NaN where lost) and confidence (T, 16) in [0, 1].
    ``on_frame`` is called once per frame read (progress). Raises TrackingError when there
    are no frames or none shows the 16 markers to label them (``fewest`` 12-15: none shows
    from that many to 15, the outer 8 among them; the others are lost until they show).
    Frames more than ``config.start_frames`` before the first that does are reported lost (a
    warning says so).
    """
    cfg = config
    iterator = iter(frames)
    counted = counting(iterator, on_frame)
    buffered, start, blobs, skipped = _first_good(counted, cfg, fewest)
    if skipped:
        log.warning("no frame before frame %d showed the markers to label them; frames 0 "
                    "to %d (more than track.start_frames = %d before it) are reported lost",
                    skipped + start, skipped - 1, cfg.start_frames)
    first = buffered[start]
    initial = _labelled(first, blobs, cfg)
    _warn_of_missing(initial, skipped + start)
    centres = np.where(initial.found[:, None], initial.centres, np.nan)
    forward = _Tracker(first.shape, initial, cfg)
    after, before = [], None
    for frame in itertools.chain(buffered[start + 1:], counted):
        if frame.shape != first.shape:
            raise TrackingError(f"frame {skipped + start + 1 + len(after)} is {frame.shape}, "
                                f"the first {first.shape}")
        after.append(forward.step(frame))
        if before is None and len(after) >= BACKWARD_AFTER:
            before, buffered = _backward(buffered[:start], initial, forward.history, cfg), None
    if before is None:
        before = _backward(buffered[:start], initial, forward.history, cfg)
    lost = [(np.full((N_MARKERS, 2), np.nan), np.zeros(N_MARKERS))] * skipped
    before = lost + before
    points = [p for p, _ in before] + [centres] + [p for p, _ in after]
    confidence = [c for _, c in before] + [initial.found * 1.0] + [c for _, c in after]
    points, confidence = np.stack(points), np.stack(confidence)
    if cfg.smooth > 1:
        points = smooth(points, cfg.smooth)
    return points, confidence


def track_live(
    frames: Iterable[np.ndarray], *, config: TrackConfig = DEFAULTS, fewest: int = N_MARKERS,
) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """Track forward only, a frame at a time as ``frames`` arrive (a camera, `stream send`).

    Yields (frame index, points (16, 2) float64 px NaN where lost, confidence (16,)) from
    the first good frame on (it waits for one, as :func:`track` does; the frames before it
    are dropped, being past). ``fewest`` as in :func:`track`: a camera cannot be read again,
    and markers hidden for a moment as it starts would be taken for hidden throughout, so
    only a video file read again is labelled from fewer. Raises TrackingError as
    :func:`track` does.
    """
    iterator = iter(frames)
    buffered, start, blobs, skipped = _first_good(iterator, config, fewest)
    first = buffered[start]
    initial = _labelled(first, blobs, config)
    _warn_of_missing(initial, skipped + start)
    yield (skipped + start, np.where(initial.found[:, None], initial.centres, np.nan),
           initial.found * 1.0)
    tracker = _Tracker(first.shape, initial, config)
    for index, frame in enumerate(itertools.chain(buffered[start + 1:], iterator),
                                  skipped + start + 1):
        if frame.shape != first.shape:
            raise TrackingError(f"frame {index} is {frame.shape}, the first {first.shape}")
        yield index, *tracker.step(frame)


def _warn_of_missing(start: "_Start", index: int) -> None:
    """A warning naming the markers not ``found`` in the labelled frame ``index``, if any."""
    if not start.found.all():
        log.warning("labelled at frame %d with %s not in view (taken as hidden by the lips; "
                    "an outer marker hidden throughout would have its inner partner in its "
                    "place); lost until they show", index,
                    ", ".join(np.array(MARKER_NAMES)[~start.found]))


class _Start(NamedTuple):
    """The labelled frame's markers in SPEC order, the trackers' starting state: centres
    (16, 2) px (of those not ``found``: where they are expected), areas (16,) px², peaks
    (16,), shapes (16, 2, 2) px² and found (16,) bool."""

    centres: np.ndarray
    areas: np.ndarray
    peaks: np.ndarray
    shapes: np.ndarray
    found: np.ndarray


def _labelled(first: np.ndarray, blobs: Blobs, cfg: TrackConfig) -> _Start:
    """The first good frame's markers (16 ``blobs``, or 12-15 read by :func:`label_partial`)
    labelled and refined."""
    weights = colour_weights(cfg.marker_colour)
    found = np.ones(N_MARKERS, dtype=bool)
    if len(blobs.areas) == N_MARKERS:
        order, places = label_markers(blobs.centres), blobs.centres
    else:
        order, places = label_partial(blobs.centres, _blob_radius(blobs))
        found = order >= 0
        order = order[found]
    discs = circle_shapes(np.sqrt(blobs.areas[order] / np.pi))
    centres, areas, peaks, shapes, shared = refine_centres(
        first, blobs.centres[order], discs, weights=weights, reach=1.5)
    shapes = np.where((shared <= 0)[:, None, None], shapes, discs)
    centres, areas, peaks, _, _ = refine_centres(first, centres, shapes, weights=weights,
                                                 reach=1.5)
    full = np.array(places, dtype=np.float64)
    full[found] = centres
    return _Start(full, _spread(areas, found), _spread(peaks, found), _spread(shapes, found),
                  found)


def _spread(values: np.ndarray, found: np.ndarray) -> np.ndarray:
    """``values`` (K, ...) of the found markers put in their places of 16 (zeros
    elsewhere)."""
    out = np.zeros((N_MARKERS, *values.shape[1:]))
    out[found] = values
    return out


def _backward(frames: list, start: _Start, history: deque, cfg: TrackConfig) -> list:
    """(points, confidence) of the ``frames`` before the first good one, tracked backwards
    from it (``start``: its centres, areas, peaks and shapes) with the mouth shapes seen
    since (``history``: the shape model for the markers it loses)."""
    if not frames:
        return []
    backward = _Tracker(frames[0].shape, start, cfg)
    backward.history = deque(history, maxlen=history.maxlen)
    return [backward.step(f) for f in reversed(frames)][::-1]


def smooth(points: np.ndarray, window: int) -> np.ndarray:
    """Centred Savitzky–Golay smoothing (degree 2, ``window`` frames) of (T, 16, 2) tracks.

    Each unbroken run of a marker's finite positions is smoothed on its own (no lag: the
    fit is centred, and at a run's ends it is the end of a fitted polynomial); runs shorter
    than the window are left as they are. NaN stays NaN.
    """
    if window < 3:
        return points
    window += 1 - window % 2  # odd
    out = points.copy()
    finite = np.isfinite(points[:, :, 0])
    for j in range(points.shape[1]):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], finite[:, j], [0]]).astype(int)))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a >= window:
                out[a:b, j] = savgol_filter(points[a:b, j], window, 2, axis=0, mode="interp")
    return out


def summary_text(points: np.ndarray, confidence: np.ndarray) -> str:
    """One log line: frames, frames with all 16 markers, frames lost per marker, confidence."""
    lost = ~np.isfinite(points[:, :, 0])
    per_marker = ", ".join(f"{name} {int(n)}" for name, n in
                           zip(MARKER_NAMES, lost.sum(axis=0), strict=True) if n)
    mean = float(confidence[~lost].mean()) if (~lost).any() else 0.0
    return (f"{len(points)} frames, all 16 markers in {int((~lost.any(axis=1)).sum())}; "
            f"frames lost per marker: {per_marker or 'none'}; mean confidence {mean:.3f}")


# --------------------------------------------------------------------------------------------
# I/O edge


def prepare_kernels() -> None:
    """Compile (or load from the cache) the tracking kernels before the first frame, saying
    so when that takes over 2 s (the first use after an install: 6-55 s; loading them from
    the cache takes ~0.4 s)."""
    notice = threading.Timer(2.0, log.info,
                             ["compiling the tracking kernels (once per install, up to ~1 min)"])
    notice.start()
    try:
        warm_up()
        square = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
        _gated_distances(square, square, 1.0)
        _weighted_affine(square, square, np.ones(4))
        ring = np.stack([np.cos(np.arange(N_MARKERS)), np.sin(np.arange(N_MARKERS))], axis=1)
        half = np.arange(N_MARKERS) % 2 == 0
        mean, basis = np.zeros(2 * N_MARKERS), np.ones((2 * N_MARKERS, 1))
        _aligned(10.0 * ring, half, 10.0 * ring, 1.0, 1.0, mean, basis)
        _shape_filled(ring, half, mean, basis)
        _from_anchors(ring, half, np.broadcast_to(ring, (N_MARKERS, N_MARKERS, 2)).copy(),
                      _SAME_PART, 1.0)
        _lips_apart(ring, ring, 0.0)
        _moves_with_its_lip(ring, half)
        _nearest_its_own(ring, ring)
        _moved_on(ring, ring, _SAME_PART)
        _holders(ring, ring, half, 1.0)
        _within(ring, ring[0], 1.0)
        _overlapping(ring, ring, half, np.ones(N_MARKERS))
        _search_box(ring, 1.0, 640, 480)
        shapes = np.broadcast_to(np.eye(2), (N_MARKERS, 2, 2)).copy()
        _cut_short(shapes, shapes, np.zeros(N_MARKERS), half)
        _pressed_together(ring, half, 1.0)
        _confidence(half, np.ones(N_MARKERS), np.ones(N_MARKERS))
        _learn_shapes(shapes.copy(), np.ones(N_MARKERS), shapes, half)
        _no_longer_than(shapes[:2], _disc_limits(shapes, np.ones(N_MARKERS), 0, 8)[0])
        _usual_sizes(np.ones(N_MARKERS), np.ones(N_MARKERS), half, np.ones(N_MARKERS),
                     np.ones(N_MARKERS), np.ones(N_MARKERS))
        _merged_blob(ring, np.ones(N_MARKERS), half, ring, 0, 8, np.ones(N_MARKERS), 1.0, 1.0)
        _own_sticker_back(np.broadcast_to(ring, (N_MARKERS, N_MARKERS, 2)).copy(), 1.0, 0, 8,
                          ring, ring, 1.0)
        _gaps(ring, ring)
        _pressed_pairs(half, ring, 1.0, np.zeros((0, 2), dtype=np.int64), half)
        _plausible(np.zeros((N_MARKERS, 2)), np.ones(N_MARKERS, dtype=bool),
                   np.zeros((N_MARKERS, 2)), 1.0)
    finally:
        notice.cancel()


def fewest_instead(error: TrackingError, path) -> int:
    """The fewest markers to label a video from, read again, after ``error`` said no frame
    of it showed all 16 but one showed 12-15: one fewer than the most any frame showed, 12
    at least (with a warning); else ``error`` is raised again. The markers missing from the
    fullest views are those hidden throughout; a view with more missing has others hidden
    for a moment, by an occluder perhaps, and those may be outer ones (hard with outer_5
    painted over, labelled from 12: the outer lower row behind a microphone, the inner row
    taken for it, 3 identity swaps)."""
    if not N_MARKERS - 4 <= error.most < N_MARKERS:
        raise error
    fewest = max(N_MARKERS - 4, error.most - 1)
    log.warning("%s: no frame shows all 16 markers (at most %d); reading it again to label "
                "them from a still frame with %d or more, the outer 8 among them", path,
                error.most, fewest)
    return fewest


def track_video(path, config: TrackConfig = DEFAULTS, *, progress: bool = False) -> Tracks:
    """Track the markers of the video at ``path`` (InputError naming the file if it cannot)."""
    from lipanim import video

    info = video.probe(path)
    prepare_kernels()

    def tracked(fewest: int, what: str):
        with progress_bar(progress and info.frames > 300, info.frames, what) as advance:
            return track(video.read_frames(path), config=config, on_frame=advance,
                         fewest=fewest)

    try:
        try:
            points, confidence = tracked(N_MARKERS, "tracking")
        except TrackingError as e:
            points, confidence = tracked(fewest_instead(e, path), "tracking again")
    except TrackingError as e:
        raise in_file(path, str(e)) from None
    warn_if_upside_down(points, path)
    return Tracks(video=str(path), fps=info.fps, image_size=(info.width, info.height),
                  times=np.arange(len(points)) / info.fps, points=points,
                  confidence=confidence)
