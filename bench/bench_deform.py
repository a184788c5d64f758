"""Deformation benchmark on the dense template (53k vertices): bind time, apply frames/s.

Apply is reported beside a plain numpy copy of the same output bytes in the same run (the
least any per-frame deformation must do: write V × 3 float32 per frame).
"""

import time
from pathlib import Path

import numpy as np

from lipanim import deform, synth
from lipanim.face import load_model

TEMPLATE = Path(__file__).resolve().parents[1] / "data" / "models" / "template.ply"


def best(f, repeat: int = 3) -> float:
    """The fastest of ``repeat`` runs of ``f()``, seconds."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> list[str]:
    model = load_model(TEMPLATE)
    v, f, ids = model.vertices, model.faces, model.marker_vertices
    rows = ["## Deformation (menpo3d template, 53,349 vertices)", "",
            "| step | time | rate | × baseline |", "|---|---|---|---|"]
    for weights in ("harmonic", "biharmonic"):
        s = best(lambda w=weights: deform.bind(v, f, ids, weights=w), repeat=2)
        rows.append(f"| bind, {weights} weights | {s:.2f} s | | |")
    rig = deform.bind(v, f, ids)
    frames = 300
    markers = synth.lip_motion(np.arange(frames) / 30.0, rest=model.rest_markers, seed=0)
    rest32 = v.astype(np.float32)
    base = best(lambda: np.broadcast_to(rest32, (frames,) + v.shape).copy())
    s = best(lambda: deform.deform(rig, v, markers))
    rows.append(f"| numpy copy of {frames} frames (baseline) | {base * 1000:.1f} ms | "
                f"{frames / base:,.0f} frames/s | 1.0 |")
    rows.append(f"| apply ({len(rig.moving)} moving vertices) | {s * 1000:.1f} ms | "
                f"{frames / s:,.0f} frames/s | {s / base:.2f} |")
    return rows


if __name__ == "__main__":
    print("\n".join(main()))
