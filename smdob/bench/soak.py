"""``smdob bench --soak``: the paper scenario in real time at 1 kHz for many minutes (issue 5).

Runs ``smdob run`` (every process, access control on) for ``minutes`` and samples the
resident memory of every process (``/proc/<pid>/status``, VmRSS) every 10 s.  At the
end it prints, per process, the memory at the first and last sample and the deadline
misses of the first and the last minute (the loops count misses per 10 s window), so
that growth in either shows.  Not part of the tests: it takes as long as it says.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile
import time


def _rss_mib(pid: int) -> float | None:
    try:
        for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def run_soak(paper_path, minutes: float = 10.0, out=None) -> int:
    seconds = minutes * 60.0
    out = pathlib.Path(out or tempfile.mkdtemp(prefix="smdob-soak-"))
    print(f"smdob bench --soak: the paper scenario for {minutes:g} min in real time at 1 kHz; output {out}")
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "smdob.cli",
            "run",
            str(paper_path),
            "--duration",
            str(seconds),
            "--out",
            str(out),
            "--no-figures",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    samples: dict[str, list[tuple[float, float]]] = {}
    t0 = time.monotonic()
    while run.poll() is None:
        time.sleep(10.0)
        try:
            info = json.loads((out / "run.json").read_text())
        except (OSError, ValueError):
            continue
        for name, spec in info["processes"].items():
            if "pid" in spec and (rss := _rss_mib(spec["pid"])) is not None:
                samples.setdefault(name, []).append((time.monotonic() - t0, rss))
    text = run.stdout.read()
    print("\n".join(line for line in text.splitlines() if "tracking RMS" in line or line.startswith("smdob")))
    marks = [m for m in range(1, int(minutes) + 1)]
    print("\nresident memory [MiB] at each minute:")
    print(f"{'process':<14} " + " ".join(f"{m:>6}" for m in marks))
    for name, series in samples.items():
        at = [min(series, key=lambda s: abs(s[0] - 60 * m))[1] for m in marks]
        print(f"{name:<14} " + " ".join(f"{v:6.1f}" for v in at))
    print(
        f"\n{'process':<14} {'RSS first [MiB]':>16} {'RSS last [MiB]':>15} {'growth':>8} "
        f"{'misses 1st min':>15} {'misses last min':>16}"
    )
    for name, series in samples.items():
        try:
            timing = json.loads((out / "reports" / f"{name}.json").read_text())["timing"]
            windows, per_min = timing["missed_per_window"], int(60 / timing["window_s"])
            rate = timing["rate_hz"]
            first = sum(windows[:per_min]) / (60 * rate)
            last = sum(windows[-per_min - 1 : -1]) / (60 * rate)  # the last full minute
            miss = f"{100 * first:14.2f}% {100 * last:15.2f}%"
        except (OSError, KeyError, ValueError, ZeroDivisionError):
            miss = f"{'n/a':>15} {'n/a':>16}"
        a, b = series[0][1], series[-1][1]
        print(f"{name:<14} {a:16.1f} {b:15.1f} {b - a:+8.1f} {miss}")
    return run.returncode
