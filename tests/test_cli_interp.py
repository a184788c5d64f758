"""`lipanim interp` end to end: file contracts of SPEC §6 and every bad input."""

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from lipanim import interp
from lipanim.markers import MARKER_NAMES

from .conftest import keys_document
from .test_interp import reference_point


def test_interp_writes_the_traj_contract(run, keys_file, tmp_path):
    doc = keys_document(count=9, rate=8.0)
    out = tmp_path / "traj.json"
    result = run("interp", keys_file(doc), "-o", out, "--fps", 30)
    assert result.exit_code == 0, result.stderr
    traj = json.loads(out.read_text())
    assert traj["format"] == "lipanim.traj" and traj["version"] == 1 and traj["fps"] == 30.0
    assert traj["markers"] == list(MARKER_NAMES)
    assert len(traj["times"]) == 31  # 0 … 1 s at 30 fps
    np.testing.assert_allclose(traj["times"], np.arange(31) / 30, atol=1e-12)
    points = np.array(traj["points"])
    assert points.shape == (31, 16, 3)
    key_x = np.array([k["points"] for k in doc["keys"]])
    key_v = np.array([k["velocities"] for k in doc["keys"]])
    key_t = np.array([k["t"] for k in doc["keys"]])
    want = np.stack([reference_point(key_t, key_x, key_v, t, 0.0) for t in traj["times"]])
    np.testing.assert_allclose(points, want, rtol=1e-9, atol=1e-15)
    assert "9 keys -> 31 frames" in result.stderr and result.stdout == ""


def test_interp_options_reach_the_math(run, keys_file, tmp_path):
    doc = keys_document(velocities=False)
    path = keys_file(doc)
    key_t = np.array([k["t"] for k in doc["keys"]])
    key_x = np.array([k["points"] for k in doc["keys"]])
    for args, v, n, mode in [
        ((), interp.central_velocities(key_t, key_x), 0.0, "paper"),
        (("--velocity", "backward", "--blend-n", "2.5", "--mode", "ring"),
         interp.backward_velocities(key_t, key_x), 2.5, "ring"),
    ]:
        out = tmp_path / "t.json"
        assert run("interp", path, "-o", out, "--fps", 60, *args).exit_code == 0
        traj = json.loads(out.read_text())
        want = interp.interpolate(key_t, key_x, v, np.array(traj["times"]), n=n, mode=mode)
        np.testing.assert_allclose(traj["points"], want, rtol=1e-12, atol=1e-15)


def test_interp_dense_velocities_from_a_traj_file(run, keys_file, tmp_path):
    doc = keys_document(count=9, velocities=False)
    dense = tmp_path / "dense.json"
    assert run("interp", keys_file(doc), "-o", dense, "--fps", 120).exit_code == 0
    out = tmp_path / "out.json"
    result = run("interp", keys_file(doc), "-o", out, "--velocity", "dense", "--dense", dense)
    assert result.exit_code == 0, result.stderr
    assert "velocity dense" in result.stderr
    result = run("interp", keys_file(doc), "-o", out, "--velocity", "dense")
    assert result.exit_code == 2 and "--dense" in result.stderr


def test_interp_config_file_sets_defaults_and_flags_win(run, keys_file, tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text("interp:\n  fps: 10\n")
    out = tmp_path / "t.json"
    assert run("interp", keys_file(), "-o", out, "--config", config).exit_code == 0
    assert json.loads(out.read_text())["fps"] == 10.0
    assert run("interp", keys_file(), "-o", out, "--config", config, "--fps", 20).exit_code == 0
    assert json.loads(out.read_text())["fps"] == 20.0


def _broken(change):
    doc = copy.deepcopy(keys_document())
    change(doc)
    return doc


BAD_KEYS = {
    "not json": ("{not json", "not valid JSON"),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\xff", "not a JSON file"),
    "wrong format": (_broken(lambda d: d.update(format="lipanim.traj")), "format is"),
    "wrong version": (_broken(lambda d: d.update(version=2)), "version 2"),
    "15 markers": (_broken(lambda d: d["markers"].pop()), "markers must be the 16 names"),
    "names out of order": (_broken(lambda d: d["markers"].reverse()), "in that order"),
    "15 points": (_broken(lambda d: d["keys"][2]["points"].pop()), "key 2: points must have"),
    "times not increasing": (_broken(lambda d: d["keys"][3].update(t=d["keys"][2]["t"])),
                             "key 3: times must strictly increase"),
    "one key": (_broken(lambda d: d.update(keys=d["keys"][:1])), "at least 2 keys"),
    "no keys": (_broken(lambda d: d.pop("keys")), "missing list 'keys'"),
    "missing t": (_broken(lambda d: d["keys"][1].pop("t")), "key 1: missing field 't'"),
    "missing points": (_broken(lambda d: d["keys"][0].pop("points")), "missing field 'points'"),
    "NaN point": ("NAN", "NaN is not a number JSON allows"),
    "infinite time": ("HUGE", "key 0 t: expected a finite number, got inf"),
    "string time": (_broken(lambda d: d["keys"][0].update(t="0")), "expected a finite number"),
    "some velocities": (_broken(lambda d: d["keys"][4].pop("velocities")),
                        "for every key or for none"),
    "units": (_broken(lambda d: d.update(units="mm")), "units must be 'm'"),
    "zero axis": (_broken(lambda d: d.update(frame={"origin": [0, 0, 0], "axis": [0, 0, 0]})),
                  "axis must not be zero"),
    "not an object": ("[1, 2, 3]", "expected a JSON object"),
}


@pytest.mark.parametrize("case", BAD_KEYS)
def test_bad_keys_files_fail_cleanly(run, tmp_path, case):
    content, message = BAD_KEYS[case]
    path = tmp_path / "bad.keys.json"
    if content == "NAN":
        content = json.dumps(keys_document()).replace("0.0", "NaN", 1)
    if content == "HUGE":
        content = json.dumps(keys_document()).replace('"t": 0.0', '"t": 1e400', 1)
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content if isinstance(content, str) else json.dumps(content))
    out = tmp_path / "out.json"
    result = run("interp", path, "-o", out)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and message in lines[0], result.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind


@pytest.mark.parametrize("args, message", [
    (("--blend-n", "-1"), "must be > -1.0"),
    (("--blend-n", "-3"), "must be > -1.0"),
    (("--fps", "0"), "must be > 0"),
    (("--velocity", "given"), "has no velocities"),
    (("--mode", "spiral"), "Invalid value for '--mode'"),
])
def test_bad_options_fail_cleanly(run, keys_file, tmp_path, args, message):
    out = tmp_path / "out.json"
    result = run("interp", keys_file(keys_document(velocities=False)), "-o", out, *args)
    assert result.exit_code == 2 and message in result.stderr, result.stderr
    assert not out.exists()


def test_failed_run_leaves_an_existing_output_untouched(run, keys_file, tmp_path):
    out = tmp_path / "out.json"
    out.write_text("precious")
    result = run("interp", keys_file("{broken"), "-o", out)
    assert result.exit_code == 2 and out.read_text() == "precious"


def test_missing_output_folder_is_one_clear_line(run, keys_file, tmp_path):
    result = run("interp", keys_file(), "-o", tmp_path / "nope" / "t.json")
    assert result.exit_code == 2 and "does not exist" in result.stderr


def test_installed_console_script_reports_errors_without_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "lipanim", "interp", str(tmp_path / "missing.json"), "-o",
         str(tmp_path / "o.json")], capture_output=True, text=True, check=False)
    assert result.returncode == 2
    assert "missing.json: no such file" in result.stderr and "Traceback" not in result.stderr


def test_help_lists_commands(run):
    result = run("--help")
    assert result.exit_code == 0
    for name in ("interp", "config"):
        assert name in result.stdout
    assert "--velocity" in run("interp", "--help").stdout
