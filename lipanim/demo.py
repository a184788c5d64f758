"""`lipanim demo`: the pipeline's stages that exist so far, on the bundled sample.

The sample (``data/samples/``) is synthetic speech with its dense truth: keys at the paper's
8 keys/s and the true motion at 30 fps. The demo interpolates the keys with every velocity
scheme, builds the muscle wireframe and reports each result's error against the truth.
"""

import io
from pathlib import Path

import numpy as np

from lipanim import interp, muscle, synth
from lipanim.config import Config
from lipanim.errors import InputError
from lipanim.files import write_atomic
from lipanim.formats import Keys, Trajectory, keys_json, load_keys, load_traj, traj_json

SAMPLES = Path(__file__).resolve().parents[1] / "data" / "samples"


def speech_sample(
    *, duration: float = 10.0, seed: int = 0, key_rate: float = 8.0, fps: float = 30.0
) -> tuple[Keys, Trajectory]:
    """Synthetic speech: keys (no velocities) at ``key_rate`` and the dense truth at ``fps``."""
    times = interp.output_times(0.0, duration, fps)
    key_t = interp.output_times(0.0, duration, key_rate)
    truth = synth.lip_motion(times, duration=duration, seed=seed)
    keys = synth.lip_motion(key_t, duration=duration, seed=seed)
    return Keys(t=key_t, points=keys), Trajectory(fps=fps, times=times, points=truth)


def write_speech_sample(folder: Path = SAMPLES) -> None:
    """(Re)write ``speech.keys.json`` and ``speech.truth.json`` in ``folder``."""
    keys, truth = speech_sample()
    write_atomic(folder / "speech.keys.json", keys_json(keys))
    write_atomic(folder / "speech.truth.json", traj_json(truth))


def run_demo(out_dir: Path, config: Config, samples: Path = SAMPLES) -> list[str]:
    """Run the demo into ``out_dir``; returns the report lines (also written to report.md)."""
    keys_path, truth_path = samples / "speech.keys.json", samples / "speech.truth.json"
    if not keys_path.exists():
        raise InputError(f"{keys_path}: bundled sample missing (run from a lipanim checkout)")
    keys, truth = load_keys(keys_path), load_traj(truth_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = config.interp
    lines = [
        f"sample: {keys_path.name}: {len(keys.t)} keys over {keys.t[-1] - keys.t[0]:g} s; "
        f"truth {len(truth.times)} frames at {truth.fps:g} fps",
        "",
        "| velocity scheme | mean error mm | max error mm |",
        "|---|---|---|",
    ]
    results = {}
    for scheme in ("backward", "central", "dense"):
        v = interp.key_velocities(
            scheme, keys.t, keys.points, dense_t=truth.times, dense_x=truth.points,
            half_window=cfg.dense_half_window, order=cfg.dense_order,
        )
        points = interp.interpolate(keys.t, keys.points, v, truth.times, n=cfg.blend_n,
                                    mode=cfg.mode)
        error = np.linalg.norm(points - truth.points, axis=-1) * 1000
        results[scheme] = points
        lines.append(f"| {scheme} | {error.mean():.3f} | {error.max():.2f} |")
    traj_path = out_dir / "speech.traj.json"
    write_atomic(traj_path, traj_json(Trajectory(truth.fps, truth.times, results["dense"])))
    nodes = muscle.nodes(results["dense"], ring=config.muscle.ring)
    nodes_path = out_dir / "speech.nodes.npz"
    write_atomic(nodes_path, _npz_bytes(times=truth.times, nodes=nodes,
                                        quads=muscle.quads()))
    lines += ["", f"interpolated motion (dense velocities): {traj_path}",
              f"muscle wireframe {nodes.shape[1:]} per frame (times, nodes, quads): {nodes_path}"]
    write_atomic(out_dir / "report.md", "\n".join(lines) + "\n")
    return lines


def _npz_bytes(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()
