"""Errors against ground truth (SPEC §8): pure functions over arrays.

``times`` in s, positions in m; results in mm where named so.
"""

import numpy as np


def matched(times_a: np.ndarray, times_b: np.ndarray, *, tolerance: float = 1e-6):
    """Indices (ia, ib) of the samples of a and b at the same time (within ``tolerance`` s)."""
    times_a, times_b = np.asarray(times_a), np.asarray(times_b)
    j = np.clip(np.searchsorted(times_b, times_a), 1, max(len(times_b) - 1, 1))
    j = np.where(np.abs(times_b[j - 1] - times_a) <= np.abs(times_b[j] - times_a), j - 1, j)
    ok = np.abs(times_b[j] - times_a) <= tolerance
    return np.flatnonzero(ok), j[ok]


def point_error_mm(estimate: np.ndarray, truth: np.ndarray,
                   mask: np.ndarray | None = None) -> dict:
    """Mean, RMS and max distance (mm) between (…, 3) point sets, where ``mask`` and both
    are finite."""
    distance = np.linalg.norm(np.asarray(estimate) - np.asarray(truth), axis=-1) * 1000
    ok = np.isfinite(distance) if mask is None else np.isfinite(distance) & mask
    if not ok.any():
        return {"mean_mm": None, "rms_mm": None, "max_mm": None, "count": 0}
    d = distance[ok]
    return {"mean_mm": float(d.mean()), "rms_mm": float(np.sqrt((d ** 2).mean())),
            "max_mm": float(d.max()), "count": int(d.size)}
