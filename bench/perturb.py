"""Tracking on the sample sessions with their decoded frames changed (`make perturb`).

What the synthetic sessions never vary, done to clean and hard after decoding: H.264 again
at a worse quality, exposure (gain, gamma), white balance, defocus, vignetting, scale,
camera shake, repeated and dropped frames, the view panned until the mouth is half out of
it, the camera rolled about its axis, and stickers painted over with the skin round them
in every frame (fallen off: such videos never show all 16, and are tracked again from the
markers in view, as `lipanim track` does). Where a change moves the image, the truth moves
with it (and a marker panned out of the view, or painted over, is hidden). Each row is
tracked and scored against that truth; the table goes to stdout and
``bench/out/perturb.md`` (~1.5 min on 2 cores).
"""

import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lipanim import track as tr  # noqa: E402
from lipanim import video  # noqa: E402
from lipanim.evaluate import evaluate  # noqa: E402
from lipanim.markers import MARKER_NAMES  # noqa: E402
from lipanim.session import load_truth  # noqa: E402

SESSIONS = ROOT / "data" / "sample_sessions"
OUT = ROOT / "bench" / "out"
CHANGES = ["none", "crf:30", "crf:36", "gain:0.5", "gain:1.4", "gamma:0.6", "gamma:1.6",
           "warm:0.2", "cool:0.2", "defocus:1", "defocus:2", "vignette:0.6", "scale:0.5",
           "scale:2", "shake:3", "shake:8", "twice:10", "drop:7", "drop:2", "pan:200", "pan:300",
           "pan:350", "roll:20", "roll:30", "roll:-30", "roll:40", "paint:8+12", "paint:9+10",
           "paint:13+14", "paint:0", "paint:2", "paint:5"]
DESCRIBED = {
    "crf": "H.264 again at crf {}", "gain": "gain {} (clipped)", "gamma": "gamma {}",
    "warm": "red up, blue down by {}", "cool": "blue up, red down by {}",
    "defocus": "defocus, Gaussian σ {} px", "vignette": "vignetting, {} darker at the corners",
    "scale": "scaled by {}", "shake": "camera shake: a random walk of σ {} px a frame",
    "twice": "every {}th frame twice", "drop": "every {}th frame dropped",
    "pan": "the view panned {} px left and back over 3 s",
    "roll": "the camera rolled {}° about its axis",
    "paint": "stickers {} painted over",
}


def _affine(frames, points, matrix, size, border=cv2.BORDER_REFLECT):
    """``frames`` warped by the 2×3 ``matrix`` into ``size`` (w, h); ``points`` (T, 16, 2)
    moved with them (a (T, 2, 3) stack: one matrix per frame)."""
    m = np.broadcast_to(matrix, (len(frames), 2, 3))
    out = [cv2.warpAffine(f, mi, size, flags=cv2.INTER_LINEAR, borderMode=border,
                          borderValue=(32, 32, 36)) for f, mi in zip(frames, m, strict=True)]
    moved = np.einsum("tij,tkj->tki", m[:, :, :2], points) + m[:, None, :, 2]
    return out, moved


def _reencoded(frames, crf: int, fps: float):
    """``frames`` through H.264 at ``crf`` (:func:`lipanim.video.mp4_writer`) and back."""
    h, w = frames[0].shape[:2]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "again.mp4"
        with video.mp4_writer(path, fps=fps, width=w, height=h, crf=crf) as writer:
            for frame in frames:
                writer.write(frame)
        return list(video.read_frames(path))


def changed(change: str, frames: list, points: np.ndarray, visible: np.ndarray, fps: float):
    """(frames, truth points (T, 16, 2) px, visible (T, 16)) after ``change`` ("kind:value")."""
    kind, _, arg = change.partition(":")
    a = float(arg) if arg and kind != "paint" else 0.0
    h, w = frames[0].shape[:2]
    rng = np.random.default_rng(1)
    if kind == "none":
        return frames, points, visible
    if kind == "crf":
        return _reencoded(frames, int(a), fps), points, visible
    if kind in ("gain", "gamma", "warm", "cool"):
        if kind == "gain":
            lut = np.clip(np.arange(256) * a, 0, 255)
            lut = np.stack([lut] * 3)
        elif kind == "gamma":
            lut = np.stack([255 * (np.arange(256) / 255) ** a] * 3)
        else:
            sign = 1 if kind == "warm" else -1
            lut = np.clip(np.outer([1 + sign * a, 1.0, 1 - sign * a], np.arange(256)), 0, 255)
        lut = lut.astype(np.uint8)
        return [np.stack([lut[c][f[..., c]] for c in range(3)], axis=-1) for f in frames], \
            points, visible
    if kind == "defocus":
        return [cv2.GaussianBlur(f, (0, 0), a) for f in frames], points, visible
    if kind == "vignette":
        yy, xx = np.mgrid[:h, :w]
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        gain = (1 - a * r2)[..., None]
        return [np.clip(f * gain, 0, 255).astype(np.uint8) for f in frames], points, visible
    if kind == "scale":
        size = (int(round(w * a / 2)) * 2, int(round(h * a / 2)) * 2)
        how = cv2.INTER_AREA if a < 1 else cv2.INTER_LINEAR
        return [cv2.resize(f, size, interpolation=how) for f in frames], \
            points * a + (0.5 * a - 0.5), visible
    if kind == "shake":
        offsets = np.cumsum(rng.normal(0, a, (len(frames), 2)), axis=0)
        offsets -= offsets.mean(axis=0)
        m = np.zeros((len(frames), 2, 3))
        m[:, 0, 0] = m[:, 1, 1] = 1.0
        m[:, :, 2] = offsets
        out, moved = _affine(frames, points, m, (w, h))
        return out, moved, visible
    if kind in ("twice", "drop"):
        k = int(a)
        keep = ([i for i in range(len(frames)) for _ in range(2 if i % k == 0 else 1)]
                if kind == "twice" else [i for i in range(len(frames)) if i % k != k - 1])
        return [frames[i] for i in keep], points[keep], visible[keep]
    if kind == "pan":
        shift = a * 0.5 * (1 - np.cos(2 * np.pi * np.arange(len(frames)) / (3 * fps)))
        m = np.zeros((len(frames), 2, 3))
        m[:, 0, 0] = m[:, 1, 1] = 1.0
        m[:, 0, 2] = -shift
        out, moved = _affine(frames, points, m, (w, h), border=cv2.BORDER_CONSTANT)
        return out, moved, visible & (moved[..., 0] > 3)
    if kind == "roll":
        m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), a, 1.0)
        out, moved = _affine(frames, points, m, (w, h))
        return out, moved, visible
    if kind == "paint":
        return _painted(frames, points, [int(j) for j in arg.split("+")]), points, \
            visible & ~np.isin(np.arange(16), [int(j) for j in arg.split("+")])
    raise ValueError(f"unknown change {change!r}")


def _painted(frames, points, markers):
    """``frames`` with the stickers of ``markers`` covered, in each frame, by the median
    colour of the ring round them: a disc of a sticker's reach (0.55 of the first frame's
    median nearest-marker distance, + 2 px), less the pixels nearer another marker (a
    neighbour's sticker that touches stays)."""
    first = points[0]
    gaps = np.linalg.norm(first[:, None] - first[None], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    radius = int(np.ceil(0.55 * np.median(gaps.min(axis=1)))) + 2
    h, w = frames[0].shape[:2]
    yy, xx = np.mgrid[:h, :w]
    out = []
    for frame, where in zip(frames, points, strict=True):
        frame = frame.copy()
        for j in markers:
            x0, y0 = np.maximum(np.floor(where[j]).astype(int) - radius - 4, 0)
            box = np.s_[y0:y0 + 2 * radius + 9, x0:x0 + 2 * radius + 9]
            d2 = ((xx[box][..., None] - where[:, 0]) ** 2 + (yy[box][..., None] - where[:, 1]) ** 2)
            mine = d2[..., j]
            nearest = d2.argmin(axis=-1) == j
            disc = (mine <= radius ** 2) & nearest
            ring = (mine > radius ** 2) & (mine <= (radius + 3) ** 2) & nearest
            patch = frame[box]
            if ring.any():
                patch[disc] = np.median(patch[ring], axis=0).astype(np.uint8)
        out.append(frame)
    return out


def describe(change: str) -> str:
    kind, _, arg = change.partition(":")
    if change == "drop:2":
        return "every other frame dropped (15 fps)"
    if kind == "paint":
        names = ", ".join(MARKER_NAMES[int(j)] for j in arg.split("+"))
        return DESCRIBED[kind].format(names)
    return "unchanged" if kind == "none" else DESCRIBED[kind].format(arg)


def main() -> list[str]:
    names = ["clean", "hard"]
    lines = ["Tracking on the sample sessions with their decoded frames changed (`make "
             "perturb`, bench/perturb.py): RMSE px on visible markers, detection rate, "
             "identity swaps.", "",
             "| change | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    cells = {change: [] for change in CHANGES}
    for name in names:
        folder = SESSIONS / name
        truth = load_truth(folder / "truth.json")
        frames = list(video.read_frames(folder / "video.mp4"))
        for change in CHANGES:
            fr, points, visible = changed(change, frames, truth.points2d, truth.visible,
                                          truth.fps)
            try:
                try:
                    found, _ = tr.track(fr)
                except tr.TrackingError as e:  # read again from fewer, as track_video does
                    found, _ = tr.track(fr, fewest=tr.fewest_instead(e, f"{name} {change}"))
            except tr.TrackingError as e:
                cells[change].append(f"error: {e}")
                continue
            r = evaluate(found, points, visible)
            cells[change].append(f"{r['rmse_px_all']:.3f}, {r['detection_rate']:.3f}, "
                                 f"{r['identity_swaps']}")
            print(f"{name} {change}: {cells[change][-1]}", file=sys.stderr)
    for change in CHANGES:
        lines.append(f"| {describe(change)} | " + " | ".join(cells[change]) + " |")
    return lines


if __name__ == "__main__":
    table = main()
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "perturb.md").write_text("\n".join(table) + "\n")
    print("\n".join(table))
