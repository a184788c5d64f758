"""Homotopy interpolation of marker motion between keyframes (SPEC §3).

For one marker between keys k and k+1, with Δ = t_{k+1} − t_k and s = (t − t_k)/Δ:

    R(s)  = (1+n) s² / ((1+n) s² + (1−s)²)          blending, n > −1
    h1(s) = s³ − 2s² + s,   h2(s) = s³ − s²           scaling (Hermite tangent bases)
    c(s)  = (1 − R)(c1 + h1·p1) + R (c2 + h2·p2)       p = velocity · Δ

so c(0) = c1, c(1) = c2, c′(0) = p1, c′(1) = p2: the motion is C¹ across keys.

Arrays: ``key_t`` (K,) float64 s, strictly increasing; ``key_x`` (K, M, 3) float64 m;
``key_v`` (K, M, 3) float64 m/s; ``t`` (T,) float64 s; results (T, M, 3) float64 m.
M is 16 in every file, but nothing here depends on it.
"""

import math
from dataclasses import dataclass

import numpy as np

MODES = ("paper", "ring")
VELOCITY_SCHEMES = ("given", "backward", "central", "dense")
TIME_TOLERANCE = 1e-9  # s: output times may overshoot the last key by this much
_CHUNK = 16384  # output frames per vectorised block (bounds temporary memory)
RING_MIN_RADIUS = 1e-3  # m: ring mode needs markers this far off the mouth axis


@dataclass(frozen=True)
class MouthFrame:
    """The mouth's centre and axis in model space: ``origin`` (3,) m, ``axis`` (3,) unit."""

    origin: np.ndarray
    axis: np.ndarray


# --- the paper's functions ------------------------------------------------------------------


def blend(s: np.ndarray, n: float = 0.0) -> np.ndarray:
    """Blending function R_n(s) (SPEC §3, the paper's eq. 6 corrected). s in [0, 1]."""
    s = np.asarray(s, dtype=np.float64)
    a = (1.0 + n) * s * s
    return a / (a + (1.0 - s) ** 2)


def scaling(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scaling functions (h1, h2)(s) = (s³ − 2s² + s, s³ − s²): Hermite tangent bases."""
    s = np.asarray(s, dtype=np.float64)
    s2 = s * s
    return s2 * s - 2.0 * s2 + s, s2 * s - s2


def homotopy(s, c1, p1, c2, p2, *, n: float = 0.0) -> np.ndarray:
    """c(s) = (1 − R)(c1 + h1·p1) + R (c2 + h2·p2), per component.

    ``s`` (T,); ``c1, p1, c2, p2`` (T, ...) with ``p`` already multiplied by the segment length.
    """
    s = np.asarray(s, dtype=np.float64)
    R = blend(s, n)
    h1, h2 = scaling(s)
    shape = (-1,) + (1,) * (np.ndim(c1) - 1)
    R, h1, h2 = R.reshape(shape), h1.reshape(shape), h2.reshape(shape)
    return (1.0 - R) * (c1 + h1 * p1) + R * (c2 + h2 * p2)


# --- mouth frame ------------------------------------------------------------------------------


def fit_mouth_frame(rest: np.ndarray) -> MouthFrame:
    """Mouth centre and axis fitted to a rest contour ``rest`` (M, 3) m.

    Origin: centroid of the outer contour (the first 8 markers when M = 16, else all).
    Axis: normal of the least-squares plane through all markers (smallest singular vector),
    signed to point out of the face (+Z).
    """
    rest = np.asarray(rest, dtype=np.float64)
    origin = rest[:8].mean(axis=0) if len(rest) == 16 else rest.mean(axis=0)
    _, sv, vt = np.linalg.svd(rest - rest.mean(axis=0))
    axis = vt[-1] if sv[1] > 1e-9 * max(sv[0], 1e-300) else np.array([0.0, 0.0, 1.0])
    if axis[2] < 0:
        axis = -axis
    return MouthFrame(origin=origin, axis=axis / np.linalg.norm(axis))


def _perpendicular_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (e1, e2) with (e1, e2, axis) right-handed orthonormal; e1 near +X."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ axis) * axis
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


# --- velocities at keys -----------------------------------------------------------------------


def backward_velocities(key_t: np.ndarray, key_x: np.ndarray) -> np.ndarray:
    """The paper's scheme: v_k = (x_k − x_{k−1}) / (t_k − t_{k−1}); the first key takes v_1."""
    slopes = np.diff(key_x, axis=0) / np.diff(key_t)[:, None, None]
    return np.concatenate([slopes[:1], slopes], axis=0)


def central_velocities(key_t: np.ndarray, key_x: np.ndarray) -> np.ndarray:
    """Derivative of the parabola through each key and its neighbours (uneven spacing allowed).

    Interior keys: (h₊·s₋ + h₋·s₊)/(h₋ + h₊) from the one-sided slopes s₋, s₊ over gaps h₋, h₊;
    end keys: the same parabola's derivative at the end (second order). Two keys: the slope.
    """
    h = np.diff(key_t)[:, None, None]
    slopes = np.diff(key_x, axis=0) / h
    if len(key_t) == 2:
        return np.concatenate([slopes, slopes], axis=0)
    h0, h1 = h[:-1], h[1:]
    s0, s1 = slopes[:-1], slopes[1:]
    interior = (h1 * s0 + h0 * s1) / (h0 + h1)
    first = ((2 * h0[0] + h1[0]) * s0[0] - h0[0] * s1[0]) / (h0[0] + h1[0])
    last = ((2 * h1[-1] + h0[-1]) * s1[-1] - h1[-1] * s0[-1]) / (h0[-1] + h1[-1])
    return np.concatenate([first[None], interior, last[None]], axis=0)


def dense_velocities(
    frame_t: np.ndarray,
    frame_x: np.ndarray,
    key_t: np.ndarray,
    *,
    half_window: float = 0.1,
    order: int = 2,
) -> np.ndarray:
    """Velocities at ``key_t`` from dense samples by a local polynomial fit (Savitzky–Golay).

    ``frame_t`` (N,) s increasing; ``frame_x`` (N, M, 3) m, NaN where a marker was lost.
    For each key and marker, a degree-``order`` polynomial in (t − t_k) is fitted by least
    squares to the samples within ±``half_window`` s; its slope at t_k is the velocity.
    Returns (K, M, 3) m/s, NaN where fewer than ``order + 2`` samples were available.
    """
    frame_t = np.asarray(frame_t, dtype=np.float64)
    frame_x = np.asarray(frame_x, dtype=np.float64)
    key_t = np.asarray(key_t, dtype=np.float64)
    eps = 1e-9
    lo = np.searchsorted(frame_t, key_t - half_window - eps, side="left")
    hi = np.searchsorted(frame_t, key_t + half_window + eps, side="right")
    width = int(max((hi - lo).max(initial=0), 1))
    idx = lo[:, None] + np.arange(width)
    in_window = idx < hi[:, None]
    idx = np.minimum(idx, len(frame_t) - 1)
    dt = (frame_t[idx] - key_t[:, None]) / half_window  # (K, W), scaled for conditioning
    x = frame_x[idx]  # (K, W, M, 3)
    ok = in_window[:, :, None] & np.isfinite(x).all(axis=-1)  # (K, W, M)
    x = np.where(ok[..., None], x, 0.0)
    powers = dt[..., None] ** np.arange(order + 1)  # (K, W, P)
    w = ok.astype(np.float64)
    gram = np.einsum("kwp,kwm,kwq->kmpq", powers, w, powers)
    rhs = np.einsum("kwp,kwm,kwmd->kmpd", powers, w, x)
    enough = ok.sum(axis=1) >= order + 2  # (K, M)
    gram[~enough] = np.eye(order + 1)
    coef = np.linalg.solve(gram, rhs)  # (K, M, P, 3)
    v = coef[:, :, 1, :] / half_window
    v[~enough] = np.nan
    return v


def key_velocities(
    scheme: str,
    key_t: np.ndarray,
    key_x: np.ndarray,
    *,
    given: np.ndarray | None = None,
    dense_t: np.ndarray | None = None,
    dense_x: np.ndarray | None = None,
    half_window: float = 0.1,
    order: int = 2,
) -> np.ndarray:
    """Velocities (K, M, 3) m/s at the keys by ``scheme`` (one of VELOCITY_SCHEMES).

    ``dense`` falls back to ``central`` for a key and marker without enough dense samples.
    """
    if scheme == "given":
        if given is None:
            raise ValueError("velocity scheme 'given' needs velocities in the keys")
        return np.asarray(given, dtype=np.float64)
    if scheme == "backward":
        return backward_velocities(key_t, key_x)
    if scheme == "central":
        return central_velocities(key_t, key_x)
    if scheme == "dense":
        if dense_t is None or dense_x is None:
            raise ValueError("velocity scheme 'dense' needs the dense samples")
        v = dense_velocities(dense_t, dense_x, key_t, half_window=half_window, order=order)
        return np.where(np.isnan(v), central_velocities(key_t, key_x), v)
    raise ValueError(f"unknown velocity scheme {scheme!r} (known: {', '.join(VELOCITY_SCHEMES)})")


# --- interpolation ----------------------------------------------------------------------------


def output_times(t0: float, t_end: float, fps: float) -> np.ndarray:
    """t0 + i/fps for i = 0 … ⌊(t_end − t0)·fps⌋ (the last may pass t_end by ≤ 1e-9 s)."""
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    count = math.floor((t_end - t0 + TIME_TOLERANCE) * fps) + 1
    return t0 + np.arange(count, dtype=np.float64) / fps


def interpolate(
    key_t: np.ndarray,
    key_x: np.ndarray,
    key_v: np.ndarray,
    t: np.ndarray,
    *,
    n: float = 0.0,
    mode: str = "paper",
    frame: MouthFrame | None = None,
) -> np.ndarray:
    """Marker positions (T, M, 3) m at times ``t`` (T,) s by the homotopy of SPEC §3.

    ``mode`` "paper": in each marker's cylindrical frame at its key (the paper's eq. 8–12, in
    the additive form; equal to Cartesian). "ring": radius, angle about the mouth axis and
    height are interpolated, so points sweep arcs round the mouth; a marker that comes within
    :data:`RING_MIN_RADIUS` of the axis (where its angle is undefined) is interpolated as in
    "paper". ``frame`` defaults to ``fit_mouth_frame(key_x[0])``.
    """
    key_t = np.asarray(key_t, dtype=np.float64)
    key_x = np.asarray(key_x, dtype=np.float64)
    key_v = np.asarray(key_v, dtype=np.float64)
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    _check_keys(key_t, key_x, key_v)
    if not n > -1 or not math.isfinite(n):
        raise ValueError(f"blending parameter n must be a finite number > -1, got {n}")
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    if t.ndim != 1 or not np.isfinite(t).all():
        raise ValueError("output times must be a finite 1-D array")
    if t.size and (t.min() < key_t[0] - TIME_TOLERANCE or t.max() > key_t[-1] + TIME_TOLERANCE):
        raise ValueError(
            f"output times [{t.min()}, {t.max()}] s leave the keys' span "
            f"[{key_t[0]}, {key_t[-1]}] s"
        )
    if frame is None:
        frame = fit_mouth_frame(key_x[0])
    if mode == "paper":
        return _sweep(_paper_segments, key_t, key_x, key_v, frame, t, n)
    # polar angles are undefined on the axis: a marker that comes near it goes straight
    d = key_x - frame.origin
    near = (np.linalg.norm(d - (d @ frame.axis)[..., None] * frame.axis, axis=-1).min(axis=0)
            < RING_MIN_RADIUS)
    out = np.zeros((len(t),) + key_x.shape[1:])
    for segments, which in ((_ring_segments, ~near), (_paper_segments, near)):
        if which.any():
            out[:, which] = _sweep(segments, key_t, key_x[:, which], key_v[:, which], frame,
                                   t, n)
    return out


def _sweep(segment_data, key_t, key_x, key_v, frame, t, n) -> np.ndarray:
    """The homotopy at times ``t`` (T,) of the keys' segments in ``segment_data``'s
    coordinates (``_paper_segments`` or ``_ring_segments``): (T, M, 3) m."""
    data, to_world = segment_data(key_t, key_x, key_v, frame)
    out = np.zeros((len(t),) + key_x.shape[1:])
    for start in range(0, len(t), _CHUNK):
        tc = t[start : start + _CHUNK]
        seg = np.clip(np.searchsorted(key_t, tc, side="right") - 1, 0, len(key_t) - 2)
        s = np.clip((tc - key_t[seg]) / (key_t[seg + 1] - key_t[seg]), 0.0, 1.0)
        c1, p1, c2, p2 = (d[seg] for d in data)
        out[start : start + _CHUNK] = to_world(homotopy(s, c1, p1, c2, p2, n=n), seg)
    return out


def _check_keys(key_t, key_x, key_v) -> None:
    if key_t.ndim != 1 or len(key_t) < 2:
        raise ValueError(f"need at least 2 keys, got {key_t.shape}")
    if key_x.ndim != 3 or key_x.shape[0] != len(key_t) or key_x.shape[2] != 3:
        raise ValueError(f"key positions must be (K, M, 3) with K = {len(key_t)}: {key_x.shape}")
    if key_v.shape != key_x.shape:
        raise ValueError(f"key velocities {key_v.shape} must match positions {key_x.shape}")
    if not (np.isfinite(key_t).all() and np.isfinite(key_x).all() and np.isfinite(key_v).all()):
        raise ValueError("keys contain NaN or infinity")
    if not (np.diff(key_t) > 0).all():
        raise ValueError("key times must strictly increase")


def _paper_segments(key_t, key_x, key_v, frame: MouthFrame):
    """Per segment k and marker, the cylindrical frame (U_r, U_θ, U_z) at the key position A.

    Returns the segment data (c1, p1, c2, p2) in local coordinates, (K−1, M, 3) each, and a
    function mapping local results back to model space.
    """
    origin, axis = frame.origin, frame.axis
    d = key_x[:-1] - origin
    radial = d - (d @ axis)[..., None] * axis
    length = np.linalg.norm(radial, axis=-1, keepdims=True)
    e1, _ = _perpendicular_basis(axis)
    u_r = np.where(length > 1e-12, radial / np.maximum(length, 1e-300), e1)
    u_theta = np.cross(axis, u_r)
    u_z = np.broadcast_to(axis, u_r.shape)
    basis = np.stack([u_r, u_theta, u_z], axis=-2)  # (K-1, M, 3, 3), rows are unit vectors
    delta = np.diff(key_t)[:, None, None]

    def local(vectors):
        return np.einsum("kmij,kmj->kmi", basis, vectors)

    data = (
        local(key_x[:-1] - origin),
        local(key_v[:-1] * delta),
        local(key_x[1:] - origin),
        local(key_v[1:] * delta),
    )

    def to_world(values, seg):
        return origin + np.einsum("tmij,tmi->tmj", basis[seg], values)

    return data, to_world


def _ring_segments(key_t, key_x, key_v, frame: MouthFrame):
    """Keys in polar coordinates (ρ, φ, z) about the mouth axis, with their rates.

    ρ̇ = v·U_r, φ̇ = v·U_θ/ρ, ż = v·U_z; φ is unwrapped along the keys per marker.
    """
    origin, axis = frame.origin, frame.axis
    e1, e2 = _perpendicular_basis(axis)
    d = key_x - origin
    px, py, z = d @ e1, d @ e2, d @ axis
    rho = np.hypot(px, py)  # >= RING_MIN_RADIUS: interpolate() sends nearer markers to paper
    phi = np.unwrap(np.arctan2(py, px), axis=0)
    u_r = (px[..., None] * e1 + py[..., None] * e2) / rho[..., None]
    u_theta = np.cross(axis, u_r)
    polar = np.stack([rho, phi, z], axis=-1)
    rates = np.stack(
        [
            np.einsum("kmi,kmi->km", key_v, u_r),
            np.einsum("kmi,kmi->km", key_v, u_theta) / rho,
            key_v @ axis,
        ],
        axis=-1,
    )
    delta = np.diff(key_t)[:, None, None]
    data = (polar[:-1], rates[:-1] * delta, polar[1:], rates[1:] * delta)

    def to_world(values, seg):
        rho_t, phi_t, z_t = values[..., 0:1], values[..., 1:2], values[..., 2:3]
        return origin + rho_t * (np.cos(phi_t) * e1 + np.sin(phi_t) * e2) + z_t * axis

    return data, to_world
