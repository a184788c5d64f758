"""Live mode's logic without sockets: the sender's key sampling and the receiver's playback
(SPEC §7), against the offline pipeline they must agree with."""

import json

import numpy as np
import pytest

from lipanim import interp, lift, protocol, synth
from lipanim.stream import KeySampler, LiveSession, PlaybackSettings, held

FPS, RATE = 30.0, 8.0


def _speech(seconds=4.0, start=0.8, seed=2):
    times = start + np.arange(round(seconds * FPS)) / FPS
    return times, synth.lip_motion(times, seed=seed)


def _sampled(times, points):
    sampler, keys, arrivals = KeySampler(RATE, FPS), [], []
    for t, x in zip(times, points, strict=True):
        made = sampler.push(t, x, np.ones(16, bool))
        keys += made
        arrivals += [t] * len(made)
    keys += sampler.finish()
    return keys, arrivals


def _messages(keys):
    """The keys as a receiver reads them off the wire."""
    wire = b"".join(protocol.encode(protocol.key_message(i, k.t, k.points, k.velocities,
                                                         k.valid)) for i, k in enumerate(keys))
    return protocol.Decoder().feed(wire)


def _session(rest, **settings):
    session = LiveSession(rest, PlaybackSettings(fps=FPS, **settings), now=0.0)
    session.handle(protocol.hello_message(RATE), 0.0)
    return session


def test_live_keys_are_the_keys_animate_samples_with_the_same_velocities():
    times, points = _speech()
    keys, arrivals = _sampled(times, points)
    chosen = lift.key_frames(times, RATE)
    np.testing.assert_array_equal([k.t for k in keys], times[chosen])
    for key, index in zip(keys, chosen, strict=True):
        np.testing.assert_array_equal(key.points, points[index])
    offline = interp.dense_velocities(times, points, times[chosen])
    interior = slice(1, -1)  # the last key's window is cut by the end in both
    np.testing.assert_allclose(np.stack([k.velocities for k in keys])[interior],
                               offline[interior], rtol=1e-9, atol=1e-12)
    # each key leaves once its ±0.1 s window has been seen (3 frames later), not before
    waited = np.array(arrivals) - np.array([k.t for k in keys[:len(arrivals)]])
    assert np.allclose(waited, 0.1, atol=1 / FPS)
    assert (waited >= 0.1 - 1e-9).all()


def test_a_marker_lost_around_a_key_takes_the_slope_from_the_key_before():
    times, points = _speech(seconds=2.0)
    points = points.copy()
    chosen = lift.key_frames(times, RATE)
    gap = slice(chosen[3] - 3, chosen[3] + 4)
    points[gap, 5] = np.nan  # marker 5 unknown in the whole window of key 3 but at the key
    points[chosen[3], 5] = synth.lip_motion(times, seed=2)[chosen[3], 5]
    keys, _ = _sampled(times, points)
    slope = (keys[3].points[5] - keys[2].points[5]) / (keys[3].t - keys[2].t)
    np.testing.assert_allclose(keys[3].velocities[5], slope)
    assert np.isfinite(np.stack([k.velocities for k in keys])).all()


def test_playback_with_keys_on_time_is_the_offline_homotopy():
    times, points = _speech()
    keys, _ = _sampled(times, points)
    session = _session(points[0])
    for message in _messages(keys):
        session.handle(message, 0.0)
    session.advance(0.0)
    key_t = np.array([k.t for k in keys])
    expected_t = interp.output_times(key_t[0], key_t[-1], FPS)
    expected = interp.interpolate(key_t, np.stack([k.points for k in keys]),
                                  np.stack([k.velocities for k in keys]), expected_t)
    np.testing.assert_allclose(session.times, expected_t, atol=1e-12)
    np.testing.assert_allclose(session.markers, expected, atol=1e-12)
    assert not session.extrapolated.any() and not session.dropped


def test_a_late_key_is_extrapolated_with_the_last_velocity_until_it_comes():
    times, points = _speech()
    keys, arrivals = _sampled(times, points)
    session = _session(points[0], slack=0.05)
    late = 10  # the link stalls 0.3 s before key 10 (TCP keeps order: the rest come after it)
    arrival = np.array(arrivals + [arrivals[-1]] * (len(keys) - len(arrivals)))
    arrival = arrival - arrival[0] + 0.02  # 20 ms on the wire; the first key sets the clock
    arrival[late:] += 0.3
    messages = _messages(keys)
    order = np.argsort(arrival, kind="stable")
    now, i = 0.0, 0
    while i < len(order):
        now += 1 / (4 * FPS)
        while i < len(order) and arrival[order[i]] <= now:
            session.handle(messages[order[i]], now)
            i += 1
        session.advance(now)
    session.finish()
    before = keys[late - 1]
    frames = session.times
    guessed = session.extrapolated
    assert guessed.any()
    assert (frames[guessed] > before.t).all()  # all from key 9, the one before the stall
    for t, x in zip(frames[guessed], session.markers[guessed], strict=True):
        np.testing.assert_allclose(x, before.points + before.velocities * (t - before.t))
    # the playback clock then waits 0.3 s longer: every later frame is interpolated
    assert guessed.sum() <= (0.3 + 0.05) * FPS
    key_t = np.array([k.t for k in keys])
    expected = interp.interpolate(key_t, np.stack([k.points for k in keys]),
                                  np.stack([k.velocities for k in keys]), frames)
    np.testing.assert_allclose(session.markers[~guessed], expected[~guessed], atol=1e-12)
    lag = session.lag()
    on_time = np.isfinite(lag) & (frames < before.t)
    assert lag[on_time].max() <= 1 / RATE + 0.05 + 0.02 + 1 / (4 * FPS) + 1e-9
    after = np.isfinite(lag) & (frames > keys[late].t)
    assert lag[after].max() <= 1 / RATE + 0.05 + 0.02 + 0.3 + 1 / (4 * FPS) + 1e-9


def test_a_silent_sender_is_extrapolated_for_at_most_max_extrapolation_then_held():
    times, points = _speech(seconds=1.0)
    keys, _ = _sampled(times, points)
    session = _session(points[0], max_extrapolation=0.2)
    for message in _messages(keys[:4]):
        session.handle(message, 0.0)
    session.advance(2.0)
    last = keys[3]
    beyond = session.times > last.t
    assert session.extrapolated[beyond].all() and beyond.sum() > 20
    reach = np.minimum(session.times[beyond] - last.t, 0.2)[:, None, None]
    np.testing.assert_allclose(session.markers[beyond], last.points + last.velocities * reach)


def test_unknown_markers_are_held_where_they_were():
    rest = synth.lip_motion(np.zeros(1))[0]
    points = np.where(np.arange(16)[:, None] == 2, np.nan, rest + 0.001)
    played, velocities = held(points, np.ones((16, 3)), rest)
    np.testing.assert_array_equal(played[2], rest[2])
    assert (velocities[2] == 0).all() and (velocities[3] == 1).all()
    session = _session(rest)
    session.handle(protocol.key_message(0, 0.0, points, np.ones((16, 3)), np.ones(16, bool)),
                   0.0)
    np.testing.assert_array_equal(session.keys[0].points[2], rest[2])  # the model's rest
    assert not session.keys[0].valid[2]


def test_the_receiver_drops_what_does_not_fit_and_plays_the_rest():
    times, points = _speech(seconds=2.0)
    keys, _ = _sampled(times, points)
    good = _messages(keys)
    session = _session(points[0])
    rng = np.random.default_rng(0)
    junk = [ValueError("not JSON"), {"type": "key"}, {"type": "nonsense"},
            protocol.hello_message(RATE), {"type": "key", "seq": "1"}]
    for i, message in enumerate(good):
        session.handle(message, 0.0)
        session.handle(junk[i % len(junk)], 0.0)
        stale = dict(good[max(i - 1, 0)])  # a repeat: out of order
        session.handle(stale, 0.0)
        jumped = dict(message, seq=10_000 + i, t=message["t"] + 60.0)
        if rng.random() < 0.2:
            session.handle(jumped, 0.0)  # t leaps a minute: dropped
    assert len(session.keys) == len(keys)
    assert session.closing is None and not session.ended
    assert {"bad key", "unreadable message", "a second hello", "unknown message type " +
            "'nonsense'"} <= set(session.dropped)
    session.handle(protocol.BYE, 0.0)
    assert session.ended
    session.finish()
    key_t = np.array([k.t for k in keys])
    np.testing.assert_allclose(session.times[-1], key_t[-1], atol=1e-9)


@pytest.mark.parametrize("first, reason", [
    ({"type": "key"}, "first message must be a hello"),
    ({**protocol.hello_message(RATE), "version": 9}, "bad hello: protocol version"),
    (protocol.hello_message(RATE), "wrong or missing token"),
    (protocol.hello_message(RATE, "guess"), "wrong or missing token"),
])
def test_a_connection_that_starts_wrong_is_closed(first, reason):
    session = LiveSession(np.zeros((16, 3)), PlaybackSettings(token="s3cret"), now=0.0)
    session.handle(json.loads(json.dumps(first)), 0.0)
    assert reason in session.closing


def test_silence_closes_a_connection():
    session = LiveSession(np.zeros((16, 3)), PlaybackSettings(hello_timeout=1.0,
                                                               idle_timeout=3.0), now=0.0)
    assert session.timed_out(0.9) is None and "no hello" in session.timed_out(1.1)
    session.handle(protocol.hello_message(RATE), 1.0)
    assert session.timed_out(3.9) is None and "no message taken" in session.timed_out(4.1)
    assert session.wait(2.0) == pytest.approx(2.0)
    for now in (2.0, 3.0, 3.9):
        session.handle({"type": "chatter"}, now)  # junk keeps no connection open
    assert "no message taken" in session.timed_out(4.1)


def test_a_session_ends_after_max_seconds_of_frames():
    times, points = _speech(seconds=3.0)
    keys, _ = _sampled(times, points)
    session = _session(points[0], max_seconds=1.0)
    for message in _messages(keys):
        session.handle(message, 0.0)
    session.advance(0.0)
    assert len(session.times) == 30 and "1 s played" in session.closing
