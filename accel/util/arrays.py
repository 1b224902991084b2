"""Growable arrays for loops that do not know their output size in advance."""

import numba as nb
import numpy as np


@nb.njit(cache=True)
def grow(a, need):
    """``a`` itself if it has ``need`` rows, else a copy with at least twice the rows."""
    if need <= a.shape[0]:
        return a
    shape = (max(need, 2 * a.shape[0]),) + a.shape[1:]
    b = np.empty(shape, dtype=a.dtype)
    b[: a.shape[0]] = a
    return b


def grown(a, rows):
    """A copy of ``a`` with ``rows`` rows (at least as many as ``a``), the first of them ``a``'s.

    For the Python side of a numba loop: arrays numpy makes are backed by huge
    pages where the kernel allows them, which numba's own allocations are
    not, so their first touch costs far fewer page faults.
    """
    out = np.empty((rows,) + a.shape[1:], dtype=a.dtype)
    out[:a.shape[0]] = a
    return out
