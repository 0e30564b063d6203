"""``smdob bench``: the figures of issue 2, each beside a baseline measured in the same run.

1. Wall time of the 30 s paper scenario (in-process, virtual time), median of
   ``repeat`` runs after one warm-up run (which also compiles the plant's integrator and
   is reported apart), against the straightforward baseline of :mod:`smdob.sim.baseline`
   on the same scenario with the broadcast leader velocity and explicit Euler, the
   variant the baseline implements.
2. Controller step time per agent, Theorem 11 with explicit Euler, for 1 agent and for
   1000 agents in one batch, median over blocks of steps.
3. The same step for each observer scheme (``euler``, ``substeps``, ``implicit``), on
   inputs recorded from the scenario (an iterating solve's cost depends on them).

Medians, not means: this machine stalls now and then.
"""

from __future__ import annotations

import dataclasses
import statistics
import time

import numpy as np

from controller import ProtocolParams, Theorem11Protocol
from controller.params import SCHEMES
from plant_sim.dynamics import VanDerPol

from ..scenario import load
from ..sim.baseline import run_baseline
from ..sim.runner import simulate
from ..sim.step_cost import recorded_inputs, scheme_step_time


def median_wall(fn, repeat: int) -> tuple[float, list[float]]:
    """The median wall time of ``repeat`` calls of ``fn``, and every wall."""
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls), walls


def step_time(params, agents: int, m: int = 1, steps: int = 2000, blocks: int = 7, seed: int = 0) -> float:
    """Median seconds per ``Theorem11Protocol.step`` on a batch of ``agents`` (random inputs)."""
    rng = np.random.default_rng(seed)
    proto = Theorem11Protocol(params, VanDerPol().f, (agents, m))
    inputs = [rng.normal(scale=0.5, size=(5, agents, m)) for _ in range(16)]
    proto.step(*inputs[0])  # first call: kernel load
    per_step = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for s in range(steps):
            proto.step(*inputs[s & 15])
        per_step.append((time.perf_counter() - t0) / steps)
    return statistics.median(per_step)


def call_overhead(number: int = 20_000, repeat: int = 7) -> tuple[float, float, float]:
    """Seconds per call, medians: the core's ``protocol_rows`` for one element of the ``none``
    protocol (a few flops: the binding's own cost, its arguments checked), a Python function
    of the same 16 arguments that does nothing, and the whole ``NoObserverProtocol.step``."""
    import timeit

    from controller import binding, core64
    from controller.protocols import NoObserverProtocol

    one = [np.zeros((1, 1)) for _ in range(9)]
    kind, _ = binding.PROTOCOLS["none"]
    record = binding.protocol_record(binding.ProtocolScalars(1.0, 2.0, 1e-3), ())
    args = (kind, record, (), *one[:6], 0, one[6], one[7], None, 0, 1, 1)

    def nothing(*a):
        return None

    proto = NoObserverProtocol(ProtocolParams(protocol="none"), lambda x, v: x, (1, 1))

    def per_call(fn):
        return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number

    core = per_call(lambda: core64.protocol_rows(*args))
    python = per_call(lambda: nothing(*args))
    step = per_call(lambda: proto.step(*one[:5]))
    return core, python, step


def run_bench(paper_path, repeat: int = 5, quick: bool = False) -> int:
    extra = ["duration_s=3", "metrics.tail_s=1"] if quick else []
    sc = load(paper_path, extra)
    sc_b = load(paper_path, extra + ["controller.leader_velocity=broadcast", "controller.scheme=euler"])
    print(
        f"smdob bench: paper scenario, {sc.duration_s:g} s at {sc.rate_hz:g} Hz, "
        f"{sc.n} followers; medians of {repeat} runs"
    )

    t0 = time.perf_counter()
    tr_first = simulate(sc)
    first = time.perf_counter() - t0
    ours, _ = median_wall(lambda: simulate(sc), repeat)
    ours_b, _ = median_wall(lambda: simulate(sc_b), repeat)
    base_runs = max(1, min(repeat, 3))
    holder = {}
    base, _ = median_wall(lambda: holder.setdefault("x", run_baseline(sc_b)), base_runs)
    agree = float(np.abs(holder["x"]["x"] - simulate(sc_b).x).max())
    del tr_first

    print("\n1. paper scenario wall time (each tick steps the followers through the C core)")
    print(f"  smdob sim, estimated v0 (default)  {ours:8.3f} s   (first run, with the plant's compile: {first:.3f} s)")
    print(f"  smdob sim, broadcast v0, euler     {ours_b:8.3f} s")
    print(f"  straightforward baseline           {base:8.3f} s   (broadcast v0, euler, median of {base_runs})")
    print(f"  smdob sim / baseline               {ours_b / base:8.3f}")
    print(f"  largest |x| difference, smdob vs baseline: {agree:.2e}")

    print("\n2. Theorem 11 controller step, explicit Euler (random inputs; section 3 has every scheme)")
    for agents in (1, 1000):
        t = step_time(sc_b.protocol, agents, steps=2000 if agents == 1 else 300)
        print(
            f"  {agents:5d} agent(s) per batch: {t * 1e6:9.2f} us per step, "
            f"{t / agents * 1e9:9.1f} ns per agent-step, {agents / t:14,.0f} agent-steps/s"
        )
    print("  target: >= 2,000,000 agent-steps/s for the 1000-agent batch")
    core, python, step = call_overhead(5_000 if quick else 20_000)
    print(
        f"  the C core's per-call cost (controller/core/module.c, a CPython extension): {core * 1e6:.2f} us for one "
        f"element of 'none' (a Python call of the same 16 arguments: {python * 1e6:.2f} us); the whole "
        f"protocol step object around it {step * 1e6:.2f} us"
    )
    _schemes(sc, quick)
    loop_at_scale(paper_path.parent / "ring1000.toml", quick)
    return 0


def loop_at_scale(ring_path, quick: bool, section: str = "4") -> dict[str, dict[str, float]]:
    """4. The loop at scale: the 1000-follower ring, a few seconds, agent-steps per second;
    printed, and returned as ``{scheme: {run: agent-steps per second}}``."""
    seconds = 1.0 if quick else 2.0
    print(f"\n{section}. {ring_path.name}: 1000 followers, {seconds:g} s at 1 kHz, recorded every 10th tick, loop only")
    runs = {"loop": {}}
    rates: dict[str, dict[str, float]] = {}
    for scheme in ("euler", "implicit"):
        sc = load(ring_path, [f"duration_s={seconds}", f"controller.scheme={scheme}"])
        short = load(ring_path, ["duration_s=0.01", f"controller.scheme={scheme}"])
        for kw in runs.values():
            simulate(short, 10, **kw)  # the plant's integrator compiled
        steps = sc.n * sc.ticks
        cells, rates[scheme] = [], {}
        for name, kw in runs.items():
            wall, _ = median_wall(lambda s=sc, k=kw: simulate(s, 10, **k), 1 if quick else 3)
            rates[scheme][name] = steps / wall
            cells.append(f"{name} {wall:5.2f} s ({steps / wall / 1e6:4.2f} M/s)")
        print(f"  {scheme:9s} " + ", ".join(cells))
    print("  agent-steps per second; target: >= 5 M")
    return rates


def _schemes(sc, quick: bool) -> None:
    """3. The observers' schemes: a Theorem 11 step on recorded inputs, each beside euler."""
    inputs = recorded_inputs(sc, 300 if quick else 2000, start_s=1.0 if quick else 10.0)
    print(f"\n3. Theorem 11 step by observer scheme, on {len(inputs)} ticks of inputs recorded from the scenario")
    for agents in (1, 1000):
        base = None
        for scheme in SCHEMES:
            t = scheme_step_time(sc, dataclasses.replace(sc.protocol, scheme=scheme), inputs, agents)
            base = t if base is None else base
            print(
                f"  {agents:5d} agent(s), {scheme:9s} {t * 1e6:9.2f} us per step, "
                f"{t / agents * 1e9:9.1f} ns per agent-step, {t / base:5.2f} x euler"
            )
    print(f"  substeps: {sc.protocol.observer_substeps} a period; target: implicit <= 2 x euler")
