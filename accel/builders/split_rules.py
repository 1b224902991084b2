"""The split rules of the binary builders (see :mod:`accel.builders.binary`).

Each rule maps the voxels ``s:e`` of a node, their inclusive bounds ``tight``
and the node's cell to ``(axis, plane)``: voxels with coordinate ``< plane``
on ``axis`` go to child 0.  :func:`middle_split` leaves both sides non-empty;
:func:`sah_split` may leave one side empty, but its plane lies strictly
inside the cell, so both children's cells are smaller than their parent's.
"""

import numba as nb
import numpy as np

MIDDLE = 0
"""Rule code: middle of the longest axis (BVH)."""

SAH = 1
"""Rule code: binned surface-area heuristic with volume weights (KD tree)."""


@nb.njit(cache=True)
def middle_split(P, s, e, tight, cell):
    """Middle of the longest axis of the voxels' bounds ``tight``."""
    a = 0
    for k in range(1, 3):
        if tight[3 + k] - tight[k] > tight[3 + a] - tight[a]:
            a = k
    return a, (tight[a] + tight[3 + a] + 1) // 2


N_BINS = 32
"""Bins per axis of the SAH rule."""


@nb.njit(cache=True)
def _split_cost(cell, k, plane, below, above):
    """``V_below * below + V_above * above`` for the plane ``plane`` on axis ``k`` of ``cell``."""
    vol_below = 1.0
    vol_above = 1.0
    for q in range(3):
        if q == k:
            vol_below *= plane - cell[q]
            vol_above *= cell[3 + q] - plane
        else:
            vol_below *= cell[3 + q] - cell[q]
            vol_above *= cell[3 + q] - cell[q]
    return vol_below * below + vol_above * above


@nb.njit(cache=True)
def sah_split(P, s, e, tight, cell):
    """(axis, plane) of the lowest-cost binned-SAH split of voxels ``s:e`` in ``cell``.

    The candidates on each axis are the boundaries of ``min(32, extent)``
    equal bins over the cell (every integer plane where the cell is shorter
    than 32), and the voxels' bounds ``tight[k]`` and ``tight[3 + k] + 1``,
    all strictly inside the cell.  A bound plane leaves one side without
    voxels at no cost for that side, which is how a node cuts off empty space.
    The cost is ``V_below * N_below + V_above * N_above`` (cell volume times
    voxel count).  Ties go to the lower axis, then the lower plane: per axis
    the candidates are evaluated from low to high, because a bin boundary
    below the lower bound (above the upper one) costs more than that bound.

    A cell holding more than one voxel is longer than 1 on some axis, so there
    is always a candidate.
    """
    counts = np.zeros((3, N_BINS), dtype=np.int64)
    nbins = np.empty(3, dtype=np.int64)
    for k in range(3):
        nbins[k] = min(N_BINS, cell[3 + k] - cell[k])
    for i in range(s, e):
        for k in range(3):
            ext = cell[3 + k] - cell[k]
            counts[k, (np.int64(P[i, k]) - cell[k]) * nbins[k] // ext] += 1
    best_cost = np.inf
    best_axis = -1
    best_plane = 0
    n = e - s
    for k in range(3):
        lo, hi = cell[k], cell[3 + k]
        ext = hi - lo
        if lo < tight[k]:
            cost = _split_cost(cell, k, tight[k], 0, n)
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, tight[k]
        below = 0
        for j in range(1, nbins[k]):
            below += counts[k, j - 1]
            # Smallest coordinate whose bin is >= j: the plane between bins j-1 and j.
            plane = lo + (j * ext + nbins[k] - 1) // nbins[k]
            cost = _split_cost(cell, k, plane, below, n - below)
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, plane
        if tight[3 + k] + 1 < hi:
            cost = _split_cost(cell, k, tight[3 + k] + 1, n, 0)
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, tight[3 + k] + 1
    return best_axis, best_plane
