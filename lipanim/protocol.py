"""The stream mode's wire format (SPEC §7): length-prefixed JSON messages over TCP.

Each message is a 4-byte big-endian length N (1 ≤ N ≤ :data:`MAX_MESSAGE`) and N bytes of
UTF-8 JSON, an object with a ``"type"``:

- ``hello``: ``{"type": "hello", "version": 1, "markers": [16 names], "units": "m",
  "key_rate": R, "token": "…" (optional)}``, first on every connection;
- ``key``: ``{"type": "key", "seq": n, "t": s, "points": [[x, y, z] or null ×16],
  "velocities": [[vx, vy, vz] or null ×16], "valid": [bool ×16]}`` in model space, metres
  and m/s; a null point is a marker the sender has no estimate of (``valid`` false);
- ``bye``: ``{"type": "bye"}``, the sender's last word.

Pure functions: :func:`encode` makes a message's bytes; :class:`Decoder` cuts a byte stream
into messages; :func:`parse_hello` and :func:`parse_key` check one (ValueError saying what
is wrong). Sockets live in ``lipanim.stream``.
"""

import json
import math
import struct
from dataclasses import dataclass

import numpy as np

from lipanim.markers import MARKER_NAMES, N_MARKERS

VERSION = 1
MAX_MESSAGE = 65536  # bytes of JSON in one message
MAX_COORDINATE = 100.0  # m: a marker farther from the model's origin is not a face's
MAX_SPEED = 1000.0  # m/s
_LENGTH = struct.Struct(">I")


class FramingError(ValueError):
    """The byte stream cannot be cut into messages any more (a length out of range): the
    connection must be closed."""


@dataclass(frozen=True)
class Hello:
    """A sender's greeting: protocol ``version``, ``key_rate`` (keys/s), optional ``token``."""

    version: int
    key_rate: float
    token: str | None = None


@dataclass(frozen=True)
class Key:
    """One keyframe: sequence number, time ``t`` (s), ``points`` (16, 3) m and ``velocities``
    (16, 3) m/s, NaN where the sender sent null, and ``valid`` (16,) bool (tracked, not
    estimated)."""

    seq: int
    t: float
    points: np.ndarray
    velocities: np.ndarray
    valid: np.ndarray


def encode(message: dict) -> bytes:
    """The bytes of one message: length prefix and compact JSON (ValueError if it is too
    long or holds NaN / infinity)."""
    body = json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if not 1 <= len(body) <= MAX_MESSAGE:
        raise ValueError(f"a message is {len(body)} bytes; the limit is {MAX_MESSAGE}")
    return _LENGTH.pack(len(body)) + body


def hello_message(key_rate: float, token: str | None = None) -> dict:
    """The ``hello`` a sender opens with."""
    message = {"type": "hello", "version": VERSION, "markers": list(MARKER_NAMES),
               "units": "m", "key_rate": float(key_rate)}
    if token:
        message["token"] = token
    return message


def key_message(seq: int, t: float, points: np.ndarray, velocities: np.ndarray,
                valid: np.ndarray) -> dict:
    """A ``key`` from (16, 3) points (m) and velocities (m/s), NaN rows sent as null."""

    def rows(array):
        return [None if not np.isfinite(row).all() else [float(v) for v in row]
                for row in np.asarray(array, dtype=np.float64)]

    return {"type": "key", "seq": int(seq), "t": float(t), "points": rows(points),
            "velocities": rows(velocities), "valid": [bool(v) for v in valid]}


BYE = {"type": "bye"}


class Decoder:
    """Cuts a TCP byte stream into messages. :meth:`feed` bytes as they arrive; it returns
    the messages completed, each a dict with a ``"type"`` or a ValueError saying why that
    one is unreadable (the stream stays in step: drop it and go on). Raises FramingError
    when a length prefix is 0 or over :data:`MAX_MESSAGE` (nothing after it can be trusted).
    """

    def __init__(self):
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list:
        self._buffer += data
        out = []
        while len(self._buffer) >= _LENGTH.size:
            (length,) = _LENGTH.unpack_from(self._buffer)
            if not 1 <= length <= MAX_MESSAGE:
                raise FramingError(f"message length {length} is outside 1 … {MAX_MESSAGE}")
            if len(self._buffer) < _LENGTH.size + length:
                break
            body = bytes(self._buffer[_LENGTH.size:_LENGTH.size + length])
            del self._buffer[:_LENGTH.size + length]
            out.append(_decode(body))
        return out

    @property
    def pending(self) -> int:
        """Bytes received but not yet a whole message."""
        return len(self._buffer)


def _decode(body: bytes):
    try:
        message = json.loads(body.decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError:
        return ValueError("not UTF-8")
    except ValueError as e:
        return ValueError(f"not JSON ({e})")
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        return ValueError("not a JSON object with a string \"type\"")
    return message


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number")


def parse_hello(message: dict) -> Hello:
    """Check a ``hello`` (ValueError naming the bad field)."""
    version = message.get("version")
    if version != VERSION:
        raise ValueError(f"protocol version {version!r} is not supported (this is {VERSION})")
    if message.get("markers") != list(MARKER_NAMES):
        raise ValueError("markers must be the 16 names outer_0 … inner_7 in SPEC order")
    if message.get("units") != "m":
        raise ValueError(f"units must be \"m\", got {message.get('units')!r}")
    rate = message.get("key_rate")
    if not _is_number(rate) or not 0 < rate <= 1000:
        raise ValueError(f"key_rate must be a number in (0, 1000] keys/s, got {rate!r}")
    token = message.get("token")
    if token is not None and not isinstance(token, str):
        raise ValueError("token must be a string")
    return Hello(version=version, key_rate=float(rate), token=token)


def parse_key(message: dict) -> Key:
    """Check a ``key`` (ValueError naming the bad field). Null points and velocities become
    NaN rows; a finite point needs a finite velocity."""
    seq, t = message.get("seq"), message.get("t")
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        raise ValueError(f"seq must be an integer >= 0, got {seq!r}")
    if not _is_number(t) or abs(t) > 1e9:
        raise ValueError(f"t must be a finite number of seconds, got {t!r}")
    points = _rows(message.get("points"), "points", MAX_COORDINATE)
    velocities = _rows(message.get("velocities"), "velocities", MAX_SPEED)
    valid = message.get("valid")
    if not isinstance(valid, list) or len(valid) != N_MARKERS or not all(
            isinstance(v, bool) for v in valid):
        raise ValueError("valid must be a list of 16 booleans")
    known = np.isfinite(points).all(axis=1)
    if (known & ~np.isfinite(velocities).all(axis=1)).any():
        raise ValueError("a marker with a point needs a velocity")
    valid = np.array(valid) & known
    return Key(seq=seq, t=float(t), points=points, velocities=velocities, valid=valid)


def _rows(value, name: str, limit: float) -> np.ndarray:
    """(16, 3) float64 from a list of 16 [x, y, z] or null; ValueError otherwise."""
    if not isinstance(value, list) or len(value) != N_MARKERS:
        raise ValueError(f"{name} must be a list of 16 [x, y, z] or null")
    out = np.full((N_MARKERS, 3), np.nan)
    for j, row in enumerate(value):
        if row is None:
            continue
        if not isinstance(row, list) or len(row) != 3 or not all(_is_number(v) for v in row):
            raise ValueError(f"{name}[{j}] must be [x, y, z] numbers or null")
        if max(abs(v) for v in row) > limit:
            raise ValueError(f"{name}[{j}] is out of range (|value| > {limit:g})")
        out[j] = row
    return out


def _is_number(value) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))
