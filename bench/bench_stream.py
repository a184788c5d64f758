"""Live mode (SPEC §7) on the clean session: the sender's stages per frame beside offline
tracking alone, the receiver's playback per frame beside the offline homotopy over all
frames at once, and the bytes a key takes on the wire. Decoding is done before timing."""

import time

import numpy as np

from lipanim import interp, protocol, video
from lipanim.config import Config
from lipanim.formats import load_camera
from lipanim.rigging import DATA, resolve_model
from lipanim.session import Session
from lipanim.stream import LiveSession, PlaybackSettings, _live_keys
from lipanim.track import track


def main() -> list[str]:
    session = Session(DATA / "sample_sessions" / "clean")
    if not session.exists():
        return ["## Live mode", "", f"(skipped: no session at {session.folder})"]
    config, model = Config(), resolve_model(Config())
    camera = load_camera(session.camera_path)
    frames = list(video.read_frames(session.video_path))
    size = (frames[0].shape[1], frames[0].shape[0])
    track(frames[:40], config=config.track)  # compile and warm outside the timed part

    start = time.perf_counter()
    track(frames, config=config.track)
    offline = time.perf_counter() - start
    start = time.perf_counter()
    keys = list(_live_keys(iter(frames), 30.0, model, config, camera, size, pace=False))
    live = time.perf_counter() - start

    messages = [protocol.encode(protocol.key_message(i, k.t, k.points, k.velocities, k.valid))
                for i, k in enumerate(keys)]
    decoded = protocol.Decoder().feed(b"".join(messages))
    start = time.perf_counter()
    player = LiveSession(model.rest_markers, PlaybackSettings(), now=0.0)
    player.handle(protocol.hello_message(8.0), 0.0)
    for message in decoded:
        player.handle(message, 0.0)
        player.advance(0.0)
    played = time.perf_counter() - start
    key_t = np.array([k.t for k in keys])
    start = time.perf_counter()
    interp.interpolate(key_t, np.stack([k.points for k in keys]),
                       np.stack([k.velocities for k in keys]), player.times)
    batch = time.perf_counter() - start
    n = len(frames)
    rows = [("offline tracking alone (`track.track`), baseline 1", n / offline, 1.0),
            ("sender: track forward + calibrate + lift (depth prior) + keys, vs 1", n / live,
             offline / live),
            ("offline homotopy, all frames at once, baseline 2", len(player.times) / batch, 1.0),
            ("receiver: decode, check, homotopy a frame at a time, vs 2",
             len(player.times) / played, batch / played)]
    sizes = [len(m) for m in messages]
    return [
        "## Live mode (clean session, 300 frames decoded beforehand)", "",
        "| step | frames/s | × its baseline | × real time (30 fps) |", "|---|---|---|---|",
        *(f"| {name} | {rate:.0f} | {ratio:.3g} | {rate / 30:.1f} |"
          for name, rate, ratio in rows),
        "", f"A key on the wire: {np.mean(sizes):.0f} bytes (max {max(sizes)}); "
        f"at 8 keys/s {8 * np.mean(sizes) / 1000:.1f} kB/s.",
    ]

if __name__ == "__main__":
    print("\n".join(main()))
