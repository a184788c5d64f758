"""`lipanim stream send / receive` over real sockets: a sample session end to end, a
receiver that outlives bad peers, and the sender's errors."""

import dataclasses
import itertools
import json
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lipanim import interp, protocol, synth
from lipanim.animation import load_animation
from lipanim.config import Config
from lipanim.rigging import resolve_model, rig_for
from lipanim.stream import KeySampler, receive
from lipanim.video import mp4_writer

ROOT = Path(__file__).resolve().parents[1]
CLEAN = ROOT / "data" / "sample_sessions" / "clean"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def template():
    model = resolve_model(Config())
    return model, rig_for(model, Config())


def _start_receiver(tmp_path, *args):
    """`lipanim stream receive --port 0 ARGS` in a subprocess (stdout to tmp_path /
    "stdout.txt"); returns (process, port)."""
    with open(tmp_path / "stdout.txt", "w") as stdout:
        process = subprocess.Popen(
            [sys.executable, "-m", "lipanim", "stream", "receive", "--port", "0",
             *map(str, args)], stdout=stdout, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    lines = []
    for line in process.stderr:
        lines.append(line)
        if "listening on" in line:
            return process, int(line.split("listening on ")[1].split()[0].rsplit(":", 1)[1])
    raise AssertionError("the receiver did not start: " + "".join(lines))


def _pose_error(camera, truth):
    """(camera centre distance mm, rotation angle degrees) between two camera.json dicts."""
    R, t = np.array(camera["R"]), np.array(camera["t"])
    R0, t0 = np.array(truth["R"]), np.array(truth["t"])
    centre = 1000 * np.linalg.norm(R.T @ t - R0.T @ t0)
    angle = np.degrees(np.arccos(np.clip((np.trace(R @ R0.T) - 1) / 2, -1, 1)))
    return centre, angle


def test_calibrate_finds_the_helmet_cameras_pose(run, tmp_path):
    truth = json.loads((CLEAN / "camera.json").read_text())
    intrinsics = {k: v for k, v in truth.items() if k not in ("R", "t")}
    (tmp_path / "intrinsics.json").write_text(json.dumps(intrinsics))
    result = run("calibrate", CLEAN / "video.mp4", "-o", tmp_path / "camera.json",
                 "--camera", tmp_path / "intrinsics.json")
    assert result.exit_code == 0, result.stderr
    assert re.search(r"pose on frame \d+: 0\.0\d\d px reprojection", result.stderr)
    camera = json.loads((tmp_path / "camera.json").read_text())
    centre, angle = _pose_error(camera, truth)
    assert centre < 0.3 and angle < 0.1
    assert camera["K"] == truth["K"]
    text = tmp_path / "notes.mp4"
    text.write_text("not a video")
    bad = run("calibrate", text, "-o", tmp_path / "bad.json")
    assert bad.exit_code == 2 and "notes.mp4: not a readable video" in bad.stderr
    (tmp_path / "small.json").write_text(json.dumps({**intrinsics, "image_size": [320, 240]}))
    bad = run("calibrate", CLEAN / "video.mp4", "-o", tmp_path / "bad.json", "--camera",
              tmp_path / "small.json")
    assert bad.exit_code == 2 and "(320, 240) differs from the video's (640, 480)" in bad.stderr
    assert not (tmp_path / "bad.json").exists()


def test_calibrate_says_when_a_video_looks_mirrored(run, tmp_path):
    from lipanim.video import read_frames

    flipped = tmp_path / "selfie.mp4"
    with mp4_writer(flipped, fps=30, width=640, height=480) as writer:
        for frame in itertools.islice(read_frames(CLEAN / "video.mp4"), 40):
            writer.write(np.ascontiguousarray(frame[:, ::-1]))
    result = run("calibrate", flipped, "-o", tmp_path / "camera.json")
    assert result.exit_code == 0, result.stderr
    assert "the video looks mirrored" in result.stderr and "hflip" in result.stderr
    upright = run("calibrate", CLEAN / "video.mp4", "-o", tmp_path / "camera2.json")
    assert "mirrored" not in upright.stderr and "fit no early frame" not in upright.stderr


def test_a_sample_session_streamed_live_matches_the_truth_and_the_keys_sent(run, tmp_path):
    # the user's steps: calibrate on a video that starts at rest (no intrinsics known), then
    # stream with that pose
    calibrated = run("calibrate", CLEAN / "video.mp4", "-o", tmp_path / "camera.json")
    assert calibrated.exit_code == 0, calibrated.stderr
    receiver, port = _start_receiver(tmp_path, "--once", "--out", "live.usd", "--out",
                                     "live.npz", "--jsonl")
    try:
        sent = run("stream", "send", CLEAN / "video.mp4", "--port", port, "--fast",
                   "--camera", tmp_path / "camera.json", "--keys-out", tmp_path / "sent.json")
        assert sent.exit_code == 0, sent.stderr
        log = receiver.communicate(timeout=60)[1]
    finally:
        receiver.kill()
    assert receiver.returncode == 0, log
    keys = json.loads((tmp_path / "sent.json").read_text())["keys"]
    assert f"bye; {len(keys)} keys" in log and len(keys) > 70
    assert "0 extrapolated" in log and "0 messages dropped" in log
    live = np.load(tmp_path / "live.npz")
    # the receiver played exactly the homotopy of the keys the sender sent
    key_t = np.array([k["t"] for k in keys])
    expected = interp.interpolate(key_t, np.array([k["points"] for k in keys]),
                                  np.array([k["velocities"] for k in keys]), live["times"])
    np.testing.assert_allclose(live["markers"], expected, atol=1e-12)
    np.testing.assert_allclose(live["times"], interp.output_times(key_t[0], key_t[-1], 30.0))
    # against the truth: as close as `animate` gets offline (0.53 mm mean on clean; 0.52
    # measured here)
    truth = json.loads((CLEAN / "truth.json").read_text())["frames"]
    frames = np.rint(live["times"] * 30).astype(int)
    target = np.array([truth[i]["points3d"] for i in frames])
    error_mm = 1000 * np.linalg.norm(live["markers"] - target, axis=-1)
    assert error_mm.mean() < 0.65 and frames[0] < 30 and frames[-1] == 299
    # --jsonl: the same frames, printed as they were made
    printed = [json.loads(line) for line in (tmp_path / "stdout.txt").read_text().splitlines()]
    np.testing.assert_allclose([f["t"] for f in printed], live["times"], atol=1e-12)
    np.testing.assert_allclose([f["markers"] for f in printed], live["markers"], atol=1e-7)
    assert not any(f["extrapolated"] for f in printed)
    usd = load_animation(tmp_path / "live.usd")
    assert usd.points.shape == (len(frames), 53349, 3)
    np.testing.assert_allclose(usd.markers, live["markers"], atol=1e-6)


def _connect(port):
    return socket.create_connection(("127.0.0.1", port), timeout=10)


def _closed_by_peer(connection) -> bool:
    """True once the receiver has closed ``connection`` (it read what it needed)."""
    try:
        while connection.recv(1024):
            pass
    except ConnectionResetError:
        pass
    return True


def test_the_receiver_outlives_bad_peers_and_plays_the_next_sender(template, tmp_path):
    model, rig = template
    config = dataclasses.replace(Config(), stream=dataclasses.replace(
        Config().stream, hello_timeout=0.3, token="s3cret"))
    listening = threading.Event()
    ports, played = [], []

    def serve():
        played.append(receive(model, config, [tmp_path / "live.npz"], host="127.0.0.1",
                              port=0, sessions=2, rig=rig,
                              on_listening=lambda p: (ports.append(p), listening.set())))

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert listening.wait(30)
    port = ports[0]
    hello = protocol.encode(protocol.hello_message(8.0, "s3cret"))
    peers = [
        os.urandom(3000),  # noise: a length prefix out of range sooner or later
        struct.pack(">I", protocol.MAX_MESSAGE + 1) + b"{}",  # oversized
        struct.pack(">I", 10) + b"\xff" * 10 + protocol.encode({"type": "key"}),  # no hello
        protocol.encode(protocol.hello_message(8.0, "wrong")),  # bad token
        protocol.encode({**protocol.hello_message(8.0, "s3cret"), "version": 0}),
        b"",  # silent: closed after the hello timeout
        hello + b'\x00\x00\x00\x20{"type":"key","t":NaN,"seq":1}   ',  # NaN, then vanishes
    ]
    for data in peers:
        with _connect(port) as peer:
            peer.sendall(data)
            if data[:len(hello)] == hello:
                continue  # vanishes without bye
            assert _closed_by_peer(peer)
    assert thread.is_alive()
    # a good sender: synthetic speech on the template's markers
    times = np.arange(60) / 30
    motion = synth.lip_motion(times, rest=model.rest_markers, seed=5)
    sampler, keys = KeySampler(8.0, 30.0), []
    for t, x in zip(times, motion, strict=True):
        keys += sampler.push(t, x, np.ones(16, bool))
    keys += sampler.finish()
    for n in (1, 2):  # two senders in turn
        with _connect(port) as peer:
            peer.sendall(hello)
            for i, key in enumerate(keys[:len(keys) // n]):
                peer.sendall(protocol.encode(protocol.key_message(i, key.t, key.points,
                                                                  key.velocities, key.valid)))
                peer.sendall(protocol.encode({"type": "key", "seq": i}))  # junk between keys
            peer.sendall(protocol.encode(protocol.BYE))
            assert _closed_by_peer(peer)
    thread.join(30)
    assert not thread.is_alive() and played == [2]
    for name, count in (("live.npz", len(keys)), ("live-2.npz", len(keys) // 2)):
        live = np.load(tmp_path / name)
        key_t = np.array([k.t for k in keys[:count]])
        expected = interp.interpolate(key_t, np.stack([k.points for k in keys[:count]]),
                                      np.stack([k.velocities for k in keys[:count]]),
                                      live["times"])
        np.testing.assert_allclose(live["markers"], expected, atol=1e-12)
        assert live["times"][-1] == pytest.approx(key_t[-1])
    assert live["times"][-1] < times[-1] - 0.5


def _one_line_error(result):
    assert result.exit_code == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert "Traceback" not in result.stderr
    return lines[-1]


def test_the_sender_says_in_one_line_what_stops_it(run, tmp_path):
    port = _free_port()  # nobody listens there
    keys = tmp_path / "sent.json"
    error = _one_line_error(run("stream", "send", CLEAN / "video.mp4", "--port", port,
                                "--fast", "--keys-out", keys))
    assert f"cannot connect to the receiver at 127.0.0.1:{port}" in error
    assert not keys.exists()
    text = tmp_path / "notes.mp4"
    text.write_text("not a video")
    assert "notes.mp4: not a readable video" in _one_line_error(
        run("stream", "send", text, "--port", port))
    grey = tmp_path / "grey.mp4"
    with mp4_writer(grey, fps=30, width=64, height=48) as writer:
        for _ in range(5):
            writer.write(np.full((48, 64, 3), 128, np.uint8))
    assert "grey.mp4: found 0 green blobs" in _one_line_error(
        run("stream", "send", grey, "--port", port))
    assert "camera 7: cannot be opened" in _one_line_error(
        run("stream", "send", "7", "--port", port))
    assert "port 70000" in _one_line_error(run("stream", "send", grey, "--port", 70000))


def test_the_sender_reads_a_video_that_never_shows_all_16_again(run, tmp_path):
    """As `lipanim track` does: a video file whose inner markers stay hidden is labelled
    from the outer 8 and the others in view, read again (then it wants the receiver)."""
    from .trackframes import mouth_motion, render

    truth = mouth_motion(40, seed=1)
    visible = np.ones(truth.shape[:2], dtype=bool)
    visible[:, [9, 11]] = False
    video = tmp_path / "curled.mp4"
    with mp4_writer(video, fps=30, width=640, height=480) as writer:
        for frame in render(truth, visible, noise=2.0):
            writer.write(frame)
    port = _free_port()  # nobody listens there
    result = run("stream", "send", video, "--port", port, "--fast")
    assert f"cannot connect to the receiver at 127.0.0.1:{port}" in _one_line_error(result)
    assert "no frame shows all 16 markers (at most 14); reading it again" in result.stderr
    assert "with inner_1, inner_3 not in view" in result.stderr


def test_the_sender_and_calibrate_say_when_the_mouth_looks_upside_down(run, tmp_path):
    # a camera mounted upside down: the lips read swapped (then the sender wants the receiver)
    from lipanim.video import read_frames

    turned = tmp_path / "upside_down.mp4"
    with mp4_writer(turned, fps=30, width=640, height=480) as writer:
        for frame in itertools.islice(read_frames(CLEAN / "video.mp4"), 60):
            writer.write(np.ascontiguousarray(frame[::-1, ::-1]))
    port = _free_port()  # nobody listens there
    result = run("stream", "send", turned, "--port", port, "--fast")
    assert f"cannot connect to the receiver at 127.0.0.1:{port}" in _one_line_error(result)
    assert "upside_down.mp4: the mouth looks upside down" in result.stderr
    result = run("calibrate", turned, "-o", tmp_path / "camera.json")
    assert "upside_down.mp4: the mouth looks upside down" in result.stderr


def test_a_receiver_that_refuses_the_sender_stops_it_with_an_error(run, tmp_path):
    receiver, port = _start_receiver(tmp_path, "--out", "live.npz", "--token", "s3cret")
    try:
        result = run("stream", "send", CLEAN / "video.mp4", "--port", port, "--fast")
        error = _one_line_error(result)
        assert f"the receiver at 127.0.0.1:{port} closed the connection" in error
    finally:
        receiver.terminate()
        log = receiver.communicate(timeout=30)[1]
    assert "wrong or missing token" in log and not (tmp_path / "live.npz").exists()


def test_the_receiver_refuses_bad_options(run, tmp_path):
    assert "nothing to write" in _one_line_error(run("stream", "receive"))
    assert "nope.txt" in _one_line_error(run("stream", "receive", "--out", "nope.txt"))
    assert "missing/live.usd" in _one_line_error(
        run("stream", "receive", "--out", tmp_path / "missing" / "live.usd"))
    config = tmp_path / "slack.yaml"
    config.write_text("stream:\n  slack: -0.1\n")
    assert "stream.slack must be >= 0" in _one_line_error(
        run("stream", "receive", "--out", tmp_path / "a.npz", "--config", config))
    assert "port 70000 is outside" in _one_line_error(
        run("stream", "receive", "--out", tmp_path / "a.npz", "--port", 70000))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert f"cannot listen on 127.0.0.1:{port}" in _one_line_error(
            run("stream", "receive", "--out", tmp_path / "a.npz", "--port", port))


def test_a_camera_file_without_a_pose_has_its_pose_solved_with_its_intrinsics(run, tmp_path):
    from lipanim.formats import camera_json, load_camera

    truth = json.loads((CLEAN / "camera.json").read_text())
    (tmp_path / "intrinsics.json").write_text(json.dumps(
        {k: v for k, v in truth.items() if k not in ("R", "t")}))
    camera = load_camera(tmp_path / "intrinsics.json")
    assert not camera.posed and load_camera(CLEAN / "camera.json").posed
    assert "R" not in json.loads(camera_json(camera))
    receiver, port = _start_receiver(tmp_path, "--once", "--out", "live.npz")
    try:
        sent = run("stream", "send", CLEAN / "video.mp4", "--port", port, "--fast",
                   "--camera", tmp_path / "intrinsics.json")
        receiver.communicate(timeout=60)
    finally:
        receiver.kill()
    assert sent.exit_code == 0, sent.stderr
    assert "camera calibrated on frame" in sent.stderr
    assert "the mouth is not at rest in the first tracked frames" in sent.stderr


def test_a_camera_source_gives_rgb_frames_stamped_as_they_are_read(monkeypatch):
    import cv2

    from lipanim import stream, video

    clip = list(itertools.islice(video.read_frames(CLEAN / "video.mp4"), 5))

    class FakeCamera:  # what cv2.VideoCapture(0) gives: BGR frames, then read() fails
        def __init__(self, index):
            self.index, self.frames = index, [f[:, :, ::-1].copy() for f in clip]

        def isOpened(self):
            return self.index == 0

        def get(self, prop):
            return {cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_FRAME_WIDTH: 640,
                    cv2.CAP_PROP_FRAME_HEIGHT: 480}[prop]

        def read(self):
            time.sleep(0.01)
            return (True, self.frames.pop(0)) if self.frames else (False, None)

        def release(self):
            pass

    monkeypatch.setattr(cv2, "VideoCapture", FakeCamera)
    frames, info, stamps = stream._open_source("0")
    assert (info.fps, info.width, info.height) == (30.0, 640, 480)
    read = list(frames)
    assert len(read) == 5 and all((a == b).all() for a, b in zip(read, clip, strict=True))
    assert stamps[0] == 0 and (np.diff(stamps) >= 0.009).all()
