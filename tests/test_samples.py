"""The bundled keyframe sample is what its generator makes, and interpolates well."""

import json

import numpy as np

from lipanim.formats import load_keys, load_traj
from lipanim.samples import SAMPLES, speech_sample


def test_bundled_sample_is_what_the_generator_makes():
    """To rounding: numpy's maths differs in the last bit between machines and releases
    (its SIMD kernels are chosen by the CPU), which files made on one machine cannot
    follow (1 ulp in 21 of 3,888 values on an AMD EPYC with numpy 2.4.6)."""
    keys, truth = speech_sample()
    for shipped, made in ((load_keys(SAMPLES / "speech.keys.json").points, keys.points),
                          (load_traj(SAMPLES / "speech.truth.json").points, truth.points)):
        np.testing.assert_allclose(shipped, made, rtol=1e-12, atol=1e-15)


def test_interp_of_the_sample_is_close_to_its_truth(run, tmp_path):
    out = tmp_path / "t.json"
    result = run("interp", SAMPLES / "speech.keys.json", "-o", out, "--fps", 30)
    assert result.exit_code == 0, result.stderr
    points = np.array(json.loads(out.read_text())["points"])
    truth = load_traj(SAMPLES / "speech.truth.json").points
    error = np.linalg.norm(points - truth, axis=-1) * 1000
    assert error.mean() < 1.0 and error.max() < 10.0  # mm, 8 keys/s, central velocities
