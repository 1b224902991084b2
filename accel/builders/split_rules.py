"""The split rules of the binary builders (see :mod:`accel.builders.binary`).

Each rule maps the voxels ``s:e`` of a node, their inclusive bounds ``tight``
and the node's cell to ``(axis, plane)``: voxels with coordinate ``< plane``
on ``axis`` go to child 0.  A rule must leave both sides non-empty.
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
def sah_split(P, s, e, tight, cell):
    """(axis, plane) of the lowest-cost binned-SAH split of voxels ``s:e``."""
    counts = np.zeros((3, N_BINS), dtype=np.int64)
    nbins = np.empty(3, dtype=np.int64)
    for k in range(3):
        nbins[k] = min(N_BINS, tight[3 + k] - tight[k] + 1)
    for i in range(s, e):
        for k in range(3):
            ext = tight[3 + k] - tight[k] + 1
            counts[k, (np.int64(P[i, k]) - tight[k]) * nbins[k] // ext] += 1
    best_cost = np.inf
    best_axis = -1
    best_plane = 0
    n = e - s
    for k in range(3):
        ext = tight[3 + k] - tight[k] + 1
        below = 0
        for j in range(1, nbins[k]):
            below += counts[k, j - 1]
            # Smallest coordinate whose bin is >= j: the plane between bins j-1 and j.
            plane = tight[k] + (j * ext + nbins[k] - 1) // nbins[k]
            vol_below = 1.0
            vol_above = 1.0
            for q in range(3):
                if q == k:
                    vol_below *= plane - cell[q]
                    vol_above *= cell[3 + q] - plane
                else:
                    vol_below *= cell[3 + q] - cell[q]
                    vol_above *= cell[3 + q] - cell[q]
            cost = vol_below * below + vol_above * (n - below)
            if cost < best_cost:
                best_cost = cost
                best_axis = k
                best_plane = plane
    return best_axis, best_plane
