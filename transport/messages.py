"""Messages on the wire: msgpack maps with a schema version, validated on decode.

Every message carries the schema version, its kind, the sender's agent id (followers
numbered from 1 as in the paper, 0 for the plant and the leader), a sequence number,
the sender's tick and time, the sender's wall clock at publish (``stamp_ns``, the
clock zenoh's own stamps use; comparable between processes of one host), its arrays with their shapes, and a few
named scalars.  :func:`decode` checks all of it and raises :class:`DecodeError` with a
short ``reason``; a receiver counts rejections per reason and drops the message.
"""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np

SCHEMA_VERSION = 1
MAX_PAYLOAD = 1 << 20  # bytes; a larger payload is refused before it is parsed
MAX_ELEMENTS = 1 << 16  # per array

# kind -> (required arrays, optional arrays, required scalars)
_SCHEMAS = {
    "state": (("x", "v"), (), ()),
    "cmd": (("vr",), (), ("state_tick", "state_stamp_ns")),
    "leader": (("x0", "v0"), (), ()),
    "leader_estimate": (("w",), (), ()),
    # telemetry and plant telemetry come in batches of ticks: first axis = tick in batch
    "telemetry": (("ticks", "vr", "sliding"), ("dh_hat", "w", "age_max", "stale", "idle"), ()),
    "plant": (("ticks", "x", "v", "x0", "v0", "u", "fallback"), (), ()),
    # blocks (many followers a process): first axis = the followers listed in "agents"
    "states": (("agents", "x", "v"), ("x0", "v0"), ()),
    "cmds": (("agents", "vr", "active"), (), ("state_tick", "state_stamp_ns")),
    "estimates": (("agents", "w"), (), ()),
}
SCHEMAS = {k: (frozenset(a), frozenset(b), c) for k, (a, b, c) in _SCHEMAS.items()}
BATCHED = frozenset({"telemetry", "plant"})
BLOCKS = frozenset({"states", "cmds", "estimates"})
_PER_AGENT_ROW = frozenset({"x", "v", "vr", "active", "w"})  # a block's arrays with a row per follower
MAX_INT = 1 << 53
_TOP = ("version", "kind", "agent", "origin", "seq", "tick", "t", "stamp_ns", "arrays", "scalars")
_TOP_SET = frozenset(_TOP)


class DecodeError(ValueError):
    """A message that failed validation; ``reason`` is a short counter name."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


class Message:
    """One decoded (or to-be-encoded) message; treat it as immutable.

    ``origin`` identifies the sending process's lifetime (a random number drawn at its
    start): sequence numbers restart from 0 when it changes, as after a restart.

    A plain class with slots, not a frozen dataclass: the frozen one's ``__init__``
    assigns through ``object.__setattr__`` and cost 4.5 us a message here, a fifth of a
    whole decode (every controller decodes five or six messages a tick).
    """

    __slots__ = ("kind", "agent", "seq", "tick", "t", "stamp_ns", "arrays", "scalars", "origin")

    def __init__(self, kind, agent, seq, tick, t, stamp_ns, arrays=None, scalars=None, origin=0):
        self.kind = kind
        self.agent = agent
        self.seq = seq
        self.tick = tick
        self.t = t
        self.stamp_ns = stamp_ns
        self.arrays = {} if arrays is None else arrays
        self.scalars = {} if scalars is None else scalars
        self.origin = origin

    def __repr__(self) -> str:
        return (
            f"Message({self.kind!r}, agent={self.agent}, seq={self.seq}, tick={self.tick}, "
            f"arrays={sorted(self.arrays)}, scalars={self.scalars!r}, origin={self.origin})"
        )


_F8 = np.dtype("<f8")


def encode(msg: Message) -> bytes:
    """The msgpack bytes of ``msg`` (arrays as little-endian float64 with their shape)."""
    arrays = {}
    for name, arr in msg.arrays.items():
        if arr.__class__ is not np.ndarray or arr.dtype != _F8:  # tobytes() is C order anyway
            arr = np.ascontiguousarray(arr, dtype=_F8)
        arrays[name] = [list(arr.shape), arr.tobytes()]
    return msgpack.packb(
        {
            "version": SCHEMA_VERSION,
            "kind": msg.kind,
            "agent": int(msg.agent),
            "origin": int(msg.origin),
            "seq": int(msg.seq),
            "tick": int(msg.tick),
            "t": float(msg.t),
            "stamp_ns": int(msg.stamp_ns),
            "arrays": arrays,
            "scalars": dict(msg.scalars),
        },
        use_bin_type=True,
    )


def _int(name, value, lo=0) -> int:
    if value.__class__ is not int:
        raise DecodeError("type", f"{name} must be an integer, got {type(value).__name__}")
    if value < lo:
        raise DecodeError("range", f"{name} = {value} < {lo}")
    return value


def _array(name: str, value) -> np.ndarray:
    if value.__class__ is not list or len(value) != 2:
        raise DecodeError("type", f"array {name} must be [shape, bytes]")
    shape, data = value
    if shape.__class__ is not list or len(shape) > 3 or not all(s.__class__ is int and s >= 0 for s in shape):
        raise DecodeError("shape", f"array {name} has a bad shape {shape!r}")
    size = 1
    for s in shape:
        size *= s
    if size > MAX_ELEMENTS:
        raise DecodeError("too_large", f"array {name} has {size} elements")
    if data.__class__ is not bytes or len(data) != 8 * size:
        raise DecodeError(
            "shape", f"array {name}: {len(data) if isinstance(data, bytes) else 'no'} bytes for shape {list(shape)}"
        )
    arr = np.frombuffer(data, dtype="<f8")
    # np.all(np.isfinite(a)) costs 8 us on a tiny array, a Python loop 0.5 us
    finite = all(map(math.isfinite, arr.tolist())) if size <= 64 else bool(np.isfinite(arr).all())
    if not finite:
        raise DecodeError("non_finite", f"array {name} holds NaN or infinity")
    return arr.reshape(shape).copy()  # writable, native float64


def decode(
    payload: bytes,
    *,
    kind: str | None = None,
    agent: int | None = None,
    shapes: dict[str, tuple[int, ...]] | None = None,
    agents: tuple[int, ...] | None = None,
    needs: tuple[str, ...] = (),
) -> Message:
    """Parse and validate ``payload``.

    ``kind`` and ``agent`` are what the key it arrived on says it must be;
    ``shapes`` the array shapes the receiver expects; ``agents`` the followers a block
    must list, in order (a block laid out for another process is refused, ``layout``);
    ``needs`` optional arrays the receiver cannot do without (``field``).
    Raises DecodeError.

    A message of a per-tick kind (state, leader, leader estimate, command) takes a fast
    path first, :func:`_decode_hot`: the same checks written for the common case, which
    either returns exactly what the full validation returns or hands the payload to it
    (then the full validation names what is wrong).  Measured here (``smdob bench --tick``):
    17-23 us a state message instead of 28-38 (``tests/test_messages.py`` holds the two
    equal on fuzzed input).
    """
    raw = _parse(payload)
    if agents is not None or needs:
        return _fits(_validate(raw, kind, agent, shapes), agents, needs)
    return _decode_hot(raw, kind, agent, shapes) or _validate(raw, kind, agent, shapes)


def _fits(msg: Message, agents: tuple[int, ...] | None, needs: tuple[str, ...]) -> Message:
    """``msg`` when it lists the followers ``agents`` and holds the arrays ``needs``."""
    have = msg.arrays.get("agents")
    if agents is not None and (have is None or have.shape != (len(agents),) or have.tolist() != list(agents)):
        listed = "none" if have is None else have.astype(int).tolist()[:8]
        raise DecodeError("layout", f"{msg.kind} block lists followers {listed}, expected {list(agents)[:8]}")
    missing = [name for name in needs if name not in msg.arrays]
    if missing:
        raise DecodeError("field", f"{msg.kind} lacks {missing}, which this receiver needs")
    return msg


def _parse(payload):
    """``payload`` unpacked, once it is bytes of an acceptable size (both decoders' first step)."""
    if payload.__class__ is not bytes:
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise DecodeError("type", "payload is not bytes")
        payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise DecodeError("too_large", f"payload of {len(payload)} bytes")
    try:
        return msgpack.unpackb(
            payload, raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD, max_array_len=64, max_map_len=64
        )
    except Exception as exc:  # msgpack raises several types for malformed input
        raise DecodeError("malformed", f"not msgpack ({type(exc).__name__})") from None


# per-tick kinds: their arrays (no optional ones) and required scalars, for _decode_hot
_HOT = {k: (frozenset(a), c) for k, (a, b, c) in _SCHEMAS.items() if k not in BATCHED | BLOCKS}
_isfinite = math.isfinite
_UNPACK: dict = {}  # size -> struct unpack of that many little-endian float64


def _decode_hot(raw, kind, agent, shapes) -> Message | None:
    """``raw`` (an unpacked payload) as a Message when it is a plain valid per-tick message,
    else None.  Every check of :func:`_validate` is here, in the order that fails fastest;
    whatever is unusual (a batched kind, a shape of more than one axis, an error) returns
    None and goes the full way."""
    if raw.__class__ is not dict or len(raw) != 10 or raw.keys() != _TOP_SET or raw["version"] != SCHEMA_VERSION:
        return None
    k = raw["kind"]
    hot = _HOT.get(k) if k.__class__ is str else None
    if hot is None or (kind is not None and k != kind):
        return None
    sender, seq, tick, origin = raw["agent"], raw["seq"], raw["tick"], raw["origin"]
    stamp, t = raw["stamp_ns"], raw["t"]
    if not (
        sender.__class__ is int
        and seq.__class__ is int
        and tick.__class__ is int
        and origin.__class__ is int
        and stamp.__class__ is int
        and t.__class__ is float
        and sender >= 0
        and (agent is None or sender == agent)
        and 0 <= seq <= MAX_INT
        and 0 <= tick <= MAX_INT
        and 0 <= origin <= MAX_INT
        and stamp >= 0
        and _isfinite(t)
    ):
        return None
    arrays_in, scalars = raw["arrays"], raw["scalars"]
    if arrays_in.__class__ is not dict or scalars.__class__ is not dict or arrays_in.keys() != hot[0]:
        return None
    arrays = {}
    for name, value in arrays_in.items():
        if value.__class__ is not list or len(value) != 2:
            return None
        shape, data = value
        if shape.__class__ is not list or len(shape) != 1:
            return None
        size = shape[0]
        if size.__class__ is not int or not 0 <= size <= MAX_ELEMENTS or data.__class__ is not bytes:
            return None
        if len(data) != 8 * size or (shapes is not None and name in shapes and shapes[name] != (size,)):
            return None
        unpack = _UNPACK.get(size)
        if unpack is None:
            if size > 64:  # per-tick arrays are short; a long one goes the full way
                return None
            unpack = _UNPACK[size] = struct.Struct(f"<{size}d").unpack
        values = unpack(data)
        if not all(map(_isfinite, values)):
            return None
        arrays[name] = np.array(values)  # writable, native float64 (1.5 us less than frombuffer + copy)
    for name, value in scalars.items():
        cls = value.__class__
        if name.__class__ is not str or not (cls is int or (cls is float and _isfinite(value))):
            return None
    for name in hot[1]:
        if name not in scalars:
            return None
    return Message(k, sender, seq, tick, t, stamp, arrays, scalars, origin)


def decode_full(
    payload: bytes,
    *,
    kind: str | None = None,
    agent: int | None = None,
    shapes: dict[str, tuple[int, ...]] | None = None,
    agents: tuple[int, ...] | None = None,
    needs: tuple[str, ...] = (),
) -> Message:
    """:func:`decode` without its fast path: every payload checked step by step."""
    msg = _validate(_parse(payload), kind, agent, shapes)
    return msg if agents is None and not needs else _fits(msg, agents, needs)


def _validate(raw, kind, agent, shapes) -> Message:
    """Every check of an unpacked payload, one by one; raises DecodeError naming the first that fails."""
    if not isinstance(raw, dict):
        raise DecodeError("malformed", "not a map")
    if raw.get("version") != SCHEMA_VERSION:
        raise DecodeError("version", f"schema version {raw.get('version')!r}, expected {SCHEMA_VERSION}")
    if raw.keys() != _TOP_SET:
        raise DecodeError("field", f"fields {sorted(map(str, set(raw) ^ _TOP_SET))} wrong")
    k = raw["kind"]
    if k.__class__ is not str or k not in SCHEMAS:
        raise DecodeError("kind", f"unknown kind {k!r}")
    if kind is not None and k != kind:
        raise DecodeError("kind", f"kind {k!r} on a {kind!r} key")
    sender = _int("agent", raw["agent"])
    if agent is not None and sender != agent:
        raise DecodeError("agent", f"agent {sender} on the key of agent {agent}")
    seq, tick = _int("seq", raw["seq"]), _int("tick", raw["tick"])
    origin = _int("origin", raw["origin"])
    if seq > MAX_INT or tick > MAX_INT or origin > MAX_INT:
        raise DecodeError("range", "seq, tick or origin beyond 2**53")
    stamp = _int("stamp_ns", raw["stamp_ns"])
    t = raw["t"]
    if t.__class__ is not float or not math.isfinite(t):
        raise DecodeError("type", "t must be a finite float")
    required, optional, scalars_needed = SCHEMAS[k]
    arrays_in, scalars_in = raw["arrays"], raw["scalars"]
    if arrays_in.__class__ is not dict or scalars_in.__class__ is not dict:
        raise DecodeError("type", "arrays and scalars must be maps")
    names = arrays_in.keys()
    if not names >= required or not names <= required | optional:
        raise DecodeError("field", f"{k} arrays {sorted(map(str, names))}, expected {sorted(required)}")
    arrays = {}
    for name in arrays_in:
        arr = _array(name, arrays_in[name])
        if shapes is not None and k not in BATCHED and name in shapes and arr.shape != tuple(shapes[name]):
            raise DecodeError("shape", f"array {name} of shape {arr.shape}, expected {tuple(shapes[name])}")
        arrays[name] = arr
    scalars = {}
    for name, value in scalars_in.items():
        cls = value.__class__
        if name.__class__ is not str or not (cls is int or (cls is float and math.isfinite(value))):
            raise DecodeError("type", f"scalar {name!r} must be a finite number")
        scalars[name] = value
    missing = [s for s in scalars_needed if s not in scalars]
    if missing:
        raise DecodeError("field", f"{k} lacks scalars {missing}")
    if k in BLOCKS:
        _check_block(k, arrays)
    if k in BATCHED:  # one row per tick: every array has as many rows as "ticks"
        rows = arrays["ticks"].shape
        if len(rows) != 1 or any(a.ndim < 1 or a.shape[0] != rows[0] for a in arrays.values()):
            raise DecodeError("shape", f"{k} batch arrays disagree on the number of rows")
        for name, row in (shapes or {}).items():
            if name in arrays and arrays[name].shape[1:] != tuple(row):
                raise DecodeError(
                    "shape", f"{k} array {name} rows of shape {arrays[name].shape[1:]}, expected {tuple(row)}"
                )
    return Message(k, sender, seq, tick, t, stamp, arrays, scalars, origin)


def _check_block(k: str, arrays: dict) -> None:
    """A block's ``agents`` are follower numbers (integers >= 1, ascending, each once), every
    per-follower array has a row for each, the leader's state is whole or absent and a
    commands block's ``active`` is 0 or 1."""
    agents = arrays["agents"]
    if agents.ndim != 1 or not len(agents):
        raise DecodeError("shape", f"{k} block: agents must be a non-empty list")
    if not (agents >= 1).all() or not (agents == np.round(agents)).all() or not (np.diff(agents) > 0).all():
        raise DecodeError("range", f"{k} block: agents must be ascending follower numbers from 1")
    for name, arr in arrays.items():
        if name in _PER_AGENT_ROW and (arr.ndim < 1 or arr.shape[0] != len(agents)):
            raise DecodeError("shape", f"{k} block: {name} has {arr.shape[:1]} rows for {len(agents)} followers")
    if ("x0" in arrays) != ("v0" in arrays):
        raise DecodeError("field", f"{k} block: the leader's x0 and v0 come together")
    if k == "cmds" and not np.isin(arrays["active"], (0.0, 1.0)).all():
        raise DecodeError("range", "cmds block: active must be 0 or 1")
