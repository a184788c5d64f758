"""Synthetic-session benchmark: frames/s of `lipanim synth`'s capture, per kind of session.

The bundled template (53,349 vertices) at the default 640×480 with 4× MSAA; per frame: speech
motion, deformation, sticker placement, render + depth read-back, visibility, image effects
(no encoding: libx264 is measured in bench_render). "noisy" renders 5 sub-frames per frame
for motion blur; "hard" adds occluders, extreme shapes and fast speech.
"""

import dataclasses
import time

from lipanim import capture
from lipanim.config import Config, SynthConfig
from lipanim.rigging import resolve_model, rig_for

FRAMES = 15
KINDS = {
    "clean": {},
    "noisy": {"noise": True, "blur": True, "flicker": True},
    "hard": {"occlusion": True, "extreme": True, "fast": True},
}


def main() -> list[str]:
    config = Config()
    model = resolve_model(config)
    rig = rig_for(model, config)
    rows = [f"## Synthetic sessions (`lipanim synth`, template, {SynthConfig().width}×"
            f"{SynthConfig().height}, {SynthConfig().msaa}× MSAA)", "",
            "| session | frames/s | s per 10 s session (300 frames) |", "|---|---|---|"]
    for name, settings in KINDS.items():
        cfg = dataclasses.replace(SynthConfig(), duration=(FRAMES + 1) / 30.0, **settings)
        frames = capture.capture(model, rig, cfg)
        next(frames)  # warm up: GL context, shaders, first upload
        started = time.perf_counter()
        count = sum(1 for _ in frames)
        rate = count / (time.perf_counter() - started)
        rows.append(f"| {name} | {rate:.2f} | {300 / rate:.0f} |")
    return rows


if __name__ == "__main__":
    print("\n".join(main()))
