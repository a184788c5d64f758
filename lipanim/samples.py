"""The bundled keyframe sample (``data/samples/``): synthetic speech keys at the paper's
8 keys/s (no velocities) and the true motion at 30 fps, for `lipanim interp` and its tests.

    .venv/bin/python -c "from lipanim.samples import write_speech_sample; write_speech_sample()"
"""

from pathlib import Path

from lipanim import interp, synth
from lipanim.files import write_atomic
from lipanim.formats import Keys, Trajectory, keys_json, traj_json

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
