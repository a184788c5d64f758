"""SPEC §3 properties of the homotopy, at random inputs."""

import numpy as np
import pytest

from lipanim import interp, synth


def random_keys(rng, count=6, markers=16, uneven=True):
    gaps = rng.uniform(0.05, 0.3, size=count - 1) if uneven else np.full(count - 1, 0.125)
    key_t = np.concatenate([[rng.uniform(-1, 1)], rng.uniform(-1, 1) + np.cumsum(gaps)])
    key_t[1:] = key_t[0] + np.cumsum(gaps)
    base = synth.default_rest()[:markers] if markers == 16 else rng.normal(size=(markers, 3))
    key_x = base + rng.normal(scale=0.004, size=(count, markers, 3))
    key_v = rng.normal(scale=0.1, size=(count, markers, 3))
    return key_t, key_x, key_v


def reference_point(key_t, key_x, key_v, t, n):
    """Independent scalar implementation of SPEC §3, one marker and one time at a time."""
    k = max(i for i in range(len(key_t) - 1) if key_t[i] <= t) if t < key_t[-1] else len(key_t) - 2
    delta = key_t[k + 1] - key_t[k]
    s = (t - key_t[k]) / delta
    r = (1 + n) * s**2 / ((1 + n) * s**2 + (1 - s) ** 2)
    h1, h2 = s**3 - 2 * s**2 + s, s**3 - s**2
    out = []
    for m in range(key_x.shape[1]):
        c1, c2 = key_x[k, m], key_x[k + 1, m]
        p1, p2 = key_v[k, m] * delta, key_v[k + 1, m] * delta
        out.append([(1 - r) * (c1[i] + h1 * p1[i]) + r * (c2[i] + h2 * p2[i]) for i in range(3)])
    return np.array(out)


@pytest.mark.parametrize("n", [-0.9, 0.0, 0.5, 3.0])
def test_blend_endpoints_midpoint_and_flat_ends(n):
    assert interp.blend(0.0, n) == 0.0
    assert interp.blend(1.0, n) == 1.0
    assert interp.blend(0.5, n) == pytest.approx((1 + n) / (2 + n), rel=1e-14)
    eps = 1e-6
    assert interp.blend(eps, n) / eps < 1e-4  # R'(0) = 0
    assert (1 - interp.blend(1 - eps, n)) / eps < 1e-4  # R'(1) = 0
    s = np.linspace(0, 1, 101)
    assert (np.diff(interp.blend(s, n)) >= 0).all()


def test_blend_limits_favour_one_key():
    s = np.linspace(0.05, 0.95, 19)
    assert interp.blend(s, -1 + 1e-9).max() < 1e-6  # n -> -1: stays at c1
    assert interp.blend(s, 1e9).min() > 1 - 1e-6  # large n: jumps to c2


def test_scaling_functions_are_hermite_tangent_bases():
    h1, h2 = interp.scaling(np.array([0.0, 1.0]))
    assert h1.tolist() == [0.0, 0.0] and h2.tolist() == [0.0, 0.0]
    eps = 1e-7
    d1 = (interp.scaling(eps)[0] - 0) / eps, (0 - interp.scaling(1 - eps)[0]) / eps
    d2 = (interp.scaling(eps)[1] - 0) / eps, (0 - interp.scaling(1 - eps)[1]) / eps
    assert d1 == pytest.approx((1, 0), abs=1e-6)
    assert d2 == pytest.approx((0, 1), abs=1e-6)


@pytest.mark.parametrize("mode", interp.MODES)
@pytest.mark.parametrize("seed", range(3))
def test_endpoints_and_end_derivatives(mode, seed):
    rng = np.random.default_rng(seed)
    key_t, key_x, key_v = random_keys(rng)
    n = rng.uniform(-0.5, 2)
    at_keys = interp.interpolate(key_t, key_x, key_v, key_t, n=n, mode=mode)
    np.testing.assert_allclose(at_keys, key_x, atol=1e-12)
    h = 1e-5
    steps = np.array([0.0, h, 2 * h])
    for k in range(len(key_t) - 1):  # second-order one-sided derivatives inside each segment
        a = interp.interpolate(key_t, key_x, key_v, key_t[k] + steps, n=n, mode=mode)
        b = interp.interpolate(key_t, key_x, key_v, key_t[k + 1] - steps, n=n, mode=mode)
        start = (-3 * a[0] + 4 * a[1] - a[2]) / (2 * h)
        end = (3 * b[0] - 4 * b[1] + b[2]) / (2 * h)
        np.testing.assert_allclose(start, key_v[k], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(end, key_v[k + 1], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("mode", interp.MODES)
def test_motion_is_c1_across_uneven_keys(mode):
    rng = np.random.default_rng(7)
    key_t, key_x, key_v = random_keys(rng, count=8, uneven=True)
    h = 1e-6
    for k in range(1, len(key_t) - 1):
        t = key_t[k] + np.array([-h, 0.0, h])
        x = interp.interpolate(key_t, key_x, key_v, t, n=0.7, mode=mode)
        before, after = (x[1] - x[0]) / h, (x[2] - x[1]) / h
        np.testing.assert_allclose(before, after, atol=5e-5)
        np.testing.assert_allclose(after, key_v[k], atol=5e-5)


@pytest.mark.parametrize("seed", range(4))
def test_paper_mode_equals_independent_cartesian_reference(seed):
    rng = np.random.default_rng(100 + seed)
    key_t, key_x, key_v = random_keys(rng, count=7)
    n = rng.uniform(-0.8, 4)
    t = np.sort(rng.uniform(key_t[0], key_t[-1], size=50))
    t = np.concatenate([[key_t[0]], t, key_t[1:3], [key_t[-1]]])
    got = interp.interpolate(key_t, key_x, key_v, t, n=n, mode="paper")
    want = np.stack([reference_point(key_t, key_x, key_v, ti, n) for ti in t])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_ring_mode_keeps_radius_for_pure_rotation_and_paper_mode_does_not():
    origin, axis = np.array([0.01, -0.02, 0.03]), np.array([0.0, 0.0, 1.0])
    frame = interp.MouthFrame(origin=origin, axis=axis)
    radius, omega = 0.02, 2.0  # m, rad/s
    key_t = np.arange(5) * 0.25
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)[None, :] + omega * key_t[:, None]
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=-1)
    key_x = origin + radius * ring
    tangent = np.stack([-np.sin(angles), np.cos(angles), np.zeros_like(angles)], axis=-1)
    key_v = radius * omega * tangent
    t = np.linspace(0, key_t[-1], 97)
    r_ring = np.linalg.norm(
        interp.interpolate(key_t, key_x, key_v, t, mode="ring", frame=frame) - origin, axis=-1)
    r_paper = np.linalg.norm(
        interp.interpolate(key_t, key_x, key_v, t, mode="paper", frame=frame) - origin, axis=-1)
    assert np.abs(r_ring - radius).max() < 1e-12
    assert np.abs(r_paper - radius).max() > 1e-5  # chords, not arcs


def test_ring_mode_takes_markers_crossing_the_axis_straight():
    """A marker whose path crosses the mouth axis (an inner middle marker as the lips meet)
    has no polar angle there: it is interpolated as in paper mode, the others on rings."""
    key_t = np.arange(0, 3.0, 1 / 8)
    key_x = synth.lip_motion(key_t, seed=0)
    frame = interp.fit_mouth_frame(key_x[0])
    d = key_x[:, 10] - frame.origin
    offset = d - np.outer(d @ frame.axis, frame.axis)
    key_x[:, 10] -= offset * np.linspace(1, 0, len(key_t))[:, None]  # onto the axis at the end
    key_v = interp.central_velocities(key_t, key_x)
    t = np.linspace(0, key_t[-1], 91)
    ring = interp.interpolate(key_t, key_x, key_v, t, mode="ring", frame=frame)
    paper = interp.interpolate(key_t, key_x, key_v, t, mode="paper", frame=frame)
    assert np.isfinite(ring).all()
    np.testing.assert_allclose(ring[:, 10], paper[:, 10], rtol=0, atol=1e-15)
    assert np.abs(ring[:, 0] - paper[:, 0]).max() > 1e-7  # the corner still sweeps an arc


def test_interpolation_of_smooth_motion_converges_with_true_velocities():
    """Error falls at least linearly with the key spacing.

    Not faster in general: the rational blend R does not reproduce uniform motion between keys
    (at s = 1/4, n = 0 it lags by 2.8 % of the segment's travel), so the order is about 1.5.
    """
    t = np.linspace(0, 2, 401)
    errors = []
    for rate in (8, 16, 32):
        key_t = np.arange(0, 2 + 1e-9, 1 / rate)
        motion = lambda tt: synth.lip_motion(tt, duration=2.0, seed=3)  # noqa: E731
        key_x = motion(key_t)
        h = 1e-6
        key_v = (motion(key_t + h) - motion(key_t - h)) / (2 * h)
        est = interp.interpolate(key_t, key_x, key_v, t)
        errors.append(np.abs(est - motion(t)).max())
    assert errors[1] < errors[0] / 2 and errors[2] < errors[1] / 2


def test_fit_mouth_frame_recovers_centre_and_axis():
    rest = synth.default_rest()
    rotation = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    if np.linalg.det(rotation) < 0:
        rotation[:, 0] *= -1
    moved = rest @ rotation.T + np.array([0.1, 0.2, 0.3])
    frame = interp.fit_mouth_frame(moved)
    np.testing.assert_allclose(frame.origin, rotation @ rest[:8].mean(axis=0) + [0.1, 0.2, 0.3],
                               atol=1e-12)
    expected_axis = rotation @ interp.fit_mouth_frame(rest).axis
    assert abs(abs(frame.axis @ expected_axis) - 1) < 1e-9
    assert interp.fit_mouth_frame(rest).axis[2] > 0.9  # out of the face


def test_backward_and_central_velocities_on_polynomials():
    key_t = np.array([0.0, 0.1, 0.25, 0.3, 0.6])
    line = (2.0 + 3.0 * key_t)[:, None, None] * np.ones((1, 16, 3))
    np.testing.assert_allclose(interp.backward_velocities(key_t, line), 3.0)
    quad = (1 + 2 * key_t - 5 * key_t**2)[:, None, None] * np.ones((1, 16, 3))
    np.testing.assert_allclose(interp.central_velocities(key_t, quad)[..., 0, 0],
                               2 - 10 * key_t, atol=1e-12)  # exact for parabolas, ends included


def test_dense_velocities_are_exact_for_quadratics_and_skip_lost_samples():
    frame_t = np.arange(0, 2, 1 / 30)
    key_t = frame_t[::4]
    x = (0.01 + 0.2 * frame_t - 0.3 * frame_t**2)[:, None, None] * np.ones((1, 16, 3))
    x[5:9, 3] = np.nan  # a marker lost for 4 frames
    v = interp.dense_velocities(frame_t, x, key_t, half_window=0.1, order=2)
    finite = np.isfinite(v)
    assert finite[:, :3].all() and finite[:, 4:].all()
    np.testing.assert_allclose(v[finite].reshape(-1), np.broadcast_to(
        (0.2 - 0.6 * key_t)[:, None, None], v.shape)[finite], atol=1e-10)


def test_dense_falls_back_to_central_where_samples_are_missing():
    frame_t = np.arange(0, 1, 1 / 30)
    x = np.random.default_rng(0).normal(size=(len(frame_t), 16, 3))
    x[:, 5] = np.nan
    key_t, key_x = frame_t[::4], x[::4].copy()
    key_x[:, 5] = np.arange(len(key_t))[:, None] * 0.01
    v = interp.key_velocities("dense", key_t, key_x, dense_t=frame_t, dense_x=x)
    np.testing.assert_allclose(v[:, 5], interp.central_velocities(key_t, key_x)[:, 5])


def test_output_times_follow_the_contract():
    t = interp.output_times(0.5, 2.5, 30)
    assert len(t) == 61 and t[0] == 0.5 and t[-1] == pytest.approx(2.5, abs=1e-12)
    assert len(interp.output_times(0.0, 1.0 - 1e-10, 10)) == 11  # 1e-9 s tolerance
    assert len(interp.output_times(0.0, 1.0 - 1e-6, 10)) == 10


def test_uniform_motion_lag_matches_the_formula():
    """c(1/4) for uniform motion, n = 0: (1 − R)h1 + R(1 + h2) = 0.221875 of the travel."""
    key_t = np.array([0.0, 1.0])
    key_x = np.zeros((2, 16, 3))
    key_x[1] = 1.0
    key_v = np.ones((2, 16, 3))
    x = interp.interpolate(key_t, key_x, key_v, [0.25], mode="paper")
    np.testing.assert_allclose(x, 0.221875, rtol=1e-14)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda t, x, v: (t[:1], x[:1], v[:1]), "at least 2 keys"),
        (lambda t, x, v: (t[::-1].copy(), x, v), "strictly increase"),
        (lambda t, x, v: (t, x[:, :, :2], v), "(K, M, 3)"),
        (lambda t, x, v: (t, x, v[:-1]), "must match"),
        (lambda t, x, v: (t, np.where(x > 0, np.nan, x), v), "NaN"),
    ],
)
def test_interpolate_rejects_bad_keys(change, message):
    key_t, key_x, key_v = random_keys(np.random.default_rng(0))
    key_t, key_x, key_v = change(key_t, key_x, key_v)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        interp.interpolate(key_t, key_x, key_v, key_t[:1])


def test_interpolate_rejects_bad_n_and_times_outside_the_keys():
    key_t, key_x, key_v = random_keys(np.random.default_rng(0))
    with pytest.raises(ValueError, match="> -1"):
        interp.interpolate(key_t, key_x, key_v, key_t, n=-1.0)
    with pytest.raises(ValueError, match="leave the keys"):
        interp.interpolate(key_t, key_x, key_v, [key_t[-1] + 0.01])
