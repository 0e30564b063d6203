"""One follower's law as the firmware runs it (``firmware/main.c``, ``law_step``), and the
same composition of the core's calls on the host (:class:`HostLaw`), in either build:
the row's brackets, the Cao-Ren estimator, the drift of eq. (38), the protocol's step.

:class:`LawConfig` is what the firmware's configuration frame carries, built from a
scenario as :class:`smdob.follower.Follower` builds its step objects; :class:`Steps` are
step records (a step frame's payload each), recorded from a run or made by a test.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np

from controller import core32, core64, make_protocol
from controller.binding import PROTOCOLS

from ..scenario import Scenario
from . import frames

CORES = {"float": core32, "double": core64}


@dataclasses.dataclass(frozen=True)
class LawConfig:
    precision: str
    protocol: str
    m: int
    d: int
    flags: int  # frames.CFG_*
    cr_step: float  # the estimator's beta h
    cr_degree: float  # its row's degree sum_j a_ij + b_i
    drift: np.ndarray  # (3, m): a, b, b c of eq. (38)
    observers: tuple  # the protocol's ObserverParams
    scalars: tuple  # its ProtocolScalars
    weights: np.ndarray  # (d,) nominal a_ij
    pin: float  # nominal b_i

    @property
    def real(self) -> np.dtype:
        return np.dtype("<f4") if self.precision == "float" else np.dtype("<f8")

    @property
    def estimated(self) -> bool:
        return bool(self.flags & frames.CFG_ESTIMATED)

    def record(self) -> bytes:
        """The core's smdob_protocol_params in this precision."""
        core = CORES[self.precision]
        obs = [core.observer_params(*o) for o in self.observers] + [None] * (2 - len(self.observers))
        eta, k, h = self.scalars
        return core.protocol_params(eta, k, h, obs[0], obs[1])

    def payload(self) -> bytes:
        real = self.real
        head = bytes([PROTOCOLS[self.protocol][0], self.m, self.d, self.flags]).ljust(real.itemsize, b"\0")
        body = np.concatenate([[self.cr_step, self.cr_degree], self.drift.reshape(-1)]).astype(real).tobytes()
        return head + body + self.record()

    def step_reals(self, set_estimate: bool) -> int:
        m, d = self.m, self.d
        return 4 * m + 2 + 2 * d + 2 * d * m + (d * m if self.estimated else 0) + (m if set_estimate else 0)


def law_config(sc: Scenario, i: int, precision: str = "float") -> LawConfig:
    """Follower ``i``'s (0-based) law, as its controller process steps it."""
    if precision not in CORES:
        raise ValueError(f"precision {precision!r}: expected float or double")
    m, g = sc.m, sc.graph
    dynamics = sc.plant.dynamics.subset([i])
    proto = make_protocol(sc.protocol, dynamics.drift((1, m)), (1, m))
    d = len(g.in_neighbours(i))
    if d > frames.MAX_D or m > frames.MAX_M:
        raise ValueError(f"follower {i + 1}: {d} in-neighbours and m = {m}; the firmware takes at most "
                         f"{frames.MAX_D} and {frames.MAX_M}")  # fmt: skip
    flags = frames.CFG_PINNED if g.pinned(i) else 0
    step = degree = 0.0
    if sc.estimated:
        lve = sc.leader_velocity_estimator([i])
        flags |= frames.CFG_ESTIMATED | (frames.CFG_CAO_REN_IMPLICIT if lve.scheme == "implicit" else 0)
        step, degree = lve.h * float(lve.params.beta), float(g.degree[i])  # as the estimator's step
    if not hasattr(dynamics, "a"):  # the double integrator: f = 0
        flags |= frames.CFG_ZERO_DRIFT
        drift = np.zeros((3, m))
    else:
        drift = np.stack([c[0] for c in dynamics.coefficients(1, m)])
    row = g.row_brackets(i, m)
    scalars = (float(proto.params.eta), float(proto.params.k), float(proto.h))
    return LawConfig(precision, sc.protocol.protocol, m, d, flags, step, degree, drift,
                     tuple(o.params for o in proto.observers), scalars,
                     row.wx.copy(), float(row.pin[0]))  # fmt: skip


@dataclasses.dataclass
class Steps:
    """Step records, each a step frame's payload, all of one length (``set_estimate``
    records carry the estimate's start and are padded to it)."""

    config: LawConfig
    records: np.ndarray  # (N, stride) uint8
    lengths: np.ndarray  # (N,) each record's own length

    def payload(self, k: int) -> bytes:
        return self.records[k, : self.lengths[k]].tobytes()

    @property
    def stride(self) -> int:
        return self.records.shape[1]

    def __len__(self) -> int:
        return self.records.shape[0]


def encode_step(cfg: LawConfig, flags: int, x, v, x0, v0, pin, wx, ww, nx, nv, nw, w_start=None) -> bytes:
    """A step frame's payload (``firmware/main.c``, ``law_step``)."""
    parts = [x, v, x0, v0, pin, wx, ww, nx, nv] + ([nw] if cfg.estimated else [])
    if flags & frames.STEP_SET_ESTIMATE:
        parts.append(w_start)
    reals = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1) for p in parts]).astype(cfg.real)
    return frames.slot(flags, cfg.real) + reals.tobytes()


def record_steps(sc: Scenario, tr, i: int, precision: str = "float") -> Steps:
    """Follower ``i``'s step records from a run's trajectories (recorded every tick): its
    own and its in-neighbours' states and estimates, the leader's, the nominal weights;
    the first record starts the law (``controller.init = measured``) and its estimate."""
    cfg = law_config(sc, i, precision)
    nbrs = sc.graph.in_neighbours(i)
    ticks = tr.vr.shape[0]
    stride = (1 + cfg.step_reals(True)) * cfg.real.itemsize
    out = np.zeros((ticks, stride), dtype=np.uint8)
    lengths = np.zeros(ticks, dtype=np.int64)
    pin = np.array([cfg.pin, cfg.pin])
    w = tr.w if tr.w is not None else np.zeros_like(tr.x[:-1])
    start = frames.STEP_START if sc.protocol.init == "measured" else 0
    for k in range(ticks):
        flags = (start | frames.STEP_SET_ESTIMATE) if k == 0 else 0
        rec = encode_step(cfg, flags, tr.x[k, i], tr.v[k, i], tr.x0[k], tr.v0[k], pin, cfg.weights, cfg.weights,
                          tr.x[k, nbrs], tr.v[k, nbrs], w[k, nbrs], w[0, i] if k == 0 else None)  # fmt: skip
        out[k, : len(rec)] = np.frombuffer(rec, dtype=np.uint8)
        lengths[k] = len(rec)
    return Steps(cfg, out, lengths)


class HostLaw:
    """``law_step`` of the firmware with this host's build of the core (core32 or core64),
    call for call."""

    def __init__(self, cfg: LawConfig):
        self.cfg, self.core = cfg, CORES[cfg.precision]
        m, real = cfg.m, cfg.real
        self._kind, n_state = PROTOCOLS[cfg.protocol]
        self._record = cfg.record()
        self.states = tuple(np.zeros((1, m), dtype=real) for _ in range(n_state))
        self.w = np.zeros((1, m), dtype=real)
        self.ex, self.evc, self.ew = (np.zeros((1, m), dtype=real) for _ in range(3))
        self.fx = np.zeros((1, m), dtype=real)
        self.drift = [np.ascontiguousarray(c[None], dtype=real) for c in cfg.drift]
        self.degree = np.array([cfg.cr_degree], dtype=real)

    def step(self, payload: bytes) -> np.ndarray:
        """One step record in; command, sliding, dh_hat, w out (4 x m, this precision)."""
        cfg, core, m, d = self.cfg, self.core, self.cfg.m, self.cfg.d
        real = cfg.real
        (flags,) = struct.unpack_from("<B", payload)
        r = np.frombuffer(payload, dtype=real, offset=real.itemsize)
        x, v, x0, v0, pin = r[:m], r[m : 2 * m], r[2 * m : 3 * m], r[3 * m : 4 * m], r[4 * m : 4 * m + 2]
        at = 4 * m + 2
        wx, ww = r[at : at + d], r[at + d : at + 2 * d]
        at += 2 * d
        nx, nv = r[at : at + d * m].reshape(d, m), r[at + d * m : at + 2 * d * m].reshape(d, m)
        at += 2 * d * m
        nw = r[at : at + d * m].reshape(d, m) if cfg.estimated else np.zeros((d, m), dtype=real)
        if cfg.estimated:
            at += d * m
        if flags & frames.STEP_SET_ESTIMATE:
            self.w[0] = r[at : at + m]
        pinned = bool(cfg.flags & frames.CFG_PINNED)
        # the estimate before this step feeds (7)/(29); broadcast, v0 does
        v_ff = self.w.copy() if cfg.estimated else np.ascontiguousarray(v0[None])
        core.row_brackets(x, v, self.w[0], nx, nv, nw, x0, v0, wx, ww, pin, pinned, cfg.estimated,
                          self.ex, self.evc, self.ew)  # fmt: skip
        if cfg.estimated:
            core.cao_ren_rows(self.w, self.ew, cfg.cr_step, self.degree, bool(cfg.flags & frames.CFG_CAO_REN_IMPLICIT))
        xs, vs = np.ascontiguousarray(x[None]), np.ascontiguousarray(v[None])
        if cfg.flags & frames.CFG_ZERO_DRIFT:
            self.fx[:] = 0
        else:
            core.van_der_pol(xs, vs, *self.drift, self.fx)  # (38)
        out = np.empty((4, m), dtype=real)
        command, sliding, dh = out[0:1], out[1:2], out[2:3]
        core.protocol_rows(self._kind, self._record, self.states, xs, vs, self.ex, self.evc, v_ff, self.fx,
                           int(flags & frames.STEP_START), command, sliding, dh, 0, 1, 1)  # fmt: skip
        out[3] = self.w[0]
        return out


class FirmwareLaw:
    """The same law on the firmware, one step frame at a time."""

    def __init__(self, board, cfg: LawConfig):
        if board.info.real_size != cfg.real.itemsize:
            raise ValueError(
                f"the firmware is built in {board.info.real_size * 8}-bit reals, the law in {cfg.precision}"
            )
        self.board, self.cfg = board, cfg
        board.request(frames.CONFIG, cfg.payload(), frames.INFO)
        self.last_ticks = 0
        self.seq = 0  # the last step's sequence number, which its answer carries back
        self.late = 0  # answers to steps the host stopped waiting for, dropped

    def step(self, payload: bytes) -> np.ndarray:
        """One step frame and its answer.  Answers to earlier requests (ones the host gave up
        waiting for: the board's socket timeout) are dropped and counted in :attr:`late`."""
        self.seq = (self.seq + 1) & 0xFFFF
        numbered = bytearray(payload)
        numbered[2:4] = struct.pack("<H", self.seq)
        self.board.send(frames.frame(frames.STEP, bytes(numbered)))
        while True:
            got, reply = self.board.reply()
            if got == frames.ERROR:
                raise frames.FrameError(frames.error_text(reply))
            if got == frames.OUTPUT:
                ticks, seq = struct.unpack_from("<IH", reply)
                if seq == self.seq:
                    break
            self.late += 1
        self.last_ticks = ticks
        return np.frombuffer(reply, dtype=self.cfg.real, offset=frames.OUTPUT_HEAD).reshape(4, self.cfg.m)
