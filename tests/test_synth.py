"""Synthetic lip motion and helmet-camera sessions (`lipanim synth`) with their ground truth."""

import dataclasses
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from lipanim import capture, synth
from lipanim.config import Config, SynthConfig, load_config
from lipanim.deform import deform
from lipanim.errors import InputError
from lipanim.face import load_model
from lipanim.rigging import rig_for
from lipanim.session import Session, load_truth, pinhole

MODELS = Path(__file__).resolve().parents[1] / "data" / "models"
SMALL = MODELS / "mediapipe.ply"  # 468 vertices: binds and renders fast
TEMPLATE = MODELS / "template.ply"  # dense: stickers lie on a smooth surface


@pytest.fixture(scope="module")
def small_model():
    model = load_model(SMALL)
    return model, rig_for(model, Config())


@pytest.fixture(scope="module")
def template_model():
    model = load_model(TEMPLATE)
    return model, rig_for(model, Config())


# --- motion -----------------------------------------------------------------------------------


def test_motion_is_deterministic_and_starts_at_the_models_rest(small_model):
    model, _ = small_model
    t = np.linspace(0, 2, 61)
    a = synth.lip_motion(t, duration=2, rest=model.rest_markers, seed=3)
    assert np.array_equal(a, synth.lip_motion(t, duration=2, rest=model.rest_markers, seed=3))
    assert not np.allclose(a, synth.lip_motion(t, duration=2, rest=model.rest_markers, seed=4))
    # the script starts at rest (jaw 0.05): within 2 mm of the model's own rest markers
    assert np.abs(a[0] - model.rest_markers).max() < 0.002


def test_extreme_and_fast_speech_move_more():
    t = np.linspace(0, 10, 601)
    plain = synth.lip_motion(t, seed=1)
    extreme = synth.lip_motion(t, seed=1, extreme=True)
    fast = synth.lip_motion(t, seed=1, fast=True)
    opening = lambda x: x[:, 14, 1] - x[:, 10, 1]  # noqa: E731 (inner lower − upper middle)
    assert (-opening(extreme)).max() > 1.2 * (-opening(plain)).max()
    speed = lambda x: np.linalg.norm(np.diff(x, axis=0), axis=-1).max()  # noqa: E731
    assert speed(fast) > 1.2 * speed(plain)
    # the ordinary script is unchanged by the options' existence (the bundled sample)
    names, _, _ = synth.speech_script(10.0, seed=1)
    assert not set(names) & set(synth.EXTREME_SHAPES)


# --- rendered frames against the truth ---------------------------------------------------------


def _frames(model, rig, **settings):
    cfg = dataclasses.replace(SynthConfig(), **settings)
    return capture.camera_for(model, cfg), list(capture.capture(model, rig, cfg))


def _green_blobs(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mask (H, W) bool, centroids (B, 2) px, areas (B,)) of the green sticker pixels."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    mask = (np.abs(hsv[..., 0].astype(int) - 65) < 20) & (hsv[..., 1] > 120) & (hsv[..., 2] > 60)
    count, _, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
    return mask, centroids[1:], stats[1:, cv2.CC_STAT_AREA]


def test_stickers_appear_where_the_truth_says(template_model):
    model, rig = template_model
    camera, frames = _frames(model, rig, duration=1.0, fps=10, width=320, height=240)
    radius_px = SynthConfig().marker_radius * camera.K[0, 0] / SynthConfig().distance
    matched = 0
    for frame in frames:
        mask, centroids, areas = _green_blobs(frame.image)
        p = frame.points2d
        gap = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(16) * 1e9
        for j in np.flatnonzero(frame.visible):
            if frame.coverage[j] < 1 or gap[j].min() < 3 * radius_px:
                continue  # partly hidden, or its blob may merge with a neighbour's
            distance = np.linalg.norm(centroids - p[j], axis=1)
            assert distance.min() <= 0.5, (frame.t, j, distance.min())
            matched += 1
    assert matched >= 5 * len(frames)


def test_sticker_images_are_centred_on_the_markers(template_model):
    """Each sticker's projected outline (its triangles' area centroid) is centred on the
    marker's projection to well under the tracker's 0.15 px goal, at rest and in motion."""
    model, rig = template_model
    cfg = SynthConfig()
    camera = capture.camera_for(model, cfg)
    decals = capture.Stickers(model.faces, model.marker_vertices, radius=cfg.marker_radius)
    faces = decals.faces().reshape(16, -1, 3) - (np.arange(16) * decals.per_sticker)[:, None,
                                                                                      None]
    times = np.linspace(0, 3, 7)
    for markers in capture.motion(dataclasses.replace(cfg, extreme=True, duration=3.0),
                                  model.rest_markers, times):
        vertices = deform(rig, model.vertices, markers)[0]
        points = decals.vertices(vertices, camera.centre).reshape(16, decals.per_sticker, 3)
        for j in range(16):
            tri = camera.project(points[j])[faces[j]]  # (F, 3, 2)
            e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            centroid = (area[:, None] * tri.mean(axis=1)).sum(axis=0) / area.sum()
            assert np.linalg.norm(centroid - camera.project(markers[j:j + 1])[0]) < 0.08


def test_hidden_markers_do_not_show(template_model):
    model, rig = template_model
    camera, frames = _frames(model, rig, duration=1.0, fps=10, width=320, height=240,
                             occlusion=True, occluders=1, extreme=True)
    radius_px = SynthConfig().marker_radius * camera.K[0, 0] / SynthConfig().distance
    hidden = 0
    for frame in frames:
        mask, _, _ = _green_blobs(frame.image)
        rows, cols = np.mgrid[:mask.shape[0], :mask.shape[1]]
        p = frame.points2d
        for j in np.flatnonzero(~frame.visible):
            others = np.delete(np.arange(16), j)
            if np.linalg.norm(p[others] - p[j], axis=1).min() < 3 * radius_px:
                continue  # a neighbour's sticker may show there
            near = (cols - p[j, 0]) ** 2 + (rows - p[j, 1]) ** 2 <= radius_px ** 2
            if not near.any():
                continue  # outside the image
            # green pixels, as a fraction of a sticker seen face-on: under half of it shows
            # (with some slack: visibility is sampled at 25 points of the sticker)
            shown = mask[near].sum() / (math.pi * radius_px**2)
            assert shown < (0.1 if frame.coverage[j] == 0 else 0.6), (frame.t, j, shown)
            hidden += 1
    assert hidden >= 10  # the occluder hid markers


def test_missing_stickers_are_left_off_and_hidden_in_the_truth(template_model):
    """synth.missing: those markers' stickers are not drawn (fallen off) and the truth says
    they are hidden; the others are drawn as before."""
    model, rig = template_model
    settings = dict(duration=0.3, fps=10, width=320, height=240)
    _, whole = _frames(model, rig, **settings)
    _, frames = _frames(model, rig, missing="inner_0, outer_4", **settings)
    for full, less in zip(whole, frames, strict=True):
        assert not less.visible[[8, 4]].any()
        assert (less.visible == full.visible & ~np.isin(np.arange(16), [8, 4])).all()
        assert len(_green_blobs(less.image)[1]) < len(_green_blobs(full.image)[1])
    with pytest.raises(InputError, match="synth.missing: 'inner_9' is not a marker"):
        capture.check_settings(dataclasses.replace(SynthConfig(), missing="inner_9"))


# --- the session folder -----------------------------------------------------------------------


def _synth(run, out, *args):
    return run("synth", "--out", out, "--model", SMALL, "--width", 160, "--height", 120, *args)


def test_session_files_are_self_consistent(run, tmp_path):
    out = tmp_path / "s"
    result = _synth(run, out, "--duration", 0.5, "--seed", 2, "--noise")
    assert result.exit_code == 0, result.stderr
    session = Session(out)
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "session.yaml",
                                                      "truth.json", "video.mp4"]
    truth, camera = session.load_truth(), session.load_camera()
    assert truth.fps == 30 and len(truth.times) == 15
    np.testing.assert_allclose(truth.times, np.arange(15) / 30)
    assert camera.image_size == (160, 120) and camera.dist.shape == (5,)
    projected, _ = cv2.projectPoints(truth.points3d.reshape(-1, 3), cv2.Rodrigues(camera.R)[0],
                                     camera.t, camera.K, camera.dist)
    assert np.abs(projected.reshape(truth.points2d.shape) - truth.points2d).max() <= 0.01
    np.testing.assert_allclose(pinhole(camera).project(truth.points3d[3]), truth.points2d[3],
                               atol=0.01)
    info = session.video_info()
    assert (info.width, info.height, info.fps) == (160, 120, 30)
    assert sum(1 for _ in session.frames()) == 15
    settings = session.load_settings()  # a --config file with every setting used
    assert settings.synth.duration == 0.5 and settings.synth.seed == 2 and settings.synth.noise
    assert settings.model.path == str(SMALL)
    assert load_config(session.settings_path) == settings


def test_same_seed_same_video(run, tmp_path, small_model):
    args = ("--duration", 0.3, "--noise", "--flicker", "--occlusion", "--blur")
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        assert _synth(run, tmp_path / name, "--seed", seed, *args).exit_code == 0
    frames = {name: np.stack(list(Session(tmp_path / name).frames())) for name in "abc"}
    assert frames["a"].shape == (9, 120, 160, 3)
    assert np.array_equal(frames["a"], frames["b"])
    assert np.abs(frames["a"].astype(int) - frames["c"]).mean() > 2
    assert (tmp_path / "a" / "video.mp4").read_bytes() == (tmp_path / "b" / "video.mp4"
                                                          ).read_bytes()
    assert (tmp_path / "a" / "truth.json").read_bytes() == (tmp_path / "b" / "truth.json"
                                                           ).read_bytes()
    # the rendered frames themselves are bit for bit the same
    model, rig = small_model
    cfg = dataclasses.replace(SynthConfig(), duration=0.2, width=160, height=120, seed=5,
                              noise=True, flicker=True, occlusion=True, blur=True)
    first = [f.image for f in capture.capture(model, rig, cfg)]
    again = [f.image for f in capture.capture(model, rig, cfg)]
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))


@pytest.mark.parametrize("args, message", [
    (("--duration", "-1"), "duration must be > 0"),
    (("--duration", "0"), "duration must be > 0"),
    (("--duration", "nan"), "must be finite"),
    (("--duration", "1e9"), "at most 3600"),
    (("--fps", "0"), "fps must be > 0"),
    (("--width", "161"), "must be even"),
    (("--seed", "-3"), "seed must be > -1"),
    (("--model", "nope.ply"), "nope.ply: no such file"),
])
def test_bad_input_is_one_clear_line_and_writes_nothing(run, tmp_path, args, message):
    out = tmp_path / "s"
    result = run("synth", "--out", out, "--model", SMALL, "--duration", "0.2", *args)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_rolled_camera_turns_the_image_clockwise_about_its_centre():
    rest = synth.default_rest()
    upright, rolled = (capture.helmet_camera(rest, width=640, height=480, fov_deg=45,
                                             distance=0.12, roll_deg=r) for r in (0.0, 25.0))
    a = np.radians(25.0)
    clockwise = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])  # y is down
    centre = upright.K[:2, 2]
    np.testing.assert_allclose(rolled.project(rest),
                               (upright.project(rest) - centre) @ clockwise.T + centre,
                               atol=1e-9)
    assert rolled.project(rest)[4, 1] > rolled.project(rest)[0, 1]  # the right corner lower
    with pytest.raises(InputError, match="roll_deg must be within"):
        capture.check_settings(dataclasses.replace(SynthConfig(), roll_deg=95.0))


def test_bad_out_folder(run, tmp_path):
    afile = tmp_path / "file"
    afile.write_text("x")
    for out, message in ((afile, "not a folder"), (tmp_path / "no" / "s", "does not exist")):
        result = _synth(run, out, "--duration", 0.2)
        lines = result.stderr.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"] and afile.read_text() == "x"


def test_truth_reader_rejects_damaged_files(tmp_path):
    path = tmp_path / "truth.json"
    path.write_text('{"format": "lipanim.truth", "version": 1, "fps": 30, "markers": []}')
    with pytest.raises(InputError, match="markers must be"):
        load_truth(path)


def test_frame_times_cover_the_duration():
    assert len(capture.frame_times(10.0, 30.0)) == 300
    assert len(capture.frame_times(0.01, 30.0)) == 1
    assert math.isclose(capture.frame_times(1.0, 30.0)[-1], 29 / 30)


def test_session_round_trips_truth_and_camera(tmp_path):
    from lipanim.session import Truth, camera_file

    session = Session(tmp_path)
    rng = np.random.default_rng(0)
    truth = Truth(fps=30.0, times=np.arange(4) / 30, points3d=rng.normal(size=(4, 16, 3)),
                  points2d=rng.normal(size=(4, 16, 2)) * 100,
                  visible=rng.uniform(size=(4, 16)) > 0.3)
    session.save_truth(truth)
    back = session.load_truth()
    np.testing.assert_allclose(back.points3d, truth.points3d, atol=1e-8)
    np.testing.assert_allclose(back.points2d, truth.points2d, atol=1e-4)
    assert np.array_equal(back.visible, truth.visible) and back.fps == 30
    camera = capture.helmet_camera(synth.default_rest(), width=64, height=48, fov_deg=40,
                                   distance=0.1)
    session.save_camera(camera_file(camera))
    loaded = pinhole(session.load_camera())
    np.testing.assert_allclose(loaded.K, camera.K)
    np.testing.assert_allclose(loaded.project(synth.default_rest()),
                               camera.project(synth.default_rest()), atol=1e-9)
    data = json.loads(session.camera_path.read_text())
    data["R"] = [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    session.camera_path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="camera.json: R must be a rotation"):
        session.load_camera()


def test_a_killed_synth_leaves_no_temporary_or_partial_file(tmp_path):
    """SIGTERM (`timeout`, a job scheduler) while the video is being written: exit 143, and
    the temporary file is gone (a kill used to leave it)."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-m", "lipanim", "synth", "-q", "--duration", "2",
                             "--out", str(out)], stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(out.glob(".video.*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "synth ended before it was writing its video"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    assert not out.exists() or not [p.name for p in out.iterdir() if p.name.startswith(".")]
