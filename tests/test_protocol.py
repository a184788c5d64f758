"""The stream wire format (SPEC §7): framing, and what a peer may send."""

import json
import struct

import numpy as np
import pytest

from lipanim import protocol
from lipanim.markers import MARKER_NAMES


def _key(seq=0, t=0.0, rng=None):
    rng = np.random.default_rng(seq) if rng is None else rng
    return protocol.key_message(seq, t, rng.normal(0, 0.02, (16, 3)),
                                rng.normal(0, 0.1, (16, 3)), np.ones(16, bool))


def _raw(body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + body


def test_messages_survive_any_cut_of_the_byte_stream():
    messages = [protocol.hello_message(8.0, "secret")] + [_key(i, i / 8) for i in range(5)]
    messages.append(protocol.BYE)
    stream = b"".join(protocol.encode(m) for m in messages)
    for chunk in (1, 3, 7, 1000, len(stream)):
        decoder, out = protocol.Decoder(), []
        for i in range(0, len(stream), chunk):
            out += decoder.feed(stream[i:i + chunk])
        assert out == messages
        assert decoder.pending == 0


def test_a_key_round_trips_exactly_with_nulls_for_unknown_markers():
    rng = np.random.default_rng(4)
    points, velocities = rng.normal(0, 0.02, (16, 3)), rng.normal(0, 0.1, (16, 3))
    points[3] = np.nan
    valid = np.ones(16, bool)
    valid[[3, 9]] = False
    message = protocol.key_message(7, 1.25, points, velocities, valid)
    assert message["points"][3] is None
    (decoded,) = protocol.Decoder().feed(protocol.encode(message))
    key = protocol.parse_key(decoded)
    assert key.seq == 7 and key.t == 1.25
    np.testing.assert_array_equal(key.points, points)  # NaN where null, exact elsewhere
    np.testing.assert_array_equal(key.velocities[[0, 1, 2, 4]], velocities[[0, 1, 2, 4]])
    assert key.valid.tolist() == valid.tolist()


def test_the_length_prefix_is_bounded_on_both_sides():
    at_limit = b'{"type":"x","pad":"' + b"a" * (protocol.MAX_MESSAGE - 21) + b'"}'
    assert len(at_limit) == protocol.MAX_MESSAGE
    (message,) = protocol.Decoder().feed(_raw(at_limit))
    assert message["type"] == "x"
    for length in (0, protocol.MAX_MESSAGE + 1, 2 ** 32 - 1):
        with pytest.raises(protocol.FramingError, match="outside 1"):
            protocol.Decoder().feed(struct.pack(">I", length) + b"{}")
    with pytest.raises(ValueError, match="limit"):
        protocol.encode({"type": "x", "pad": "a" * protocol.MAX_MESSAGE})
    with pytest.raises(ValueError):
        protocol.encode({"type": "key", "t": float("nan")})


@pytest.mark.parametrize("body, problem", [
    (b"\xff\xfe{", "not UTF-8"),
    (b"{not json", "not JSON"),
    (b'{"type": "key", "t": NaN}', "not JSON"),
    (b'{"type": "key", "t": Infinity}', "not JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"kind": "key"}', "JSON object"),
    (b'{"type": 3}', "JSON object"),
])
def test_an_unreadable_message_is_reported_and_the_stream_stays_in_step(body, problem):
    decoder = protocol.Decoder()
    bad, good = decoder.feed(_raw(body) + protocol.encode(protocol.BYE))
    assert isinstance(bad, ValueError) and problem in str(bad)
    assert good == protocol.BYE


def test_hello_fields_are_checked():
    hello = protocol.parse_hello(protocol.hello_message(8.0, "t0k"))
    assert (hello.version, hello.key_rate, hello.token) == (1, 8.0, "t0k")
    assert protocol.parse_hello(protocol.hello_message(8)).token is None
    bad = [({"version": 2}, "version"), ({"version": "1"}, "version"),
           ({"markers": list(reversed(MARKER_NAMES))}, "markers"),
           ({"markers": None}, "markers"), ({"units": "mm"}, "units"),
           ({"key_rate": 0}, "key_rate"), ({"key_rate": True}, "key_rate"),
           ({"key_rate": "8"}, "key_rate"), ({"key_rate": 1e9}, "key_rate"),
           ({"token": 5}, "token")]
    for change, field in bad:
        with pytest.raises(ValueError, match=field):
            protocol.parse_hello({**protocol.hello_message(8.0), **change})


def test_key_fields_are_checked():
    good = _key(3, 0.5)
    assert protocol.parse_key(json.loads(json.dumps(good))).seq == 3
    row = [0.0, 0.0, 0.0]
    bad = [({"seq": -1}, "seq"), ({"seq": 1.5}, "seq"), ({"seq": True}, "seq"),
           ({"t": "0.5"}, "t must"), ({"t": None}, "t must"), ({"t": 1e12}, "t must"),
           ({"points": [row] * 15}, "points must"), ({"points": "x"}, "points must"),
           ({"points": [[0, 0]] + [row] * 15}, r"points\[0\]"),
           ({"points": [[0, 0, True]] + [row] * 15}, r"points\[0\]"),
           ({"points": [[0, 0, "1"]] + [row] * 15}, r"points\[0\]"),
           ({"points": [[0, 0, 1e6]] + [row] * 15}, "out of range"),
           ({"velocities": [None] * 16}, "needs a velocity"),
           ({"valid": [1] * 16}, "valid"), ({"valid": [True] * 3}, "valid")]
    for change, problem in bad:
        with pytest.raises(ValueError, match=problem):
            protocol.parse_key({**good, **change})


def test_a_marker_without_a_point_is_not_valid_whatever_the_sender_says():
    message = _key(0, 0.0)
    message["points"][5] = None
    message["velocities"][5] = None
    key = protocol.parse_key(message)
    assert not key.valid[5] and key.valid.sum() == 15
