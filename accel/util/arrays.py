"""Growable arrays for loops that do not know their output size in advance, and a pool to reuse them."""

import threading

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


class ArrayPool:
    """Arrays lent and given back, so that a loop over batches writes memory it has written before.

    Each large array numpy makes is fresh pages, which the kernel zeroes as
    they are first written: for the step buffers of a frame's replay (a few
    hundred MB a batch) that was a tenth of the replay's time.  An array lent
    is a view of a buffer given back earlier where one is large enough (the
    smallest such), else of a new one; :meth:`give_back` takes the arrays
    :meth:`empty` lent, as they were lent.  It keeps for reuse at most as
    many buffers as it has lent at once (the largest): as many as a batch's
    replays take, however many threads and widths they are.  Thread-safe.
    """

    def __init__(self):
        self._free, self._lent, self._most = [], {}, 0
        self._lock = threading.Lock()

    def empty(self, shape, dtype):
        """An uninitialised array of ``shape`` (an int or a tuple) and ``dtype``."""
        dtype = np.dtype(dtype)
        shape = (int(shape),) if np.ndim(shape) == 0 else tuple(int(n) for n in shape)
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        with self._lock:
            fits = [k for k, b in enumerate(self._free) if len(b) >= nbytes]
            buf = self._free.pop(min(fits, key=lambda k: len(self._free[k]))) if fits else None
        if buf is None:
            # An eighth more than asked, so that the next batch's arrays, a little larger, fit in it; and at least a
            # byte: a view of an empty buffer would share its address with others.
            buf = np.empty(max(nbytes + nbytes // 8, 1), np.uint8)
        out = buf[:nbytes].view(dtype).reshape(shape)
        with self._lock:
            self._lent[id(out)] = (out, buf)
            self._most = max(self._most, len(self._lent))
        return out

    def give_back(self, *arrays):
        """Take back arrays :meth:`empty` lent: their memory may be lent again at once."""
        with self._lock:
            for a in arrays:
                self._free.append(self._lent.pop(id(a))[1])
            if len(self._free) > self._most:
                self._free.sort(key=len)
                del self._free[:len(self._free) - self._most]

    @property
    def lent(self):
        """Arrays lent and not given back."""
        return len(self._lent)
