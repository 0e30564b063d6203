"""What the firmware costs: flash and RAM (``arm-none-eabi-size``, the deepest stack of
``-fcallgraph-info=su`` and the stack measured on the board), and the instructions a step
of each protocol and scheme takes, counted under QEMU (``-icount shift=0``: one
instruction a nanosecond of the board's clock, SysTick calibrated against a loop of known
length) over steps recorded from the paper scenario."""

from __future__ import annotations

import dataclasses
import pathlib
import re
import subprocess

import numpy as np

from ..firmware.board import Board, fnv1a_blocks
from ..firmware.build import Image, tool
from ..firmware.law import FirmwareLaw, HostLaw, record_steps
from ..scenario import load
from ..sim.runner import simulate

ROOT = pathlib.Path(__file__).resolve().parents[2]
PROTOCOLS = ("none", "theorem7", "theorem11")
SCHEMES = ("euler", "substeps", "implicit")
CLOCK_HZ = 168e6  # an STM32F4-class Cortex-M4F
# cycles an instruction: 1 is the floor (every instruction single-cycle); 1.5 allows for this
# code's divisions and square roots (14 cycles each), loads (2) and taken branches (2-4)
CPI = (1.0, 1.5)


@dataclasses.dataclass
class StepCost:
    protocol: str
    scheme: str
    steps: int
    mean: float  # instructions a step
    max: float
    equal: bool  # the firmware's outputs hash as the host's build of the core
    stack_used: int  # the deepest stack the board's painted stack shows after the steps

    def us(self, cpi: float, value: float | None = None) -> float:
        return (self.mean if value is None else value) * cpi / CLOCK_HZ * 1e6


def sizes(image: Image) -> dict[str, int]:
    out = subprocess.run([tool("arm-none-eabi-size"), str(image.elf)], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in out.stdout.splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss}


def static_stack(image: Image) -> tuple[int, list[str]]:
    """The deepest stack from ``main`` over the call graph GCC wrote (``.ci`` files), an
    indirect call being any protocol step of the core; and the callees it has no figure
    for (library functions: counted as 0)."""
    frame: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    names: dict[str, str] = {}
    for ci in image.folder.glob("*.ci"):
        text = ci.read_text()
        for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]+)"', text):
            names[title] = label.split("\\n")[0]
            bytes_ = re.search(r"(\d+) bytes \((static|dynamic)", label)
            if bytes_:
                frame[title] = int(bytes_.group(1))
        for src, dst in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            calls.setdefault(src, set()).add(dst)
    steps = {t for t, n in names.items() if n in ("smdob_none_step", "smdob_theorem7_step", "smdob_theorem11_step")}
    unknown: set[str] = set()

    def depth(f: str, seen: tuple = ()) -> int:
        if f == "__indirect_call":
            return max(depth(s, seen) for s in steps)
        if f in seen:
            raise ValueError(f"the firmware's call graph recurses through {names.get(f, f)}")
        if f not in frame:
            unknown.add(names.get(f, f))
        return frame.get(f, 0) + max((depth(c, (*seen, f)) for c in calls.get(f, ())), default=0)

    return depth("main"), sorted(unknown)


def step_costs(image: Image, seconds: float = 10.0, block: int = 1000, follower: int = 2) -> list[StepCost]:
    """Each protocol and scheme on steps of the paper scenario at 1 kHz (``seconds`` of
    it), replayed on the board, their outputs hashed against the host build's."""
    costs = []
    for protocol in PROTOCOLS:
        for scheme in SCHEMES:
            sc = load(ROOT / "scenarios" / "paper.toml", [f"duration_s={seconds}", f"controller.protocol={protocol}",
                                                          f"controller.scheme={scheme}"])  # fmt: skip
            steps = record_steps(sc, simulate(sc, 1), follower - 1, image.precision)
            host = HostLaw(steps.config)
            outputs = np.array([host.step(steps.payload(k)) for k in range(len(steps))])
            with Board(image, records=steps.records.tobytes()) as board:
                per_tick = board.instructions_per_tick()
                FirmwareLaw(board, steps.config)
                got = board.replay(len(steps), steps.stride, block)
                stack = board.hello().stack_used
            equal = got.hashes == fnv1a_blocks(outputs, block)
            costs.append(StepCost(protocol, scheme, got.count, got.ticks_total * per_tick / got.count,
                                  got.ticks_max * per_tick, equal, stack))  # fmt: skip
    return costs


def report(image: Image, seconds: float = 10.0) -> dict:
    size = sizes(image)
    stack, unknown = static_stack(image)
    costs = step_costs(image, seconds)
    return {
        "precision": image.precision,
        "flash_bytes": size["text"] + size["data"],
        "ram_bytes": size["data"] + size["bss"] + stack,
        "sizes": size,
        "stack_static_bytes": stack,
        "stack_static_unknown": unknown,
        "stack_measured_bytes": max(c.stack_used for c in costs),
        "clock_hz": CLOCK_HZ,
        "cpi": list(CPI),
        "steps": [
            dataclasses.asdict(c)
            | {
                "us_at_168MHz": [round(c.us(cpi), 2) for cpi in CPI],
                "share_of_1kHz": [round(c.us(cpi) / 1000, 4) for cpi in CPI],
            }
            for c in costs
        ],  # fmt: skip
    }


def table(rep: dict) -> str:
    lo, hi = rep["cpi"]
    lines = [
        f"firmware ({rep['precision']}): flash {rep['flash_bytes']} B (text {rep['sizes']['text']} + data "
        f"{rep['sizes']['data']}), RAM {rep['ram_bytes']} B (data + bss {rep['sizes']['data'] + rep['sizes']['bss']} "
        f"+ deepest stack {rep['stack_static_bytes']}, {rep['stack_measured_bytes']} measured; "
        "library callees counted 0: "
        f"{', '.join(rep['stack_static_unknown']) or 'none'})",
        f"{'protocol':<10} {'scheme':<9} {'steps':>6} {'instr mean':>10} {'instr max':>9} "
        f"{'us @168MHz (CPI ' + str(lo) + '-' + str(hi) + ')':>26} {'1 kHz share':>12} {'bit-equal':>9}",
    ]
    if rep["precision"] == "double":
        lines.append(
            "(the double build calls newlib's exp and log, not the host's: bit-equal only where they are not used)"
        )
    for s in rep["steps"]:
        us, share = s["us_at_168MHz"], s["share_of_1kHz"]
        lines.append(f"{s['protocol']:<10} {s['scheme']:<9} {s['steps']:>6} {s['mean']:>10.0f} {s['max']:>9.0f} "
                     f"{us[0]:>12.1f} - {us[1]:<11.1f} {share[0]:>5.1%}-{share[1]:<5.1%} "
                     f"{'yes' if s['equal'] else 'NO':>9}")  # fmt: skip
    return "\n".join(lines)
