"""A run as an MCAP file (``recording.mcap``), for PlotJuggler, Foxglove and the ``mcap`` tools.

One channel per key of the run, its topic the key itself, each with a registered JSON
schema (``jsonschema``) and JSON messages, one message per tick:

- ``<prefix>/agent/<i>/state``: ``x``, ``v`` of follower i at the tick;
- ``<prefix>/leader/state``: ``x0``, ``v0``;
- ``<prefix>/agent/<i>/cmd``: ``vr``, the command computed on the tick's state;
- ``<prefix>/agent/<i>/leader_estimate``: ``w``, the leader-velocity estimate that fed it
  (estimated v0 only);
- ``<prefix>/agent/<i>/telemetry``: ``sliding``, ``dh_hat`` (Theorem 11), and over the
  network ``age_max`` (s) and ``stale``;
- ``<prefix>/plant/telemetry``: ``u`` (the applied, saturated input, one row per follower)
  and ``fallback`` (per follower, whether the plant applied its safe command).

Every message carries ``tick`` and ``t`` (s).  Its publish time is the sender's tick time,
``t`` in ns; its log time, from ``smdob run``, the wall-clock ns at which the sender had that
tick's data: a telemetry batch's stamp less a period for every later tick in the batch (the
recorder hears the control traffic through the plant's and the controllers' telemetry,
which carry every tick's states, inputs, commands and estimates: subscribing to the traffic
itself would cost the real-time processes a subscriber each); from ``smdob sim --mcap``, the
virtual time, equal to the publish time.  Arrays of m components are JSON lists.
"""

from __future__ import annotations

import json

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from transport import keys

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": _NUM}


def _schema(title: str, fields: dict, required: list[str]) -> bytes:
    props = {"tick": {"type": "integer"}, "t": {"type": "number", "description": "s"}, **fields}
    return json.dumps(
        {"title": title, "type": "object", "properties": props, "required": ["tick", "t", *required]}
    ).encode()


SCHEMAS = {
    "state": _schema("smdob.state", {"x": _VEC, "v": _VEC}, ["x", "v"]),
    "leader": _schema("smdob.leader", {"x0": _VEC, "v0": _VEC}, ["x0", "v0"]),
    "cmd": _schema("smdob.cmd", {"vr": _VEC}, ["vr"]),
    "leader_estimate": _schema("smdob.leader_estimate", {"w": _VEC}, ["w"]),
    "telemetry": _schema(
        "smdob.telemetry",
        {"sliding": _VEC, "dh_hat": _VEC, "age_max": {"type": "number", "description": "s"}, "stale": _NUM},
        ["sliding"],
    ),
    "plant": _schema(
        "smdob.plant",
        {"u": {"type": "array", "items": _VEC}, "fallback": {"type": "array", "items": {"type": "boolean"}}},
        ["u", "fallback"],
    ),
}  # fmt: skip


class McapRun:
    """An MCAP file being written: channels registered on first use, messages counted."""

    def __init__(self, path, rate_hz: float):
        self._fh = open(path, "wb")
        self._w = Writer(self._fh, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="smdob")
        self._schemas = {k: self._w.register_schema(f"smdob.{k}", "jsonschema", data) for k, data in SCHEMAS.items()}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.period_ns = int(round(1e9 / rate_hz))
        self.rate_hz = float(rate_hz)

    def add(self, topic: str, kind: str, tick: int, fields: dict, log_ns: int | None = None) -> None:
        """One tick's message on ``topic``; ``log_ns`` None: virtual time (log = publish)."""
        data = json.dumps({"tick": int(tick), "t": tick / self.rate_hz, **fields}, allow_nan=True).encode()
        self.add_json(topic, kind, int(tick), data, log_ns)

    def add_json(self, topic: str, kind: str, tick: int, data: bytes, log_ns: int | None = None) -> None:
        """:meth:`add` with the message's JSON already written."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = self._w.register_channel(topic, "json", self._schemas[kind])
            self.counts[topic] = 0
        publish = int(round(tick * 1e9 / self.rate_hz))
        seq = self.counts[topic]
        self._w.add_message(ch, publish if log_ns is None else log_ns, data, publish, seq)
        self.counts[topic] = seq + 1

    def close(self) -> None:
        self._w.finish()
        self._fh.close()


def _row(a: np.ndarray) -> list:
    return a.tolist()


def mcap_from_trajectories(sc, tr, path, run: str) -> dict[str, int]:
    """``smdob sim --mcap``: the run's record as MCAP in virtual time; returns the counts per topic."""
    out = McapRun(path, sc.rate_hz)
    every = getattr(tr, "record_every", 1)
    n = sc.n
    try:
        for r in range(tr.x.shape[0]):
            k = r * every
            if k > tr.ticks_run:
                break
            out.add(keys.leader(run), "leader", k, {"x0": _row(tr.x0[r]), "v0": _row(tr.v0[r])})
            for i in range(n):
                out.add(keys.state(run, i + 1), "state", k, {"x": _row(tr.x[r, i]), "v": _row(tr.v[r, i])})
            if r >= tr.vr.shape[0] or k >= tr.ticks_run:
                continue
            out.add(keys.plant_telemetry(run), "plant", k, {"u": _row(tr.u[r]), "fallback": [False] * n})
            for i in range(n):
                out.add(keys.cmd(run, i + 1), "cmd", k, {"vr": _row(tr.vr[r, i])})
                tel = {"sliding": _row(tr.sliding[r, i])}
                if tr.dh_hat is not None:
                    tel["dh_hat"] = _row(tr.dh_hat[r, i])
                out.add(keys.telemetry(run, i + 1), "telemetry", k, tel)
                if tr.w is not None:
                    out.add(keys.leader_estimate(run, i + 1), "leader_estimate", k, {"w": _row(tr.w[r, i])})
    finally:
        out.close()
    return out.counts


def _floats(values: list) -> str:
    """A list of finite floats as ``json.dumps`` writes it (it writes ``float.__repr__``)."""
    return "[" + ", ".join(map(repr, values)) + "]"


def mcap_from_messages(sc, frames, path, run: str) -> dict[str, int]:
    """``smdob run``: the decoded telemetry messages ``frames`` (``(key, message)`` in the order
    the recorder heard them) as MCAP, one message per tick row; returns the counts per topic.

    The JSON is written here rather than by ``json.dumps`` of a dict, byte for byte the same
    (the decoder let no NaN or infinity through, and every name is the module's own): a run
    of 100 followers writes 400 000 messages, and the dicts and ``json.dumps`` took 40 of the
    55 us each here (``tests/test_mcap.py`` holds the two writers' files equal)."""
    out = McapRun(path, sc.rate_hz)
    period, n = out.period_ns, sc.n
    state = [keys.state(run, i + 1) for i in range(n)]
    leader, plant = keys.leader(run), keys.plant_telemetry(run)
    per_agent = {}  # agent -> its cmd, telemetry and leader-estimate topics
    add = out.add_json
    try:
        for key, msg in frames:
            kind, agent = keys.parse(key)
            a = msg.arrays
            ticks = a["ticks"].astype(int).tolist()
            last = ticks[-1] if ticks else 0
            rows = {name: arr.tolist() for name, arr in a.items() if name != "ticks"}
            if kind == "plant":
                for row, tk in enumerate(ticks):
                    log = msg.stamp_ns - (last - tk) * period  # the sender had tick tk's data then
                    head = f'{{"tick": {tk}, "t": {tk / out.rate_hz!r}, '
                    x0, v0 = _floats(rows["x0"][row]), _floats(rows["v0"][row])
                    add(leader, "leader", tk, f'{head}"x0": {x0}, "v0": {v0}}}'.encode(), log)
                    xs, vs = rows["x"][row], rows["v"][row]
                    for i in range(n):
                        add(
                            state[i], "state", tk, f'{head}"x": {_floats(xs[i])}, "v": {_floats(vs[i])}}}'.encode(), log
                        )
                    u = "[" + ", ".join(map(_floats, rows["u"][row])) + "]"
                    fb = "[" + ", ".join("true" if f > 0 else "false" for f in rows["fallback"][row]) + "]"
                    add(plant, "plant", tk, f'{head}"u": {u}, "fallback": {fb}}}'.encode(), log)
                continue
            topics = per_agent.get(agent)
            if topics is None:
                topics = per_agent[agent] = (
                    keys.cmd(run, agent),
                    keys.telemetry(run, agent),
                    keys.leader_estimate(run, agent),
                )
            for row, tk in enumerate(ticks):
                log = msg.stamp_ns - (last - tk) * period
                head = f'{{"tick": {tk}, "t": {tk / out.rate_hz!r}, '
                add(topics[0], "cmd", tk, f'{head}"vr": {_floats(rows["vr"][row])}}}'.encode(), log)
                tel = f'{head}"sliding": {_floats(rows["sliding"][row])}'
                if "dh_hat" in rows:
                    tel += f', "dh_hat": {_floats(rows["dh_hat"][row])}'
                for name in ("age_max", "stale"):
                    if name in rows:
                        tel += f', "{name}": {float(rows[name][row])!r}'
                add(topics[1], "telemetry", tk, (tel + "}").encode(), log)
                if "w" in rows:
                    add(topics[2], "leader_estimate", tk, f'{head}"w": {_floats(rows["w"][row])}}}'.encode(), log)
    finally:
        out.close()
    return out.counts


def read_mcap(path, times: bool = False):
    """Yield ``(topic, kind, agent, fields)`` of every message of an MCAP file of a run (the
    ``kind``/``agent`` of :func:`transport.keys.parse`; a topic that is not a run's key, or a
    message that is not JSON, is skipped), in log-time order; with ``times``, each followed
    by the message's log time and publish time (ns)."""
    with open(path, "rb") as fh:
        for _schema_rec, channel, message in make_reader(fh).iter_messages():
            try:
                kind, agent = keys.parse(channel.topic)
                fields = json.loads(message.data)
            except (ValueError, UnicodeDecodeError):
                continue
            if times:
                yield channel.topic, kind, agent, fields, message.log_time, message.publish_time
            else:
                yield channel.topic, kind, agent, fields
