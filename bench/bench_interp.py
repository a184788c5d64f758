"""Interpolation benchmark: error of 7.5 keys/s against dense truth, and speed.

Error (SPEC §8): synthetic speech (lipanim.synth) sampled at 30 fps is the truth; every 4th
frame is kept as a key; the other frames are reconstructed by each method and compared.
"noisy" adds 0.2 mm Gaussian tracking noise to the frames the keys and dense velocities are
taken from (the truth stays clean). Speed: 16 markers × 10 min at 120 fps output.
"""

import json
from pathlib import Path

import numpy as np
from bench_deform import best
from scipy.interpolate import CubicSpline

from lipanim import interp, synth

FPS = 30.0
KEEP_EVERY = 4
SEEDS = range(5)
DURATION = 20.0
NOISE = 0.0002  # m


def _sessions(noise: float):
    for seed in SEEDS:
        t = np.arange(int(DURATION * FPS) + 1) / FPS
        truth = synth.lip_motion(t, seed=seed)
        rng = np.random.default_rng(1000 + seed)
        observed = truth + rng.normal(scale=noise, size=truth.shape) if noise else truth
        yield t, truth, observed


def _methods():
    def linear(kt, kx, t, dense_t, dense_x):
        seg = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
        w = ((t - kt[seg]) / (kt[seg + 1] - kt[seg]))[:, None, None]
        return (1 - w) * kx[seg] + w * kx[seg + 1]

    def spline(kt, kx, t, dense_t, dense_x):
        return CubicSpline(kt, kx, axis=0, bc_type="natural")(t)

    def homotopy(scheme, mode="paper", n=0.0):
        def run(kt, kx, t, dense_t, dense_x):
            v = interp.key_velocities(scheme, kt, kx, dense_t=dense_t, dense_x=dense_x)
            return interp.interpolate(kt, kx, v, t, mode=mode, n=n)
        return run

    yield "linear", linear
    yield "natural cubic spline", spline
    for mode in interp.MODES:
        for scheme in ("backward", "central", "dense"):
            yield f"homotopy {mode}, {scheme}", homotopy(scheme, mode)
    for n in (-0.5, 1.0):
        yield f"homotopy paper, dense, n = {n:g}", homotopy("dense", "paper", n)


REAL = Path(__file__).resolve().parent / "data" / "carphone_lips.json"


def real_motion():
    """(t (T,), points (T, 16, 3) m) of MediaPipe's lip landmarks on the carphone video,
    scaled so that the mean mouth width (outer corners) is 50 mm."""
    data = json.loads(REAL.read_text())
    width, height = data["image_size"]
    x = np.array(data["frames"], dtype=np.float64) * np.array([width, height, width])
    scale = 0.05 / np.linalg.norm(x[:, 4] - x[:, 0], axis=1).mean()
    return np.arange(len(x)) / data["fps"], x * scale


def real_table() -> list[str]:
    t, x = real_motion()
    keys = np.arange(0, len(t), KEEP_EVERY)
    between = np.setdiff1d(np.arange(keys[-1] + 1), keys)
    rows = ["| method | mean mm | max mm |", "|---|---|---|"]
    for name, method in _methods():
        if "n = " in name or "ring" in name:
            continue
        e = np.linalg.norm(method(t[keys], x[keys], t[between], t, x) - x[between], axis=-1)
        rows.append(f"| {name} | {e.mean() * 1000:.3f} | {e.max() * 1000:.2f} |")
    return rows


def error_table() -> list[str]:
    rows = ["| method | clean: mean mm | clean: max mm | noisy: mean mm | noisy: max mm |",
            "|---|---|---|---|---|"]
    data = {noise: list(_sessions(noise)) for noise in (0.0, NOISE)}
    for name, method in _methods():
        cells = []
        for noise in (0.0, NOISE):
            errors = []
            for t, truth, observed in data[noise]:
                keys = np.arange(0, len(t), KEEP_EVERY)
                between = np.setdiff1d(np.arange(keys[-1] + 1), keys)
                estimate = method(t[keys], observed[keys], t[between], t, observed)
                errors.append(np.linalg.norm(estimate - truth[between], axis=-1).ravel())
            e = np.concatenate(errors) * 1000
            cells += [f"{e.mean():.3f}", f"{e.max():.2f}"]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return rows


def speed_table() -> list[str]:
    key_t = np.arange(0, 600.0 + 1e-9, 1 / 8)
    t = interp.output_times(0.0, 600.0, 120.0)
    key_x = synth.lip_motion(key_t, seed=0)
    key_v = interp.central_velocities(key_t, key_x)

    def lerp():  # baseline: linear interpolation, the least any method must do
        seg = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, len(key_t) - 2)
        w = ((t - key_t[seg]) / (key_t[seg + 1] - key_t[seg]))[:, None, None]
        return (1 - w) * key_x[seg] + w * key_x[seg + 1]

    base = best(lerp)
    rows = [f"Output: {len(t)} frames × 16 markers (10 min at 120 fps) from {len(key_t)} keys.",
            "", "| step | seconds | × linear baseline |", "|---|---|---|",
            f"| linear interpolation (baseline) | {base:.3f} | 1.0 |"]
    for mode in interp.MODES:
        s = best(lambda mode=mode: interp.interpolate(key_t, key_x, key_v, t, mode=mode))
        rows.append(f"| homotopy, mode {mode} | {s:.3f} | {s / base:.1f} |")
    s = best(lambda: interp.central_velocities(key_t, key_x))
    rows.append(f"| central velocities | {s:.4f} | {s / base:.2f} |")
    return rows


def main() -> list[str]:
    lines = ["## Interpolation error (keys every 4th frame of 30 fps synthetic speech)", "",
             f"{len(SEEDS)} sessions × {DURATION:g} s; noisy = {NOISE * 1000:g} mm tracking noise.",
             ""]
    lines += error_table()
    lines += ["", "## Interpolation error on real lip motion", "",
              "MediaPipe Face Landmarker's 16 lip landmarks (SPEC's MediaPipe marker set) on",
              "the real carphone video (120 frames, 29.97 fps; bench/extract_real_lips.py),",
              "scaled to a 50 mm mouth; keys every 4th frame, error on the frames between.", ""]
    lines += real_table()
    lines += ["", "## Interpolation speed", ""]
    lines += speed_table()
    return lines


if __name__ == "__main__":
    print("\n".join(main()))
