"""`lipanim demo` on the bundled sample, and the sample's provenance."""

import json

import numpy as np

from lipanim.demo import SAMPLES, speech_sample
from lipanim.formats import load_keys, load_traj


def test_bundled_sample_is_what_the_generator_makes():
    keys, truth = speech_sample()
    np.testing.assert_allclose(load_keys(SAMPLES / "speech.keys.json").points, keys.points,
                               rtol=0, atol=0)
    np.testing.assert_allclose(load_traj(SAMPLES / "speech.truth.json").points, truth.points,
                               rtol=0, atol=0)


def test_demo_reports_errors_against_truth(run, tmp_path):
    result = run("demo", "--out", tmp_path / "d")
    assert result.exit_code == 0, result.stderr
    rows = {line.split("|")[1].strip(): float(line.split("|")[2])
            for line in result.stdout.splitlines() if line.startswith("| ") and "mm" not in line}
    assert set(rows) == {"backward", "central", "dense"}
    assert rows["dense"] < rows["central"] and rows["dense"] < 1.0  # mm, mean
    traj = json.loads((tmp_path / "d" / "speech.traj.json").read_text())
    assert np.array(traj["points"]).shape == (301, 16, 3)
    with np.load(tmp_path / "d" / "speech.nodes.npz") as npz:
        assert npz["nodes"].shape == (301, 160, 3) and npz["quads"].shape == (120, 4)
