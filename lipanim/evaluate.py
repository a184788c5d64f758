"""Tracking accuracy against ground truth (SPEC §8): `lipanim eval`.

Truth comes from a synthetic session's ``truth.json`` (``{"format": "lipanim.truth",
"version": 1, "fps", "markers", "frames": [{"t", "points2d" (16 × [x, y] px), "visible"
(16 bools), ...}]}``); only the 2D fields are read here. Points are (T, 16, 2) px in image space
(SPEC §2), NaN where a tracker lost a marker.
"""


import numpy as np

from lipanim.markers import MARKER_NAMES, N_MARKERS


def evaluate(points: np.ndarray, truth: np.ndarray, visible: np.ndarray, *,
             misplaced_px: float = 2.0) -> dict:
    """Accuracy of tracks ``points`` (T, 16, 2) px against ``truth`` (T, 16, 2) px.

    ``visible`` (T, 16) bool says where the truth marker can be seen. Returns a dict:
    ``rmse_px`` per marker and ``rmse_px_all`` (over visible, tracked points),
    ``max_error_px``, ``detection_rate`` (tracked among visible), ``false_detections``
    (tracked among hidden, count, and ``false_detection_rate``), ``misplaced`` (visible,
    tracked, but farther than ``misplaced_px`` from the truth), ``hidden_misplaced`` (the
    same among the false detections: a hidden marker reported somewhere else than where it
    is, rather than a half-hidden one found), ``identity_swaps`` (times a
    marker's point starts being nearer another visible marker's truth than its own) and
    ``swapped_frames`` (marker-frames in that state).
    """
    points = np.asarray(points, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    visible = np.asarray(visible, dtype=bool)
    tracked = np.isfinite(points).all(axis=-1)
    good = tracked & visible
    error = np.linalg.norm(points - truth, axis=-1)
    sq = np.where(good, error, 0.0) ** 2
    count = good.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_marker = np.sqrt(sq.sum(axis=0) / count)
    # nearest visible truth marker of each tracked point
    d = np.linalg.norm(points[:, :, None, :] - truth[:, None, :, :], axis=-1)  # (T, 16, 16)
    d = np.where(visible[:, None, :], d, np.inf)
    nearest = np.argmin(np.where(np.isnan(d), np.inf, d), axis=2)
    swapped = good & (nearest != np.arange(N_MARKERS)[None, :])
    onsets = swapped & ~np.vstack([np.zeros((1, N_MARKERS), dtype=bool), swapped[:-1]])
    hidden = ~visible
    return {
        "frames": int(len(points)),
        "rmse_px": {name: _num(v) for name, v in zip(MARKER_NAMES, per_marker, strict=True)},
        "rmse_px_all": _num(np.sqrt(sq.sum() / good.sum()) if good.any() else np.nan),
        "max_error_px": _num(error[good].max() if good.any() else np.nan),
        "detection_rate": _num(good.sum() / visible.sum() if visible.any() else np.nan),
        "visible": int(visible.sum()),
        "hidden": int(hidden.sum()),
        "false_detections": int((tracked & hidden).sum()),
        "false_detection_rate": _num((tracked & hidden).sum() / hidden.sum()
                                     if hidden.any() else 0.0),
        "misplaced": int((good & (error > misplaced_px)).sum()),
        "hidden_misplaced": int((tracked & hidden & (error > misplaced_px)).sum()),
        "identity_swaps": int(onsets.sum()),
        "swapped_frames": int(swapped.sum()),
    }


def _num(value) -> float | None:
    value = float(value)
    return round(value, 6) if np.isfinite(value) else None


def report_text(result: dict) -> str:
    """A few lines of text for ``lipanim eval``."""
    lines = [
        f"frames {result['frames']}: RMSE {_fmt(result['rmse_px_all'])} px, "
        f"max {_fmt(result['max_error_px'])} px",
        f"detection rate {_fmt(result['detection_rate'], 4)} of {result['visible']} visible; "
        f"false detections {result['false_detections']} of {result['hidden']} hidden "
        f"({result['hidden_misplaced']} over 2 px off); "
        f"misplaced {result['misplaced']}; identity swaps {result['identity_swaps']} "
        f"({result['swapped_frames']} marker-frames)",
        "RMSE per marker (px):",
    ]
    names = list(result["rmse_px"])
    for start in range(0, len(names), 8):
        lines.append("  " + "  ".join(
            f"{n} {_fmt(result['rmse_px'][n])}" for n in names[start:start + 8]))
    return "\n".join(lines) + "\n"


def _fmt(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"
