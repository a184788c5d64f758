"""Synthetic lip motion with ground truth (SPEC §8): muscle controls driven by mouth shapes.

Controls, named after the muscles of the paper's Fig. 7 (values about 0 … 1):
jaw_open, corner_pull (zygomaticus / risorius), rounding and protrusion (orbicularis oris),
upper_raise (levator labii), lower_depress (depressor labii), lip_press.
A timed sequence of mouth shapes (vowels a i u e o, closures m/b/p, smile, rest) at speaking
rate sets their targets (optionally with extreme shapes: a shout, a hard pucker, a wide grin,
lips pressed and rolled in; and fast speech); Cohen–Massaro dominance functions blend
neighbouring shapes (coarticulation), so controls are smooth, analytic functions of time.
Deterministic per seed.

Arrays: rest markers (16, 3) m in model space (SPEC §2); motion (T, 16, 3) m.
"""

import numpy as np

from lipanim.markers import CORNERS_ON_CONTOUR, INNER, LOWER_ON_CONTOUR, N_MARKERS, OUTER

CONTROLS = (
    "jaw_open", "corner_pull", "rounding", "protrusion", "upper_raise", "lower_depress",
    "lip_press",
)
# Control targets per mouth shape, in CONTROLS order.
SHAPES = {
    "rest":  (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # the model as it is
    "a":     (1.0, 0.1, 0.0, 0.0, 0.25, 0.35, 0.0),
    "i":     (0.3, 0.8, 0.0, 0.0, 0.15, 0.1, 0.0),
    "u":     (0.2, 0.0, 1.0, 0.8, 0.0, 0.0, 0.0),
    "e":     (0.55, 0.45, 0.0, 0.0, 0.1, 0.2, 0.0),
    "o":     (0.7, 0.0, 0.7, 0.45, 0.05, 0.1, 0.0),
    "m":     (0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 1.0),
    "smile": (0.1, 1.0, 0.0, 0.0, 0.3, 0.0, 0.0),
}
# Extreme shapes (the hard session): beyond the range of ordinary speech.
EXTREME_SHAPES = {
    "shout":  (1.7, 0.2, 0.0, 0.0, 0.5, 0.8, 0.0),
    "pucker": (0.15, 0.0, 1.5, 1.5, 0.0, 0.0, 0.0),
    "grin":   (0.3, 1.7, 0.0, 0.0, 0.7, 0.45, 0.0),
    "rollin": (0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 1.0),
}
SHAPES.update(EXTREME_SHAPES)
VOWELS = ("a", "i", "u", "e", "o")
# How strongly a shape holds its targets against its neighbours (closures must close).
DOMINANCE = {"m": 4.0, "rest": 0.7, "smile": 1.5, "shout": 2.0, "pucker": 2.0, "grin": 2.0,
             "rollin": 4.0}
EXTREME_SHARE = 0.3  # with extreme shapes: the fraction of vowels replaced by one
FAST_FACTOR = 1.8  # fast speech: the speaking rate times this


def default_rest() -> np.ndarray:
    """A plausible closed-mouth rest contour (16, 3) m centred on the origin, facing +Z.

    Outer contour 50 mm wide, 21 mm tall; inner 42 mm wide, lips 3 mm apart.
    """
    theta = np.pi - np.arange(8) * np.pi / 4  # 0 left corner, over the upper lip first
    c, s = np.cos(theta), np.sin(theta)
    bulge = 1.0 - np.abs(c)
    outer = np.stack([0.025 * c, np.where(s > 0, 0.011, 0.010) * s, 0.006 * bulge], axis=1)
    inner = np.stack([0.021 * c, 0.0015 * s, 0.002 + 0.003 * bulge], axis=1)
    return np.vstack([outer, inner])


def speech_script(duration: float, *, seed: int = 0, rate: float = 5.0, extreme: bool = False):
    """A random timed sequence of mouth shapes: (names list, centre times (S,), widths (S,)).

    Syllables (consonant closure or none, then a vowel) at ``rate`` syllables/s with jitter,
    pauses at rest and the odd smile. Starts and ends at rest. With ``extreme``, about
    ``EXTREME_SHARE`` of the vowels become extreme shapes, held a little longer (the script
    without ``extreme`` is unchanged: extra random draws come from a second generator).
    """
    if not (rate > 0 and np.isfinite(rate)):
        raise ValueError(f"rate must be > 0 syllables/s, got {rate}")
    rng = np.random.default_rng(seed)
    wild = np.random.default_rng([seed, 1])
    names, centres, widths = ["rest"], [0.0], [0.25]
    t = 0.3
    while t < duration - 0.4:
        syllable = 1.0 / rate * rng.uniform(0.7, 1.4)
        roll = rng.uniform()
        if roll < 0.08:
            names.append("rest")
            widths.append(0.2)
            centres.append(t + 0.15)
            t += 0.35
            continue
        if roll < 0.12:
            names.append("smile")
            widths.append(0.35)
            centres.append(t + 0.3)
            t += 0.6
            continue
        if rng.uniform() < 0.35:
            names.append("m")
            widths.append(0.35 * syllable)
            centres.append(t + 0.2 * syllable)
        names.append(VOWELS[rng.integers(len(VOWELS))])
        if extreme and wild.uniform() < EXTREME_SHARE:
            names[-1] = list(EXTREME_SHAPES)[wild.integers(len(EXTREME_SHAPES))]
            syllable *= 1.3
        widths.append(0.5 * syllable)
        centres.append(t + 0.65 * syllable)
        t += syllable
    names.append("rest")
    centres.append(duration)
    widths.append(0.25)
    return names, np.array(centres), np.array(widths)


def controls_at(t: np.ndarray, names, centres, widths) -> np.ndarray:
    """Control values (T, 7) at times ``t`` (T,) s: dominance-weighted blend of shape targets."""
    t = np.asarray(t, dtype=np.float64)
    targets = np.array([SHAPES[name] for name in names])  # (S, 7)
    strength = np.array([DOMINANCE.get(name, 1.0) for name in names])
    dominance = strength * np.exp(-(((t[:, None] - centres) / widths) ** 2))  # (T, S)
    dominance += 1e-12  # far from every shape: an even blend instead of 0/0
    return (dominance @ targets) / dominance.sum(axis=1, keepdims=True)


def shape_markers(rest: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Marker positions (T, 16, 3) m for control values (T, 7) on rest markers (16, 3) m.

    Displacements scale with the mouth's half-width; the jaw rotates the lower lip about a
    pivot behind and above the mouth, so it moves down and back on an arc.
    """
    rest = np.asarray(rest, dtype=np.float64)
    centre = rest[OUTER].mean(axis=0)
    half_width = 0.5 * np.ptp(rest[OUTER, 0])
    k = half_width / 0.025  # scale relative to a 50 mm mouth
    rel = rest - centre
    side = np.clip(rel[:, 0] / half_width, -1.0, 1.0)
    on_contour = np.arange(N_MARKERS) % 8
    upper = np.isin(on_contour, (1, 2, 3)).astype(float)
    lower = np.isin(on_contour, LOWER_ON_CONTOUR).astype(float)
    corner = np.isin(on_contour, CORNERS_ON_CONTOUR).astype(float)
    inner = np.zeros(N_MARKERS)
    inner[INNER] = 1.0
    c = {name: controls[:, i][:, None] for i, name in enumerate(CONTROLS)}

    x = np.broadcast_to(rel[:, 0], (len(controls), N_MARKERS)).copy()
    y = np.broadcast_to(rel[:, 1], x.shape).copy()
    z = np.broadcast_to(rel[:, 2], x.shape).copy()
    # rounding narrows the mouth and opens the inner contour into a small round hole
    x *= 1.0 - 0.35 * c["rounding"]
    y += 0.003 * k * c["rounding"] * inner * (upper - lower)
    # corner pull: corners out, up and back; the inner contour flattens
    pull = c["corner_pull"] * side**2
    x += 0.009 * k * pull * np.sign(side)
    y += 0.002 * k * pull
    z -= 0.004 * k * pull
    y -= 0.3 * c["corner_pull"] * inner * rel[:, 1]
    # protrusion: forward, most in the middle
    z += 0.007 * k * c["protrusion"] * (1.0 - 0.6 * side**2)
    # upper raise / lower depress
    y += k * c["upper_raise"] * (0.004 * upper + 0.001 * inner * upper + 0.001 * corner)
    y -= k * c["lower_depress"] * (0.004 * lower + 0.001 * inner * lower)
    # lip press: inner lips meet, outer lips roll back a little
    y -= c["lip_press"] * inner * y
    z -= 0.002 * k * c["lip_press"] * (1.0 - inner)
    # jaw: rotate about an effective pivot 15 mm above and 85 mm behind the mouth (the jaw
    # joint's turn and forward glide together), lower lip most: opening moves it down and
    # back, as the chin does (about 1 mm back for 3 mm down)
    weight = np.where(lower > 0, np.where(inner > 0, 1.0, 0.9), 0.0) + 0.45 * corner + 0.1 * upper
    angle = 0.2 * c["jaw_open"] * weight
    py, pz = 0.015 * k, -0.085 * k
    dy, dz = y - py, z - pz
    cos, sin = np.cos(angle), np.sin(angle)
    y, z = py + cos * dy - sin * dz, pz + sin * dy + cos * dz
    return centre + np.stack([x, y, z], axis=-1)


def lip_motion(
    times: np.ndarray,
    *,
    duration: float | None = None,
    rest: np.ndarray | None = None,
    seed: int = 0,
    rate: float = 5.0,
    extreme: bool = False,
    fast: bool = False,
) -> np.ndarray:
    """Speech-like marker motion (T, 16, 3) m at ``times`` (T,) s.

    ``rest`` (16, 3) m: the rest markers the motion starts from (e.g. a face model's
    ``rest_markers``; default :func:`default_rest`); displacements scale with its mouth width.
    ``rate`` syllables/s; ``fast`` multiplies it by ``FAST_FACTOR`` (more undershoot, higher
    speeds); ``extreme`` mixes in :data:`EXTREME_SHAPES`. The motion is a function of
    (``duration`` s, default the last time; ``seed``; ``rate``; the options) alone, so any set
    of times samples the same motion.
    """
    times = np.asarray(times, dtype=np.float64)
    rest = default_rest() if rest is None else rest
    duration = float(times.max(initial=0.0)) if duration is None else duration
    script = speech_script(duration, seed=seed, rate=rate * (FAST_FACTOR if fast else 1.0),
                           extreme=extreme)
    return shape_markers(rest, controls_at(times, *script))
