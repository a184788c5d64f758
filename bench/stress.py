"""Tracking on 24 short synthetic sessions beyond the sample ones (`make stress`).

Each ``bench/stress/NAME.yaml`` overrides the default synth settings: stickers smaller and
larger, another sticker shade and hue, darker skin, dim light, the camera nearer, farther,
to the side and rolled about its axis, heavy noise, motion blur in fast speech, the
MediaPipe face with noise and blur, occlusion with extreme shapes; ``*_s2.yaml`` are six of
those again with other seeds (held out while session 6 changed the tracker). They stand in
for videos from other generators (issue 5's acceptance). Sessions are made once with
``lipanim synth`` into ``bench/out/stress/NAME`` (made again when their settings or the
generator's code change; 5 s each, ~20 min for all on 2 cores), then tracked and scored
against their truth; the table goes to stdout and ``bench/out/stress.md``.
"""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from made import generator_digest, is_current, mark_made  # noqa: E402

from lipanim import track as tr  # noqa: E402
from lipanim import video  # noqa: E402
from lipanim.evaluate import evaluate  # noqa: E402
from lipanim.session import load_truth  # noqa: E402

CONFIGS = ROOT / "bench" / "stress"
OUT = ROOT / "bench" / "out" / "stress"


def session(config: Path) -> Path:
    """The session folder for ``config``, made (again) when missing, or when its settings or
    the generator's code changed (:mod:`made`)."""
    folder = OUT / config.stem
    key = generator_digest(config.read_bytes())
    if not is_current(folder, key):
        folder.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "lipanim", "synth", "-q", "--config", str(config),
                        "--out", str(folder)], check=True, cwd=ROOT)
        mark_made(folder, key)
        print(f"made {folder.relative_to(ROOT)} in {time.perf_counter() - started:.0f} s",
              file=sys.stderr)
    return folder


def main() -> list[str]:
    lines = ["Tracking on the stress sessions (`make stress`, bench/stress/*.yaml): RMSE on "
             "visible markers, detection rate, identity swaps, hidden markers reported.", "",
             "| session | settings | frames | RMSE px | detection | swaps | false / hidden |",
             "|---|---|---|---|---|---|---|"]
    rows = []
    for config in sorted(CONFIGS.glob("*.yaml")):
        folder = session(config)
        truth = load_truth(folder / "truth.json")
        frames = list(video.read_frames(folder / "video.mp4"))
        settings = ", ".join(line.strip() for line in config.read_text().splitlines()
                             if line.startswith("  ") and "duration" not in line)
        try:
            points, _ = tr.track(frames)
        except tr.TrackingError as e:
            lines.append(f"| {config.stem} | {settings} | {len(frames)} | error: {e} | | | |")
            continue
        r = evaluate(points, truth.points2d, truth.visible)
        rows.append((r["rmse_px_all"], r["detection_rate"], r["identity_swaps"]))
        lines.append(f"| {config.stem} | {settings} | {len(frames)} | {r['rmse_px_all']:.3f} | "
                     f"{r['detection_rate']:.3f} | {r['identity_swaps']} | "
                     f"{r['false_detections']} / {r['hidden']} |")
    if rows:
        a = np.array(rows)
        lines += ["", f"{len(rows)} sessions tracked: median RMSE {np.median(a[:, 0]):.3f} px, "
                      f"mean detection {a[:, 1].mean():.3f}, {int(a[:, 2].sum())} swaps in "
                      f"{int((a[:, 2] > 0).sum())} sessions."]
    return lines


if __name__ == "__main__":
    text = "\n".join(main())
    print(text)
    (ROOT / "bench" / "out").mkdir(exist_ok=True)
    (ROOT / "bench" / "out" / "stress.md").write_text(text + "\n")
