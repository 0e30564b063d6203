"""A run as ROS 2 sees it: topic names, ``rmw_zenoh``'s key expressions, liveliness tokens and
attachment, and the CDR payloads of ``std_msgs/msg/Float64MultiArray``.

The rules are those of ``ros2/rmw_zenoh`` (``docs/design.md`` and the middleware's sources):

- data key: ``<domain>/<topic without its leading />/<pkg>::msg::dds_::<Type>_/<type hash>``;
- liveliness tokens: ``@ros2_lv/<domain>/<zenoh id>/<node id>/<entity id>/<kind>/<enclave>/
  <namespace>/<node>`` for a node (``NN``, its entity id its node id), and for a publisher
  (``MP``) the same followed by ``/<topic>/<type>/<type hash>/<qos>``; every ``/`` inside a
  name is written ``%`` (the empty namespace and the default enclave are ``%``);
- attachment of every sample, 33 bytes: the publisher's sequence number (from 1) and the
  source timestamp (ns), each a little-endian int64, then the gid's length (16, one byte) and
  the 16-byte gid;
- the payload: CDR, little endian, with its 4-byte encapsulation header ``00 01 00 00``.

Every topic is a ``Float64MultiArray`` (a standard type: a ROS 2 machine echoes, plots and
records it with nothing to build).  Its layout names the fields: one dimension per field, in
order, ``label`` the field's name, ``size`` and ``stride`` its number of values, so that
``data`` is the fields one after the other (``x`` then ``v`` for a state of m components).

A run's topics live under the namespace ``/smdob/<run>`` (the run id with every character that
a ROS name does not allow written ``_``):

=======================================  ======================================================
topic                                    data
=======================================  ======================================================
``/smdob/<run>/agent_<i>/state``         ``x`` (m), ``v`` (m) of follower i at the tick
``/smdob/<run>/leader/state``            ``x0`` (m), ``v0`` (m)
``/smdob/<run>/agent_<i>/cmd``           ``vr`` (m), the command computed on the tick's state
``/smdob/<run>/agent_<i>/leader_estimate``  ``w`` (m) (estimated leader velocity only)
``/smdob/<run>/agent_<i>/telemetry``     ``sliding`` (m), then as present ``dh_hat`` (m),
                                         ``age_max`` (s), ``stale``
``/smdob/<run>/plant/telemetry``         ``u`` (n x m, row by row), ``fallback`` (n, 0 or 1)
=======================================  ======================================================
"""

from __future__ import annotations

import hashlib
import re
import struct

import numpy as np

TYPE = "std_msgs/msg/Float64MultiArray"
DDS_TYPE = "std_msgs::msg::dds_::Float64MultiArray_"
# RIHS01: the SHA-256 of the type's description (with MultiArrayLayout and MultiArrayDimension),
# as rosbags computes it (tests/test_ros2.py holds the two equal)
TYPE_HASH = "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"
# The message definitions, as a ROS 2 machine has them (for readers that load types from text)
MSG_DEFS = {
    "std_msgs/msg/Float64MultiArray": "MultiArrayLayout layout\nfloat64[] data\n",
    "std_msgs/msg/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset\n",
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride\n",
}
ADMIN_SPACE = "@ros2_lv"
NODE_NAME = "smdob_bridge"
# reliable (1), volatile (2), keep last (1) 10; deadline, lifespan and liveliness left at
# their defaults (infinite, automatic). Reliability and durability are written out: rmw_zenoh
# releases differ in which they take as default (transient local in some), and an explicit
# value reads the same under either.
QOS = "1:2:1,10:,:,:,,"
CDR_HEADER = b"\x00\x01\x00\x00"

FIELDS = {
    "state": ("x", "v"),
    "leader": ("x0", "v0"),
    "cmd": ("vr",),
    "leader_estimate": ("w",),
    "telemetry": ("sliding", "dh_hat", "age_max", "stale"),
    "plant": ("u", "fallback"),
}
KINDS = tuple(FIELDS)

_BAD = re.compile(r"[^A-Za-z0-9_]+")


def ros_name(run: str) -> str:
    """A run id as one token of a ROS name: letters, digits and single ``_`` (a ROS name has no
    ``__``), not starting with a digit."""
    name = _BAD.sub("_", run) or "run"
    name = re.sub("__+", "_", name)
    return f"r{name}" if name[0].isdigit() else name


def namespace(run: str) -> str:
    return f"/smdob/{ros_name(run)}"


def topic(run: str, kind: str, agent: int = 0) -> str:
    """The ROS 2 topic of ``kind`` (a key of :data:`FIELDS`) for follower ``agent`` (from 1)."""
    ns = namespace(run)
    if kind == "leader":
        return f"{ns}/leader/state"
    if kind == "plant":
        return f"{ns}/plant/telemetry"
    if kind not in FIELDS:
        raise ValueError(f"no ROS 2 topic for {kind!r}")
    return f"{ns}/agent_{int(agent)}/{kind}"


def topics(run: str, n: int, estimated: bool) -> list[tuple[str, str, int]]:
    """``(topic, kind, agent)`` of every topic a run of ``n`` followers has."""
    out = [(topic(run, "leader"), "leader", 0), (topic(run, "plant"), "plant", 0)]
    for i in range(1, n + 1):
        for kind in ("state", "cmd", "telemetry", *(("leader_estimate",) if estimated else ())):
            out.append((topic(run, kind, i), kind, i))
    return out


def mangle(name: str) -> str:
    return name.replace("/", "%")


def data_key(domain: int, topic_name: str) -> str:
    return f"{int(domain)}/{topic_name.strip('/')}/{DDS_TYPE}/{TYPE_HASH}"


def node_token(domain: int, zid: str, ns: str, node: str = NODE_NAME, node_id: int = 0, enclave: str = "/") -> str:
    return f"{ADMIN_SPACE}/{int(domain)}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(ns)}/{mangle(node)}"


def entity_token(
    kind: str,
    domain: int,
    zid: str,
    ns: str,
    entity_id: int,
    topic_name: str,
    node: str = NODE_NAME,
    node_id: int = 0,
    enclave: str = "/",
    qos: str = QOS,
) -> str:
    """The token of a publisher (``MP``) or subscription (``MS``) of node ``node``."""
    return (
        f"{ADMIN_SPACE}/{int(domain)}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/{mangle(ns)}/"
        f"{mangle(node)}/{mangle(topic_name)}/{DDS_TYPE}/{TYPE_HASH}/{qos}"
    )


def gid(token: str) -> bytes:
    """A publisher's 16-byte gid, from its liveliness token (unique as the token is)."""
    return hashlib.sha256(token.encode()).digest()[:16]


_ATTACH = struct.Struct("<qqB16s")


def attachment(seq: int, stamp_ns: int, source_gid: bytes) -> bytes:
    return _ATTACH.pack(seq, stamp_ns, 16, source_gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """``(sequence number, source timestamp ns, gid)``; ValueError unless exactly the 33-byte form."""
    if len(data) != _ATTACH.size:
        raise ValueError(f"attachment of {len(data)} bytes, expected {_ATTACH.size}")
    seq, stamp, n, g = _ATTACH.unpack(data)
    if n != 16:
        raise ValueError(f"gid length {n}, expected 16")
    return seq, stamp, g


def layout_of(kind: str, fields: dict) -> tuple[tuple[str, int], ...]:
    """``((label, size), ...)`` of the fields of ``kind`` present in ``fields``, in order."""
    return tuple((name, int(np.size(fields[name]))) for name in FIELDS[kind] if name in fields)


def values_of(kind: str, fields: dict) -> np.ndarray:
    """The fields of ``kind`` present in ``fields`` as one float64 vector (``data``)."""
    parts = [np.asarray(fields[name], dtype=np.float64).ravel() for name in FIELDS[kind] if name in fields]
    return np.concatenate(parts) if parts else np.zeros(0)


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


class Encoder:
    """CDR payloads of ``Float64MultiArray``.  The bytes before ``data``'s values depend on the
    layout and their number alone: rosbags serialises one message of each once, and a message is that
    prefix and its values: 0.6 us a state against rosbags' 5.3 us here, with
    ``python -m timeit -s "import numpy as np; from transport import ros2; e = ros2.Encoder();
    l = (('x', 1), ('v', 1)); d = np.array([0.1, 0.2])" "e.encode(l, d)"`` (and
    ``"e.serialize(l, d)"``); ``tests/test_ros2.py`` holds every payload equal to rosbags' own."""

    def __init__(self, store=None):
        self.store = store if store is not None else _typestore()
        self._prefix: dict[tuple, bytes] = {}

    def message(self, layout: tuple[tuple[str, int], ...], data: np.ndarray):
        t = self.store.types
        dims = [t["std_msgs/msg/MultiArrayDimension"](label=lab, size=s, stride=s) for lab, s in layout]
        lay = t["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
        return t[TYPE](layout=lay, data=np.asarray(data, dtype=np.float64))

    def serialize(self, layout, data) -> bytes:
        """rosbags' own serialisation (the reference)."""
        return bytes(self.store.serialize_cdr(self.message(layout, data), TYPE))

    def prefix(self, layout: tuple[tuple[str, int], ...], count: int | None = None) -> bytes:
        """The bytes of a payload of ``layout`` before its ``count`` values (by default the
        layout's sizes summed)."""
        total = sum(s for _, s in layout) if count is None else int(count)
        pre = self._prefix.get((layout, total))
        if pre is None:
            ref = self.serialize(layout, np.zeros(total))
            pre = self._prefix[(layout, total)] = ref[: len(ref) - 8 * total]
        return pre

    def encode(self, layout: tuple[tuple[str, int], ...], data: np.ndarray) -> bytes:
        values = np.ascontiguousarray(data, dtype="<f8").ravel()
        return self.prefix(layout, values.size) + values.tobytes()

    def decode(self, payload: bytes):
        """``(layout, data)`` of a payload, with rosbags (raises on a malformed one)."""
        msg = self.store.deserialize_cdr(payload, TYPE)
        return tuple((d.label, int(d.size)) for d in msg.layout.dim), np.asarray(msg.data)
