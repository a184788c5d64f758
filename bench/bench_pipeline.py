"""End-to-end benchmark: a 10 s session, track → USD (no rendering), and USD writing alone.

USD writing is reported beside writing the same float32 bytes with numpy (np.save) to the
same folder in the same run.
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from lipanim.config import Config
from lipanim.formats import tracks_json
from lipanim.pipeline import animate_file
from lipanim.rigging import DATA, resolve_model, rig_for
from lipanim.session import Session
from lipanim.track import track_video


def main() -> list[str]:
    session = Session(DATA / "sample_sessions" / "clean")
    if not session.exists():
        return ["## Pipeline", "", f"(skipped: no session at {session.folder})"]
    config = Config()
    model = resolve_model(config)
    rig_for(model, config)  # warm imports and caches outside the timed part
    with tempfile.TemporaryDirectory(dir=".") as folder:
        out = Path(folder)
        started = time.perf_counter()
        tracks = track_video(session.video_path, config.track)
        (out / "tracks.json").write_text(tracks_json(tracks))
        tracked = time.perf_counter()
        result = animate_file(out / "tracks.json", model, config, [out / "lips.usd"],
                              camera_path=session.camera_path)
        done = time.perf_counter()
        points = result.cache.points
        start = time.perf_counter()
        from lipanim import export

        export.write(out / "again.usd", result.cache)
        usd = time.perf_counter() - start
        start = time.perf_counter()
        np.save(out / "same.npy", points)
        raw = time.perf_counter() - start
    frames = len(tracks.times)
    return [
        "## Pipeline (clean session, 53k-vertex template, no rendering)", "",
        "| step | seconds |", "|---|---|",
        f"| track {frames} frames (decode included) | {tracked - started:.2f} |",
        f"| animate: calibrate, lift, keys, interpolate, bind, deform, write USD | "
        f"{done - tracked:.2f} |",
        f"| **track → USD total** | **{done - started:.2f}** |",
        f"| USD write alone ({len(points)} frames × {points.shape[1]} vertices) | {usd:.2f} |",
        f"| np.save of the same float32 points (baseline) | {raw:.2f} (USD {usd / raw:.1f}×) |",
    ]


if __name__ == "__main__":
    print("\n".join(main()))
