"""Kernels compiled ahead of time: numba's machine code without numba at run time.

A restarted controller cannot wait for numba (its import and first cache load are about
1 s of CPU here), and interpreted, a step costs about seven times the compiled one's (98
against 13 us for one follower's Theorem 11 step): at 1 kHz the restarted controller then
answered about half the plant's periods, and its follower left its band in the paper
scenario's saturated turn in most runs (docs/results.md, "Twelfth pass").  So the
install step builds the kernels a controller calls into an extension module,
``controller/_aot`` (``python -m smdob.nodes.aot``, with ``numba.pycc``), beside a manifest,
``controller/_aot.json``: each exported kernel, the types of the arguments it was built
for, and the size and time stamp of every source file it was compiled from.

With ``SMDOB_KERNELS=ahead-of-time`` (an exec'd restart's, when the module is there:
``smdob run --restart-kernels auto``) the kernels are the interpreted ones
(:mod:`controller.jit`) and each step object, on its first call
(:func:`controller.kernels.entry_point`), takes the ahead-of-time one built for its
kernel and its arguments' types instead, when there is one.  A kernel it has none for, a
manifest whose sources changed since (an edited kernel), a module that does not import
(another numpy) or no module at all: the interpreted kernel, which computes the same, bit
for bit, only slower; :func:`report` says which.
"""

from __future__ import annotations

import json
import os
import pathlib

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent  # the folder of controller/, plant_sim/, ...: the manifest's paths are relative to it
MODULE, MANIFEST = "controller._aot", HERE / "_aot.json"

_state: dict = {}  # "exports", "module", "why" once loaded; "bound", "interpreted": counts


def describe(value):
    """What numba's ``typeof`` tells apart in a kernel's arguments, without numba: an array's
    dimensions, dtype, layout and whether it is writeable; a record's class and fields."""
    if hasattr(value, "dtype") and hasattr(value, "ndim"):
        flags = value.flags
        return f"a{value.ndim}{value.dtype.str}{'C' if flags.c_contiguous else 'A'}{'w' if flags.writeable else 'r'}"
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return [type(value).__module__ + "." + type(value).__qualname__, [describe(v) for v in value]]
    if isinstance(value, tuple):
        return ["tuple", [describe(v) for v in value]]
    return type(value).__name__  # bool, int, float (numba's bool, int64, float64)


def stamps(paths) -> dict:
    """``{path: [size, mtime_ns]}`` of source files (relative to :data:`ROOT`)."""
    out = {}
    for p in paths:
        st = os.stat(ROOT / p)
        out[p] = [st.st_size, st.st_mtime_ns]
    return out


def why_not() -> str | None:
    """None when the built module can serve, else why not (one line)."""
    try:
        manifest = json.loads(MANIFEST.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return "not built (python -m smdob.nodes.aot)"
    except (OSError, ValueError) as exc:
        return f"its manifest {MANIFEST.name} does not read: {exc}"
    try:
        now = stamps(manifest["sources"])
    except (OSError, KeyError, TypeError) as exc:
        return f"its manifest names sources that are not there: {exc}"
    if now != manifest["sources"]:
        changed = sorted(p for p in now if now[p] != manifest["sources"][p])
        return f"built before {', '.join(changed)} changed (python -m smdob.nodes.aot)"
    _state["exports"] = manifest.get("exports", {})
    return None


def _load() -> None:
    _state.update(bound=0, interpreted=0, why=why_not(), module=None)
    if _state["why"] is None:
        import importlib

        try:
            _state["module"] = importlib.import_module(MODULE)
        except ImportError as exc:
            _state["why"] = f"{MODULE} does not import: {exc}"


def entry(kernel, args):
    """The ahead-of-time entry point of ``kernel`` built for the types of ``args``, or the
    (interpreted) kernel itself."""
    if "why" not in _state:
        _load()
    module = _state["module"]
    if module is not None:
        wanted = describe(args)
        for name, built in _state["exports"].get(f"{kernel.__module__}.{kernel.__qualname__}", {}).items():
            if built == wanted:
                _state["bound"] += 1
                return getattr(module, name)
    _state["interpreted"] += 1
    return kernel


def report() -> dict | None:
    """How the step objects' kernels were bound: ahead of time, or interpreted (and why,
    when the module could not serve); None before any was."""
    if "why" not in _state:
        return None
    return {"ahead_of_time": _state["bound"], "interpreted": _state["interpreted"], "why_not": _state["why"]}
