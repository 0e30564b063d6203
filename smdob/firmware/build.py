"""The firmware's build: ``firmware/`` and ``controller/core/`` with the ARM toolchain, for
a Cortex-M4F with its single-precision FPU, in float (the core's ``SMDOB_FLOAT``) or in
double (software double arithmetic and newlib's ``exp``/``log``)."""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
import subprocess

ROOT = pathlib.Path(__file__).resolve().parents[2]
SOURCE = ROOT / "firmware"
CORE = ROOT / "controller" / "core"
SOURCES = (SOURCE / "main.c", SOURCE / "startup.c", CORE / "smdob.c", CORE / "smdob_mathf.c")
INSTALL = "apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
CPU = ["-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb"]
# the host build's IEEE flags (setup.py), with -fno-math-errno so that sqrtf is the FPU's
# instruction (correctly rounded, as the host's) and not a libm call that sets errno
FLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno", "-ffunction-sections",
         "-fdata-sections", "-Wall", "-Wextra", "-Wdouble-promotion", "-fstack-usage",
         "-fcallgraph-info=su"]  # fmt: skip
PRECISIONS = ("float", "double")


class ToolMissing(RuntimeError):
    """The ARM toolchain or QEMU is not installed."""


@dataclasses.dataclass(frozen=True)
class Image:
    precision: str
    elf: pathlib.Path
    folder: pathlib.Path  # the objects' .su and .ci files (stack use, call graph)


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise ToolMissing(f"{name} is not installed: {INSTALL}")
    return path


def default_folder() -> pathlib.Path:
    return SOURCE / "build"


def build(precision: str = "float", out: pathlib.Path | None = None) -> Image:
    """Compile and link the firmware into ``out/<precision>/firmware.elf``; raises
    :class:`ToolMissing` without the toolchain, ``RuntimeError`` with the compiler's
    message when the build fails."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    gcc = tool("arm-none-eabi-gcc")
    folder = (out or default_folder()) / precision
    folder.mkdir(parents=True, exist_ok=True)
    for stale in (*folder.glob("*.o"), *folder.glob("*.su"), *folder.glob("*.ci")):
        stale.unlink()
    defines = ["-DSMDOB_FLOAT"] if precision == "float" else []
    objects = []
    for src in SOURCES:
        obj = folder / (src.stem + ".o")
        run([gcc, *CPU, *FLAGS, *defines, f"-I{CORE}", f"-I{SOURCE}", "-c", str(src), "-o", str(obj)], folder)
        objects.append(str(obj))
    elf = folder / "firmware.elf"
    link = [gcc, *CPU, "-nostartfiles", "-Wl,--gc-sections", f"-T{SOURCE / 'mps2_an386.ld'}",
            f"-Wl,-Map={folder / 'firmware.map'}", *objects, "-lm", "-o", str(elf)]  # fmt: skip
    run(link, folder)
    return Image(precision, elf, folder)


def run(cmd: list[str], cwd: pathlib.Path) -> None:
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{pathlib.Path(cmd[0]).name} failed:\n{done.stderr.strip()}")
