"""``python -m smdob.nodes.aot``: build a controller's kernels ahead of time (:mod:`controller.aot`).

The install step runs it (README, ``.ci/run``).  It builds the step objects of every
follower of the paper scenario, under each protocol, as a controller process builds them
(:class:`~smdob.nodes.pack.Pack` and its warm-up, :func:`smdob.follower.warm_up`), with
numba, and records each kernel they call with the numba types of its arguments.  Each is
then exported from one extension module by ``numba.pycc`` (about 20 s here), and the
manifest says what each export was built for and which sources it was built from.  A build
that cannot be done (no C compiler, a numba without ``pycc``) is one line on stderr and
status 1; nothing of an earlier build is left to be taken for this one.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import warnings

from controller import aot
from controller.params import PROTOCOLS

from ..follower import Follower, warm_up
from ..scenario import load
from .pack import Pack

PAPER = aot.ROOT / "scenarios" / "paper.toml"
PACKAGES = ("controller", "plant_sim")  # any source of theirs changed: built again


def captured() -> list[tuple]:
    """``(kernel, numba types, description)`` of every distinct kernel and argument types a
    controller calls, read as each call is made; a ValueError where two calls of one
    kernel that numba types apart share a description (:func:`controller.aot.describe`)."""
    import numba

    from controller import kernels

    seen: dict[tuple, tuple] = {}
    bind = kernels.entry_point

    def record(kernel, *args):
        types, described = tuple(numba.typeof(a) for a in args), aot.describe(args)
        key = (kernel.py_func.__module__, kernel.py_func.__qualname__, json.dumps(described))
        if seen.setdefault(key, (kernel, types, described))[1] != types:
            raise ValueError(f"{key[1]}: two argument types share the description {key[2]}")
        return bind(kernel, *args)

    kernels.entry_point = record
    try:
        for protocol in PROTOCOLS:
            sc = load(PAPER, [f"controller.protocol={protocol}"])
            for i in range(sc.n):
                warm_up(sc, i)
                Pack(sc, [Follower(sc, "aot", i)]).warm_up()
            Pack(sc, [Follower(sc, "aot", i) for i in range(sc.n)]).warm_up()
    finally:
        kernels.entry_point = bind
    return list(seen.values())


def build(out_dir=aot.HERE) -> dict:
    """Build the module and its manifest in ``out_dir``; returns the manifest."""
    import numba
    import numpy as np

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
        from numba.pycc import CC
    manifest_path = out_dir / aot.MANIFEST.name
    manifest_path.unlink(missing_ok=True)  # a failed build leaves none that claims to be fresh
    sources = sorted(str(p.relative_to(aot.ROOT)) for pkg in PACKAGES for p in (aot.ROOT / pkg).glob("*.py"))
    stamped = aot.stamps(sources)  # before: a source edited during the build makes it stale
    cc = CC(aot.MODULE.rpartition(".")[2])
    exports: dict[str, dict] = {}
    for n, (kernel, types, described) in enumerate(captured()):
        f = kernel.py_func
        name = f"{f.__name__}_{n}"
        cc.export(name, kernel.overloads[types].signature.return_type(*types))(f)
        exports.setdefault(f"{f.__module__}.{f.__qualname__}", {})[name] = described
    with tempfile.TemporaryDirectory() as tmp:
        cc.output_dir = tmp
        cc.compile()
        for built in os.listdir(tmp):
            os.replace(os.path.join(tmp, built), out_dir / built)
    manifest = {"numba": numba.__version__, "numpy": np.__version__, "exports": exports, "sources": stamped}
    manifest_path.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def main() -> int:
    try:
        manifest = build()
    except Exception as exc:  # the controllers still run, interpreted on a restart
        print(f"smdob: the kernels were not built ahead of time: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    n = sum(len(v) for v in manifest["exports"].values())
    print(f"smdob: built {n} kernels ahead of time into {aot.MODULE} ({aot.MANIFEST})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
