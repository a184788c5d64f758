"""Tracking on the rendered sample sessions (data/sample_sessions/{clean,noisy,hard}).

Skipped where a session is missing. The floors asserted are what the tracker achieves today;
the tests named ``test_goal_*`` are issue 5's goals.
"""

from pathlib import Path

import cv2
import numpy as np
import pytest

from lipanim import track as tr
from lipanim import video
from lipanim.config import TrackConfig
from lipanim.evaluate import evaluate
from lipanim.session import load_truth

from .trackframes import ping_pong

SESSIONS = Path(__file__).resolve().parents[1] / "data" / "sample_sessions"
# name: (largest RMSE px, largest number of identity swaps, least detection rate)
FLOORS = {"clean": (0.2, 2, 0.88), "noisy": (0.45, 2, 0.9), "hard": (0.55, 2, 0.78)}
_cache = {}


def _tracked(name: str) -> tuple:
    """(points (T, 16, 2) px, truth) of the sample session ``name``, tracked once."""
    folder = SESSIONS / name
    if not (folder / "video.mp4").exists() or not (folder / "truth.json").exists():
        pytest.skip(f"no sample session {folder}")
    if name not in _cache:
        truth = load_truth(folder / "truth.json")
        points, _ = tr.track(video.read_frames(folder / "video.mp4"), config=TrackConfig())
        n = min(len(points), len(truth.points2d))
        _cache[name] = points[:n], truth
    return _cache[name]


def _result(name: str) -> dict:
    points, truth = _tracked(name)
    n = len(points)
    return evaluate(points, truth.points2d[:n], truth.visible[:n])


@pytest.mark.parametrize("name", sorted(FLOORS))
def test_sample_session_tracking(name):
    rmse, swaps, detection = FLOORS[name]
    result = _result(name)
    assert result["rmse_px_all"] <= rmse
    assert result["identity_swaps"] <= swaps
    assert result["detection_rate"] >= detection


def test_the_lips_inner_markers_are_tracked_while_the_lips_are_pressed_together():
    # the inner markers of a column, both visible and nearer than 9 px (1.3 sticker radii:
    # what the tracker once had to drop as one sticker over the other) while the lips are
    # closed, are found in over half of those frames (1 in 20 before), close to where they
    # are. Not yet in the first ten, tracked backwards from the first labelled frame, where
    # the pairs' fits are not trusted.
    points, truth = _tracked("clean")
    n = len(points)
    found, error, later = [], [], []
    for upper, lower in tr._ACROSS_PAIRS:
        gap = np.linalg.norm(truth.points2d[:n, upper] - truth.points2d[:n, lower], axis=1)
        pressed = (gap < 9.0) & truth.visible[:n, upper] & truth.visible[:n, lower]
        pair = [upper, lower]
        found.append(np.isfinite(points[pressed][:, pair, 0]).ravel())
        error.append(np.linalg.norm(points[pressed][:, pair]
                                    - truth.points2d[:n][pressed][:, pair], axis=-1).ravel())
        later.append(np.repeat(np.flatnonzero(pressed) >= 10, 2))
    found, error, later = map(np.concatenate, (found, error, later))
    assert later.sum() >= 120  # marker-frames: the session closes its lips for over a second
    assert found[later].mean() >= 0.5  # 0.05 before
    assert np.sqrt(np.nanmean(error**2)) <= 0.6


@pytest.mark.parametrize("name", ["clean", "noisy"])
def test_hidden_markers_reported_are_where_they_are(name):
    # markers the truth calls hidden (under half of the disc uncovered, or seen at under a
    # tenth of its area) and that are still reported lie within a few px of their true
    # place: a half-hidden sticker, not a misplaced one
    result = _result(name)
    assert result["hidden_misplaced"] <= 0.1 * max(result["false_detections"], 1)


def test_goal_rmse_noisy():
    assert _result("noisy")["rmse_px_all"] <= 0.5


def test_goal_rmse_clean():
    assert _result("clean")["rmse_px_all"] <= 0.15


@pytest.mark.parametrize("name", ["clean", "noisy", "hard"])
def test_goal_no_swaps(name):
    assert _result(name)["identity_swaps"] == 0


@pytest.mark.parametrize("name", ["clean", "noisy", "hard"])
def test_goal_occluded_markers_reported_lost(name):
    assert _result(name)["false_detections"] == 0


def _a_minute(name: str) -> dict:
    """:func:`evaluate` of the sample session ``name`` played forward and backward to a
    minute (1,800 frames, the same arrays), tracked once: a user's video runs for minutes,
    and from the second pass on the tracker's state (its shape model, the stickers' sizes
    and shapes) comes from more frames."""
    folder = SESSIONS / name
    if not (folder / "video.mp4").exists() or not (folder / "truth.json").exists():
        pytest.skip(f"no sample session {folder}")
    if ("minute", name) not in _cache:
        frames = list(video.read_frames(folder / "video.mp4"))
        truth = load_truth(folder / "truth.json")
        index = ping_pong(len(frames), 1800)
        points, _ = tr.track([frames[i] for i in index], config=TrackConfig())
        _cache["minute", name] = evaluate(points, truth.points2d[index], truth.visible[index])
    return _cache["minute", name]


@pytest.mark.parametrize("name", ["clean", "noisy", "hard"])
def test_a_minute_of_video_keeps_every_identity(name):
    # no swap and no hidden marker reported over a minute, and as many found as in its 10 s
    # (hard had its hidden left outer corner on the inner one's sticker for a frame in two
    # passes, and 5 partly hidden marker-frames reported 4-5 px off: _Tracker._corner_unsure,
    # LOPSIDED_AREA)
    minute = _a_minute(name)
    assert minute["identity_swaps"] == 0
    assert minute["false_detections"] == 0
    assert minute["detection_rate"] >= _result(name)["detection_rate"] - 0.01


@pytest.mark.parametrize("name", ["clean", "noisy", "hard"])
def test_a_minute_of_video_is_as_accurate_as_its_first_ten_seconds(name):
    # hard was not (0.382 px against 0.359) until pair fits' ellipses were kept no longer
    # than a disc's and a refit could move a centre further to mend a long one
    # (_Tracker._usual_length, REFIT_MOVE_LONG): at its frame 191 a fit of the left corner's
    # two stickers, both lost, gave the outer one a 12 px semi-major axis (9 before), and
    # the refits that would have mended it were refused, so the refinement held the outer
    # corner 5 px off for 6 frames in the second and third passes (docs/tracking.md)
    assert _a_minute(name)["rmse_px_all"] <= _result(name)["rmse_px_all"] + 0.02


@pytest.mark.parametrize("degrees", [30, -30])
def test_a_camera_rolled_about_its_axis_tracks_as_an_upright_one(degrees):
    # a helmet camera mounted askew, a head tilted: the clean session turned about the image
    # centre. The image's x order alone labelled no frame right beyond 20 degrees.
    folder = SESSIONS / "clean"
    if not (folder / "video.mp4").exists():
        pytest.skip(f"no sample session {folder}")
    truth = load_truth(folder / "truth.json")
    frames = list(video.read_frames(folder / "video.mp4"))
    h, w = frames[0].shape[:2]
    turn = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), degrees, 1.0)
    turned = truth.points2d @ turn[:, :2].T + turn[:, 2]
    for frame in range(0, len(turned), 10):
        np.testing.assert_array_equal(tr.label_markers(turned[frame]), np.arange(16))
    points, _ = tr.track(cv2.warpAffine(f, turn, (w, h), borderMode=cv2.BORDER_REFLECT)
                         for f in frames)
    result = evaluate(points, turned, truth.visible)
    assert result["identity_swaps"] == 0
    assert result["rmse_px_all"] < 0.2
    assert result["detection_rate"] > 0.9


def test_a_camera_at_15_fps_keeps_every_identity():
    # every other frame of clean (a webcam in dim light): the lips move twice as far a frame,
    # the jaw opening before the mouth's shape model has formed (0.120 px, 88 % found,
    # session 24; the rows aligned by one affine map alone: 0.144 px, 87.6 %)
    folder = SESSIONS / "clean"
    if not (folder / "video.mp4").exists():
        pytest.skip(f"no sample session {folder}")
    truth = load_truth(folder / "truth.json")
    frames = list(video.read_frames(folder / "video.mp4"))[::2]
    points, _ = tr.track(frames)
    result = evaluate(points, truth.points2d[::2], truth.visible[::2])
    assert result["identity_swaps"] == 0
    assert result["false_detections"] == 0
    assert result["rmse_px_all"] < 0.15
    assert result["detection_rate"] > 0.85


@pytest.mark.parametrize("kind", ["opencv-mp4v", "vp9"])
def test_video_from_other_encoders_tracks_as_well(kind, tmp_path):
    # the clean session's first 150 frames encoded again: by OpenCV's own VideoWriter (MPEG-4
    # Part 2, what a generator written with OpenCV makes) and as VP9 in WebM (no frame count
    # in the container): sub-pixel, no swap, as found as the H.264 original
    folder = SESSIONS / "clean"
    if not (folder / "video.mp4").exists():
        pytest.skip(f"no sample session {folder}")
    import av

    truth = load_truth(folder / "truth.json")
    frames = list(video.read_frames(folder / "video.mp4"))[:150]
    if kind == "opencv-mp4v":
        path = tmp_path / "clip.mp4"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (640, 480))
        assert writer.isOpened()
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.release()
    else:
        path = tmp_path / "clip.webm"
        with av.open(str(path), "w") as container:
            stream = container.add_stream("libvpx-vp9", rate=30)
            stream.width, stream.height, stream.pix_fmt = 640, 480, "yuv420p"
            stream.options = {"crf": "30", "b": "0", "deadline": "realtime", "cpu-used": "8"}
            for frame in frames:
                container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
            container.mux(stream.encode())
    assert video.probe(path).frames == 150
    points, _ = tr.track(video.read_frames(path), config=TrackConfig())
    result = evaluate(points, truth.points2d[:150], truth.visible[:150])
    assert result["rmse_px_all"] < 0.3 and result["identity_swaps"] == 0
    assert result["detection_rate"] > 0.9 and result["false_detections"] == 0


def _write_turned(path, frames, turns: int, rotation: int) -> None:
    """``frames`` stored turned by ``turns`` quarter turns counter-clockwise, with a display
    rotation of ``rotation`` degrees (counter-clockwise) in the file, as a phone writes."""
    import av

    stored = [np.ascontiguousarray(np.rot90(f, turns)) for f in frames]
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=30)
        stream.height, stream.width = stored[0].shape[:2]
        stream.pix_fmt, stream.options = "yuv420p", {"crf": "18"}
        if rotation:
            stream.set_display_rotation(rotation)
        for frame in stored:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def test_a_video_stored_on_its_side_is_read_as_it_is_shown(tmp_path):
    # a phone held upright stores its frames on their side with a display rotation: read
    # turned as players show them, it tracks as the upright session
    folder = SESSIONS / "clean"
    if not (folder / "video.mp4").exists():
        pytest.skip(f"no sample session {folder}")
    truth = load_truth(folder / "truth.json")
    frames = list(video.read_frames(folder / "video.mp4"))[:100]
    path = tmp_path / "phone.mp4"
    _write_turned(path, frames, turns=-1, rotation=90)  # stored turned clockwise
    info = video.probe(path)
    assert (info.width, info.height, info.frames) == (640, 480, 100)
    first = next(video.read_frames(path))
    assert first.shape == (480, 640, 3) and np.abs(first.astype(int) - frames[0]).mean() < 2
    tracks = tr.track_video(path)
    assert tracks.image_size == (640, 480)
    result = evaluate(tracks.points, truth.points2d[:100], truth.visible[:100])
    assert result["rmse_px_all"] < 0.3 and result["identity_swaps"] == 0
    assert result["detection_rate"] > 0.9


def test_a_mouth_upside_down_is_warned_about(tmp_path, caplog):
    # a camera mounted upside down: the lips read swapped (the Cupid's bow below), every
    # marker labelled wrongly; the warning says how to turn the video
    folder = SESSIONS / "clean"
    if not (folder / "video.mp4").exists():
        pytest.skip(f"no sample session {folder}")
    frames = list(video.read_frames(folder / "video.mp4"))[:100]
    path = tmp_path / "upside_down.mp4"
    _write_turned(path, frames, turns=2, rotation=0)
    with caplog.at_level("WARNING", logger="lipanim"):
        tr.track_video(path)
    assert "upside_down.mp4: the mouth looks upside down" in caplog.text
    assert "-display_rotation 180" in caplog.text
    upright, _ = tr.track(frames)
    turned, _ = tr.track(np.ascontiguousarray(np.rot90(f, 2)) for f in frames)
    assert tr.bow_depth(upright) > 0.04 and tr.bow_depth(turned) < -0.04
    assert tr.bow_depth(upright[:5]) is None  # too few frames to tell
    caplog.clear()
    _write_turned(path, frames, turns=2, rotation=180)  # shown turned back: upright
    with caplog.at_level("WARNING", logger="lipanim"):
        tracks = tr.track_video(path)
    assert "upside down" not in caplog.text
    truth = load_truth(folder / "truth.json")
    result = evaluate(tracks.points, truth.points2d[:100], truth.visible[:100])
    assert result["rmse_px_all"] < 0.3 and result["identity_swaps"] == 0
