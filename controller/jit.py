"""The kernels' compiler: numba, or none (``SMDOB_KERNELS=interpreted``).

numba costs a process about 1 s of CPU before its first compiled call on these machines
(its import 0.5 s, its typing registries at the first cache load 0.5 s; cProfile), which
is most of a restarted controller's start.  With ``SMDOB_KERNELS=interpreted`` in the
environment, :func:`njit` returns each function as written and numba is never imported:
the very same kernels run in the interpreter (about 4x slower per step: 88 against 23 us
for one follower's Theorem 11 tick here), with the same arithmetic in the same order.
An exec'd restarted controller process runs so where the kernels are not built ahead of
time (``smdob run --restart-kernels interpreted``): one follower's tick then costs about
65 us more, which a process of one follower affords up to 1 kHz only just (on a slow host
its work per tick was 564 against 300 us, and it answered half the plant's periods); a
process hosting k followers pays k times that.  A warm standby loads the compiled ones
while it waits.
With ``SMDOB_KERNELS=ahead-of-time`` (an exec'd restart's, ``--restart-kernels auto``, where
they are built) numba is not imported either, and each step object calls the kernel the
install step built for it ahead of time (:mod:`controller.aot`), at the compiled kernels'
speed, where there is one.
"""

from __future__ import annotations

import os

KERNELS = os.environ.get("SMDOB_KERNELS", "compiled")
AHEAD_OF_TIME = KERNELS == "ahead-of-time"  # interpreted, each bound to its built one if any (controller.aot)
INTERPRETED = KERNELS == "interpreted" or AHEAD_OF_TIME

if INTERPRETED:

    def njit(*args, **kwargs):
        """``numba.njit`` in its two spellings, doing nothing."""
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]
        return lambda f: f

    prange = range  # a parallel loop is a loop

    def typeof(value):  # pragma: no cover - never called: interpreted kernels are not typed
        raise RuntimeError("interpreted kernels are not typed")

else:
    from numba import njit, prange, typeof  # noqa: F401
    from numba.core import cpu

    from .cache import without_blas_probe

    _load_registries = cpu.CPUContext.load_additional_registries

    def _load_registries_without_blas_probe(self):
        """numba's first compile or cache load in a process, without its scipy import
        (:func:`controller.cache.without_blas_probe`): every kernel's, the plant's and the
        compiled loops' alike."""
        with without_blas_probe():
            return _load_registries(self)

    cpu.CPUContext.load_additional_registries = _load_registries_without_blas_probe
