"""Live mode (SPEC §7): the paper's sender and receiver over TCP.

The sender tracks the markers a frame at a time, lifts them to 3D on the face model and
sends keys (every 1/key_rate s, with 3D velocities); the receiver interpolates them with the
homotopy, one key interval behind so it can, extrapolates with the last velocity when a key
is late, and deforms the face (point caches written when the sender says bye or vanishes).

The logic is pure, with clocks passed in: :class:`KeySampler` (lifted frames → keys) on the
sender's side, :class:`LiveSession` (messages → output frames, on time) on the receiver's.
Only :func:`send` and :func:`receive`, at the bottom, touch sockets.
"""

import contextlib
import hmac
import itertools
import logging
import math
import select
import socket
import time
from bisect import bisect_right
from collections import Counter, deque
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from lipanim import interp, protocol
from lipanim.config import Config
from lipanim.errors import InputError, in_file
from lipanim.markers import N_MARKERS
from lipanim.progress import counting
from lipanim.progress import progress as progress_bar

log = logging.getLogger("lipanim")

TIME_EPS = 1e-9  # s
MAX_KEY_GAP = 2.0  # s: a key later than this after the one before is dropped
LOGGED_DROPS = 10  # messages dropped per connection that are logged one by one
CLOCK_MEMORY = 5.0  # s of keys whose arrival sets the receiver's playback clock
STATUS_EVERY = 10.0  # s between the receiver's status lines while a sender plays


# --- sender: lifted frames → keys ---------------------------------------------------------------


@dataclass(frozen=True)
class LiveKey:
    """A key as sent: time ``t`` s, ``points`` (16, 3) m (NaN: no estimate), ``velocities``
    (16, 3) m/s, ``valid`` (16,) bool (tracked in that frame)."""

    t: float
    points: np.ndarray
    velocities: np.ndarray
    valid: np.ndarray


class KeySampler:
    """Keys every 1/``key_rate`` s from lifted frames arriving in order, as `animate` samples
    them: the frame nearest to t0 + k / key_rate (t0 the first frame's time), its velocity
    the slope of a degree-``order`` polynomial fitted to the frames within ±``half_window``
    s (``interp.dense_velocities``). So a key leaves ``half_window`` after its time. Where
    too few frames hold a marker, its velocity is the slope from the key before, else zero.
    """

    def __init__(self, key_rate: float, fps: float, *, half_window: float = 0.1,
                 order: int = 2):
        self.key_rate, self.fps = key_rate, fps
        self.half_window, self.order = half_window, order
        keep = math.ceil((2 * half_window + 2 / key_rate) * fps) + 4
        self._frames = deque(maxlen=keep)  # (t, points (16, 3), valid (16,))
        self._waiting = deque()  # frames chosen as keys, waiting for their velocity window
        self._t0 = None
        self._next = 0
        self._last = None  # the last key made

    def push(self, t: float, points: np.ndarray, valid: np.ndarray) -> list[LiveKey]:
        """Add the frame at ``t`` s: its lifted ``points`` (16, 3) m, NaN where unknown, and
        ``valid`` (16,); returns the keys whose velocity window is now complete."""
        frame = (float(t), np.array(points, dtype=np.float64), np.array(valid, dtype=bool))
        self._frames.append(frame)
        if self._t0 is None:
            self._t0 = frame[0]
        half_frame = 0.5 / self.fps
        if frame[0] >= self._ideal(self._next) - half_frame - TIME_EPS:
            self._waiting.append(frame)
            while self._ideal(self._next) - half_frame <= frame[0] + TIME_EPS:
                self._next += 1
        ready = []
        while self._waiting and frame[0] >= self._waiting[0][0] + self.half_window - TIME_EPS:
            ready.append(self._key(self._waiting.popleft()))
        return ready

    def finish(self) -> list[LiveKey]:
        """The keys still waiting, with the frames there are, and the last frame as a key
        (as `animate` ends on it)."""
        if self._frames:
            last = self._frames[-1]
            made = (self._waiting[-1][0] if self._waiting
                    else self._last.t if self._last is not None else -math.inf)
            if last[0] > made + TIME_EPS:
                self._waiting.append(last)
        return [self._key(self._waiting.popleft()) for _ in range(len(self._waiting))]

    def _ideal(self, k: int) -> float:
        return self._t0 + k / self.key_rate

    def _key(self, frame) -> LiveKey:
        t, points, valid = frame
        times = np.array([f[0] for f in self._frames])
        dense = np.stack([f[1] for f in self._frames])
        v = interp.dense_velocities(times, dense, np.array([t]), half_window=self.half_window,
                                    order=self.order)[0]
        if self._last is not None:
            slope = (points - self._last.points) / (t - self._last.t)
            v = np.where(np.isnan(v), slope, v)
        v = np.where(np.isfinite(points) & np.isnan(v), 0.0, v)
        self._last = LiveKey(t, points, v, valid & np.isfinite(points).all(axis=1))
        return self._last


def held(points: np.ndarray, velocities: np.ndarray, before: np.ndarray):
    """A key's (16, 3) points and velocities with each unknown (NaN) marker held where it
    was, at ``before`` (16, 3) m, with zero velocity: how the receiver plays it."""
    unknown = ~np.isfinite(points).all(axis=1)
    return (np.where(unknown[:, None], before, points),
            np.where(unknown[:, None], 0.0, velocities))


# --- receiver: messages → output frames ---------------------------------------------------------


@dataclass(frozen=True)
class PlaybackSettings:
    """The receiver's settings: output ``fps``, the homotopy's ``blend_n`` and ``mode``,
    ``slack`` s waited beyond a key interval, ``max_extrapolation`` s, the timeouts (s) and
    the shared ``token`` ('' = none)."""

    fps: float = 30.0
    blend_n: float = 0.0
    mode: str = "paper"
    slack: float = 0.05
    max_extrapolation: float = 0.25
    hello_timeout: float = 5.0
    idle_timeout: float = 10.0
    max_seconds: float = 300.0
    token: str = ""


def playback_settings(config: Config) -> PlaybackSettings:
    """The receiver's settings from the config (InputError for a negative wait)."""
    s = config.stream
    for name in ("slack", "max_extrapolation"):
        if getattr(s, name) < 0:
            raise InputError(f"stream.{name} must be >= 0, got {getattr(s, name)}")
    return PlaybackSettings(fps=config.animate.fps, blend_n=config.interp.blend_n,
                            mode=config.interp.mode, slack=s.slack,
                            max_extrapolation=s.max_extrapolation,
                            hello_timeout=s.hello_timeout, idle_timeout=s.idle_timeout,
                            max_seconds=s.max_seconds, token=s.token)


class LiveSession:
    """One sender's connection at the receiver; every method takes ``now`` (s, a monotonic
    clock) instead of reading one.

    :meth:`handle` each message (or the ValueError of an unreadable one); :meth:`advance`
    makes the output frames that are due: frame i, at t0 + i / fps (t0 the first key's
    time), is made by the homotopy once a key at or after it has arrived, or by
    extrapolating the last key (its velocity, for at most ``max_extrapolation`` s, then
    held) once the wall clock passes its deadline: t + one key interval + ``slack`` on the
    keys' clock. That clock is the latest any key of the last :data:`CLOCK_MEMORY` s
    arrived (arrival − t): after the link stalls, playback waits that much longer, so the
    keys after the stall are interpolated again, and it catches up once the stall is
    forgotten. ``closing`` says why the connection must be closed (else None: a bad start,
    or ``max_seconds`` of frames made), ``ended`` that the sender said bye. ``times`` (N,),
    ``markers`` (N, 16, 3) m and ``extrapolated`` (N,) are the frames made so far.
    """

    def __init__(self, rest_markers: np.ndarray, settings: PlaybackSettings, *, now: float,
                 on_frame=None):
        self.rest_markers = np.asarray(rest_markers, dtype=np.float64)
        self.settings = settings
        self.on_frame = on_frame  # called with (t, markers (16, 3), extrapolated) per frame
        self.hello: protocol.Hello | None = None
        self.keys: list[protocol.Key] = []
        self.closing: str | None = None
        self.ended = False
        self.dropped = Counter()
        self._times, self._markers, self._extrapolated, self._made = [], [], [], []
        self._key_t: list[float] = []
        self._frame = None
        self._anchor = None  # the first key's arrival − its t
        self._offsets = deque()  # (t, arrival − t) of the keys of the last CLOCK_MEMORY s
        self._opened = self._heard = now

    # messages

    def handle(self, message, now: float) -> None:
        """Take one decoded message (dict) or the ValueError of an unreadable one. Only a
        message taken (not dropped) counts against the idle timeout."""
        if isinstance(message, ValueError):
            return self._drop(f"unreadable message: {message}")
        kind = message["type"]
        if self.hello is None:
            if kind != "hello":
                self.closing = f"the first message must be a hello, got {kind!r}"
                return
            try:
                hello = protocol.parse_hello(message)
            except ValueError as e:
                self.closing = f"bad hello: {e}"
                return
            if self.settings.token and not hmac.compare_digest(
                    (hello.token or "").encode(), self.settings.token.encode()):
                self.closing = "wrong or missing token"
                return
            self.hello, self._heard = hello, now
            return
        if kind == "key":
            try:
                key = protocol.parse_key(message)
            except ValueError as e:
                return self._drop(f"bad key: {e}")
            reason = self._add(key, now)
            if reason:
                self._drop(f"key {key.seq} dropped: {reason}")
            else:
                self._heard = now
        elif kind == "bye":
            self.ended = True
        elif kind == "hello":
            self._drop("a second hello")
        else:
            self._drop(f"unknown message type {kind!r}")

    def _add(self, key: protocol.Key, now: float) -> str | None:
        if self.keys:
            last = self.keys[-1]
            if key.seq <= last.seq:
                return f"out of order (after key {last.seq})"
            if key.t <= last.t + TIME_EPS:
                return f"t {key.t:.6g} s is not after the last key's {last.t:.6g} s"
            if key.t > last.t + max(MAX_KEY_GAP, 2 / self.hello.key_rate):
                return f"t {key.t:.6g} s jumps more than {MAX_KEY_GAP:g} s past the last key"
        before = self.keys[-1].points if self.keys else self.rest_markers
        points, velocities = held(key.points, key.velocities, before)
        self.keys.append(replace(key, points=points, velocities=velocities))
        self._key_t.append(key.t)
        self._offsets.append((key.t, now - key.t))
        while self._offsets[0][0] < key.t - CLOCK_MEMORY:
            self._offsets.popleft()
        if self._anchor is None:
            self._anchor = now - key.t
            self._frame = interp.fit_mouth_frame(points)
        return None

    def _drop(self, reason: str) -> None:
        total = sum(self.dropped.values())
        if total < LOGGED_DROPS:
            log.warning("dropped: %s", reason)
        elif total == LOGGED_DROPS:
            log.warning("dropping more messages; the rest are counted, not logged")
        self.dropped[reason.split(":")[0]] += 1

    # timing

    def timed_out(self, now: float) -> str | None:
        """Why the connection should be closed for silence, if it should."""
        s = self.settings
        if self.hello is None and now - self._opened > s.hello_timeout:
            return f"no hello within {s.hello_timeout:g} s"
        if now - self._heard > s.idle_timeout:
            return f"no message taken for {s.idle_timeout:g} s"
        return None

    def wait(self, now: float) -> float:
        """Seconds until something is due: the next frame's deadline or a timeout."""
        s = self.settings
        limits = [self._heard + s.idle_timeout - now]
        if self.hello is None:
            limits.append(self._opened + s.hello_timeout - now)
        if self.keys:
            limits.append(self._deadline(self._next_time()) - now)
        return max(min(limits), 0.0)

    def _next_time(self) -> float:
        return self.keys[0].t + len(self._times) / self.settings.fps

    def _deadline(self, t: float) -> float:
        clock = max(offset for _, offset in self._offsets)
        return clock + t + 1 / self.hello.key_rate + self.settings.slack

    # frames

    def advance(self, now: float) -> int:
        """Make the frames that are due; returns how many."""
        made, most = 0, round(self.settings.max_seconds * self.settings.fps)
        while self.keys and not self.closing:
            if len(self._times) >= most:
                self.closing = f"{self.settings.max_seconds:g} s played (stream.max_seconds)"
                break
            t = self._next_time()
            if t <= self.keys[-1].t + TIME_EPS:
                markers, extrapolated = self._interpolate(t), False
            elif now >= self._deadline(t):
                markers, extrapolated = self._extrapolate(t), True
            else:
                break
            self._times.append(t)
            self._markers.append(markers)
            self._extrapolated.append(extrapolated)
            self._made.append(now)
            if self.on_frame is not None:
                self.on_frame(t, markers, extrapolated)
            made += 1
        return made

    def finish(self) -> int:
        """Make the frames up to the last key (the sender is gone: nothing is late now)."""
        return self.advance(-math.inf)

    def _interpolate(self, t: float) -> np.ndarray:
        if len(self.keys) == 1:
            return self.keys[0].points.copy()
        k = min(max(bisect_right(self._key_t, t) - 1, 0), len(self.keys) - 2)
        a, b = self.keys[k], self.keys[k + 1]
        s = self.settings
        return interp.interpolate(
            np.array([a.t, b.t]), np.stack([a.points, b.points]),
            np.stack([a.velocities, b.velocities]), np.array([t]), n=s.blend_n, mode=s.mode,
            frame=self._frame)[0]

    def _extrapolate(self, t: float) -> np.ndarray:
        last = self.keys[-1]
        return last.points + last.velocities * min(t - last.t, self.settings.max_extrapolation)

    def lag(self) -> np.ndarray:
        """(N,) s each frame was made after its time on the first key's clock (its arrival
        at t0); NaN for frames made after the sender had gone."""
        if not self.keys:
            return np.zeros(0)
        made = np.array(self._made, dtype=np.float64)
        made[~np.isfinite(made)] = np.nan
        return made - (self._anchor + self.times)

    @property
    def times(self) -> np.ndarray:
        return np.array(self._times)

    @property
    def markers(self) -> np.ndarray:
        return np.array(self._markers).reshape(-1, N_MARKERS, 3)

    @property
    def extrapolated(self) -> np.ndarray:
        return np.array(self._extrapolated, dtype=bool)


# --- socket edges -------------------------------------------------------------------------------


def _address(host: str, port: int) -> str:
    return f"{host}:{port}"


def check_port(port: int) -> None:
    if not 0 <= port <= 65535:
        raise InputError(f"port {port} is outside 0 … 65535")


def send(source: str, model, config: Config, *, host: str, port: int, camera_path=None,
         realtime: bool = True, keys_out=None, token: str = "", progress: bool = False) -> int:
    """Track ``source`` (a video file, or a camera index for OpenCV), lift and sample keys,
    and send them to the receiver at ``host``:``port``. Paced at the video's frame rate
    when ``realtime`` (as a camera would be). Returns the number of keys sent.

    InputError (one line) when the source cannot be read or tracked, the receiver cannot
    be reached, or it closes the connection.
    """
    from lipanim import video
    from lipanim.files import write_atomic
    from lipanim.formats import Keys, keys_json, load_camera
    from lipanim.track import TrackingError, fewest_instead

    check_port(port)
    frames, info, stamps = _open_source(source)
    camera = load_camera(camera_path, (info.width, info.height)) if camera_path else None
    where = _address(host, port)
    sent: list[LiveKey] = []
    started = time.monotonic()
    with progress_bar(progress and info.frames > 300, info.frames, "streaming") as advance:
        def live(frames, fewest):
            return _live_keys(counting(frames, advance), info.fps, model, config, camera,
                              (info.width, info.height), pace=realtime and stamps is None,
                              stamps=stamps, fewest=fewest,
                              source=f"camera {source}" if stamps is not None else source)

        keys = live(frames, N_MARKERS)
        try:
            try:
                first = next(keys)  # labelled and calibrated: now the receiver is wanted
            except TrackingError as e:
                if stamps is not None:  # a camera: it cannot be read again
                    raise
                keys = live(video.read_frames(source), fewest_instead(e, source))
                first = next(keys)
            with _connected(host, port) as transmit:
                transmit(protocol.hello_message(config.animate.key_rate, token or None), 0)
                log.info("sending to %s: %g keys/s from %s", where, config.animate.key_rate,
                         source)
                for key in itertools.chain([first], keys):
                    transmit(protocol.key_message(len(sent), key.t, key.points,
                                                  key.velocities, key.valid), len(sent))
                    sent.append(key)
                transmit(protocol.BYE, len(sent))
        except TrackingError as e:
            raise in_file(source, str(e)) from None
    log.info("sent %d keys in %.1f s", len(sent), time.monotonic() - started)
    if keys_out is not None and len(sent) >= 2:
        points, velocities, before = [], [], model.rest_markers
        for key in sent:
            p, v = held(key.points, key.velocities, before)
            points.append(p)
            velocities.append(v)
            before = p
        write_atomic(keys_out, keys_json(Keys(np.array([k.t for k in sent]),
                                              np.stack(points), np.stack(velocities))))
    return len(sent)


def _live_keys(frames, fps: float, model, config: Config, camera, size, *, pace: bool,
               stamps: list | None = None, fewest: int = N_MARKERS, source: str = "the video"):
    """The sender's stages, a frame at a time: track (labelled from ``fewest`` markers or
    more: :func:`track.track_live`), calibrate, lift, sample keys. Yields LiveKey. Frame i is at
    i / ``fps`` s, or, from a camera, at ``stamps[i]`` (s since its first frame was read: a
    camera drops frames when the reader falls behind). ``pace``: no faster than ``fps`` (a
    file played as a camera would be). ``source`` names the video in warnings."""
    from lipanim import animate, lift
    from lipanim.track import prepare_kernels, track_live

    cfg = config.animate
    prepare_kernels()
    tracked = track_live(frames, config=config.track, fewest=fewest)
    pose, tracked = _calibrated(tracked, model.rest_markers, camera, size, cfg.fov_deg,
                                source=source)
    if cfg.depth == "prior":
        basis, spread = animate.lip_motion_model(model.rest_markers)

        def lifted(points2d):
            return lift.lift_with_prior(points2d[None], pose, model.rest_markers, basis,
                                        spread, noise=cfg.prior_noise)[0]
    else:
        def lifted(points2d):
            return lift.lift(points2d[None], pose, model.rest_markers)[0]

    sampler = KeySampler(cfg.key_rate, fps, half_window=config.interp.dense_half_window,
                         order=config.interp.dense_order)
    started, first = time.monotonic(), None
    for index, points2d, _ in tracked:
        t = index / fps if stamps is None else stamps[index]
        first = t if first is None else first
        if pace:
            time.sleep(max(0.0, started + (t - first) - time.monotonic()))
        yield from sampler.push(t, lifted(points2d), np.isfinite(points2d[:, 0]))
    yield from sampler.finish()


@contextlib.contextmanager
def _connected(host: str, port: int):
    """``transmit(message, keys sent so far)`` on a connection to the receiver; InputError
    when it cannot be reached or closes."""
    where = _address(host, port)
    try:
        connection = socket.create_connection((host, port), timeout=5.0)
    except OSError as e:
        raise InputError(f"cannot connect to the receiver at {where} "
                         f"({e.strerror or e}); start `lipanim stream receive` first") from None

    def transmit(message, count):
        try:
            connection.sendall(protocol.encode(message))
        except OSError as e:
            raise InputError(f"the receiver at {where} closed the connection after "
                             f"{count} keys ({e.strerror or e})") from None

    with connection:
        connection.settimeout(10.0)
        yield transmit


def _calibrated(tracked, rest_markers, camera, size, fov_deg: float, *, search: int = 30,
                source: str = "the video"):
    """The camera pose, and ``tracked`` (an iterator of (index, points (16, 2), confidence))
    to go on with. camera.json's pose if it has one (a helmet camera calibrated against the
    model once: `lipanim calibrate`); else solvePnP (with its intrinsics, or a centred
    pinhole of ``fov_deg``) on the one of the first ``search`` tracked frames the rest
    markers fit best, as `animate` does (those frames are held back meanwhile), warning of
    a mouth upside down in ``source``."""
    from lipanim import lift
    from lipanim.pipeline import warn_if_poor_fit
    from lipanim.track import warn_if_upside_down

    if camera is not None and camera.posed:
        index, points, confidence = next(tracked)
        pose = lift.Pose(K=camera.K, dist=camera.dist, R=camera.R, t=camera.t, rms=math.nan,
                         frame=index)
        log.info("camera pose from camera.json")
        return pose, itertools.chain([(index, points, confidence)], tracked)
    held_back = list(itertools.islice(tracked, search))
    points = np.stack([p for _, p, _ in held_back])
    warn_if_upside_down(points, source)
    K, dist = ((camera.K, camera.dist) if camera is not None
               else (lift.intrinsics_from_fov(size, fov_deg), None))
    pose = lift.calibrate(points, rest_markers, K, dist)
    index = held_back[pose.frame][0]
    pose = replace(pose, frame=index)
    log.info("camera calibrated on frame %d: reprojection error %.3f px", index, pose.rms)
    warn_if_poor_fit(points, rest_markers, pose,
                     "the mouth is not at rest in the first tracked frames (%.1f px from the "
                     "rest markers): depths will be off; calibrate the camera on a video "
                     "that starts at rest (lipanim calibrate) and give --camera")
    return pose, itertools.chain(held_back, tracked)


def _open_source(source: str):
    """(frames iterator of (H, W, 3) uint8 RGB, VideoInfo, stamps): ``stamps`` None for a
    video file, for a camera the list its frames' times (s since the first) are added to as
    they are read."""
    from lipanim import video

    if source.isdigit() and not Path(source).exists():
        import cv2

        capture = cv2.VideoCapture(int(source))
        if not capture.isOpened():
            raise InputError(f"camera {source}: cannot be opened")
        info = video.VideoInfo(fps=capture.get(cv2.CAP_PROP_FPS) or 30.0,
                               width=int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
                               height=int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), frames=0)
        if min(info.width, info.height) <= 0:
            capture.release()
            raise InputError(f"camera {source}: reports no image size")
        stamps, origin = [], []

        def frames():
            try:
                while True:
                    ok, bgr = capture.read()
                    if not ok:
                        return
                    now = time.monotonic()
                    origin[:] = origin or [now]
                    stamps.append(now - origin[0])
                    yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            finally:
                capture.release()

        return frames(), info, stamps
    return video.read_frames(source), video.probe(source), None


def receive(model, config: Config, outputs: list, *, host: str, port: int,
            sessions: int | None = None, rig=None, on_listening=None, on_frame=None,
            stop=None) -> int:
    """Listen on ``host``:``port`` and play each sender's keys in turn; when a sender says
    bye or vanishes, write its point caches to ``outputs`` (the n-th session's files get
    "-n" before the suffix). Returns the number of sessions played; stops after
    ``sessions`` of them (None: never). ``on_listening(port)`` is called once the socket
    listens, ``on_frame(t, markers, extrapolated)`` for each frame as it is made; ``stop``
    (a threading.Event) ends it between senders.
    """
    from lipanim import animate, export
    from lipanim.rigging import rig_for

    check_port(port)
    export.check_outputs(outputs)
    settings = playback_settings(config)
    rig = rig or rig_for(model, config)
    try:
        server = socket.create_server((host, port))
    except OSError as e:
        raise InputError(f"cannot listen on {_address(host, port)} ({e.strerror or e})") from None
    played = 0
    with server:
        bound = server.getsockname()[1]
        log.info("listening on %s (stop with Ctrl-C)", _address(host, bound))
        if on_listening is not None:
            on_listening(bound)
        server.settimeout(0.2)
        try:
            while stop is None or not stop.is_set():
                try:
                    connection, peer = server.accept()
                except TimeoutError:
                    continue
                where = _address(*peer[:2])
                with connection:
                    try:
                        session = _serve(connection, where, model, settings, on_frame)
                    except Exception as e:  # a bug must not take the receiver down
                        log.error("%s: dropped after an internal error: %r", where, e)
                        continue
                if len(session.times) < 2:
                    if session.keys:
                        log.warning("%s: one frame played; nothing written", where)
                    continue
                played += 1
                if outputs:
                    _write(animate.point_cache(model, rig, session.times, session.markers,
                                               config, settings.fps), outputs, played)
                if played == sessions:
                    break
        except KeyboardInterrupt:
            log.info("stopped")
    return played


def _write(cache, outputs: list, session: int) -> None:
    """The ``session``-th sender's point caches; a failure is logged (the receiver goes on)."""
    from lipanim import export

    try:
        written = [export.write(_numbered(out, session), cache) for out in outputs]
        log.info("wrote %s", ", ".join(str(p) for p in written))
    except (OSError, InputError) as e:
        log.error("could not write session %d: %s", session, e)


def _numbered(path, n: int) -> Path:
    path = Path(path)
    return path if n == 1 else path.with_name(f"{path.stem}-{n}{path.suffix}")


def _serve(connection: socket.socket, peer: str, model, settings: PlaybackSettings,
           on_frame=None):
    """Play one connection until bye, silence, a broken stream or the peer vanishing."""
    log.info("%s connected", peer)
    session = LiveSession(model.rest_markers, settings, now=time.monotonic(),
                          on_frame=on_frame)
    decoder = protocol.Decoder()
    connection.setblocking(False)
    ending, report_at = None, time.monotonic() + STATUS_EVERY
    while ending is None:
        now = time.monotonic()
        session.advance(now)
        ending = session.closing or session.timed_out(now) or ("bye" if session.ended else None)
        if ending:
            break
        if now >= report_at:
            report_at = now + STATUS_EVERY
            log.info("%s: %d keys, %d frames (to t = %.1f s), %d extrapolated", peer,
                     len(session.keys), len(session.times),
                     session.times[-1] if len(session.times) else 0.0,
                     int(session.extrapolated.sum()))
        readable, _, _ = select.select([connection], [], [], min(session.wait(now), 0.5))
        if not readable:
            continue
        try:
            data = connection.recv(1 << 16)
        except (BlockingIOError, InterruptedError):
            continue
        except OSError as e:
            ending = f"the sender vanished ({e.strerror or e})"
            break
        if not data:
            ending = "the sender vanished (connection closed without bye)"
            break
        try:
            messages = decoder.feed(data)
        except protocol.FramingError as e:
            ending = f"broken stream: {e}"
            break
        for message in messages:
            session.handle(message, time.monotonic())
            if session.closing or session.ended:
                break
    session.finish()
    lag = session.lag()
    lag = lag[np.isfinite(lag)]
    behind = ""
    if len(lag):
        median = float(np.median(lag))
        behind = (f", made a median {abs(median):.3f} s "
                  f"{'after' if median >= 0 else 'before'} their time on the first key's clock "
                  f"(latest {lag.max():+.3f} s)")
    log.info("%s: %s; %d keys, %d frames%s, %d extrapolated while a key was late; %d "
             "messages dropped", peer, ending, len(session.keys), len(session.times), behind,
             int(session.extrapolated.sum()), sum(session.dropped.values()))
    return session
