"""Malformed input (issue 5): the decoder and the subscribers' inbox, fuzzed.

Whatever arrives, ``decode`` raises only :class:`DecodeError` with a reason, and the
inbox counts it by that reason, keeps nothing of it, and hands the loop exactly what it
would have handed it without the garbage.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from transport.inbox import Inbox
from transport.messages import MAX_ELEMENTS, SCHEMA_VERSION, DecodeError, Message, decode, decode_full, encode
from transport.session import open_session

M = 2
SHAPES = {"x": (M,), "v": (M,)}


def _state(seq: int, agent: int = 1, origin: int = 7, x=(0.5, -1.0)) -> Message:
    return Message(
        "state", agent, seq, seq, seq / 1000.0, 10**18 + seq, {"x": np.array(x, float), "v": np.zeros(M)}, {}, origin
    )


def _raw(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(raw) -> bytes:
    return msgpack.packb(raw, use_bin_type=True)


def _reason(payload, **kw) -> str:
    with pytest.raises(DecodeError) as exc:
        decode(payload, kind="state", agent=1, shapes=SHAPES, **kw)
    return exc.value.reason


any_value = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=40),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def test_a_valid_message_round_trips():
    msg = _state(3)
    got = decode(encode(msg), kind="state", agent=1, shapes=SHAPES)
    assert (got.kind, got.agent, got.seq, got.tick, got.t, got.stamp_ns, got.origin) == (
        msg.kind,
        msg.agent,
        msg.seq,
        msg.tick,
        msg.t,
        msg.stamp_ns,
        msg.origin,
    )
    assert all(np.array_equal(got.arrays[k], msg.arrays[k]) for k in msg.arrays)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_raise_only_decode_errors(payload):
    try:
        decode(payload, kind="state", agent=1, shapes=SHAPES)
    except DecodeError as exc:
        assert exc.reason
    # a random payload that happens to be valid is fine too


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 200))
def test_truncated_msgpack_is_malformed(cut):
    payload = encode(_state(1))
    cut = min(cut, len(payload) - 1)
    assert _reason(payload[:cut]) == "malformed"


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(["version", "kind", "agent", "origin", "seq", "tick", "t", "stamp_ns", "arrays", "scalars"]),
    any_value,
)
def test_any_field_replaced_by_anything_is_refused_or_harmless(field, value):
    raw = _raw(_state(1))
    raw[field] = value
    try:
        payload = _pack(raw)
    except (TypeError, ValueError, OverflowError):
        return  # not even encodable: cannot arrive
    try:
        msg = decode(payload, kind="state", agent=1, shapes=SHAPES)
    except DecodeError:
        return
    # accepted: then it is a well-formed state message of agent 1 with finite arrays
    assert msg.kind == "state" and msg.agent == 1 and msg.seq >= 0 and math.isfinite(msg.t)
    assert all(np.isfinite(a).all() and a.shape == (M,) for a in msg.arrays.values())


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda r: r.update(version=SCHEMA_VERSION + 1), "version"),
        (lambda r: r.update(agent=2), "agent"),
        (lambda r: r.update(kind="cmd"), "kind"),
        (lambda r: r.update(kind="launch"), "kind"),
        (lambda r: r["arrays"].update(x=[[3], np.zeros(3).tobytes()]), "shape"),
        (lambda r: r["arrays"].update(x=[[2], np.zeros(3).tobytes()]), "shape"),
        (lambda r: r["arrays"].update(x=[[2], np.array([np.nan, 0.0]).tobytes()]), "non_finite"),
        (lambda r: r["arrays"].update(x=[[2], np.array([np.inf, 0.0]).tobytes()]), "non_finite"),
        (lambda r: r["arrays"].update(x=[[MAX_ELEMENTS + 1], b""]), "too_large"),
        (lambda r: r["arrays"].pop("v"), "field"),
        (lambda r: r.update(seq=-1), "range"),
        (lambda r: r.update(t=float("nan")), "type"),
        (lambda r: r.pop("stamp_ns"), "field"),
    ],
)
def test_each_kind_of_bad_message_has_its_reason(mutate, reason):
    raw = _raw(_state(1))
    mutate(raw)
    assert _reason(_pack(raw)) == reason


def test_a_huge_payload_is_refused_before_parsing():
    assert _reason(b"\x00" * (1 << 24)) == "too_large"


@pytest.fixture(scope="module")
def session():
    s = open_session()
    yield s
    s.close()


garbage = st.one_of(
    st.binary(max_size=120),
    st.builds(lambda m: encode(m)[:-3], st.builds(_state, st.integers(0, 50))),  # truncated
    st.builds(lambda s: encode(_state(s, agent=2)), st.integers(0, 50)),  # wrong agent
    st.builds(lambda s: encode(_state(s, x=(np.nan, 0.0))), st.integers(0, 50)),  # NaN
    st.builds(
        lambda s: encode(Message("state", 1, s, s, 0.0, 0, {"x": np.zeros(3), "v": np.zeros(M)}, {}, 7)),
        st.integers(0, 50),
    ),  # wrong shape
    st.builds(lambda s: encode(_state(s)), st.integers(0, 50)),  # old or duplicate seq
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.booleans(), garbage), max_size=60), st.randoms(use_true_random=False))
def test_the_inbox_hands_on_what_it_would_without_the_garbage(session, mixed, rnd):
    """Valid messages seq 100, 101, ... interleaved with garbage: the inbox keeps exactly
    the valid ones, counts every other payload by reason, and raises nothing."""
    clean, dirty = Inbox(session, "poll"), Inbox(session, "poll")
    key = f"fuzz/{rnd.getrandbits(32)}/agent/1/state"
    for box in (clean, dirty):
        box.subscribe(key, "state", 1, SHAPES)
    seq, seen_clean, seen_dirty = 100, [], []
    for valid_first, junk in mixed:
        if valid_first:
            for box, seen in ((clean, seen_clean), (dirty, seen_dirty)):
                box._accept(key, encode(_state(seq)), 0)
                seen.append(box.latest(key)[0].seq)
            seq += 1
        dirty._accept(key, junk, 0)
        item = dirty.latest(key)
        assert item is None or item[0].seq == (seen_dirty[-1] if seen_dirty else item[0].seq)
    assert seen_clean == seen_dirty
    if dirty.latest(key) is not None and clean.latest(key) is not None:
        a, b = dirty.latest(key)[0], clean.latest(key)[0]
        assert (a.seq, a.origin) == (b.seq, b.origin)
        assert all(np.array_equal(a.arrays[k], b.arrays[k]) for k in a.arrays)
    rejected = sum(dirty.rejected.values())
    valid_junk = dirty.received[key] - clean.received[key]  # garbage that was a valid newer message
    assert rejected + valid_junk == len(mixed)
    for box in (clean, dirty):
        box.close()


def test_sequence_numbers_going_backwards_and_duplicates_are_counted(session):
    box = Inbox(session, "poll")
    key = "fuzz/seq/agent/1/state"
    box.subscribe(key, "state", 1, SHAPES)
    for seq in (5, 6, 6, 4, 7):
        box._accept(key, encode(_state(seq)), 0)
    assert box.latest(key)[0].seq == 7 and box.rejected["seq_not_advancing"] == 2
    box._accept(key, encode(_state(0, origin=8)), 0)  # the sender restarted
    assert box.latest(key)[0].seq == 0 and box.latest(key)[0].origin == 8
    box.close()


def test_a_wait_for_a_sample_takes_one_that_came_at_once_and_a_timeout_leaves_no_trace(session):
    """wait_sample (a loop the samples clock): a sample that came since the last look is taken
    without blocking; a wait that times out is ended by a wake-up sample, which is not counted
    as a malformed message, and the next real sample is taken as usual."""
    import threading

    box = Inbox(session, "poll")
    key = "fuzz/wait/agent/1/state"
    box.subscribe(key, "state", 1, SHAPES)
    session.put(key, encode(_state(3)))  # delivered in the session, into the ring, before put returns
    assert box.wait_sample(key, 10.0) is True and box.latest(key)[0].seq == 3
    assert box.wait_sample(key, 0.0) is False  # nothing came: the watchdog's wake-up ends it
    stop = threading.Event()
    stop.set()
    assert box.wait_sample(key, 10.0, stop) is False  # a stop already set: no wait at all
    box.poll()
    assert sum(box.rejected.values()) == 0 and box.received[key] == 1
    session.put(key, encode(_state(4)))
    box.poll()
    assert box.latest(key)[0].seq == 4 and sum(box.rejected.values()) == 0
    box.close()


def test_a_wait_for_a_sample_is_refused_on_an_impaired_key_and_in_callback_mode(session):
    class Never:  # an impairment channel that is never asked
        pass

    box, lockstep = Inbox(session, "poll"), Inbox(session, "callback")
    box.impair("fuzz/wait2/agent/1/state", Never())
    for inbox in (box, lockstep):
        inbox.subscribe("fuzz/wait2/agent/1/state", "state", 1, SHAPES)
        with pytest.raises(ValueError, match="not a plain poll-mode subscription"):
            inbox.wait_sample("fuzz/wait2/agent/1/state", 1.0)
        inbox.close()


def _outcome(fn, payload, **kw):
    """What a decoder makes of ``payload``: its refusal reason, or the message's fields."""
    try:
        msg = fn(payload, **kw)
    except DecodeError as exc:
        return ("refused", exc.reason)
    arrays = {k: (a.shape, a.dtype.str, a.tobytes(), a.flags.writeable) for k, a in msg.arrays.items()}
    fields = (msg.kind, msg.agent, msg.seq, msg.tick, msg.t, msg.stamp_ns, msg.origin)
    return ("accepted", fields, arrays, dict(msg.scalars))


HOT_MESSAGES = [
    _state(3),
    Message("cmd", 1, 4, 4, 0.004, 10**18, {"vr": np.array([1.0, -2.0])}, {"state_tick": 4, "state_stamp_ns": 5}, 9),
    Message("leader", 0, 2, 2, 0.002, 10**18, {"x0": np.ones(M), "v0": np.zeros(M)}, {}, 9),
    Message("leader_estimate", 1, 2, 3, 0.002, 10**18, {"w": np.ones(M)}, {}, 9),
]
FIELDS = ["version", "kind", "agent", "origin", "seq", "tick", "t", "stamp_ns", "arrays", "scalars"]


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(HOT_MESSAGES),
    st.sampled_from(FIELDS),
    any_value,
    st.booleans(),
    st.sampled_from([None, "state", "cmd"]),
    st.sampled_from([None, 0, 1]),
)
def test_the_fast_decoder_says_exactly_what_the_full_validation_says(msg, field, value, replace, kind, agent):
    """decode()'s fast path for per-tick messages either returns what the step-by-step
    validation returns (the same fields, the same writable float64 arrays) or hands the
    payload to it: on valid messages and on any one field replaced (or a value put inside
    the arrays or scalars map), for any expected kind and agent."""
    raw = _raw(msg)
    if replace:
        raw[field] = value
    elif field in ("arrays", "scalars"):
        raw[field]["x" if field == "arrays" else "extra"] = value
    try:
        payload = _pack(raw)
    except (TypeError, ValueError, OverflowError):
        return  # not even encodable: cannot arrive
    kw = {"kind": kind, "agent": agent, "shapes": {n: (M,) for n in ("x", "v", "x0", "v0", "w", "vr")}}
    assert _outcome(decode, payload, **kw) == _outcome(decode_full, payload, **kw)


def test_the_fast_decoder_accepts_the_valid_per_tick_messages():
    for msg in HOT_MESSAGES:
        got = _outcome(decode, encode(msg))
        assert got[0] == "accepted" and got == _outcome(decode_full, encode(msg))
