"""The split rules of the binary builders (see :mod:`accel.builders.binary`).

Each rule maps the voxels ``s:e`` of a node, their inclusive bounds ``tight``
and the node's cell (both ``lo x, y, z, hi x, y, z``) to ``(axis, plane)``:
voxels with coordinate ``< plane`` on ``axis`` go to child 0.
:func:`middle_split` leaves both sides non-empty; :func:`sah_split` may
leave one side empty, but its plane lies strictly inside the cell, so both
children's cells are smaller than their parent's.
"""

import numba as nb
import numpy as np

MIDDLE = 0
"""Rule code: middle of the longest axis (BVH)."""

SAH = 1
"""Rule code: binned surface-area heuristic with volume weights (KD tree)."""


@nb.njit(cache=True)
def middle_split(tight):
    """Middle of the longest axis of the voxels' bounds ``tight`` (ties to the lower axis)."""
    a = 0
    for k in range(1, 3):
        if tight[3 + k] - tight[k] > tight[3 + a] - tight[a]:
            a = k
    return a, (tight[a] + tight[3 + a] + 1) // 2


N_BINS = 32
"""Bins per axis of the SAH rule."""

_BIN_SHIFT = 37
"""``x // d == (x * ceil(2**37 / d)) >> 37`` for ``0 <= x < 2**21`` and ``1 <= d < 2**16``.

With ``M = ceil(2**37 / d) = (2**37 + r) / d``, ``0 <= r < d``, the product is
``x / d + x r / (d 2**37)`` and the second term is below ``1 / d`` because
``x r < 2**37``, so the floor is that of ``x / d``.  Bin numbers are
``(c - lo) * nbins // extent`` with ``(c - lo) * nbins < 65535 * 32 < 2**21``:
one multiply and one shift per axis instead of a division.
"""


@nb.njit(cache=True)
def _bin_multiplier(cell, k):
    """``min(32, extent) * ceil(2**37 / extent)`` for axis ``k`` of ``cell``: bin = (c - lo) * this >> 37."""
    ext = cell[3 + k] - cell[k]
    return np.uint64(min(N_BINS, ext) * (((np.int64(1) << _BIN_SHIFT) + ext - 1) // ext))


@nb.njit(cache=True)
def sah_split(P, s, e, tight, cell, counts):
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
    is always a candidate.  ``counts`` is (3, 32) int64 scratch.
    """
    # Scalars and loops, not arrays and slices: an array made or a view taken per node costs
    # about as much as binning a small node.
    m0, m1, m2 = _bin_multiplier(cell, 0), _bin_multiplier(cell, 1), _bin_multiplier(cell, 2)
    # Unsigned indices spare numba's negative-index wrap-around in the loop.
    c0, c1, c2 = np.uint64(cell[0]), np.uint64(cell[1]), np.uint64(cell[2])
    x0, x1, x2 = np.uint64(0), np.uint64(1), np.uint64(2)
    shift = np.uint64(_BIN_SHIFT)
    for k in range(3):
        for j in range(N_BINS):
            counts[k, j] = 0
    for i in range(np.uint64(s), np.uint64(e)):
        counts[x0, ((np.uint64(P[i, x0]) - c0) * m0) >> shift] += 1
        counts[x1, ((np.uint64(P[i, x1]) - c1) * m1) >> shift] += 1
        counts[x2, ((np.uint64(P[i, x2]) - c2) * m2) >> shift] += 1
    n = e - s
    best_cost = np.inf
    best_axis = -1
    best_plane = 0
    for k in range(3):
        lo, hi = cell[k], cell[3 + k]
        ext = hi - lo
        nbins = min(N_BINS, ext)
        # Cell volumes are integers below 2**53, exact in float64 whatever the order of the product.
        cross = np.int64(1)
        for q in range(3):
            if q != k:
                cross *= cell[3 + q] - cell[q]
        if lo < tight[k]:
            cost = float(cross * (tight[k] - lo)) * 0 + float(cross * (hi - tight[k])) * n
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, tight[k]
        below = 0
        # Plane j (the smallest coordinate whose bin is >= j) is lo + ceil(j * ext / nbins), stepped
        # without a division: ext = step * nbins + rest.
        step = ext // nbins
        rest = ext - step * nbins
        whole = 0
        frac = 0
        for j in range(1, nbins):
            below += counts[k, j - 1]
            whole += step
            frac += rest
            if frac >= nbins:
                frac -= nbins
                whole += 1
            plane = lo + whole + (1 if frac > 0 else 0)
            cost = float(cross * (plane - lo)) * below + float(cross * (hi - plane)) * (n - below)
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, plane
        if tight[3 + k] + 1 < hi:
            plane = tight[3 + k] + 1
            cost = float(cross * (plane - lo)) * n + float(cross * (hi - plane)) * 0
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, plane
    return best_axis, best_plane
