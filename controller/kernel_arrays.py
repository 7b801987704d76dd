"""Arrays as the compiled (numba) kernels take them.

A kernel is compiled once per argument type, and to numba a read-only or strided view (what
``broadcast_to`` and slicing give) is another type than a fresh array: handing one over compiles the
kernel again, ~0.5 s in the middle of a plan or a control cycle (~40 ms to load from the cache). So
every array crosses into a kernel as float64, C-contiguous and writeable, copied only when it is not.
"""

from __future__ import annotations

import numpy as np


def kernel_array(values: np.ndarray | float, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``values`` as float64, C-contiguous and writeable (broadcast to ``shape`` first, if given);
    the same object when it already is one."""
    a = np.asarray(values, dtype=float)
    if shape is not None and a.shape != tuple(shape):
        a = np.broadcast_to(a, shape)
    flags = a.flags
    if not (flags.c_contiguous and flags.writeable):
        a = np.array(a, dtype=float, order="C")
    return a
