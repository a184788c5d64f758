"""The JSON files of SPEC §6 that carry marker motion: ``keys.json`` and ``traj.json``.

``load_*`` parse and validate a file (every problem is an InputError naming the file and what is
wrong); ``*_json`` turn arrays into the file's text. Writing is ``files.write_atomic``.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipanim.errors import in_file
from lipanim.files import dumps_json, read_json
from lipanim.interp import MouthFrame
from lipanim.markers import MARKER_NAMES, N_MARKERS

KEYS_FORMAT = "lipanim.keys"
TRAJ_FORMAT = "lipanim.traj"
VERSION = 1


@dataclass(frozen=True)
class Keys:
    """Keyframes: ``t`` (K,) s, ``points`` (K, 16, 3) m, ``velocities`` (K, 16, 3) m/s or None,
    ``frame`` the mouth centre and axis if the file gives them."""

    t: np.ndarray
    points: np.ndarray
    velocities: np.ndarray | None = None
    frame: MouthFrame | None = None


@dataclass(frozen=True)
class Trajectory:
    """Dense motion: ``fps``, ``times`` (T,) s, ``points`` (T, 16, 3) m."""

    fps: float
    times: np.ndarray
    points: np.ndarray


def _header(path, data, expected_format: str) -> None:
    if not isinstance(data, dict):
        raise in_file(path, f"expected a JSON object with format {expected_format!r}")
    if data.get("format") != expected_format:
        raise in_file(path, f"format is {data.get('format')!r}, expected {expected_format!r}")
    if data.get("version") != VERSION:
        raise in_file(path, f"version {data.get('version')!r} is not supported (expected 1)")
    markers = data.get("markers")
    if markers != list(MARKER_NAMES):
        raise in_file(
            path,
            f"markers must be the {N_MARKERS} names outer_0 … outer_7, inner_0 … inner_7 "
            f"in that order, got {_short(markers)}",
        )


def _read_with_fps(path, expected_format: str, data=None) -> tuple[dict, float]:
    """A lipanim JSON file (or its already parsed ``data``) with a checked header and its
    ``fps`` (> 0)."""
    data = read_json(path) if data is None else data
    _header(path, data, expected_format)
    fps = _number(path, _require(path, data, "fps", "file"), "fps")
    if fps <= 0:
        raise in_file(path, f"fps must be > 0, got {fps}")
    return data, fps


def _short(value) -> str:
    text = repr(value)
    return text if len(text) < 80 else text[:77] + "..."


def _require(path, record: dict, key: str, where: str):
    if key not in record:
        raise in_file(path, f"{where}: missing field {key!r}")
    return record[key]


def _points(path, value, shape: tuple, where: str, what: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise in_file(path, f"{where}: {what} must be numbers of shape {shape}") from None
    if array.shape != shape:
        raise in_file(path, f"{where}: {what} must have shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise in_file(path, f"{where}: {what} contain NaN or infinity")
    return array


def _number(path, value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise in_file(path, f"{where}: expected a finite number, got {_short(value)}")
    return float(value)


def load_keys(path: str | Path, data=None) -> Keys:
    """Read and validate a ``keys.json`` file (SPEC §6); ``data``: its parsed JSON, if read."""
    data = read_json(path) if data is None else data
    _header(path, data, KEYS_FORMAT)
    if data.get("units", "m") != "m":
        raise in_file(path, f"units must be 'm' (metres), got {data.get('units')!r}")
    records = data.get("keys")
    if not isinstance(records, list):
        raise in_file(path, "missing list 'keys'")
    if len(records) < 2:
        raise in_file(path, f"needs at least 2 keys to interpolate, has {len(records)}")
    times, points, velocities = [], [], []
    for i, record in enumerate(records):
        where = f"key {i}"
        if not isinstance(record, dict):
            raise in_file(path, f"{where}: expected an object with t, points")
        times.append(_number(path, _require(path, record, "t", where), f"{where} t"))
        points.append(
            _points(path, _require(path, record, "points", where), (N_MARKERS, 3), where, "points")
        )
        if "velocities" in record:
            velocities.append(
                _points(path, record["velocities"], (N_MARKERS, 3), where, "velocities")
            )
    if velocities and len(velocities) != len(records):
        raise in_file(path, "velocities must be given for every key or for none")
    t = np.array(times)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise in_file(
            path, f"key {i}: times must strictly increase (t = {t[i]} after t = {t[i - 1]})"
        )
    return Keys(
        t=t,
        points=np.stack(points),
        velocities=np.stack(velocities) if velocities else None,
        frame=_frame(path, data.get("frame")),
    )


def _frame(path, value) -> MouthFrame | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise in_file(path, "frame must be an object with origin and axis")
    origin = _points(path, _require(path, value, "origin", "frame"), (3,), "frame", "origin")
    axis = _points(path, _require(path, value, "axis", "frame"), (3,), "frame", "axis")
    length = np.linalg.norm(axis)
    if length < 1e-12:
        raise in_file(path, "frame: axis must not be zero")
    return MouthFrame(origin=origin, axis=axis / length)


def keys_json(keys: Keys) -> str:
    """The text of a ``keys.json`` file."""
    records = []
    for i, t in enumerate(keys.t):
        record = {"t": float(t), "points": keys.points[i].tolist()}
        if keys.velocities is not None:
            record["velocities"] = keys.velocities[i].tolist()
        records.append(record)
    data = {
        "format": KEYS_FORMAT,
        "version": VERSION,
        "units": "m",
        "markers": list(MARKER_NAMES),
    }
    if keys.frame is not None:
        data["frame"] = {"origin": keys.frame.origin.tolist(), "axis": keys.frame.axis.tolist()}
    data["keys"] = records
    return dumps_json(data)


def load_traj(path: str | Path) -> Trajectory:
    """Read and validate a ``traj.json`` file (SPEC §6)."""
    data, fps = _read_with_fps(path, TRAJ_FORMAT)
    times = np.array(_require(path, data, "times", "file"), dtype=object)
    if times.ndim != 1 or len(times) < 1:
        raise in_file(path, "times must be a non-empty list of numbers")
    times = np.array([_number(path, v, f"times[{i}]") for i, v in enumerate(times)])
    if not (np.diff(times) > 0).all():
        raise in_file(path, "times must strictly increase")
    points = _points(
        path, _require(path, data, "points", "file"), (len(times), N_MARKERS, 3), "file", "points"
    )
    return Trajectory(fps=fps, times=times, points=points)


def traj_json(traj: Trajectory) -> str:
    """The text of a ``traj.json`` file."""
    return dumps_json(
        {
            "format": TRAJ_FORMAT,
            "version": VERSION,
            "fps": float(traj.fps),
            "markers": list(MARKER_NAMES),
            "times": traj.times.tolist(),
            "points": traj.points.tolist(),
        }
    )


TRACKS_FORMAT = "lipanim.tracks"


@dataclass(frozen=True)
class Tracks:
    """Tracked markers in a video: ``fps``, ``image_size`` (w, h) px, ``times`` (N,) s,
    ``points`` (N, 16, 2) px with NaN where lost, ``confidence`` (N, 16) in [0, 1]."""

    video: str
    fps: float
    image_size: tuple[int, int]
    times: np.ndarray
    points: np.ndarray
    confidence: np.ndarray


def load_tracks(path: str | Path, data=None) -> Tracks:
    """Read and validate a ``tracks.json`` file (SPEC §6); ``data``: its parsed JSON, if read."""
    data, fps = _read_with_fps(path, TRACKS_FORMAT, data)
    size = _require(path, data, "image_size", "file")
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
        raise in_file(path, f"image_size must be [width, height] in pixels, got {_short(size)}")
    records = _require(path, data, "frames", "file")
    if not isinstance(records, list):
        raise in_file(path, "frames must be a list")
    times, points, confidence = [], [], []
    for i, record in enumerate(records):
        where = f"frame {i}"
        if not isinstance(record, dict):
            raise in_file(path, f"{where}: expected an object with t, points, confidence")
        times.append(_number(path, _require(path, record, "t", where), f"{where} t"))
        raw = _require(path, record, "points", where)
        if not isinstance(raw, list) or len(raw) != N_MARKERS:
            raise in_file(path, f"{where}: points must be a list of {N_MARKERS} [x, y] or null")
        row = np.full((N_MARKERS, 2), np.nan)
        for j, p in enumerate(raw):
            if p is not None:
                row[j] = _points(path, p, (2,), where, f"points[{j}]")
        points.append(row)
        conf = record.get("confidence", [1.0] * N_MARKERS)
        confidence.append(_points(path, conf, (N_MARKERS,), where, "confidence"))
    t = np.array(times)
    if not (np.diff(t) > 0).all():
        raise in_file(path, "frame times must strictly increase")
    return Tracks(
        video=str(data.get("video", "")), fps=fps, image_size=(size[0], size[1]), times=t,
        points=np.stack(points) if points else np.zeros((0, N_MARKERS, 2)),
        confidence=np.stack(confidence) if confidence else np.zeros((0, N_MARKERS)),
    )


def tracks_json(tracks: Tracks) -> str:
    """The text of a ``tracks.json`` file; a lost (NaN) point is written as null."""
    records = []
    for t, points, confidence in zip(tracks.times, tracks.points, tracks.confidence,
                                     strict=True):
        records.append({
            "t": float(t),
            "points": [[round(float(v), 4) for v in p] if np.isfinite(p).all() else None
                       for p in points],
            "confidence": [round(float(c), 4) for c in confidence],
        })
    return dumps_json({
        "format": TRACKS_FORMAT, "version": VERSION, "video": tracks.video,
        "fps": float(tracks.fps), "image_size": [int(v) for v in tracks.image_size],
        "markers": list(MARKER_NAMES), "frames": records,
    })


CAMERA_FORMAT = "lipanim.camera"


@dataclass(frozen=True)
class CameraFile:
    """A calibrated camera (OpenCV convention, model space → camera): ``image_size`` (w, h)
    px, ``K`` (3, 3), ``dist`` (k,), ``R`` (3, 3), ``t`` (3,) m; ``posed`` False where the
    file gave only the intrinsics (R, t are then identity and zero)."""

    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    posed: bool = True


def load_camera(path: str | Path, image_size: tuple[int, int] | None = None) -> CameraFile:
    """Read and validate a ``camera.json`` file; with ``image_size`` (w, h) px, it must be
    the camera's (that of the video it is used with)."""
    data = read_json(path)
    if not isinstance(data, dict) or data.get("format") != CAMERA_FORMAT:
        raise in_file(path, f"format must be {CAMERA_FORMAT!r}")
    if data.get("version") != VERSION:
        raise in_file(path, f"version {data.get('version')!r} is not supported (expected 1)")
    size = _require(path, data, "image_size", "file")
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
        raise in_file(path, f"image_size must be [width, height] in pixels, got {_short(size)}")
    K = _points(path, _require(path, data, "K", "file"), (3, 3), "file", "K")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise in_file(path, "K must have positive focal lengths")
    dist = np.array(data.get("dist", []), dtype=np.float64).ravel()
    if dist.size not in (0, 4, 5, 8, 12, 14) or not np.isfinite(dist).all():
        raise in_file(path, "dist must be 0, 4, 5, 8, 12 or 14 OpenCV coefficients")
    R = _points(path, data.get("R", np.eye(3).tolist()), (3, 3), "file", "R")
    t = _points(path, data.get("t", [0.0, 0.0, 0.0]), (3,), "file", "t")
    if image_size is not None and tuple(size) != tuple(image_size):
        raise in_file(path, f"image size {tuple(size)} differs from the video's "
                            f"{tuple(image_size)}")
    return CameraFile(image_size=(size[0], size[1]), K=K, dist=dist, R=R, t=t,
                      posed="R" in data and "t" in data)


def camera_json(camera: CameraFile) -> str:
    """The text of a ``camera.json`` file."""
    data = {"format": CAMERA_FORMAT, "version": VERSION, "image_size": list(camera.image_size),
            "K": np.asarray(camera.K).tolist(), "dist": np.asarray(camera.dist).tolist()}
    if camera.posed:
        data.update(R=np.asarray(camera.R).tolist(), t=np.asarray(camera.t).tolist())
    return dumps_json(data)
