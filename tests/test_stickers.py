"""Sticker images: colour weights and mask, blob statistics, the whole-frame search,
sub-pixel centres of image ellipses (touching, overlapping, lit unequally), the overlapping
pair's shape fit and its Jacobian, and the outline fit of stickers that do not show whole."""

import cv2
import numpy as np
import pytest

from lipanim import stickers as st
from lipanim import track as tr
from lipanim.config import TrackConfig

from .trackframes import ellipse_shape


def test_colour_weights_are_the_hue_minus_its_grey():
    np.testing.assert_allclose(st.colour_weights("green"), [-1 / 3, 2 / 3, -1 / 3], atol=1e-7)
    np.testing.assert_allclose(st.colour_weights("yellow"), [1 / 3, 1 / 3, -2 / 3], atol=1e-7)
    assert st._hue_ranges("red", 20.0) == [
        (0, 10), (170, 179)]



def test_select_is_the_kth_smallest_with_many_equal_values():
    rng = np.random.default_rng(3)
    for n in [1, 2, 3, 7, 136, 200]:
        for levels in (2, 5, 1000):  # skin's border: few distinct values, or all apart
            values = np.round(rng.random(n) * levels) / levels
            for k in {0, n // 2, n - 1, int(rng.integers(n))}:
                assert st._select(values.copy(), k) == np.sort(values)[k]
    assert st._select(np.full(50, 7.0), 25) == 7.0
    assert np.isnan(st._select(np.full(9, np.nan), 4))  # returns, as Hoare's did

def _ellipses(centres, shapes, size=(60, 80), samples=8, colours=None, over=None):
    """(H, W, 3) uint8: ellipses (second moments ``shapes`` (N, 2, 2) px² about ``centres``
    (N, 2) px; RGB ``colours``, all sticker green by default) on flat skin, anti-aliased by
    supersampling; later ones in front, and ``over`` them a (region(x, y), RGB) pair."""
    h, w = size
    sub = (np.arange(samples) + 0.5) / samples - 0.5
    ys, xs = np.mgrid[0:h * samples, 0:w * samples]
    px, py = xs // samples + sub[xs % samples], ys // samples + sub[ys % samples]
    image = np.zeros((h * samples, w * samples, 3))
    image[:] = (222.0, 171.0, 143.0)  # skin
    colours = [(40.0, 200.0, 70.0)] * len(centres) if colours is None else colours
    for c, s, colour in zip(centres, shapes, colours, strict=True):
        q = np.linalg.inv(4.0 * np.asarray(s))
        dx, dy = px - c[0], py - c[1]
        image[q[0, 0] * dx * dx + 2 * q[0, 1] * dx * dy + q[1, 1] * dy * dy <= 1.0] = colour
    if over is not None:
        region, colour = over
        image[region(px, py)] = colour
    return np.rint(image.reshape(h, samples, w, samples, 3).mean(axis=(1, 3))).astype(np.uint8)


@pytest.mark.parametrize("case", ["elongated", "touching unequal", "overlapping equal"])
def test_refined_centres_of_ellipses_that_touch_or_overlap(case):
    """Stickers seen at a slant are ellipses; at the mouth corners and closed lips they touch
    or overlap. Known shapes give their centres to a few hundredths of a pixel."""
    flat, round_ = ellipse_shape(12, 4, 0.3), ellipse_shape(7, 7, 0)
    centres, shapes = {
        "elongated": ([[40.3, 30.6]], [ellipse_shape(14, 4, 0.5)]),
        "touching unequal": ([[40.2, 20.4], [40.6, 31.7]], [round_, flat]),
        "overlapping equal": ([[30.3, 30.2], [44.1, 31.5]], [flat, flat]),
    }[case]
    centres, shapes = np.array(centres), np.array(shapes)
    image = _ellipses(centres, shapes)
    start = centres + np.array([1.2, -0.9])
    found, area, _, moments, cut = st.refine_centres(image, start, shapes,
                                                     weights=st.colour_weights("green"))
    assert np.abs(found - centres).max() < 0.06, found - centres
    assert np.allclose(area, np.pi * 4 * np.sqrt(np.linalg.det(shapes)), rtol=0.06)
    if case == "elongated":  # a sticker seen whole shows its shape
        assert cut[0] == 0 and np.allclose(moments[0], shapes[0], rtol=0.08, atol=0.3)
    # round stickers of the area-equal radius instead are off by much more
    discs = st.circle_shapes(np.sqrt(4 * np.sqrt(np.linalg.det(shapes))))
    off, *_ = st.refine_centres(image, start, discs, weights=st.colour_weights("green"))
    assert np.abs(off - centres).max() > 0.1


def test_a_brighter_sticker_in_front_does_not_pull_the_one_behind():
    """The corner pair: the inner sticker overlaps the outer one and is lit brighter. Where
    they overlap, the one behind counts at most its own contrast (``caps``): 1.9 px off
    without, 0.05 px with."""
    centres = np.array([[30.3, 30.2], [39.6, 31.5]])
    shapes = np.array([ellipse_shape(12, 4, 0.2), ellipse_shape(4, 9, 0.1)])
    weights = st.colour_weights("green")
    behind = _ellipses(centres[:1], shapes[:1])
    contrast = st.refine_centres(behind, centres[:1], shapes[:1], weights=weights)[2][0]
    image = _ellipses(centres, shapes, colours=[(40, 200, 70), (30, 255, 60)])
    start = centres + 0.5
    pulled = st.refine_centres(image, start, shapes, weights=weights)[0]
    capped = st.refine_centres(image, start, shapes, weights=weights,
                               caps=np.array([contrast, np.inf]))[0]
    assert np.abs(pulled[0] - centres[0]).max() > 1.0
    assert np.abs(capped - centres).max() < 0.08


def test_the_shapes_of_two_overlapping_stickers_are_fitted_from_their_outline():
    """A corner pair always overlaps: its shapes come from the union's outline, which then
    gives the centres to a fifth of a pixel where round shapes miss by two."""
    truth = np.array([ellipse_shape(13, 5, 0.6), ellipse_shape(5, 9, 0.1)])
    centres = np.array([[30.4, 30.7], [41.2, 33.1]])
    image = _ellipses(centres, truth)
    discs = st.circle_shapes(np.full(2, 8.0))
    start = centres + np.array([[0.8, -0.6], [-0.7, 0.5]])
    found, shapes, residual = st.fit_overlapping_pair(image, start, discs,
                                                      weights=st.colour_weights("green"))
    assert residual < 0.05
    assert np.abs(found - centres).max() < 0.2
    np.testing.assert_allclose(shapes, truth, atol=0.06 * np.abs(truth).max())
    weights = st.colour_weights("green")
    fitted, *_ = st.refine_centres(image, start, shapes, weights=weights)
    rounded, *_ = st.refine_centres(image, start, discs, weights=weights)
    assert np.abs(fitted - centres).max() < 0.2 < 1.0 < np.abs(rounded - centres).max()
    # nothing to fit (no sticker there, off the image): the start back, an infinite residual
    for where in (start + 100.0, start - 100.0, start + [0.0, 200.0]):
        back, same, residual = st.fit_overlapping_pair(image, where, discs, weights=weights)
        assert residual == np.inf and np.array_equal(back, where) and np.array_equal(same, discs)


@pytest.mark.parametrize("cfg", [TrackConfig(), TrackConfig(marker_colour="red", hue_tolerance=20),
                                 TrackConfig(marker_colour="blue", min_saturation=0.2,
                                             min_value=0.5)])
def test_colour_mask_is_opencvs_hsv_range_on_every_colour(cfg):
    """The compiled mask is bit-exact with cv2.cvtColor(RGB2HSV) + cv2.inRange on all 2²⁴
    colours, and its strided ROI is the strided mask."""
    every = np.stack(np.meshgrid(*[np.arange(256)] * 3, indexing="ij"), -1).astype(np.uint8)
    every = every.reshape(4096, 4096, 3)
    hsv = cv2.cvtColor(every, cv2.COLOR_RGB2HSV)
    low = (int(round(cfg.min_saturation * 255)), int(round(cfg.min_value * 255)))
    expected = np.zeros(every.shape[:2], dtype=np.uint8)
    for lo, hi in st._hue_ranges(cfg.marker_colour, cfg.hue_tolerance):
        expected |= cv2.inRange(hsv, (lo, *low), (hi, 255, 255))
    mask = st.colour_mask(every, cfg)
    assert np.array_equal(mask, expected) and 0 < (mask > 0).mean() < 0.3
    roi = (37, 101, 1000, 2000)
    assert np.array_equal(st.colour_mask(every, cfg, roi=roi, stride=3),
                          expected[101:2000:3, 37:1000:3])


def test_blob_statistics_are_opencvs_connected_components():
    """Areas and centroids of the 8-connected components equal cv2's (any order) on random
    masks from sparse specks to one tangled blob, and on an empty one."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        shape = rng.integers(1, 60, size=2)
        mask = (rng.random(shape) < rng.uniform(0.05, 0.7)).astype(np.uint8) * 255
        _, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        areas, centres = st.blob_stats(mask)
        ours, theirs = np.lexsort(centres.T), np.lexsort(centroids[1:].T)
        assert np.array_equal(areas[ours], stats[1:, cv2.CC_STAT_AREA][theirs])
        np.testing.assert_allclose(centres[ours], centroids[1:][theirs], atol=1e-9)
    areas, centres = st.blob_stats(np.zeros((5, 7), dtype=np.uint8))
    assert areas.shape == (0,) and centres.shape == (0, 2)


def test_whole_frame_detection_is_the_full_resolution_one():
    """The coarse-then-fine search of the whole frame finds the same blobs, to the bit, as
    the full-resolution search: on stickers, on none, on stickers at the frame's edges, and
    on a blob whose 1 px tail reaches past the box the coarse pass found (searched again
    over the whole frame). Centroids offset by a box's corner are the box's own moved."""
    cfg = TrackConfig()
    skin = np.full((120, 160, 3), (222, 171, 143), dtype=np.uint8)
    ys, xs = np.mgrid[:120, :160]
    assert len(st.detect_blobs_whole(skin, cfg).areas) == 0
    edges, frame = skin.copy(), skin.copy()
    for image, discs in ((edges, ((0.4, 3.0, 3), (158.7, 118.2, 4))),
                         (frame, ((40.3, 50.6, 5), (71.8, 48.2, 4)))):
        for x, y, r in discs:
            image[(xs - x) ** 2 + (ys - y) ** 2 <= r * r] = (16, 224, 48)
    tailed = frame.copy()
    tailed[49, 72:150] = (16, 224, 48)  # an odd row, past the box about the discs
    for image, count in ((edges, 2), (frame, 2), (tailed, 2)):
        whole, full = st.detect_blobs_whole(image, cfg), st.detect_blobs(image, cfg)
        assert np.array_equal(whole.centres, full.centres) and len(full.areas) == count
        assert np.array_equal(whole.areas, full.areas)
    assert st.detect_blobs(tailed, cfg).areas.max() > st.detect_blobs(frame, cfg).areas.max()
    mask = st.colour_mask(frame, cfg)
    areas, centres = st.blob_stats(mask[30:80, 20:100], 20, 30)
    own_areas, own_centres = st.blob_stats(mask[30:80, 20:100])
    assert np.array_equal(areas, own_areas)
    np.testing.assert_allclose(centres, own_centres + (20, 30), atol=1e-12)


def test_the_pair_fits_normal_equations_are_those_of_the_dense_forward_differences():
    """The normal equations summed only over pixels near the ellipses' edges are those of
    the forward differences of the union's coverage over every pixel and parameter (to
    rounding), and most pixels are left out."""
    centres = np.array([[30.4, 30.7], [41.2, 33.1]])
    shapes = np.array([ellipse_shape(13, 5, 0.6), ellipse_shape(5, 9, 0.1)])
    theta = np.concatenate([st._ellipse_parameters(c, s) for c, s in zip(centres, shapes,
                                                                          strict=True)])
    py, px = (a.ravel().astype(float) for a in np.mgrid[10:55, 10:65])
    observed = np.clip(np.random.default_rng(3).normal(0.3, 0.4, len(px)), 0, 1)
    own0, far0, own1, far1, model, error = st._union_model(px, py, observed, theta)
    own = own0, own1
    assert np.array_equal(model, np.maximum(own0, own1)) and 0 < own0.mean() < 0.5
    np.testing.assert_allclose(error, ((model - observed) ** 2).sum(), rtol=1e-12)
    steps = np.array([0.05 if p % 5 < 2 else abs(theta[p]) * 1e-3 + 1e-6 for p in range(10)])
    dense = np.zeros((10, len(px)))
    for p in range(10):
        moved = theta.copy()
        moved[p] += steps[p]
        other = own[1] if p < 5 else own[0]
        mine = st._union_model(px, py, observed, moved)[0 if p < 5 else 2]
        dense[p] = (np.maximum(mine, other) - model) / steps[p]
    observed = np.clip(model + np.random.default_rng(3).normal(0, 0.1, len(px)), 0, 1)
    normal, gradient = st._normal_equations(px, py, theta, steps, own0, own1, far0, far1,
                                            model, observed)
    np.testing.assert_allclose(normal, dense @ dense.T, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(gradient, dense @ (observed - model), rtol=1e-12, atol=1e-9)
    assert 0 < (dense != 0).any(axis=0).mean() < 0.1


# What hides part of a sticker of semi-axes 9 and 7 px at (40.3, 29.6), turned by 0.4 rad:
# the other lip over its lower quarter, the dark mouth opening as a wedge into it, teeth as a
# band across it, a white gloss highlight off its middle.
_HIDDEN = {
    "the other lip": (lambda x, y: y > 33.6, (170.0, 70.0, 80.0)),
    "the mouth opening": (lambda x, y: (x > 40.3) & (np.abs(y - 29.6) < 0.55 * (x - 40.3)),
                          (25.0, 12.0, 15.0)),
    "teeth": (lambda x, y: np.abs(y - 31.0) < 1.6, (235.0, 232.0, 220.0)),
    "a gloss highlight": (lambda x, y: (x - 36.3) ** 2 + (y - 27.0) ** 2 < 9.0,
                          (200.0, 245.0, 205.0)),
}


@pytest.mark.parametrize("hidden", list(_HIDDEN))
def test_the_outline_of_a_sticker_that_does_not_show_whole_gives_its_centre(hidden):
    """The centroid of what shows is off by ½ to 1½ px; the sticker shows lopsided, and the
    ellipse its edge fits is centred within 0.4 px of the whole sticker's, a third of the
    centroid's error or less (0.02-0.15 px but where the other lip cuts it: 0.34)."""
    centre, shape = np.array([[40.3, 29.6]]), np.array([ellipse_shape(9, 7, 0.4)])
    image = _ellipses(centre, shape, over=_HIDDEN[hidden])
    weights = st.colour_weights("green")
    # the tracker knows it by what shows of it: its moments
    *_, usual, _ = st.refine_centres(image, centre + 0.6, st.circle_shapes(np.array([9.0])),
                                     weights=weights)
    lopsided = np.zeros(1)
    found, *_ = st.refine_centres(image, centre + 0.6, usual, weights=weights,
                                  lopsided=lopsided)
    assert np.linalg.norm(found - centre) > 0.4
    assert lopsided[0] > tr.LOPSIDED
    outline, axes, rms, kept = st.fit_outlines(image, found, usual, weights=weights,
                                               which=np.ones(1, bool), present=np.ones(1, bool))
    error = np.linalg.norm(outline - centre)
    assert error < 0.4 and error < 0.3 * np.linalg.norm(found - centre), outline - centre
    np.testing.assert_allclose(axes[0], [9, 7], atol=0.4)
    assert tr._trusted_outlines(found, outline, axes, rms, kept, np.array([9.0]))[0]


def test_a_whole_sticker_is_symmetric_and_its_outline_is_its_centroid():
    centre, shape = np.array([[40.3, 29.6]]), np.array([ellipse_shape(9, 5, 0.4)])
    image = _ellipses(centre, shape)
    weights = st.colour_weights("green")
    lopsided = np.zeros(1)
    found, *_ = st.refine_centres(image, centre + 0.6, shape, weights=weights,
                                  lopsided=lopsided)
    assert lopsided[0] < 0.05
    outline, axes, rms, kept = st.fit_outlines(image, found, shape, weights=weights,
                                               which=np.ones(1, bool), present=np.ones(1, bool))
    assert np.linalg.norm(outline - centre) < 0.05 and np.linalg.norm(found - centre) < 0.05
    assert kept[0] == st.OUTLINE_RAYS
    assert not tr._trusted_outlines(found, outline, axes, rms, kept, np.array([9.0]))[0]


def test_no_outline_is_fitted_where_a_neighbours_sticker_touches():
    """The sticker in front hides the edge of the one behind: its outline would be a guess.
    Stickers apart are fitted."""
    shapes = np.array([ellipse_shape(9, 6, 0.0)] * 2)
    weights = st.colour_weights("green")
    for gap, fitted in ((11.5, False), (24.0, True)):
        centres = np.array([[40.0, 18.0], [41.0, 18.0 + gap]])
        image = _ellipses(centres, shapes)
        outline, *_ = st.fit_outlines(image, centres, shapes, weights=weights,
                                      which=np.array([True, False]), present=np.ones(2, bool))
        assert np.isfinite(outline[0]).all() == fitted and np.isnan(outline[1]).all()


def test_compiled_kernels_stay_inside_the_image():
    """numba does not check bounds: boxes and windows reaching past the image are clipped
    (a box off the image is empty, a sticker predicted off it is not moved)."""
    image = np.zeros((10, 12, 3), dtype=np.uint8)
    image[..., 1] = 200
    cfg = TrackConfig()
    assert st.colour_mask(image, cfg, roi=(-5, -5, 50, 50)).shape == (10, 12)
    assert st.colour_mask(image, cfg, roi=(20, 20, 30, 30)).shape == (0, 0)
    far = np.array([[500.0, -300.0], [-40.0, 900.0]])
    found, area, *_ = st.refine_centres(image, far, st.circle_shapes(np.full(2, 4.0)),
                                        weights=st.colour_weights("green"))
    assert np.array_equal(found, far) and (area == 0).all()
    near = np.array([[2.0, 3.0], [11.0, 9.0]])
    outline, *_ = st.fit_outlines(image, np.vstack([far, near]),
                                  st.circle_shapes(np.full(4, 4.0)),
                                  weights=st.colour_weights("green"), which=np.ones(4, bool),
                                  present=np.ones(4, bool))
    assert np.isnan(outline).all()
