"""Marker tracking (lipanim.track), its evaluation (lipanim.evaluate), `lipanim track` / `eval`.

Frames are synthetic (tests/trackframes.py): 16 anti-aliased green discs at known sub-pixel
positions on textured skin, moving, some hidden for a few frames.
"""

import itertools
import json

import numpy as np
import pytest

from lipanim import stickers as st
from lipanim import track as tr
from lipanim.config import TrackConfig
from lipanim.evaluate import evaluate
from lipanim.markers import MARKER_NAMES
from lipanim.video import mp4_writer

from .trackframes import GREEN, SKIN, ellipse_shape, mouth_motion, render

T = 80


@pytest.fixture(scope="module")
def scene():
    """Truth (T, 16, 2), visibility (T, 16): outer_6 hidden 20–29, inner_2 30–35, both
    corners of the left side 50–51."""
    truth = mouth_motion(T, seed=1)
    visible = np.ones((T, 16), dtype=bool)
    visible[20:30, 6] = False
    visible[30:36, 10] = False
    visible[50:52, [0, 8]] = False
    return truth, visible


def _errors(points, truth, visible):
    return np.linalg.norm(points - truth, axis=-1)[visible]


def test_predicted_lips_that_cross_are_moved_apart_by_their_share_of_the_speed():
    """A jaw snapping shut is extrapolated through the upper lip; the prediction stops the
    lips where their inner contours meet, the faster lip going back further."""
    open_mouth = mouth_motion(1, seed=2)[0]
    upper, lower = [1, 2, 3, 9, 10, 11], [5, 6, 7, 13, 14, 15]
    velocity = np.zeros((16, 2))
    velocity[lower, 1] = -60.0  # px/frame: the lower lip flies up
    velocity[upper, 1] = 20.0  # the upper lip comes down a little
    crossed = open_mouth.copy()
    gap = np.median(open_mouth[[15, 14, 13], 1] - open_mouth[[9, 10, 11], 1])
    crossed[lower] += [0.0, -(gap + 40.0)]  # 40 px past the upper lip
    fixed = tr._lips_apart(crossed, velocity, 8.0)
    meet = np.median(fixed[[15, 14, 13], 1] - fixed[[9, 10, 11], 1])
    assert abs(meet) < 1e-9  # touching
    moved_up = crossed[upper, 1] - fixed[upper, 1]
    moved_down = fixed[lower, 1] - crossed[lower, 1]
    np.testing.assert_allclose(moved_up, 10.0)  # 40 px × 20 / 80
    np.testing.assert_allclose(moved_down, 30.0)  # 40 px × 60 / 80
    assert np.array_equal(fixed[[0, 4, 8, 12]], crossed[[0, 4, 8, 12]])  # corners stay
    # lips that only press (cross by less than the slack) and open lips are left alone
    pressed = open_mouth.copy()
    pressed[lower] += [0.0, -(gap + 5.0)]
    assert np.array_equal(tr._lips_apart(pressed, velocity, 8.0), pressed)
    assert np.array_equal(tr._lips_apart(open_mouth, velocity, 8.0), open_mouth)


def test_a_marker_coming_back_alone_in_its_column_waits_for_its_partner():
    seen = np.ones(16, dtype=bool)
    seen[[7, 15, 2]] = False  # lost: outer_7 and inner_7 (one column), outer_2
    found = np.ones(16, dtype=bool)
    found[15] = False  # now inner_7 is still lost, outer_7 and outer_2 are back
    alone = tr._alone_in_its_column(found, seen, np.zeros(16, dtype=bool))
    assert list(np.flatnonzero(alone)) == [7]  # outer_2's partner inner_2 was there all along
    found[15] = True  # both of a column come back together: fine
    assert not tr._alone_in_its_column(found, seen, np.zeros(16, dtype=bool)).any()
    found[14] = False  # inner_6 lost now, outer_6 there all along: outer_6 is not coming back
    seen[6] = False  # ... but had it just come back, it would wait
    none_absent = np.zeros(16, dtype=bool)
    assert list(np.flatnonzero(tr._alone_in_its_column(found, seen, none_absent))) == [6]
    absent = none_absent.copy()
    absent[14] = True  # inner_6 not seen since the labelled frame: outer_6 comes back alone
    assert not tr._alone_in_its_column(found, seen, absent).any()


def test_the_upper_lips_outer_markers_come_back_alone_held_by_their_row():
    """The upper lip's inner row hides under the lip for seconds (a wide mouth, lips rolled
    in): its outer markers come back without their layer partners when their offset from a
    tracked neighbour on the outer contour is what it was (within 2 radii or 15 %); one
    that comes back a column off (on its neighbour's sticker) is not held."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    tracker = SimpleNamespace(radius=6.0, anchor=np.broadcast_to(truth, (16, 16, 2)).copy())
    ok = np.ones(16, dtype=bool)
    ok[[9, 10, 11]] = False  # the upper inner row hidden
    seen = ok.copy()
    seen[[2, 3]] = False  # outer_2 and outer_3 come back; outer_1 and the corners tracked
    est = truth + [3.0, -2.0]  # the mouth moved a little
    held = tr._Tracker._held_by_its_row(tracker, est, ok, seen)
    assert list(np.flatnonzero(held)) == [1, 2, 3]
    est[2] = truth[1] + [3.0, -2.0] + [4.0, 0.0]  # outer_2 back on outer_1's sticker
    est[3] = truth[2] + [3.0, -2.0]  # and outer_3 on outer_2's: held by neither neighbour
    held = tr._Tracker._held_by_its_row(tracker, est, ok, seen)
    assert not held[[2, 3]].any()
    ok[[1, 4]] = False  # no tracked neighbour: nothing holds them
    est = truth.copy()
    assert not tr._Tracker._held_by_its_row(tracker, est, ok, seen)[[2, 3]].any()


def test_a_found_sticker_over_a_lost_ones_place_is_not_trusted():
    """Two stickers of one colour that overlap show as one blob: with the other one lost,
    the found one's centre is pulled towards it, so it is not reported either."""
    from types import SimpleNamespace

    tracker = SimpleNamespace(shapes=st.circle_shapes(np.full(16, 8.0)))  # 8 px discs
    est = mouth_motion(1, seed=3)[0]
    pred = est.copy()
    ok = np.ones(16, dtype=bool)
    ok[8] = False  # inner_0 lost ...
    pred[8] = est[0] + [6.0, 2.0]  # ... and predicted 6.3 px from outer_0: one blob
    over = tr._Tracker._over_a_lost_one(tracker, est, pred, ok)
    assert list(np.flatnonzero(over)) == [0]
    pred[8] = est[0] + [16.0, 0.0]  # 16 px apart (discs of 8 px radius touch): both fine
    assert not tr._Tracker._over_a_lost_one(tracker, est, pred, ok).any()


def test_a_marker_on_a_blob_twice_its_size_beside_a_lost_partner_is_not_trusted():
    """An inner corner's small sticker beside its outer one, three times its area: with the
    outer corner lost, an inner corner found on the outer's blob (or on both merged) may
    have taken it, and is reported lost. With the partner found, or on a blob its own
    size, it stays."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    areas = np.full(16, 100.0)
    areas[[8, 12]] = 35.0  # inner corners: slivers
    tracker = SimpleNamespace(radius=6.0, ref_area=areas)
    blobs = st.Blobs(centres=truth.copy(), areas=areas.copy())
    ok = np.ones(16, dtype=bool)
    ok[0] = False  # outer_0 lost ...
    est = truth.copy()
    est[8] = truth[0] + [0.5, 0.0]  # ... and inner_0 found on outer_0's sticker
    drop = tr._Tracker._on_a_partners_blob(tracker, est, ok, blobs)
    assert list(np.flatnonzero(drop)) == [8]
    est[8] = truth[8]  # on its own sliver: kept
    assert not tr._Tracker._on_a_partners_blob(tracker, est, ok, blobs).any()
    est[8] = truth[0] + [0.5, 0.0]
    ok[0] = True  # the partner found (elsewhere): the other checks decide
    assert not tr._Tracker._on_a_partners_blob(tracker, est, ok, blobs).any()


def test_a_marker_found_again_away_from_its_layer_partner_is_not_trusted():
    """Found again after a loss, a marker must sit about where it sat from the other layer
    of its lip (a lip is a few mm thick): an upper inner marker that comes back 60 px off,
    on a merged mouth corner, took another's sticker. Back with its lip moved or stretched
    (the offset a little changed), or seen all along, it stays; moved sideways from its
    partner, it took the next column's sticker."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    tracker = SimpleNamespace(radius=6.0, anchor=np.broadcast_to(truth, (16, 16, 2)).copy())
    ok = np.ones(16, dtype=bool)
    seen = ok.copy()
    seen[9] = False  # inner_1 was lost
    est = truth.copy()
    est[9] = truth[8] + [2.0, 1.0]  # ... and comes back on the left inner corner's sticker
    assert list(np.flatnonzero(tr._Tracker._off_its_partner(tracker, est, ok, seen))) == [9]
    est[9] = truth[9] + [40.0, 25.0]  # the whole lip moved ...
    est[1] = truth[1] + [42.0, 22.0]  # ... with its outer marker
    assert not tr._Tracker._off_its_partner(tracker, est, ok, seen).any()
    # a lip thickens and thins (the offset along itself changes by up to PARTNER_SHARE of
    # it) but its layers do not slide sideways by more than PARTNER_RADII radii
    est = truth.copy()
    tracker.anchor[9][9] = truth[1] + [0.0, 40.0]  # inner_1 40 px below outer_1 when lost
    est[9] = truth[1] + [0.0, 70.0]  # back with the lip 30 px thicker: kept
    assert not tr._Tracker._off_its_partner(tracker, est, ok, seen).any()
    est[9] = truth[1] + [25.0, 40.0]  # back 25 px to the side, on the next column: dropped
    assert list(np.flatnonzero(tr._Tracker._off_its_partner(tracker, est, ok, seen))) == [9]
    est[9] = truth[8] + [2.0, 1.0]
    seen[9] = True  # tracked all along: the other checks decide
    assert not tr._Tracker._off_its_partner(tracker, est, ok, seen).any()
    # its partner was lost too when it was last seen: the next columns' offsets now stand in
    # (hard at 15 fps: inner_2 back after 20 frames on inner_6's sticker, 75 px below)
    est, seen = truth.copy(), ok.copy()
    seen[10] = False
    tracker.anchor[10][2] = np.nan  # outer_2 unseen when inner_2 was last seen
    est[10] = truth[14]  # back on the lower lip's inner sticker: dropped
    assert list(np.flatnonzero(tr._Tracker._off_its_partner(tracker, est, ok, seen))) == [10]
    est[10] = truth[10] + [0.0, 4.0]  # back where its lip's other columns say: kept
    assert not tr._Tracker._off_its_partner(tracker, est, ok, seen).any()
    est[10] = truth[14]
    found = ok.copy()
    found[[9, 11]] = False  # no other column to go by: the other checks decide
    assert not tr._Tracker._off_its_partner(tracker, est, found, seen).any()


def test_a_lower_lip_matched_a_column_over_is_not_trusted():
    """The jaw hardly slides sideways: a lower lip whose markers moved along the mouth half
    the marker spacing more than the upper lip's in a frame was matched a column over
    (clean under σ 8 px camera shake: the affine alignment put the upper lip right and the
    lower one a column over). The camera moving, the jaw opening: kept."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    spacing = 50.0
    tracker = SimpleNamespace(pos=truth.copy(), level=np.eye(2), spacing=spacing)
    ok = np.ones(16, dtype=bool)
    slid = tr._Tracker._lower_lip_slid
    assert not slid(tracker, truth + [30.0, -20.0], ok, ok).any()  # the camera shook
    opened = truth.copy()
    opened[tr._LOWER] += [3.0, 40.0]  # the jaw opened
    assert not slid(tracker, opened, ok, ok).any()
    shifted = truth.copy()
    shifted[tr._LOWER] += [0.6 * spacing, 5.0]  # the lower lip a column over
    assert list(np.flatnonzero(slid(tracker, shifted, ok, ok))) == sorted(tr._LOWER)
    found = ok.copy()
    found[[5, 6, 13, 14, 15]] = False  # one lower-lip marker tracked: nothing to go by
    assert not slid(tracker, shifted, found, ok).any()


def test_a_blurred_sticker_is_not_split_for_a_partner_predicted_across_the_open_mouth():
    """A lost upper inner marker whose lower partner shows on a blob twice a sticker's size
    (motion blur smears it): where the two touched when last seen and are predicted touching,
    both may be fitted out of the blob; where the open mouth puts the lost one far above it,
    the blob is not split (it took the lower sticker's half, 67 px off, on the other face)."""
    truth = mouth_motion(1, seed=3)[0]
    frame = render(truth[None], radius=6.0)[0]
    cfg = TrackConfig()
    blobs = st.detect_blobs(frame, cfg)
    tracker = tr._Tracker(frame.shape, tr._labelled(frame, blobs, cfg), cfg)
    hidden = np.ones((2, 16), dtype=bool)
    hidden[:, 9] = False  # inner_1's sticker behind the upper lip's edge
    smear = np.repeat(truth[None], 2, axis=0)
    smear[1, 15, 1] += 9.0  # inner_7's sticker smeared 9 px down: the union of the two
    a, b = render(smear, hidden, radius=6.0).astype(int)
    big = np.where((b[..., 1] - b[..., 0] > a[..., 1] - a[..., 0])[..., None], b, a)
    big = big.astype(np.uint8)
    blobs = st.detect_blobs(big, cfg)
    ok = np.ones(16, dtype=bool)
    ok[9] = False  # inner_1 lost ...
    tracker.anchor[9] = truth
    tracker.anchor[9][9] = truth[15] + [0.0, -12.0]  # ... last seen touching inner_7
    est, area, peak, _, _ = st.refine_centres(big, truth, tracker.shapes,
                                              weights=tracker.weights)
    pred = truth.copy()  # the open mouth: inner_1 predicted where it is, far above
    _, _, _, found = tracker._complete_pairs(big, blobs, pred, est, area, peak, ok)
    assert not found[9] and found[15]


def test_a_lost_inner_marker_does_not_take_the_free_sticker_beside_its_partner_across_the_mouth():
    """A laugh with heavy blur: inner_1 is found 14 px above its own sticker (on a smear), so
    that sticker shows free beside it; inner_7, lost, is predicted at its own sticker across
    the open mouth. inner_7 is not given inner_1's sticker (113 px off on the fourth
    independent generator)."""
    truth = mouth_motion(1, seed=3)[0]
    frame = render(truth[None], radius=6.0)[0]
    cfg = TrackConfig()
    tracker = tr._Tracker(frame.shape, tr._labelled(frame, st.detect_blobs(frame, cfg), cfg),
                          cfg)
    assert np.linalg.norm(truth[9] - truth[15]) > 5 * tracker.radius  # the mouth open
    smeared = truth.copy()
    smeared[9, 1] -= 14.0  # a smear of inner_1's sticker 14 px above it
    a, b = render(np.stack([truth, smeared]), radius=6.0).astype(int)
    both = np.where((b[..., 1] - b[..., 0] > a[..., 1] - a[..., 0])[..., None], b, a)
    frame = both.astype(np.uint8)
    blobs = st.detect_blobs(frame, cfg)
    est, area, peak, _, _ = st.refine_centres(frame, smeared, tracker.shapes,
                                              weights=tracker.weights)
    ok = np.ones(16, dtype=bool)
    ok[15] = False
    est2, _, _, found = tracker._complete_pairs(frame, blobs, truth.copy(), est, area, peak, ok)
    assert not found[15] or np.linalg.norm(est2[15] - truth[15]) < 0.5


def test_a_lost_corner_pair_merged_into_one_blob_is_fitted_out_of_it(monkeypatch):
    """Both stickers of a corner lost, overlapping into one blob no found marker holds: both
    are fitted to its outline, each to a tenth of a pixel, outer left of inner. Another free
    sticker near where they are predicted (they may be apart, the blob one smeared sticker):
    left lost. Pressed closer than the tracker tells apart: fitted once, then not again."""
    start = mouth_motion(1, seed=3)[0]
    cfg = TrackConfig()
    labelled = render(start[None], radius=6.0)[0]
    tracker = tr._Tracker(labelled.shape, tr._labelled(labelled, st.detect_blobs(labelled, cfg),
                                                        cfg), cfg)
    truth = start.copy()
    truth[8] = truth[0] + [9.0, 1.0]  # the corners pressed together: one blob
    tracker.anchor[0] = tracker.anchor[8] = truth + [[0.5, -0.5]]  # so when last seen
    ok = np.ones(16, dtype=bool)
    ok[[0, 8]] = False
    pred = truth + np.array([3.0, -2.0])
    for stray, found in ((None, True), (truth[0] + [0.0, 22.0], False)):
        points, seen = truth[None], np.ones((1, 16), dtype=bool)
        if stray is not None:  # a 17th sticker below the corner
            points, seen = np.vstack([truth, stray])[None], np.ones((1, 17), dtype=bool)
        frame = render(points, seen, radius=6.0)[0]
        blobs = st.detect_blobs(frame, cfg)
        est, area, peak, _, _ = st.refine_centres(frame, pred, tracker.shapes,
                                                  weights=tracker.weights)
        est, _, _, now = tracker._split_lost_pairs(frame, blobs, pred, est, area, peak, ok)
        assert now[[0, 8]].all() == found and now[[0, 8]].any() == found
        if found:
            assert np.abs(est[[0, 8]] - truth[[0, 8]]).max() < 0.1 and est[0, 0] < est[8, 0]
    pressed = truth.copy()
    pressed[8] = pressed[0] + [5.0, 0.0]  # closer than the tracker tells apart
    frame = render(pressed[None], radius=6.0)[0]
    blobs = st.detect_blobs(frame, cfg)
    fits = []
    monkeypatch.setattr(tr, "fit_overlapping_pair",
                        lambda *a, **k: fits.append(1) or st.fit_overlapping_pair(*a, **k))
    for _ in range(2):  # fitted once, dropped, then left alone while both stay lost
        _, _, _, now = tracker._split_lost_pairs(frame, blobs, pred, est, area, peak, ok)
        assert not now[[0, 8]].any()
    assert len(fits) == 1


def test_the_lips_inner_markers_pressed_together_are_kept_by_their_shapes():
    """Markers nearer than 1.3 radii are dropped (which is which cannot be told), but the
    lips' inner pair of a column, allowed to be pressed, is judged by its stickers' widths
    along the line between them: two edge-on stickers 3 px thick, 5.9 px apart, are kept.
    Not without the permission, not round stickers as close, not one blob taken twice, and
    not in the wrong order."""
    mouth = mouth_motion(1, seed=2)[0]
    radius = 7.0
    edge_on = np.tile(np.diag([4.0**2, 1.5**2]), (16, 1, 1))  # semi-axes 8 and 3 px
    discs = st.circle_shapes(np.full(16, radius))
    allowed = np.zeros((16, 16), dtype=bool)
    allowed[10, 14] = allowed[14, 10] = True
    found = np.ones(16, dtype=bool)

    def kept(gap, shapes, pressed):
        points = mouth.copy()
        points[14] = points[10] + [0.3, gap]
        return tr._plausible(points, found, points, radius, shapes, pressed)

    others = np.setdiff1d(np.arange(16), [10, 14])
    assert tr._plausible(mouth, found, mouth, radius).all()  # the open mouth itself
    for gap, shapes, pressed, both in ((5.9, edge_on, allowed, True),
                                       (5.9, edge_on, np.zeros_like(allowed), False),
                                       (5.9, discs, allowed, False),
                                       (1.5, edge_on, allowed, False),
                                       (-5.9, edge_on, allowed, False)):
        ok = kept(gap, shapes, pressed)
        assert ok[[10, 14]].all() == both and ok[[10, 14]].any() == both, gap
        assert ok[others].all()
    plain = kept(5.9, None, None)  # no shapes: the 1.3 radii alone
    assert not plain[[10, 14]].any()


def test_the_tracker_lets_an_inner_pair_lie_pressed_only_when_it_closed_so():
    """The pressed inner pair is kept where both were found in the last frame, or both come
    back together where they are predicted together, or were just fitted to their merged
    blob, and each shows 0.7 of its usual area; not where one comes back (lost in the last
    frame) while the other was tracked, or both come back where they are predicted apart,
    or one is pulled halfway onto the other's sticker."""
    start = mouth_motion(1, seed=2)[0]
    cfg = TrackConfig()
    frame = render(start[None], radius=6.0)[0]
    tracker = tr._Tracker(frame.shape, tr._labelled(frame, st.detect_blobs(frame, cfg), cfg), cfg)
    tracker.shapes[:] = np.diag([4.0**2, 1.5**2])  # edge-on: semi-axes 8 and 3 px
    est = tracker.pos.copy()
    est[14] = est[10] + [0.3, 5.9]  # pressed together, well under 1.3 radii
    ok = np.ones(16, dtype=bool)
    full = tracker.ref_area.copy()
    pulled = full.copy()
    pulled[10] *= 0.6
    assert tracker._plausible(est, ok, est, full)[[10, 14]].all()
    assert not tracker._plausible(est, ok, est, pulled)[[10, 14]].any()
    tracker.pos[14] = np.nan  # lost in the last frame: it comes back onto the other's sticker
    assert not tracker._plausible(est, ok, est, full)[[10, 14]].any()
    assert tracker._plausible(est, ok, est, full, fitted=[(10, 14)])[[10, 14]].all()
    tracker.pos[10] = np.nan  # both lost: they may come back together where predicted so
    assert tracker._plausible(est, ok, est, full)[[10, 14]].all()
    apart = est.copy()
    apart[14] = est[10] + [0.0, 2.5 * tracker.radius]  # predicted apart: the lips open
    assert not tracker._plausible(est, ok, apart, full)[[10, 14]].any()
    assert not tracker._plausible(est, ok, est, pulled)[[10, 14]].any()


def test_an_ellipse_longer_than_its_limit_is_cut_to_it_along_its_own_axis():
    turn = np.radians(30.0)
    shapes = np.stack([ellipse_shape(12.0, 7.0, turn), ellipse_shape(9.0, 7.0, turn),
                       ellipse_shape(14.0, 13.0, np.radians(-60.0))])
    cut = tr._no_longer_than(shapes, np.array([10.0, 10.0, 10.0]))
    np.testing.assert_allclose(cut[0], ellipse_shape(10.0, 7.0, turn), atol=1e-12)
    np.testing.assert_array_equal(cut[1], shapes[1])  # within its limit: untouched
    np.testing.assert_allclose(cut[2], ellipse_shape(10.0, 10.0, 0.0), atol=1e-12)  # both axes
    semi = st.ellipse_frames(cut)[1]
    np.testing.assert_allclose(semi, [10.0, 9.0, 10.0], atol=1e-9)


def test_a_discs_length_is_its_stickers_usual_one_or_the_median_where_that_is_longer():
    """A disc's image keeps its diameter across any tilt: a fitted ellipse is held to
    LONGEST times the sticker's usual semi-major axis, or the stickers' median where that is
    longer (a sticker seen short so far, turned from the camera, or never measured whole);
    a shape over LONG_SHAPE times that now is flagged (a refit may move further to mend it)."""
    long = np.full(16, 8.0)
    long[0] = 6.0  # outer_0 seen short so far
    long[4] = 12.0  # outer_4 large (nearer the camera)
    shapes = np.stack([ellipse_shape(8.0, 7.0, 0.35)] * 16)
    limits, flagged = tr._disc_limits(shapes, long, 0, 8)
    np.testing.assert_allclose(limits, tr.LONGEST * np.array([8.0, 8.0]))
    assert not flagged
    limits, _ = tr._disc_limits(shapes, long, 4, 12)
    np.testing.assert_allclose(limits, tr.LONGEST * np.array([12.0, 8.0]))
    shapes[8] = ellipse_shape(1.02 * tr.LONG_SHAPE * 8.0, 7.0, 0.35)
    assert tr._disc_limits(shapes, long, 0, 8)[1]
    shapes[8] = ellipse_shape(0.98 * tr.LONG_SHAPE * 8.0, 7.0, 0.35)
    assert not tr._disc_limits(shapes, long, 0, 8)[1]


def test_shapes_are_learned_from_stickers_seen_whole_only():
    shapes = np.stack([ellipse_shape(8.0, 8.0, 0.0)] * 16)
    long = np.full(16, 8.0)
    measured = np.stack([ellipse_shape(10.0, 6.0, np.pi / 4)] * 16)
    whole = np.zeros(16, dtype=bool)
    whole[[2, 9]] = True
    before = shapes.copy()
    tr._learn_shapes(shapes, long, measured, whole)
    np.testing.assert_allclose(shapes[whole], 0.5 * (before[whole] + measured[whole]))
    np.testing.assert_array_equal(shapes[~whole], before[~whole])
    np.testing.assert_allclose(long[whole], 0.95 * 8.0 + 0.05 * 10.0)  # slowly: 5 % a frame
    np.testing.assert_array_equal(long[~whole], 8.0)


def test_a_marker_without_its_partner_is_one_whose_pair_partner_is_lost():
    found = np.ones(16, dtype=bool)
    assert not tr._without_its_partner(found).any()
    found[9] = False  # inner_1: in a column with outer_1 above and inner_7 below
    assert np.flatnonzero(tr._without_its_partner(found)).tolist() == [1, 15]
    found[[0, 8]] = False  # the left corner pair, both lost: neither is alone
    assert np.flatnonzero(tr._without_its_partner(found)).tolist() == [1, 15]
    found[:] = False
    found[4] = True  # the right outer corner, its inner partner lost
    assert np.flatnonzero(tr._without_its_partner(found)).tolist() == [4]


def test_pressed_together_marks_only_found_inner_pairs_nearer_than_the_limit():
    """Only the two lips' inner markers of a column count, both found, nearer than the limit
    (their areas are then kept out of the usual ones)."""
    points = np.zeros((16, 2))
    points[:, 0] = np.arange(16) * 100.0  # all far apart
    points[14] = points[10] + [0.0, 5.0]  # an inner column pair, pressed
    points[9] = points[1] + [0.0, 5.0]  # an outer and inner marker of a lip: not a pressed pair
    found = np.ones(16, dtype=bool)
    assert np.flatnonzero(tr._pressed_together(points, found, 8.0)).tolist() == [10, 14]
    assert not tr._pressed_together(points, found, 4.0).any()
    found[14] = False
    assert not tr._pressed_together(points, found, 8.0).any()


def test_a_corner_on_its_lost_partners_sticker_is_not_trusted():
    """A grin starting fast from rest: the outer corner, predicted where it stood, takes the
    inner corner's sticker, which is lost; its own sticker shows a pair's width beyond it,
    unclaimed, so it is reported lost (and an inner corner on the outer's sticker the same).
    A corner whose partner is hidden, nothing beyond it, or the blob there another marker's,
    is kept."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    tracker = SimpleNamespace(radius=6.0, anchor=np.broadcast_to(truth, (16, 16, 2)).copy())
    grin = truth.copy()
    grin[[0, 8]] -= [30.0, 0.0]  # the left pair 30 px further left; 24 px apart
    est = grin.copy()
    est[0] = grin[8]  # the outer corner on the inner one's sticker
    ok = np.ones(16, dtype=bool)
    ok[8] = False
    blobs = st.Blobs(centres=grin.copy(), areas=np.full(16, np.pi * 36.0))
    assert list(np.flatnonzero(tr._Tracker._corner_on_its_partners(tracker, est, ok, blobs))) \
        == [0]
    # a pucker: the inner corner on the outer's sticker, its own a pair's width inside
    pucker = truth.copy()
    pucker[[4, 12]] -= [30.0, 0.0]
    est, ok = pucker.copy(), np.ones(16, dtype=bool)
    est[12], ok[4] = pucker[4], False
    blobs = st.Blobs(centres=pucker.copy(), areas=np.full(16, np.pi * 36.0))
    assert list(np.flatnonzero(tr._Tracker._corner_on_its_partners(tracker, est, ok, blobs))) \
        == [12]
    # the inner corner hidden by the lips: nothing beyond the outer one
    est, ok = truth.copy(), np.ones(16, dtype=bool)
    ok[8] = False
    hidden = st.Blobs(centres=np.delete(truth, 8, axis=0), areas=np.full(15, np.pi * 36.0))
    assert not tr._Tracker._corner_on_its_partners(tracker, est, ok, hidden).any()
    # the blob beyond is a found marker's
    est = truth.copy()
    est[1] = truth[0] - (truth[8] - truth[0])
    blobs = st.Blobs(centres=np.delete(est, 8, axis=0), areas=np.full(15, np.pi * 36.0))
    assert not tr._Tracker._corner_on_its_partners(tracker, est, ok, blobs).any()


def test_a_corner_whose_partner_vanished_without_a_sticker_beside_it_is_unsure():
    """The mouth stretching 40 px in a frame: the outer corner, its own sticker hidden in
    the crease, takes the inner one's, and the inner one is lost. Had it not, the inner
    one's sticker would show a pair's width inside: nothing does, so it is unsure. Kept:
    with the inner one's sticker there (lost for another reason), where the inner one was
    lost before this frame, and where both are found."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    tracker = SimpleNamespace(radius=6.0, anchor=np.broadcast_to(truth, (16, 16, 2)).copy())
    seen = np.ones(16, dtype=bool)
    stretched = truth.copy()
    stretched[[0, 8]] -= [40.0, 0.0]
    est = stretched.copy()
    est[0] = stretched[8]  # on the inner corner's sticker; its own hidden
    ok = np.ones(16, dtype=bool)
    ok[8] = False
    blobs = st.Blobs(centres=np.delete(stretched, 0, axis=0), areas=np.full(15, np.pi * 36.0))
    assert np.flatnonzero(tr._Tracker._corner_unsure(tracker, est, ok, seen, blobs)).tolist() \
        == [0]
    nothing = st.Blobs(np.zeros((0, 2)), np.zeros(0))
    assert np.flatnonzero(tr._Tracker._corner_unsure(tracker, est, ok, seen, nothing)).tolist() \
        == [0]
    # the outer corner on its own sticker, the inner one's beside it
    est = stretched.copy()
    blobs = st.Blobs(centres=stretched.copy(), areas=np.full(16, np.pi * 36.0))
    assert not tr._Tracker._corner_unsure(tracker, est, ok, seen, blobs).any()
    # the inner one already lost in the last frame; both found
    lost_before = seen.copy()
    lost_before[8] = False
    assert not tr._Tracker._corner_unsure(tracker, est, ok, lost_before, nothing).any()
    assert not tr._Tracker._corner_unsure(tracker, est, np.ones(16, dtype=bool), seen,
                                          nothing).any()
    # the same on the right: the inner corner found, the outer one lost
    est, ok = truth.copy(), np.ones(16, dtype=bool)
    ok[4] = False
    assert np.flatnonzero(tr._Tracker._corner_unsure(tracker, est, ok, seen, nothing)).tolist() \
        == [12]


def test_a_row_on_the_next_rows_stickers_is_not_trusted():
    """A lower lip snapping up by more than half its thickness against its prediction: its
    inner markers land on its outer stickers, its outer ones are lost. Their own stickers
    then show one layer up (unclaimed, or merged into the upper lip's blobs): in two columns
    or three (or in the one column that shows, while none shows the two rows in place), those
    inner markers are reported lost; so is one alone whose motion since the last frame left
    its row's in the columns that show. An outer row lost under a finger, the inner row in
    place, is not."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    tracker = SimpleNamespace(radius=6.0, ref_area=np.full(16, np.pi * 36.0),
                              anchor=np.broadcast_to(truth, (16, 16, 2)).copy(),
                              pos=truth.copy())
    inner, outer = [15, 14, 13], [7, 6, 5]
    est = truth.copy()
    est[inner] = truth[outer]  # on the outer stickers
    ok = np.ones(16, dtype=bool)
    ok[outer] = False
    blobs = st.Blobs(centres=np.vstack([truth[[9, 10, 11]], truth[inner], truth[outer],
                                        truth[[0, 1, 2, 3, 4, 8, 12]]]),
                     areas=np.full(16, np.pi * 36.0))
    shifted = tr._Tracker._shifted_a_row(tracker, est, ok, blobs)
    assert list(np.flatnonzero(shifted)) == sorted(inner)
    # the lip a third thinner than when last seen whole: its own stickers are 11 px (a third
    # of the layers' offset, past 1.5 radii) from where that offset puts them: still found
    thinner = st.Blobs(centres=blobs.centres.copy(), areas=blobs.areas)
    thinner.centres[3:6] = truth[inner] + 0.35 * (truth[outer] - truth[inner])
    shifted = tr._Tracker._shifted_a_row(tracker, est, ok, thinner)
    assert list(np.flatnonzero(shifted)) == sorted(inner)
    # lips closed: the inner lower stickers merged into the inner upper ones' blobs
    closed = truth.copy()
    closed[inner] = truth[[9, 10, 11]] + [0.0, 9.0]
    closed[outer] = closed[inner] + (truth[outer] - truth[inner])
    merged = st.Blobs(centres=np.vstack([(truth[[9, 10, 11]] + closed[inner]) / 2,
                                         closed[outer], truth[[0, 1, 2, 3, 4, 8, 12]]]),
                      areas=np.r_[np.full(3, 2.2 * np.pi * 36.0), np.full(10, np.pi * 36.0)])
    tracker.anchor = np.broadcast_to(closed, (16, 16, 2)).copy()
    est = closed.copy()
    est[[9, 10, 11]] = merged.centres[:3]
    est[inner] = closed[outer]
    assert list(np.flatnonzero(tr._Tracker._shifted_a_row(tracker, est, ok, merged))) \
        == sorted(inner)
    # the outer row under a finger: the inner row is where its stickers are
    est = truth.copy()
    hidden = st.Blobs(centres=np.delete(truth, outer, axis=0), areas=np.full(13, np.pi * 36.0))
    assert not tr._Tracker._shifted_a_row(tracker, est, ok, hidden).any()
    # an occluder over two columns: the one left shows the shift alone, and no column shows
    # the two rows in place, so one suspect is enough
    tracker.anchor = np.broadcast_to(truth, (16, 16, 2)).copy()
    est = truth.copy()
    est[15] = truth[7]
    left = np.zeros(16, dtype=bool)
    left[[0, 1, 8, 9, 15]] = True
    one = st.Blobs(centres=truth[[0, 1, 8, 9, 15, 7]], areas=np.full(6, np.pi * 36.0))
    assert list(np.flatnonzero(tr._Tracker._shifted_a_row(tracker, est, left, one))) == [15]
    left[[14, 6]] = True  # the middle column shows inner_6 over outer_6: no shift ...
    est[[14, 6]] = truth[[14, 6]]
    two = st.Blobs(centres=truth[[0, 1, 8, 9, 15, 7, 14, 6]], areas=np.full(8, np.pi * 36.0))
    tracker.pos = est.copy()  # ... where inner_7 moved with its row since the last frame
    assert not tr._Tracker._shifted_a_row(tracker, est, left, two).any()
    # but inner_7 jumped a lip's thickness onto outer_7's sticker while inner_6 beside it
    # stayed: it left its row's motion (an occluder over the rest, the lower lip snapping up)
    tracker.pos = truth.copy()
    assert list(np.flatnonzero(tr._Tracker._shifted_a_row(tracker, est, left, two))) == [15]


def test_a_lips_row_shifted_together_under_an_occluder_is_not_trusted():
    """A microphone over the lower lip as it reverses in fast speech: outer_5 and outer_6
    land on inner_5's and inner_6's stickers, the inner row is lost. Only outer_5's own
    sticker shows one layer down (outer_6's is under the microphone); outer_6 moved as
    outer_5 did and no column shows the two rows in place, so both are reported lost. The
    two lips' inner rows are not one lip (they part and press together): there the suspect
    is judged alone, and one that moved with its row stays."""
    from types import SimpleNamespace

    truth = mouth_motion(1, seed=3)[0]
    tracker = SimpleNamespace(radius=6.0, ref_area=np.full(16, np.pi * 36.0),
                              anchor=np.broadcast_to(truth, (16, 16, 2)).copy(),
                              pos=truth.copy())
    est = truth.copy()
    est[[5, 6]] = truth[[13, 14]]
    tracker.pos[[5, 6]] = est[[5, 6]] + [0.0, 22.0]  # both found 22 px up since the last frame
    ok = np.ones(16, dtype=bool)
    ok[[7, 13, 14, 15]] = False
    shown = [m for m in range(16) if m not in (6, 7, 15)]  # outer_6, outer_7, inner_7 hidden
    blobs = st.Blobs(centres=truth[shown], areas=np.full(len(shown), np.pi * 36.0))
    shifted = tr._Tracker._shifted_a_row(tracker, est, ok, blobs)
    assert list(np.flatnonzero(shifted)) == [5, 6]
    # the upper lip's inner row on the lower lip's inner stickers, the lower inner row lost
    est = truth.copy()
    est[[10, 11]] = truth[[14, 13]]
    tracker.pos = truth.copy()
    tracker.pos[[10, 11]] = est[[10, 11]] - [0.0, 22.0]
    ok = np.ones(16, dtype=bool)
    ok[[9, 13, 14, 15]] = False
    shown = [m for m in range(16) if m not in (9, 10, 15)]
    blobs = st.Blobs(centres=truth[shown], areas=np.full(len(shown), np.pi * 36.0))
    assert not tr._Tracker._shifted_a_row(tracker, est, ok, blobs).any()


def test_the_alignments_affine_fit_and_gated_matching():
    """The weighted affine fit about the centroids equals numpy's least squares on the
    weighted rows and recovers an exact map; points on one line leave it undetermined. The
    matching pairs each point with its own blob and leaves out those beyond the gate."""
    rng = np.random.default_rng(3)
    src = rng.uniform(100.0, 500.0, (14, 2))
    linear, shift = np.array([[1.05, 0.1], [-0.08, 0.93]]), np.array([7.0, -4.0])
    weights = rng.uniform(0.1, 1.0, 14)
    for noise in (0.0, 2.0):
        dst = src @ linear + shift + rng.normal(0.0, noise, src.shape)
        fitted, moved, determined = tr._weighted_affine(src, dst, weights)
        rows = np.hstack([src, np.ones((14, 1))]) * np.sqrt(weights)[:, None]
        expected = np.linalg.lstsq(rows, dst * np.sqrt(weights)[:, None], rcond=None)[0]
        assert determined
        np.testing.assert_allclose(np.vstack([fitted, moved]), expected, atol=1e-9)
        if noise == 0.0:
            np.testing.assert_allclose(fitted, linear, atol=1e-12)
    line = np.c_[np.linspace(0.0, 90.0, 6), 2.0 * np.linspace(0.0, 90.0, 6) + 1.0]
    assert not tr._weighted_affine(line, line, np.ones(6))[2]
    blobs = src[::-1] + rng.normal(0.0, 0.5, src.shape)
    blobs[0] += 100.0  # the last point's blob, far off
    rows, cols, distances = tr._matches(src, blobs, radius=5.0)
    assert list(rows) == list(range(13)) and list(cols) == list(range(13, 0, -1))
    np.testing.assert_allclose(distances, np.linalg.norm(src[:13] - blobs[13:0:-1], axis=1))


def test_the_shape_model_follows_a_jaw_that_one_affine_map_cannot():
    """The mouth's shape model, learned from full views in which the jaw opens (lower outer
    lip down by s, lower inner lip by 1.6 s: no affine map of the mouth does that), is fitted
    to the blobs: the aligned prediction lands on them. Before there is a model, the affine
    map and then each row's own shift land within 2.5 px (the affine map alone: 13 px)."""
    rest = mouth_motion(1, seed=2)[0]
    lower, inner_lower = [5, 6, 7, 13, 14, 15], [13, 14, 15]
    jaw = np.zeros((16, 2))
    jaw[lower, 1] = 1.0
    jaw[inner_lower, 1] = 1.6
    rng = np.random.default_rng(0)
    cfg = TrackConfig()
    areas = np.full(16, np.pi * 36.0)
    start = tr._Start(rest, areas, np.full(16, 100.0), st.circle_shapes(np.full(16, 6.0)),
                      np.ones(16, dtype=bool))
    tracker = tr._Tracker((480, 640), start, cfg)
    for s in rng.uniform(0.0, 20.0, 60):  # full views seen so far
        tracker.history.append((rest + s * jaw + rng.normal(0, 0.1, (16, 2))).ravel())
    now = rest + 15.0 * jaw  # this frame's stickers
    blobs = st.Blobs(now, areas)
    everyone = np.ones(16, dtype=bool)
    modelled = tracker._align(rest, everyone, blobs)
    assert np.abs(modelled - now).max() < 0.5
    tracker._model = None
    tracker.history.clear()  # no model yet: each row shifted on its own after the affine map
    assert np.abs(tracker._align(rest, everyone, blobs) - now).max() < 2.5  # 13 px before
    linear, shift, _ = tr._weighted_affine(rest, now, np.ones(16))
    assert np.abs(rest @ linear + shift - now).max() > 10.0  # the best affine map misses


def test_each_row_of_the_lips_shifts_on_its_own_without_a_shape_model():
    """Each part of the lips (four rows of three, two corner pairs) moves by the weighted
    mean offset to the blobs its markers match: the upper inner row up 4 px, the lower rows
    down 9 and 14 px and the left corner pair out 5 px land on their blobs. A part with one
    marker matched keeps its place; with fewer than 12 matched nothing moves."""
    rest = mouth_motion(1, seed=2)[0]  # the markers 31 px apart (median nearest)
    now = rest.copy()
    now[[9, 10, 11], 1] -= 4.0
    now[[7, 6, 5], 1] += 9.0
    now[[15, 14, 13], 1] += 14.0
    now[[0, 8], 0] -= 5.0
    np.testing.assert_allclose(tr._rows_shifted(rest, now, 15.5, 7.75), now, atol=1e-9)
    shown = [m for m in range(16) if m not in (13, 14)]  # one of the lower inner row seen
    shifted = tr._rows_shifted(rest, now[shown], 15.5, 7.75)
    np.testing.assert_allclose(shifted[:13], now[:13], atol=1e-9)
    np.testing.assert_allclose(shifted[[13, 14, 15]], rest[[13, 14, 15]], atol=1e-9)
    np.testing.assert_array_equal(tr._rows_shifted(rest, now[:11], 15.5, 7.75), rest)


def test_labels_follow_the_spec_order_whatever_the_detection_order(scene):
    truth, _ = scene
    rng = np.random.default_rng(0)
    for frame in (0, 17, 40):
        shuffle = rng.permutation(16)
        order = tr.label_markers(truth[frame][shuffle])
        np.testing.assert_array_equal(shuffle[order], np.arange(16))
    # a camera rolled about its axis (mounted askew, a head tilted): the same labels (the
    # image's x order alone mislabels this mouth at 40 degrees, the rendered sessions' at 20)
    for degrees in (15, 30, -30, 40):
        a = np.radians(degrees)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        for frame in (0, 17, 40):
            turned = (truth[frame] - 320) @ rot.T + 320
            np.testing.assert_array_equal(tr.label_markers(turned), np.arange(16),
                                          err_msg=f"{degrees} degrees, frame {frame}")


@pytest.mark.parametrize("degrees", [35, -35])
def test_a_rolled_camera_keeps_every_marker(scene, degrees):
    # which marker lies above or left of which is checked in the mouth's own axes: in the
    # image's, the corners of a mouth rolled by 35 degrees read as out of order (and were
    # dropped: 96 % found)
    truth, visible = scene
    a = np.radians(degrees)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    turned = (truth - [320, 240]) @ rot.T + [320, 240]
    points, _ = tr.track(render(turned, visible, noise=2.0), config=TrackConfig())
    result = evaluate(points, turned, visible)
    assert result["identity_swaps"] == 0 and result["false_detections"] == 0
    assert result["detection_rate"] > 0.995
    assert result["rmse_px_all"] < 0.05


def test_noiseless_tracking_is_sub_pixel_and_keeps_identities(scene):
    truth, visible = scene
    points, confidence = tr.track(render(truth, visible), config=TrackConfig())
    assert points.shape == (T, 16, 2) and confidence.shape == (T, 16)
    lost = np.isnan(points).any(axis=-1)
    np.testing.assert_array_equal(lost, ~visible)  # hidden -> NaN, re-acquired on return
    assert (confidence[lost] == 0).all() and (confidence[~lost] >= 0.4).all()
    assert np.median(confidence[~lost]) > 0.95
    errors = _errors(points, truth, visible)
    assert np.sqrt(np.mean(errors ** 2)) <= 0.05 and errors.max() < 0.1
    result = evaluate(points, truth, visible)
    assert result["identity_swaps"] == 0 and result["false_detections"] == 0
    assert result["detection_rate"] == 1.0


def test_noisy_tracking_stays_within_a_tenth_of_a_pixel(scene):
    truth, visible = scene
    points, _ = tr.track(render(truth, visible, noise=6.0, seed=3), config=TrackConfig())
    np.testing.assert_array_equal(np.isnan(points[..., 0]), ~visible)
    errors = _errors(points, truth, visible)
    assert np.sqrt(np.mean(errors ** 2)) <= 0.1
    assert evaluate(points, truth, visible)["identity_swaps"] == 0


@pytest.mark.parametrize("count", [30, T])
def test_frames_before_the_first_full_view_are_tracked_backwards(scene, count):
    """Labelling waits for a full view; the frames before it are tracked backwards once the
    forward tracker has seen tr.BACKWARD_AFTER frames (or the video ends first)."""
    truth, visible = scene
    visible = visible[:count].copy()
    visible[:4, 3] = False  # outer_3 hidden at the start: labelling waits for frame 4
    visible[1:3, 10] = False  # and inner_2 hidden before it: it must come back, backwards
    points, _ = tr.track(render(truth[:count], visible), config=TrackConfig())
    np.testing.assert_array_equal(np.isnan(points[..., 0]), ~visible)
    assert _errors(points, truth[:count], visible).max() < 0.1


def _with_larger(frames: np.ndarray, truth: np.ndarray, markers: list, radius: float):
    """``frames`` with the stickers of ``markers`` drawn at ``radius`` px (nearer the
    camera), the rest as they were (the same skin and noise)."""
    large = render(truth, radius=radius, noise=3.0)
    ys, xs = np.mgrid[:frames.shape[1], :frames.shape[2]]
    out = frames.copy()
    for i in range(len(frames)):
        near = np.zeros(frames.shape[1:3], dtype=bool)
        for j in markers:
            near |= np.hypot(xs - truth[i, j, 0], ys - truth[i, j, 1]) < radius + 2
        out[i][near] = large[i][near]
    return out


@pytest.mark.parametrize("case", ["corner pair", "lips closed", "corner pair, sizes vary"])
def test_stickers_touching_in_every_frame_of_the_start_are_split_to_label_them(case):
    """Stickers placed close at a mouth corner, or lips closed for the whole start, never
    show apart: 15 (13) blobs, one (three) of them two stickers. Labelling then splits each
    along its longer axis, fits both to its outline and tracks all 16 (this raised "found
    at most 15 green blobs" before). Stickers facing the camera show more area than two at
    a turned-away corner: the merged ones are told by their outline, not their size (with
    the upper lip's three 1.5 times as wide, this raised the same error before)."""
    truth = mouth_motion(40, seed=1)
    if case.startswith("corner pair"):
        truth[:, 8] = truth[:, 0] + [9.0, 1.0]  # inner_0 always over outer_0 (6 px discs)
    else:  # each inner lower marker 9 px below its inner upper partner
        for upper, lower in ((9, 15), (10, 14), (11, 13)):
            middle = (truth[:, upper] + truth[:, lower]) / 2
            truth[:, upper], truth[:, lower] = middle - [0, 4.5], middle + [0, 4.5]
    frames = render(truth, noise=3.0)
    if case.endswith("sizes vary"):
        frames = _with_larger(frames, truth, [1, 2, 3], radius=9.0)
    points, _ = tr.track(frames, config=TrackConfig())
    result = evaluate(points, truth, np.ones(truth.shape[:2], dtype=bool))
    assert result["identity_swaps"] == 0 and result["detection_rate"] == 1.0
    assert result["rmse_px_all"] < 0.05
    # a marker hidden throughout the start is still an error, even beside a sticker twice
    # the others' area (nearer the camera): it is round, not two discs
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[:, 5] = False
    frames = render(mouth_motion(40, seed=1), visible, noise=3.0)
    large = render(mouth_motion(40, seed=1)[:, [2] * 16], np.eye(16, dtype=bool)[[0] * 40],
                   radius=9.0, noise=3.0)
    sticker = large[..., 1].astype(int) - large[..., 0] > 100
    frames[sticker] = large[sticker]
    with pytest.raises(tr.TrackingError, match="found at most 15 green blobs"):
        tr.track(frames, config=TrackConfig())


def test_a_fragment_of_a_sticker_does_not_make_sixteen():
    """Heavy compression (MPEG-4 Part 2 at FFmpeg's default bitrate) breaks a sticker into a
    blob and a fragment while two others merge: 16 blobs, labelled wrongly (clean re-encoded
    so: 13 identity swaps, 1 with this). A blob under 0.15 of the median area is not taken as
    a marker of a set of 16; the turned-away corner stickers of the other face show 0.21."""
    centres = np.column_stack([np.arange(16) * 30.0, np.zeros(16)])
    areas = np.full(16, 200.0)
    assert tr.clean_blobs(st.Blobs(centres, areas)) is not None
    areas[3] = 0.2 * 200.0  # a sticker turned away: kept
    assert tr.clean_blobs(st.Blobs(centres, areas)) is not None
    areas[3] = 0.13 * 200.0  # a fragment
    assert tr.clean_blobs(st.Blobs(centres, areas)) is None


def test_the_labelled_frame_is_one_where_the_mouth_is_still():
    """Fast motion smears the stickers, and the pieces of the streaks may pass for 16 markers
    in the wrong places (a fast-speech session with motion blur was labelled wrongly and lost
    all of its identities: 31 swaps). A frame whose blobs each lie within STILL_RADII radii of
    the frame before is labelled first; when no frame with 16 apart is still, a still one
    with two stickers touching (split); else the first with 16 apart."""
    still = mouth_motion(1, seed=1)[0]
    jump = tr.STILL_RADII * 6.0 + 6.0  # px: more than STILL_RADII radii of the 6 px discs
    truth = np.stack([still, still + [jump, 0.0], still + [2 * jump, 0.0], still + [2 * jump, 0.0]])
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[0, 5] = False  # frame 0 cannot be labelled
    frames = render(truth, visible, noise=3.0)
    _, start, blobs, _ = tr._first_good(iter(frames), TrackConfig())
    assert start == 3
    labelled = blobs.centres[tr.label_markers(blobs.centres)]
    assert np.abs(labelled - truth[3]).max() < 0.5
    _, start, _, _ = tr._first_good(iter(frames[:3]), TrackConfig())
    assert start == 1  # none still: the first with all 16 apart
    # none still with 16 apart, but one still where a corner's two stickers touch: that one,
    # its merged blob split
    touching = truth.copy()
    touching[:, 8] = touching[:, 0] + [9.0, 1.0]  # inner_0 over outer_0 (6 px discs)
    frames = render(np.concatenate([truth[:3], touching[2:]]), noise=3.0)  # 0-2 apart, moving
    _, start, blobs, _ = tr._first_good(iter(frames), TrackConfig())
    assert start == 3  # still beside frame 2 (the stickers where they were)
    labelled = blobs.centres[tr.label_markers(blobs.centres)]
    assert np.abs(labelled - touching[3]).max() < 1.0


def test_markers_first_in_view_after_the_start_frames_are_still_tracked(caplog):
    """The first frame showing all 16 may come late (the helmet being put on, a long rest
    with some markers hidden): the search goes on past track.start_frames, the last
    start_frames before the labelled frame are tracked backwards, earlier ones reported lost
    with a warning (it was the error "found at most 13 green blobs" before)."""
    truth = np.repeat(mouth_motion(1, seed=1), 40, axis=0)  # a still mouth
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[:25, [2, 9, 14]] = False  # all 16 in view from frame 25 on (still from 26)
    frames = render(truth, visible, noise=3.0)
    cfg = TrackConfig(start_frames=10)
    with caplog.at_level("WARNING", logger="lipanim"):
        points, confidence = tr.track(frames, config=cfg)
    assert "frames 0 to 15" in caplog.text and "frame 26" in caplog.text  # 25 moved
    assert len(points) == 40
    assert np.isnan(points[:16]).all() and not confidence[:16].any()
    error = np.linalg.norm(points - truth, axis=-1)
    tracked_back = np.isfinite(error[16:26])
    assert (tracked_back == visible[16:26]).all()  # those in view, tracked backwards
    assert (error[16:26][tracked_back] < 0.3).all() and (error[26:] < 0.3).all()
    live = [index for index, _, _ in tr.track_live(iter(frames), config=cfg)]
    assert live == list(range(26, 40))  # live mode waits for it as well
    visible[:, 2] = False  # never 16 in the whole video: the error names the frames scanned
    with pytest.raises(tr.TrackingError, match="found at most 15 green blobs in the first 40"):
        tr.track(render(truth, visible), config=cfg)


def test_label_partial_reads_the_outer_contour_and_the_inner_markers_in_view():
    """12-15 points, the outer 8 among them: the inner ones in view get their places, the
    others -1 and a place where they would be; refused where a lone inner point lies on
    the line where the lips meet, or where an outer one is missing, its inner partner
    inside the line through the outer neighbours (on the 3 samples' and 24 stress
    sessions' truth: with 1-4 inner markers dropped at random, none of 6,324 frames
    labelled wrongly; with one outer other than a corner, 0-0.5 %)."""
    truth = mouth_motion(40, seed=2)
    rng = np.random.default_rng(0)
    for points in truth:
        for hidden in ([8, 12], [9, 10, 11], [8, 12, 9, 10], [13]):
            shown = np.setdiff1d(np.arange(16), hidden)
            shuffle = rng.permutation(len(shown))
            order, places = tr.label_partial(points[shown][shuffle], 6.0)
            expected = np.full(16, -1)
            expected[shown] = np.argsort(shuffle)
            assert (order == expected).all()
            assert np.abs(places[shown] - points[shown]).max() < 1e-9
            assert (tr.label_markers(places) == np.arange(16)).all()  # in their places
    for outer in (1, 3, 5, 7):  # an outer one missing: its inner partner would take its place
        shown = np.setdiff1d(np.arange(16), [outer])
        assert all(tr.label_partial(points[shown], 6.0) is None for points in truth)
    points = truth[0].copy()
    shown = np.setdiff1d(np.arange(16), [15])
    assert tr.label_partial(points[shown], 6.0) is not None
    meets = np.interp(points[9, 0], points[[8, 10], 0], [points[8, 1], points[[10, 14], 1].mean()])
    points[9, 1] = meets + 3.0  # inner_1 alone in its column, 3 px off where the lips meet
    assert tr.label_partial(points[shown], 6.0) is None
    with pytest.raises(ValueError, match="12..15"):
        tr.label_partial(truth[0][:11], 6.0)
    read = [tr.label_partial(rng.uniform(0, 100, (k, 2)), 4.0) is not None  # stray points:
            for k in rng.integers(12, 16, 2000)]  # never an exception, rarely lips
    assert np.mean(read) < 0.05


def test_inner_markers_hidden_throughout_are_tracked_from_a_partial_labelling(caplog):
    """Lips curled in may hide inner markers in every frame (the other face in extreme
    speech: never more than 14 of 16, an error before). The first pass fails saying the
    most it saw; read again, it is labelled from the still frame with the most of 12-15 in
    the first track.start_frames (``fewest``: 12), the others lost until they show, then
    found with their identities (tracked backwards or forwards)."""
    truth = mouth_motion(60, seed=1)
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[:, [8, 12]] = False  # the inner corners, throughout
    visible[:30, 10] = False  # the upper middle inner marker, until frame 30
    frames = render(truth, visible, noise=2.0)
    cfg = TrackConfig()
    with pytest.raises(tr.TrackingError) as error:
        tr.track(frames, config=cfg)
    assert error.value.most == 14
    for start_frames, labelled in ((150, 31), (10, 1)):  # 14 from frame 30 (31 still)
        caplog.clear()
        with caplog.at_level("WARNING", logger="lipanim"):
            points, confidence = tr.track(frames, config=TrackConfig(start_frames=start_frames),
                                          fewest=12)
        missing = "inner_0, inner_4" if labelled == 31 else "inner_0, inner_2, inner_4"
        assert f"labelled at frame {labelled} with {missing} not in view" in caplog.text
        error_px = np.linalg.norm(points - truth, axis=-1)
        assert (np.isfinite(error_px) == visible).all()  # inner_2 found from frame 30 on
        assert (confidence[~visible] == 0).all() and np.nanmax(error_px) < 0.3
    with pytest.raises(tr.TrackingError, match="at most 14"):  # live waits for all 16
        list(tr.track_live(iter(frames), config=cfg))
    live = list(tr.track_live(iter(frames), config=TrackConfig(start_frames=10), fewest=12))
    assert live[0][0] == 1 and np.isnan(live[0][1][[8, 10, 12]]).all()
    error_px = np.linalg.norm(np.stack([p for _, p, _ in live]) - truth[1:], axis=-1)
    assert (np.isfinite(error_px) == visible[1:]).all() and np.nanmax(error_px) < 0.3


def test_green_things_elsewhere_in_view_do_not_stop_the_labelling():
    """Two green discs in the corners of the view (a helmet part, a cable) make 18 blobs;
    those far from all the others are left out and the 16 labelled (an error before)."""
    truth = mouth_motion(40, seed=1)
    frames = render(truth, noise=3.0)
    rows, columns = np.mgrid[0:480, 0:640]
    for y, x in ((40, 40), (420, 600)):
        frames[:, (rows - y) ** 2 + (columns - x) ** 2 <= 64] = (40, 200, 70)
    points, _ = tr.track(frames, config=TrackConfig())
    result = evaluate(points, truth, np.ones(truth.shape[:2], dtype=bool))
    assert result["identity_swaps"] == 0 and result["detection_rate"] == 1.0
    assert result["rmse_px_all"] < 0.05


def test_a_mouth_covered_whole_is_found_again_where_it_comes_back():
    """All 16 hidden for 10 frames (a hand over the mouth), back 125 px away: the whole frame
    is searched while the mouth is lost and the first view of all 16 labelled afresh (before:
    14 % of them found again, 7 swaps)."""
    truth = mouth_motion(80, seed=1)
    truth[40:] += [110.0, 60.0]
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[30:40] = False
    points, _ = tr.track(render(truth, visible, noise=3.0), config=TrackConfig())
    np.testing.assert_array_equal(np.isnan(points[..., 0]), ~visible)
    result = evaluate(points, truth, visible)
    assert result["identity_swaps"] == 0 and result["rmse_px_all"] < 0.05


def test_a_mouth_found_again_with_its_lips_pressed_is_labelled_with_the_pairs_split():
    """The mouth covered whole for 10 frames, back 125 px away with the lips pressed shut:
    the inner pairs merge into 3 blobs and 16 never show apart, so it is labelled afresh
    from the blobs with the merged pairs split (:func:`_split_merged_pairs`, as at the
    start), which the tracker tries every other frame while fewer than RELABEL_BELOW markers
    are found (before: none of them found again)."""
    truth = mouth_motion(50, seed=1)
    truth[40:] += [110.0, 60.0]
    for upper, lower in ((9, 15), (10, 14), (11, 13)):  # 9 px apart: 6 px discs merge
        middle = (truth[40:, upper] + truth[40:, lower]) / 2
        truth[40:, upper], truth[40:, lower] = middle - [0, 4.5], middle + [0, 4.5]
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[30:40] = False
    points, _ = tr.track(render(truth, visible, noise=3.0), config=TrackConfig())
    assert np.abs(points[41] - truth[41]).max() < 0.3  # all 16 back (tried every other frame)
    result = evaluate(points, truth, visible)
    assert result["identity_swaps"] == 0 and result["false_detections"] == 0
    assert result["rmse_px_all"] < 0.1 and result["detection_rate"] > 0.9


def test_markers_lost_under_an_occluder_are_labelled_again_from_fourteen(monkeypatch):
    """An occluder hides all but the lower lip's left four markers for 10 frames while the
    upper lip rises 45 px, and the mouth never again shows all 16 (the upper inner side
    markers curled in): the predictions of the hidden ones, from the four tracked, are too
    far off to find them, so they are labelled afresh from the 14 in view (label_partial),
    the four tracked agreeing (before: 0.71 of the visible found after the occluder)."""
    truth = mouth_motion(60, seed=1)
    rise = np.clip((np.arange(60) - 30) / 8.0, 0, 1) * 45.0
    truth[:, [1, 2, 3, 9, 10, 11], 1] -= rise[:, None]
    truth[:, [0, 4, 8, 12], 1] -= 0.5 * rise[:, None]
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[30:40] = False
    visible[30:40, [6, 7, 14, 15]] = True
    visible[40:, [9, 11]] = False
    frames = render(truth, visible, noise=2.0)
    points, _ = tr.track(frames, config=TrackConfig())
    after = evaluate(points[40:], truth[40:], visible[40:])
    assert after["detection_rate"] > 0.9 and after["identity_swaps"] == 0
    assert after["false_detections"] == 0 and after["rmse_px_all"] < 0.05
    monkeypatch.setattr(tr._Tracker, "_labelled_partly", lambda self, *args: None)
    points, _ = tr.track(frames, config=TrackConfig())
    assert evaluate(points[40:], truth[40:], visible[40:])["detection_rate"] < 0.8


def test_a_merged_pair_beside_a_missing_partner_is_not_labelled_from_a_partial_view():
    """15 blobs of which one is a corner pair merged: label_partial reads the merged blob as
    the outer corner and the inner one as missing; the tracker refuses that reading."""
    truth = mouth_motion(1, seed=1)[0]
    frame = render(truth[None])[0]
    cfg = TrackConfig()
    blobs = st.detect_blobs(frame, cfg)
    tracker = tr._Tracker(frame.shape, tr._labelled(frame, blobs, cfg), cfg)
    seen = np.ones(16, dtype=bool)
    keep = np.ones(16, dtype=bool)
    keep[[9, 11]] = False  # 14 apart, read by label_partial
    order = tr.label_markers(blobs.centres)
    fourteen = st.Blobs(blobs.centres[order][keep], blobs.areas[order][keep])
    places = tracker._labelled_partly(fourteen, truth, seen & keep)
    assert places is not None and np.abs(places[keep] - truth[keep]).max() < 0.5
    off = truth + [1.5 * tracker.gate, 0.0]  # the tracked ones predicted elsewhere
    assert tracker._labelled_partly(fourteen, off, seen & keep) is None
    merged = keep.copy()
    merged[8] = False  # inner_0 merged into outer_0's blob (stickers placed close)
    centres, areas = blobs.centres[order].copy(), blobs.areas[order].copy()
    centres[0], areas[0] = truth[0] + [4.0, 0.0], 2.2 * tracker.ref_area[0]
    fifteen = st.Blobs(centres[merged], areas[merged])
    assert tr.label_partial(fifteen.centres, tracker.radius) is not None
    assert tracker._labelled_partly(fifteen, truth, seen & merged) is None


def test_smoothing_has_no_lag_and_keeps_gaps():
    t = np.arange(40.0)
    points = np.zeros((40, 16, 2))
    points[:, :, 0] = (3.0 * t + 0.05 * t ** 2)[:, None]  # accelerating: a lagging filter errs
    points[10:14, 5] = np.nan
    out = tr.smooth(points, 7)
    np.testing.assert_allclose(out[np.isfinite(out)], points[np.isfinite(points)], atol=1e-9)
    assert np.isnan(out[10:14, 5]).all()


def test_a_half_hidden_marker_is_lost_not_misplaced(scene):
    truth, visible = scene
    frames = render(truth[:12], visible[:12])
    # cover the left two thirds of outer_2 from frame 6 on with skin
    x, y = np.rint(truth[6:12, 2]).astype(int).T
    for i, (xi, yi) in enumerate(zip(x, y, strict=True)):
        frames[6 + i, yi - 9:yi + 10, xi - 9:xi + 2] = frames[0, 5, 5]
    points, _ = tr.track(frames, config=TrackConfig())
    assert np.isnan(points[6:, 2]).all() and np.isfinite(points[:6, 2]).all()


def test_a_sticker_with_a_highlight_is_reported_at_its_centre(scene, monkeypatch):
    """A gloss highlight off a sticker's middle takes weight from the centroid of what
    shows; the ellipse its edge fits is centred on the sticker (the tracker itself follows
    the centroid either way: the same markers are found)."""
    truth, visible = scene
    frames = render(truth[:12], visible[:12], radius=7.0)
    ys, xs = np.mgrid[:480, :640]
    for i in range(6, 12):  # a pale spot 3 px across, 3 px up and left of outer_2's centre
        x, y = truth[i, 2] - 3.0
        spot = np.hypot(xs - x, ys - y) < 3.0
        frames[i][spot] = (0.4 * frames[i][spot] + 0.6 * 235).astype(np.uint8)
    points, _ = tr.track(frames, config=TrackConfig())
    error = np.linalg.norm(points[6:, 2] - truth[6:12, 2], axis=1)
    monkeypatch.setattr(tr, "LOPSIDED", np.inf)  # the centroids alone
    centroids, _ = tr.track(frames, config=TrackConfig())
    off = np.linalg.norm(centroids[6:, 2] - truth[6:12, 2], axis=1)
    assert (off > 0.4).all() and (error < 0.1).all(), (off, error)  # ~0.45 and ~0.04
    assert np.array_equal(np.isnan(points), np.isnan(centroids))
    np.testing.assert_array_equal(points[:6], centroids[:6])


def test_a_sticker_just_over_half_hidden_is_reported_lost(scene):
    """An edge (the other lip, a crease) over the left of outer_2's sticker: with just over
    half of it showing, its centroid is ~3 px off and half its edge does not fix the
    ellipse, so it is reported lost (and tracked on); with 70 % showing, its edge does, and
    it is reported at its centre. The other markers are found where they were."""
    truth, visible = scene
    frames = render(truth[:12], visible[:12], radius=7.0)
    without = visible[:12].copy()
    without[:, 2] = False
    skin = render(truth[:12], without, radius=7.0)
    columns = np.arange(640)
    for i, short in ((6, 0.5), (7, 0.5), (10, 2.0), (11, 2.0)):  # whole in 8 and 9
        left = columns < truth[i, 2, 0] - short  # the columns this far left of its centre
        frames[i][:, left] = skin[i][:, left]
    points, _ = tr.track(frames, config=TrackConfig())
    assert np.isnan(points[6:8, 2]).all()
    shown = np.r_[0:6, 8:12]
    assert (np.linalg.norm(points[shown, 2] - truth[shown, 2], axis=-1) < 0.1).all()
    others = np.r_[0:2, 3:16]
    assert (np.linalg.norm(points[:, others] - truth[:12, others], axis=-1) < 0.1).all()


def test_an_inner_sticker_is_not_outlined_while_its_pressed_partner_is_lost():
    ok = np.ones(16, dtype=bool)
    ok[13] = False  # inner_5, under inner_3 (the lips pressed together)
    lopsidedness = np.full(16, 2 * tr.LOPSIDED)
    lopsidedness[0] = 0.5 * tr.LOPSIDED  # outer_0 symmetric: its centroid stands
    fitted = tr._to_outline(ok, lopsidedness)
    assert not fitted[[0, 11, 13]].any() and fitted[np.r_[1:11, 12, 14, 15]].all()


def _ellipse_image(semi_x: float, semi_y: float, *, cut_right: float = np.inf) -> np.ndarray:
    """(40, 40, 3) uint8: a green ellipse of semi-axes ``semi_x``, ``semi_y`` px at (20, 20)
    on skin, anti-aliased (8× supersampled), right of x = 20 + ``cut_right`` px skin."""
    fine = (np.arange(40 * 8) + 0.5) / 8 - 0.5
    y, x = np.meshgrid(fine, fine, indexing="ij")
    inside = (((x - 20) / semi_x) ** 2 + ((y - 20) / semi_y) ** 2 <= 1) & (x <= 20 + cut_right)
    cover = inside.reshape(40, 8, 40, 8).mean(axis=(1, 3))[..., None]
    return np.rint((1 - cover) * SKIN + cover * np.asarray(GREEN)).astype(np.uint8)


def test_a_sticker_cut_across_its_long_axis_is_reported_lost_but_a_slanted_one_is_not():
    """A disc seen at a slant keeps its long axis: turned further it shows less area, but
    its image's long axis stays; an edge across the long axis shortens it (the centre of
    what shows is then off); nor does one seen smaller, farther away on the curved lip.
    Usual shape: a 7 × 4.2 px ellipse (a sticker at a slant)."""
    usual = np.diag([7.0 ** 2 / 4, 4.2 ** 2 / 4])[None]
    weights = st.colour_weights("green")
    centre = np.array([[20.0, 20.0]])

    def measured(image):
        est, area, _, moments, shared = st.refine_centres(image, centre, usual,
                                                          weights=weights, iterations=4)
        return est[0], area[0] / (np.pi * 7.0 * 4.2), moments, shared

    def cut_short(m, shared=None):
        return tr._cut_short(m[2], usual, m[3] if shared is None else shared,
                             np.array([m[1]]) < tr.CUT_AREA)[0]

    whole = measured(_ellipse_image(7.0, 4.2))
    assert abs(whole[1] - 1) < 0.05 and not cut_short(whole)
    slanted = measured(_ellipse_image(7.0, 2.5))  # turned further: 60 % of the area
    assert slanted[1] < 0.7 and np.linalg.norm(slanted[0] - 20) < 0.1
    assert not cut_short(slanted)
    # on a curved lip in perspective a whole sticker shows both axes ~13 % short (session
    # 18's independent generator): not cut
    curved = measured(_ellipse_image(6.1, 3.65))
    assert curved[1] < 0.8 and np.linalg.norm(curved[0] - 20) < 0.1
    assert not cut_short(curved)
    cut = measured(_ellipse_image(7.0, 4.2, cut_right=2.5))  # its right 30 % behind skin
    assert cut[0][0] < 19.0  # what shows is centred 1+ px off
    assert cut_short(cut)
    # shared with a neighbour: its moments are not its own alone, so no verdict
    assert not cut_short(cut, shared=np.array([3.0]))


def test_evaluate_counts_a_known_case():
    truth = np.zeros((5, 16, 2))
    truth[:, :, 0] = np.arange(16) * 10.0
    visible = np.ones((5, 16), dtype=bool)
    visible[4, 15] = False
    points = truth.copy()
    points[:, 0, 0] += 0.3  # outer_0: 0.3 px off in every frame
    points[2:4, [1, 2]] = truth[2:4, [2, 1]]  # outer_1 and outer_2 swapped for 2 frames
    points[1, 5] = np.nan  # a visible marker missed
    # inner_7 hidden in frame 4 but reported: a false detection
    result = evaluate(points, truth, visible)
    assert result["rmse_px"]["outer_0"] == pytest.approx(0.3)
    assert result["rmse_px"]["outer_1"] == pytest.approx(np.sqrt(2 * 100 / 5))
    assert result["identity_swaps"] == 2 and result["swapped_frames"] == 4
    assert result["detection_rate"] == pytest.approx(78 / 79)
    assert result["false_detections"] == 1 and result["hidden"] == 1
    assert result["misplaced"] == 4 and result["hidden_misplaced"] == 0


# ---------------------------------------------------------------------------- command line


def _write_video(path, frames, fps=30):
    with mp4_writer(path, fps=fps, width=frames.shape[2], height=frames.shape[1]) as w:
        for frame in frames:
            w.write(frame)
    return path


def _write_truth(path, truth, visible, fps=30):
    path.write_text(json.dumps({
        "format": "lipanim.truth", "version": 1, "fps": fps, "markers": list(MARKER_NAMES),
        "frames": [{"t": i / fps, "points2d": p.tolist(), "visible": v.tolist()}
                   for i, (p, v) in enumerate(zip(truth, visible, strict=True))],
    }))
    return path


def test_track_and_eval_commands(run, scene, tmp_path):
    truth, visible = scene
    n = 40
    video = _write_video(tmp_path / "v.mp4", render(truth[:n], visible[:n], noise=2.0))
    out = tmp_path / "tracks.json"
    result = run("track", video, "-o", out)
    assert result.exit_code == 0, result.stderr
    assert "40 frames" in result.stderr and "outer_6 10" in result.stderr
    data = json.loads(out.read_text())
    assert data["format"] == "lipanim.tracks" and data["version"] == 1
    assert data["fps"] == 30.0 and data["image_size"] == [640, 480]
    assert data["markers"] == list(MARKER_NAMES) and data["video"] == str(video)
    assert len(data["frames"]) == n and data["frames"][1]["t"] == pytest.approx(1 / 30)
    assert data["frames"][20]["points"][6] is None and data["frames"][20]["confidence"][6] == 0
    truth_path = _write_truth(tmp_path / "truth.json", truth[:n], visible[:n])
    result = run("eval", out, "--truth", truth_path, "--json")
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["identity_swaps"] == 0 and report["false_detections"] == 0
    assert report["detection_rate"] == 1.0 and report["rmse_px_all"] < 0.2
    text = run("eval", out, "--truth", truth_path).stdout
    assert "identity swaps 0" in text and "outer_0" in text


def test_track_says_when_it_compiles_its_kernels(scene, tmp_path):
    """The first `lipanim track` after an install compiles the kernels (6-13 s, no frame
    tracked yet): it says so; the next one finds them compiled and does not."""
    import os
    import subprocess
    import sys

    truth, visible = scene
    video = _write_video(tmp_path / "v.mp4", render(truth[:20], visible[:20], noise=2.0))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "kernels"))  # an empty cache
    said = []
    for _ in range(2):
        result = subprocess.run([sys.executable, "-m", "lipanim", "track", str(video), "-o",
                                 str(tmp_path / "t.json")], env=env, capture_output=True,
                                text=True, timeout=300)
        assert result.returncode == 0, result.stderr
        said.append("compiling the tracking kernels" in result.stderr)
    assert said == [True, False]


def _bad(run, tmp_path, video, *extra):
    out = tmp_path / "out.json"
    result = run("track", video, "-o", out, *extra)
    assert result.exit_code == 2 and not out.exists()
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    return result.stderr


def test_track_command_labels_a_late_first_view_and_says_what_it_lost(run, tmp_path):
    """Markers first all in view after track.start_frames: tracks for every frame, the early
    ones lost, a one-line warning on stderr, exit 0 (an error before)."""
    truth = np.repeat(mouth_motion(1, seed=1), 30, axis=0)
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[:20, [2, 9, 14]] = False
    video = _write_video(tmp_path / "late.mp4", render(truth, visible, noise=2.0))
    config = tmp_path / "start.yaml"
    config.write_text("track:\n  start_frames: 5\n")
    out = tmp_path / "tracks.json"
    result = run("track", video, "-o", out, "--config", config)
    assert result.exit_code == 0, result.stderr
    warning = [line for line in result.stderr.splitlines() if "reported lost" in line]
    assert len(warning) == 1 and "frames 0 to 15" in warning[0] and "frame 21" in warning[0]
    frames = json.loads(out.read_text())["frames"]
    assert len(frames) == 30
    assert all(p is None for f in frames[:16] for p in f["points"])
    assert all(p is not None for f in frames[21:] for p in f["points"])


def test_track_command_labels_a_video_that_never_shows_all_16(run, tmp_path):
    """No frame with all 16: `lipanim track` reads the video again and labels it from a
    frame with the outer 8 and the inner ones in view; warnings say so, exit 0."""
    truth = mouth_motion(40, seed=1)
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[:, [9, 11]] = False
    video = _write_video(tmp_path / "curled.mp4", render(truth, visible, noise=2.0))
    out = tmp_path / "tracks.json"
    result = run("track", video, "-o", out)
    assert result.exit_code == 0, result.stderr
    assert "no frame shows all 16 markers (at most 14); reading it again" in result.stderr
    assert "with inner_1, inner_3 not in view" in result.stderr
    frames = json.loads(out.read_text())["frames"]
    assert len(frames) == 40
    assert all(f["points"][9] is None and f["points"][11] is None for f in frames)
    error = [np.hypot(*(np.array(p) - t)) for f, tr_ in zip(frames, truth, strict=True)
             for p, t in zip(f["points"], tr_, strict=True) if p is not None]
    assert len(error) == 40 * 14 and np.sqrt(np.mean(np.square(error))) < 0.2


def test_track_rejects_bad_videos(run, scene, tmp_path):
    truth, visible = scene
    text = tmp_path / "notes.mp4"
    text.write_text("not a video")
    assert "not a readable video" in _bad(run, tmp_path, text)
    assert "no such file" in _bad(run, tmp_path, tmp_path / "missing.mp4")
    with mp4_writer(tmp_path / "empty.mp4", fps=30, width=64, height=48):
        pass
    assert "empty.mp4" in _bad(run, tmp_path, tmp_path / "empty.mp4")

    skin = _write_video(tmp_path / "skin.mp4", render(truth[:3], np.zeros((3, 16), bool)))
    assert "found 0 green blobs in the first 3 frames; check track.marker_colour" in _bad(
        run, tmp_path, skin)
    few = visible[:3].copy()
    few[:, [2, 9, 14, 11, 13]] = False
    assert "found at most 11 green blobs" in _bad(
        run, tmp_path, _write_video(tmp_path / "few.mp4", render(truth[:3], few)))
    with pytest.raises(tr.TrackingError, match="at most 11 green blobs in the first 3 frames, "
                       "and no still frame with 12 to 15 apart that read as the 8 outer"):
        tr.track(render(truth[:3], few), config=TrackConfig(), fewest=12)
    once, speck = visible[:3].copy(), truth[:3].copy()
    once[[0, 2], 2] = False  # outer_2 fallen off; a green speck on the chin in frame 1 alone
    speck[1, 2] = truth[1, 6] + [0, 25]
    assert ("no frame in the first 3 frames shows 16 green blobs that read as the 16 markers "
            "with the mouth still (15 to 16 a frame: a sticker fallen off") in _bad(
        run, tmp_path, _write_video(tmp_path / "once.mp4", render(speck, once)))
    config = tmp_path / "blue.yaml"
    config.write_text("track:\n  marker_colour: blue\n")
    good = _write_video(tmp_path / "good.mp4", render(truth[:3], visible[:3]))
    assert "found 0 blue blobs" in _bad(run, tmp_path, good, "--config", config)


def test_a_video_read_again_is_labelled_from_views_missing_one_more_than_the_fullest(caplog):
    """The markers missing from the fullest views are those hidden throughout; a view with
    more missing has others hidden for a moment (an occluder over a lip's outer row)."""
    with caplog.at_level("WARNING", logger="lipanim"):
        assert [tr.fewest_instead(tr.TrackingError("x", most), "v.mp4")
                for most in (15, 14, 13, 12)] == [14, 13, 12, 12]
    assert "v.mp4: no frame shows all 16 markers (at most 15)" in caplog.text
    assert "from a still frame with 14 or more" in caplog.text
    for most in (0, 11, 16):
        with pytest.raises(tr.TrackingError):
            tr.fewest_instead(tr.TrackingError("x", most), "v.mp4")


def test_track_of_no_frames_is_an_error():
    with pytest.raises(tr.TrackingError, match="no frames"):
        tr.track(iter([]), config=TrackConfig())


def test_eval_rejects_bad_truth(run, tmp_path):
    tracks = tmp_path / "tracks.json"
    tracks.write_text(json.dumps({
        "format": "lipanim.tracks", "version": 1, "video": "v.mp4", "fps": 30.0,
        "image_size": [640, 480], "markers": list(MARKER_NAMES),
        "frames": [{"t": 0.0, "points": [[1.0, 2.0]] * 16, "confidence": [1.0] * 16}]}))
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"format": "lipanim.keys", "version": 1}))
    result = run("eval", tracks, "--truth", truth)
    assert result.exit_code == 2 and "expected 'lipanim.truth'" in result.stderr


def test_the_contour_depths_are_numpys_interpolation_to_the_bit():
    """:func:`_depths_inside` interpolates the line through a marker's two neighbours in
    Python's floats; it gives np.interp's values exactly, ties in x included."""
    def with_numpy(outer):
        depth = np.zeros(8)
        for j in (1, 2, 3, 5, 6, 7):
            ends = outer[sorted([j - 1, (j + 1) % 8], key=lambda i: outer[i, 0])]
            depth[j] = (1.0 if j < 4 else -1.0) * (outer[j, 1]
                                                   - np.interp(outer[j, 0], *ends.T))
        return depth
    rng = np.random.default_rng(0)
    for k in range(3000):
        outer = rng.normal(size=(8, 2)) * 50
        if k % 3 == 0:
            outer = np.round(outer / 10)  # ties in x
        if k % 7 == 0:
            outer[1, 0] = outer[0, 0] = outer[2, 0]
        assert np.array_equal(tr._depths_inside(outer), with_numpy(outer))


def test_the_compiled_assignment_pairs_as_scipys_does():
    """The tracker's compiled assignment (inside its compiled alignment) gives the pairs of
    scipy.optimize.linear_sum_assignment on gated distance costs, square and rectangular
    either way, ties included (its tie-breaking ported with it)."""
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(0)
    for trial in range(3000):
        p, n = rng.integers(1, 22, 2)
        points, centres = rng.uniform(0, 100, (p, 2)), rng.uniform(0, 100, (n, 2))
        if trial % 3 == 0:  # most near their own
            m = min(p, n)
            centres[:m] = points[:m] + rng.normal(0, 3, (m, 2))
        _, cost = tr._gated_distances(points, centres, rng.uniform(5, 60))
        if trial % 5 == 0:
            cost = np.round(cost / 50) * 50
        expected, got = linear_sum_assignment(cost), tr._assignment(cost)
        assert np.array_equal(expected[0], got[0]) and np.array_equal(expected[1], got[1])


def test_the_small_solver_solves_as_lapack_does():
    """The shape fit's compiled solver (a few unknowns) agrees with np.linalg.solve on
    well- and ill-conditioned ridge systems, to rounding."""
    rng = np.random.default_rng(1)
    for n in (1, 3, 6):
        for scale in (1.0, 1e-6):
            a = rng.normal(size=(n, n)) * np.geomspace(1, scale, n)
            system = a @ a.T + np.diag(np.r_[np.ones(n - 1), 0.0]) + 1e-9 * np.eye(n)
            b = rng.normal(size=n)
            expected = np.linalg.solve(system, b)
            np.testing.assert_allclose(tr.solve_small(system, b), expected,
                                       rtol=1e-6, atol=1e-9 * np.abs(expected).max())


def test_a_mouth_corner_turned_edge_on_is_labelled_from_its_slivers():
    """A head turned from the camera shows the far corner's two stickers edge-on, as
    slivers under 15 % of the others' size (session 18's generator: 11-12 px² against
    ~100): where no frame shows 16 otherwise, a still frame with exactly 16 blobs whose
    slivers label as mouth corners starts the tracking. A sliver elsewhere (a fragment of
    a sticker) does not."""
    points = mouth_motion(12, seed=3, speed=0.05)
    cfg = TrackConfig()

    def frames_with_slivers(markers):
        whole, bare = render(points, radius=6.0), render(points, np.zeros((12, 16), bool))
        small = render(points, radius=1.6)
        for i, m in itertools.product(range(len(points)), markers):
            x, y = np.rint(points[i, m]).astype(int)  # painted over, a sliver of it left
            whole[i, y - 8:y + 9, x - 8:x + 9] = bare[i, y - 8:y + 9, x - 8:x + 9]
            whole[i, y - 4:y + 5, x - 4:x + 5] = small[i, y - 4:y + 5, x - 4:x + 5]
        return list(whole)

    edge_on = frames_with_slivers([0, 8])
    blobs = st.detect_blobs(edge_on[0], cfg)
    assert len(blobs.areas) == 16 and blobs.areas.min() < 0.15 * np.median(blobs.areas)
    assert tr.clean_blobs(blobs) is None  # no frame shows 16 the usual way
    _, index, labelled, _ = tr._first_good(edge_on, cfg)
    assert index <= 2
    order = tr.label_markers(labelled.centres)
    assert np.abs(labelled.centres[order] - points[index]).max() < 1.0
    with pytest.raises(tr.TrackingError):
        tr._first_good(frames_with_slivers([2, 10]), cfg)  # not corners: fragments
