"""Shape checks shared by the step objects: the compiled kernels index their arrays blindly."""

from __future__ import annotations

import numpy as np


def check_shape(shape) -> tuple[int, int]:
    """``shape`` as ``(agents, m)`` ints, both >= 1, or ``ValueError``."""
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 or shape[0] < 1 or shape[1] < 1:
        raise ValueError(f"shape: expected (agents, m) with both >= 1, got {shape}")
    return shape


_F8 = np.dtype(np.float64)


def as_input(name: str, value, shape: tuple[int, int], dtype: np.dtype = _F8) -> np.ndarray:
    """``value`` as a C-contiguous array of ``dtype`` (the core's real: float64, or float32
    for the float build, each value rounded to it) and ``shape`` (the kernels index it
    blindly).

    One that already is (a step object's usual input) is returned at once: the general
    path's ``asarray`` and ``ascontiguousarray`` cost 1.3 us an input here, seven a step."""
    if value.__class__ is np.ndarray and value.shape == shape and value.dtype == dtype and value.flags.c_contiguous:
        return value
    arr = np.asarray(value, dtype=dtype)
    if arr.shape != shape:
        try:
            arr = np.broadcast_to(arr, shape)
        except ValueError:
            raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}") from None
    return np.ascontiguousarray(arr)
