"""Pipeline error on a session whose marker motion is real lip motion (issue #6).

The default depth prior (``animate.depth: prior``) is a linear lip-motion model fitted to
lipanim.synth's speech, the generator that also made the sample sessions, so its errors on
them are optimistic. Here the motion comes from a real talking face instead: MediaPipe's 16
lip landmarks on the carphone video (``bench_interp.real_motion``). Mapping it onto the face
model:

- axes: MediaPipe's image-like axes (x right, y down, z away from the camera: the lip middle
  is nearer than the corners) become model axes (y up, z towards the viewer): y, z negated;
- head motion: the video's head moves and turns (the lips move ~60 mm in the image, tilt by
  ~20°), while a helmet camera moves with the head. Each frame is rotated so that the corner
  line (outer_0 → outer_4) lies along +x (removes roll and yaw; pitch is left, it is poorly
  determined by lip points) and moved so that the upper outer contour (outer_0 … outer_4)
  has its mean at the origin. MediaPipe's z is used as it is, unsmoothed and unscaled: it
  jitters less from frame to frame than x and y, and is on x's scale (the lip middle is
  19 mm in front of the corners, the template's 17 mm);
- reference: the frame whose inner lips are most closed (the template's rest is closed);
  each marker's displacement from it, scaled by the template's mouth width over the real
  one at that frame, is added to the template's rest markers;
- length: the 4 s clip played forward and backward (ping-pong) for a 10 s session, the clean
  session's length, starting at the reference frame: the pipeline calibrates the camera on
  the most rest-like of the first 30 frames, so a session must start at rest (the synthetic
  ones do); started at the clip's frame 0 (mouth 10 mm open), solvePnP is 15 px and the
  camera 9 mm off, and every error grows. Interpolated in time by PCHIP (shape-preserving
  cubic: no overshoot, so lips that touch in the video do not cross in the session).

The session is rendered with the clean session's synth settings, then run through the same
code as ``make regress`` (``sessions.run_session``) with ``animate.depth`` prior and camera;
the clean session itself is run the same way for comparison.
"""

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]

from bench_interp import real_motion  # noqa: E402
from made import generator_digest, is_current, mark_made  # noqa: E402

from lipanim.capture import write_session  # noqa: E402
from lipanim.config import load_config, override  # noqa: E402
from lipanim.rigging import DATA, resolve_model, rig_for  # noqa: E402
from lipanim.session import Session  # noqa: E402
from lipanim.sessions import run_session  # noqa: E402
from tests.trackframes import ping_pong  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"
SESSION = OUT / "real_motion_session"
CLEAN = DATA / "sample_sessions" / "clean"
DURATION = 10.0  # s, as the clean session
MEDIAPIPE_TO_MODEL = np.array([1.0, -1.0, -1.0])
UPPER = [0, 1, 2, 3, 4]  # outer_0 … outer_4: corners and upper outer lip, the anchor
CORNERS = (0, 4)  # outer_0, outer_4
INNER_MIDDLES = (10, 14)  # inner_2 (upper), inner_6 (lower)
OUTER_MIDDLES = (2, 6)


def head_aligned(points: np.ndarray) -> np.ndarray:
    """(T, 16, 3) in a head frame: corner line along +x, upper outer contour's mean at 0."""
    x = points[:, CORNERS[1]] - points[:, CORNERS[0]]
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.array([0.0, 1.0, 0.0]) - x[:, 1:2] * x
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    rotation = np.stack([x, y, np.cross(x, y)], axis=1)  # rows: the head frame's axes
    centred = points - points[:, UPPER].mean(axis=1, keepdims=True)
    return np.einsum("tij,tmj->tmi", rotation, centred)


def distance(points: np.ndarray, pair: tuple[int, int]) -> np.ndarray:
    return np.linalg.norm(points[..., pair[1], :] - points[..., pair[0], :], axis=-1)


def model_motion(points: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, int, float]:
    """Real landmarks (T, 16, 3) → model markers (T, 16, 3), the reference frame, the scale."""
    aligned = head_aligned(points * MEDIAPIPE_TO_MODEL)
    ref = int(np.argmin(distance(aligned, INNER_MIDDLES)))
    scale = distance(rest, CORNERS) / distance(aligned[ref], CORNERS)
    return rest + scale * (aligned - aligned[ref]), ref, float(scale)


def motion_function(markers: np.ndarray, fps: float, duration: float, start: int):
    """``motion_at(times) -> (T, 16, 3)``: ``markers`` played ping-pong from frame ``start``
    for ``duration`` s."""
    index = ping_pong(len(markers), int(np.ceil(duration * fps)) + 2, start)
    times = np.arange(len(index)) / fps
    curve = PchipInterpolator(times, markers[index], axis=0)
    return lambda t: curve(np.clip(np.asarray(t, dtype=np.float64), 0.0, times[-1]))


def amplitude_lines(name: str, markers: np.ndarray) -> list[str]:
    cells = []
    for label, pair in (("inner opening", INNER_MIDDLES), ("outer opening", OUTER_MIDDLES),
                        ("mouth width", CORNERS)):
        d = distance(markers, pair) * 1000
        cells.append(f"{label} {d.min():.1f} … {d.max():.1f} mm")
    return [f"- {name}: " + ", ".join(cells)]


def errors(session: Path, out: Path, model, config, depth: str) -> list[float]:
    """[tracking RMSE px, lift mean, interp mean, interp max (mm)] of the regress pipeline."""
    config = dataclasses.replace(config, animate=override(config.animate, depth=depth))
    report = run_session(Session(session), out, model, config, outputs=("lips.npz",),
                         preview=False)
    return [report["track"]["rmse_px_all"], report["lift"]["mean_mm"],
            report["interp"]["mean_mm"], report["interp"]["max_mm"]]


def _render_key(markers: np.ndarray, config, model) -> str:
    """A digest of everything the rendered session depends on: the motion, the synth
    settings, the model's rest markers and the generator's code."""
    return generator_digest(np.ascontiguousarray(markers).tobytes(), repr(config.synth).encode(),
                            np.ascontiguousarray(model.rest_markers).tobytes())


def main() -> list[str]:
    started = time.perf_counter()
    config = load_config(None)
    synth = dataclasses.replace(load_config(CLEAN / "session.yaml").synth, duration=DURATION)
    config = dataclasses.replace(config, synth=synth)
    model = resolve_model(config)
    rig = rig_for(model, config)

    t, points = real_motion()
    fps = (len(t) - 1) / (t[-1] - t[0])
    markers, ref, scale = model_motion(points, model.rest_markers)
    key = _render_key(markers, config, model)
    if is_current(SESSION, key):
        rendered_how = "kept from an earlier run (same motion, settings, model and renderer)"
    else:
        SESSION.mkdir(parents=True, exist_ok=True)
        motion_at = motion_function(markers, fps, DURATION, ref)
        write_session(SESSION, config, model, rig, motion_at=motion_at,
                      note="real lip motion (bench/bench_real_motion.py)")
        mark_made(SESSION, key)
        rendered_how = f"rendered in {time.perf_counter() - started:.0f} s"
    rendered = time.perf_counter()

    rows = ["| session | depth | tracking RMSE px | lift mean mm | interp mean mm | "
            "interp max mm |", "|---|---|---|---|---|---|"]
    for name, folder in (("real motion", SESSION), ("synthetic clean", CLEAN)):
        for depth in ("prior", "camera"):
            values = errors(folder, OUT / "real_motion_runs" / f"{folder.name}_{depth}", model,
                            config, depth)
            rows.append(f"| {name} | {depth} | " + " | ".join(
                "n/a" if v is None else f"{v:.3f}" for v in values) + " |")

    truth = Session(CLEAN).load_truth().points3d
    lines = ["## Pipeline on real lip motion (issue #6)", "",
             f"MediaPipe lip landmarks of the carphone video ({len(t)} frames, {fps:.2f} fps), "
             f"head motion removed, displacements from frame {ref} (inner lips most closed) "
             f"× {scale:.3f} onto the template, ping-pong from that frame to {DURATION:g} s, "
             "rendered with the clean session's synth settings (bench/out/real_motion_session); "
             "errors from `sessions.run_session` as in `make regress`.", ""]
    lines += amplitude_lines("real motion on the template", markers)
    lines += amplitude_lines("synthetic clean session (truth)", truth)
    lines += [""] + rows
    lines += ["", f"Session {rendered_how}; four pipeline runs "
                  f"{time.perf_counter() - rendered:.0f} s."]
    return lines


if __name__ == "__main__":
    print("\n".join(main()))
