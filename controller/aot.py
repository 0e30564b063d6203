"""Kernels compiled ahead of time: numba's machine code without numba at run time.

A restarted controller cannot wait for numba (its import and first cache load are about
1 s of CPU here), and interpreted, a step costs about three times the compiled one's (a
follower's whole step, 44 against 14 us idle; its Theorem 11 kernel alone, 98 against 13).
At 1 kHz on a busy host that costs the follower: a standby restarted with interpreted
kernels ran under half its ticks and met the restart's targets in 3 of 8 runs against 8 of 8
compiled, its follower out of its band in the saturated turn (docs/results.md, "Twelfth
pass").  So the install step builds the kernels a controller calls into an extension
module, ``controller/_aot`` (``python -m smdob.nodes.aot``, with ``numba.pycc``), beside a
manifest, ``controller/_aot.json``: each exported kernel, the types of the arguments it was
built for, the size and CRC of every source file it was compiled from, and numpy's version.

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
import pathlib
import zlib

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent  # the folder of controller/, plant_sim/, ...: the manifest's paths are relative to it
MODULE, MANIFEST = "controller._aot", HERE / "_aot.json"

_state: dict = {}  # "exports", "module", "why" once loaded; "bound", "interpreted": counts


def describe(value):
    """What numba's ``typeof`` tells apart in a kernel's arguments, without numba: an array's
    dimensions, dtype, layout (C, else F, else any, as numba orders them), whether it is
    aligned and writeable; a numpy scalar's dtype; a record's class and fields.  The build
    checks that no two of the types it exports share a description."""
    if isinstance(value, np.generic):
        return "s" + value.dtype.str
    if isinstance(value, np.ndarray):
        f = value.flags
        layout = "C" if f.c_contiguous else "F" if f.f_contiguous else "A"
        return f"a{value.ndim}{value.dtype.str}{layout}{'a' if f.aligned else 'u'}{'w' if f.writeable else 'r'}"
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return [type(value).__module__ + "." + type(value).__qualname__, [describe(v) for v in value]]
    if isinstance(value, tuple):
        return ["tuple", [describe(v) for v in value]]
    return type(value).__name__  # bool, int, float (numba's bool, int64, float64)


def stamps(paths) -> dict:
    """``{path: [size, crc32]}`` of source files (relative to :data:`ROOT`): a copy that
    keeps time stamps is told apart all the same."""
    out = {}
    for p in paths:
        data = (ROOT / p).read_bytes()
        out[p] = [len(data), zlib.crc32(data)]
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
        built, exports = manifest["sources"], dict(manifest["exports"])
        now = stamps(built)
        numpy_then = manifest["numpy"]
    except (OSError, KeyError, TypeError, ValueError, AttributeError) as exc:
        return f"its manifest {MANIFEST.name} is not one this version writes, or names sources not there: {exc!r}"
    if now != built:
        changed = sorted(p for p in now if now[p] != built[p])
        return f"built before {', '.join(changed)} changed (python -m smdob.nodes.aot)"
    if numpy_then != np.__version__:
        return f"built against numpy {numpy_then}, this is {np.__version__} (python -m smdob.nodes.aot)"
    _state["exports"] = exports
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
            found = getattr(module, name, None) if built == wanted else None  # (a manifest of another build)
            if found is not None:
                _state["bound"] += 1
                return found
    _state["interpreted"] += 1
    return kernel


def report() -> dict | None:
    """How the step objects' kernels were bound: ahead of time, or interpreted (and why,
    when the module could not serve); None before any was."""
    if "why" not in _state:
        return None
    return {"ahead_of_time": _state["bound"], "interpreted": _state["interpreted"], "why_not": _state["why"]}
