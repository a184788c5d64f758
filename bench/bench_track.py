"""Tracking benchmark: lipanim's tracker against OpenCV's own trackers on the same videos.

Videos: synthetic discs (tests/trackframes.py: 16 anti-aliased green discs on textured skin,
640×480, sensor noise σ = 4, H.264 round trip, some hidden) and rendered helmet-camera
sessions (data/sample_sessions/{clean,noisy,hard}, else a 3 s ``lipanim synth`` made in
bench/out/); the baselines run on the discs and the first rendered session.
Decoding is timed apart; tracking times are for tracking alone on decoded frames, the best of
5 runs (the median beside it: on a shared machine the same code runs up to 1.5x slower at
times), one thread (the per-pixel kernels are numba-compiled, single-threaded).
The OpenCV baselines (KCF, CSRT; opencv-contrib) get 16 instances started from the *true*
first-frame boxes (they cannot find markers themselves) and report every frame (they do not
know when a marker is hidden).
"""

import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from lipanim import track as tr
from lipanim import video
from lipanim.config import TrackConfig
from lipanim.evaluate import evaluate
from lipanim.session import load_truth

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "bench"), str(ROOT)]
from made import generator_digest, is_current, mark_made  # noqa: E402

from tests.trackframes import mouth_motion, ping_pong, render  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"
BASELINE_FRAMES = 90
RUNS = 5  # tracking runs per video: the best and the median rate (the machine is shared)
MINUTE = 1800  # frames: a minute of 30 fps video, the sample sessions played ping-pong
MINUTE_RUNS = 2


def _discs_session():
    OUT.mkdir(exist_ok=True)
    count = 300
    truth = mouth_motion(count, seed=5, speed=1.5)
    visible = np.ones((count, 16), dtype=bool)
    for j in range(16):
        visible[20 + 17 * j:28 + 17 * j, j] = False
    path = OUT / "track_discs.mp4"
    frames = render(truth, visible, noise=4.0, seed=5)
    with video.mp4_writer(path, fps=30, width=640, height=480) as w:
        for frame in frames:
            w.write(frame)
    return "synthetic discs", path, truth, visible


def _made_here(name: str, *args) -> Path:
    """A session made by ``lipanim synth ARGS`` in bench/out/NAME (kept; made again when the
    arguments, a settings file among them, or the generator's code change)."""
    folder = OUT / name
    key = generator_digest(*(Path(a).read_bytes() if str(a).endswith(".yaml") else
                             str(a).encode() for a in args))
    if not is_current(folder, key):
        subprocess.run([str(Path(sys.executable).parent / "lipanim"), "synth", "-q",
                        "--out", str(folder), *map(str, args)], check=True)
        mark_made(folder, key)
    return folder


def _rendered_sessions():
    """The sample sessions there are (clean, noisy, hard), else a 3 s clean one made here;
    another face: MediaPipe's canonical mesh (468 vertices), its own camera distance and
    sticker size in pixels, sensor noise, another seed; the same face in fast speech with
    motion blur, flicker and noise; the clean session rendered again with lossless H.264
    (crf 0) and at crf 23 (x264's default, 225 kbit/s: the shipped clean session until session
    6). Made once in bench/out and kept."""
    found = []
    for name in ("clean", "noisy", "hard"):
        folder = ROOT / "data" / "sample_sessions" / name
        if (folder / "video.mp4").exists() and (folder / "truth.json").exists():
            found.append(folder)
    if not found:
        found.append(_made_here("track_session", "--duration", 3))
    mediapipe = ROOT / "data" / "models" / "mediapipe.ply"
    found.append(_made_here("track_mediapipe_face", "--model", mediapipe, "--duration", 10,
                            "--seed", 3, "--noise"))
    found.append(_made_here("track_mediapipe_fast", "--model", mediapipe, "--duration", 6,
                            "--seed", 21, "--fast", "--blur", "--flicker", "--noise"))
    clean = ROOT / "data" / "sample_sessions" / "clean" / "session.yaml"
    if clean.exists():  # the clean session with other H.264 losses: what the codec costs
        for crf, name in ((0, "clean_lossless"), (23, "clean_crf23")):
            settings = yaml.safe_load(clean.read_text())
            settings["synth"]["crf"] = crf
            OUT.mkdir(exist_ok=True)
            config = OUT / f"{name}.yaml"
            config.write_text(yaml.safe_dump(settings))
            found.append(_made_here(f"track_{name}", "--config", config))
    for folder in found:
        truth = load_truth(folder / "truth.json")
        yield (f"rendered session {folder.relative_to(ROOT)}", folder / "video.mp4",
               truth.points2d, truth.visible)


def _opencv(kind: str, frames_bgr, truth, radius: float):
    create = {"KCF": cv2.TrackerKCF_create, "CSRT": cv2.TrackerCSRT_create}[kind]
    size = int(round(2 * radius + 6))
    trackers = []
    for x, y in truth[0]:
        t = create()
        t.init(frames_bgr[0], (int(round(x - size / 2)), int(round(y - size / 2)), size, size))
        trackers.append(t)
    points = np.full((len(frames_bgr), 16, 2), np.nan)
    points[0] = truth[0]
    started = time.perf_counter()
    for i, frame in enumerate(frames_bgr[1:], start=1):
        for j, t in enumerate(trackers):
            ok, (bx, by, bw, bh) = t.update(frame)
            if ok:
                points[i, j] = (bx + bw / 2 - 0.5, by + bh / 2 - 0.5)
    return points, (len(frames_bgr) - 1) / (time.perf_counter() - started)


def _row(name, fps, points, truth, visible, ratio=None) -> str:
    """A table row: rate, then ``ratio`` (a column of its own, if given), then the errors."""
    r = evaluate(points, truth, visible)
    rate = f"{fps:,.0f}" if ratio is None else f"{fps:,.0f} | {ratio:.2f}"
    return (f"| {name} | {rate} | {r['rmse_px_all']:.3f} | {r['detection_rate']:.3f} | "
            f"{r['false_detections']} / {r['hidden']} | {r['misplaced']} | "
            f"{r['identity_swaps']} |")


def main() -> list[str]:
    lines = ["Tracking (`lipanim track`): frames/s of tracking alone (decoded frames in memory, "
             f"1 process, the best of {RUNS} runs), error against truth on visible markers; "
             "misplaced = tracked > 2 px from the truth; baselines over the first "
             f"{BASELINE_FRAMES} frames, started from the true positions.", ""]
    samples = []  # (name, frames, truth, visible, its rate) of the sample sessions
    for k, (name, path, truth, visible) in enumerate(
            [_discs_session(), *_rendered_sessions()]):
        started = time.perf_counter()
        frames = list(video.read_frames(path))
        decode = len(frames) / (time.perf_counter() - started)
        if k == 0:  # the compiled kernels load (or compile, once per install) on first use
            started = time.perf_counter()
            tr.track(frames[:30], config=TrackConfig())
            lines += [f"First call (loads the compiled kernels; compiles them once per "
                      f"install): {time.perf_counter() - started:.2f} s, not counted.", ""]
        truth, visible = truth[:len(frames)], visible[:len(frames)]
        rates = []
        for _ in range(RUNS):
            started = time.perf_counter()
            points, _ = tr.track(frames, config=TrackConfig())
            rates.append(len(frames) / (time.perf_counter() - started))
        fps, typical = max(rates), float(np.median(rates))
        if path.parent.parent == ROOT / "data" / "sample_sessions":
            samples.append((path.parent.name, frames, truth, visible, fps))
        h, w = frames[0].shape[:2]
        lines += [f"{name}: {len(frames)} frames {w}×{h}, decoding (PyAV) {decode:,.0f} "
                  f"frames/s; tracking best of {RUNS} runs {fps:,.0f} frames/s, median "
                  f"{typical:,.0f}", "",
                  "| tracker | frames/s | RMSE px | detection rate | false / hidden | "
                  "misplaced | identity swaps |", "|---|---|---|---|---|---|---|",
                  _row("lipanim", fps, points, truth, visible)]
        if k > 1:  # baselines on the synthetic discs and the first rendered session
            lines.append("")
            continue
        n = min(BASELINE_FRAMES, len(frames))
        bgr = [cv2.cvtColor(f, cv2.COLOR_RGB2BGR) for f in frames[:n]]
        ours_n = evaluate(points[:n], truth[:n], visible[:n])
        lines.append(f"| lipanim, first {n} frames | – | {ours_n['rmse_px_all']:.3f} | "
                     f"{ours_n['detection_rate']:.3f} | {ours_n['false_detections']} / "
                     f"{ours_n['hidden']} | {ours_n['misplaced']} | "
                     f"{ours_n['identity_swaps']} |")
        radius = 6.0 if "discs" in name else 8.0
        for kind in ("KCF", "CSRT"):
            base, base_fps = _opencv(kind, bgr, truth[:n], radius)
            lines.append(_row(f"OpenCV {kind} × 16, first {n} frames", base_fps, base,
                              truth[:n], visible[:n]))
        lines.append("")
    return lines + _minute_rows(samples)


def _minute_rows(samples) -> list[str]:
    """A minute of each sample session (played forward and backward to :data:`MINUTE`
    frames, its truth likewise: the frames are the same arrays, no copies): what a user's
    video is like, the first good frame's search done once."""
    if not samples:
        return []
    lines = [f"A minute of video: each sample session played forward and backward to {MINUTE} "
             f"frames (its truth likewise), tracked alone, the best of {MINUTE_RUNS} runs; "
             "× 10 s: against its 10 s rate above, in this process.", "",
             "| session | frames/s | × 10 s | RMSE px | detection rate | false / hidden | "
             "misplaced | identity swaps |", "|---|---|---|---|---|---|---|---|"]
    for name, frames, truth, visible, short in samples:
        index = ping_pong(len(frames), MINUTE)
        minute = [frames[i] for i in index]
        rates = []
        for _ in range(MINUTE_RUNS):
            started = time.perf_counter()
            points, _ = tr.track(minute, config=TrackConfig())
            rates.append(len(minute) / (time.perf_counter() - started))
        lines.append(_row(name, max(rates), points, truth[index], visible[index],
                          ratio=max(rates) / short))
    return lines + [""]


if __name__ == "__main__":
    print("\n".join(main()))
