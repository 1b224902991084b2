"""Growable arrays for numba loops that do not know their output size in advance."""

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
