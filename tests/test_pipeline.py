"""Every command end to end: synth → track → animate → render (`demo`), and `regress`."""

from pathlib import Path

import av
import numpy as np
import pytest

from lipanim.sessions import load_thresholds

ROOT = Path(__file__).resolve().parents[1]
SESSIONS = ROOT / "data" / "sample_sessions"


@pytest.fixture(scope="module")
def short_session(tmp_path_factory):
    from click.testing import CliRunner

    from lipanim.cli import cli

    folder = tmp_path_factory.mktemp("session") / "s"
    result = CliRunner().invoke(cli, ["synth", "--out", str(folder), "--duration", "1.5",
                                      "--seed", "3"], catch_exceptions=False)
    assert result.exit_code == 0, result.stderr
    return folder


def test_demo_runs_every_stage_and_reports_errors(run, short_session, tmp_path):
    out = tmp_path / "demo"
    result = run("demo", "--session", short_session, "--out", out)
    assert result.exit_code == 0, result.stderr
    text = result.stdout
    for stage in ("track", "camera", "lift", "interp", "mesh", "live"):
        assert f"  {stage} " in text
    for name in ("tracks.json", "lips.usd", "lips.glb", "lips.npz", "preview.mp4",
                 "camera.json", "live.npz"):
        assert (out / name).stat().st_size > 0
    with av.open(str(out / "preview.mp4")) as video:
        stream = video.streams.video[0]
        assert stream.codec_context.name == "h264" and stream.codec_context.pix_fmt == "yuv420p"
        assert stream.width == 3 * 640  # video | model | synthesised
    interp_mm = float(text.split("  interp ")[1].split("output frames: ")[1].split(" mm")[0])
    assert interp_mm < 5.0
    live_mm = float(text.split("  live ")[1].split("3D markers ")[1].split(" mm")[0])
    assert live_mm < 5.0


def test_regress_passes_on_the_clean_session_and_flags_a_regression(run, tmp_path):
    limits = load_thresholds(SESSIONS / "thresholds.yaml")
    assert set(limits) == {"clean", "noisy", "hard"}
    good = tmp_path / "good.yaml"
    good.write_text("clean:\n" + "".join(f"  {k}: {v}\n" for k, v in limits["clean"].items()))
    result = run("regress", "--thresholds", good, "--out", tmp_path / "r")
    assert result.exit_code == 0, result.stdout + result.stderr
    assert result.stdout.count("| clean |") == len(limits["clean"]) and "REGRESSION" not in \
        result.stdout
    assert (tmp_path / "r" / "regress.md").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("clean:\n  interp_mean_mm: 0.01\n")
    result = run("regress", "--thresholds", bad, "--out", tmp_path / "r2")
    assert result.exit_code == 1 and "REGRESSION" in result.stdout


def test_regress_rejects_bad_thresholds(run, tmp_path):
    path = tmp_path / "t.yaml"
    path.write_text("clean:\n  speed: 3\n")
    result = run("regress", "--thresholds", path)
    assert result.exit_code == 2 and "metrics must be among" in result.stderr


def test_demo_on_a_folder_that_is_not_a_session(run, tmp_path):
    result = run("demo", "--session", tmp_path, "--out", tmp_path / "o")
    assert result.exit_code == 2 and "not a capture session" in result.stderr
    assert not (tmp_path / "o").exists()


def test_animate_from_tracks_recovers_the_camera(run, tmp_path):
    session = SESSIONS / "clean"
    tracks = tmp_path / "tracks.json"
    assert run("track", session / "video.mp4", "-o", tracks).exit_code == 0
    out = tmp_path / "lips.npz"
    result = run("animate", tracks, "--camera", session / "camera.json", "--out", out,
                 "--key-rate", 8)
    assert result.exit_code == 0, result.stderr
    assert "reprojection error" in result.stderr
    with np.load(out) as npz:
        assert npz["markers"].shape[1:] == (16, 3) and len(npz["times"]) >= 290
