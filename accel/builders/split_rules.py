"""The split rules of the binary builders (see :mod:`accel.builders.binary`).

Each rule maps the voxels ``s:e`` of a node, their inclusive bounds ``tight``
and the node's cell (both ``lo x, y, z, hi x, y, z``) to ``(axis, plane)``:
voxels with coordinate ``< plane`` on ``axis`` go to child 0.
:func:`middle_split` leaves both sides non-empty; :func:`sah_split` may
leave one side empty, but its plane lies strictly inside the cell, so both
children's cells are smaller than their parent's.

The KD tree's two costs (:func:`sah_split`):

- ``SURFACE``, the binned SAH of Wald & Havran (2006), which the reference
  study cites: ``K_T + K_I (1 - b) (A_below N_below + A_above N_above) / A``,
  each child weighed by its cell's surface area ``A``, with the empty-space
  bonus ``b`` = :data:`EMPTY_BONUS` where one side holds no voxels (pbrt-v3's
  ``KdTreeAccel`` constant) and ``K_T / K_I`` = :data:`TRAVERSAL_COST` (a
  traversal step against one voxel test).  A node of at most
  :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels is still split where
  that costs less than testing its voxels, ``K_I N``, so leaves shed their
  empty space too.
- ``VOLUME``, the study's own words for its cost, sub-volume × voxel count,
  ``V_below N_below + V_above N_above``.  An empty cut wins with it only when
  it removes more than half of the cell, so its trees stay near balanced.
"""

import numba as nb
import numpy as np

MIDDLE = 0
"""Rule code: middle of the longest axis (BVH)."""

VOLUME = 1
"""Rule code: binned SAH weighing each child by its cell's volume (KD tree, ``volume`` builders)."""

SURFACE = 2
"""Rule code: binned SAH weighing each child by its cell's surface area, with an empty-space bonus (KD tree)."""

EMPTY_BONUS = 0.5
"""``b``: the share of a split's cost waived where one side holds no voxels (pbrt-v3's ``emptyBonus``)."""

TRAVERSAL_COST = 1.0
"""``K_T / K_I``: a traversal step's cost in voxel tests (a KD step and a voxel test are each one slab test)."""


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
    """``min(32, extent) * ceil(2**37 / extent)`` for axis ``k`` of ``cell``: bin = (c - lo) * this >> 37.

    A cell at most 32 long has a bin per plane, ``c - lo``, which ``2**37`` gives without a division: most
    nodes of a tree are that small, and the division was the largest part of their split's cost.
    """
    ext = np.uint64(cell[3 + k] - cell[k])
    one = np.uint64(1) << np.uint64(_BIN_SHIFT)
    if ext <= N_BINS:
        return one
    return np.uint64(N_BINS) * ((one + ext - np.uint64(1)) // ext)


@nb.njit(cache=True)
def _cost(rule, cross, around, below_len, above_len, below, above):
    """A split's cost without ``K_T``, in units of ``K_I``, times the cell's area (SURFACE) or as is (VOLUME).

    The children's cells share the two sides across the axis (``cross``,
    their product, and ``around``, their sum) and are ``below_len`` and
    ``above_len`` long on it.
    """
    if rule == VOLUME:
        return float(cross * below_len) * below + float(cross * above_len) * above
    cost = 2.0 * (float(below_len * around + cross) * below + float(above_len * around + cross) * above)
    return cost * (1.0 - EMPTY_BONUS) if below == 0 or above == 0 else cost


_RUN_VOXELS = 64
"""Nodes of at least this many voxels are binned by runs (:func:`_count_runs`)."""


@nb.njit(cache=True)
def _count_runs(P, s, e, c0, c1, c2, m0, m1, m2, counts):
    """Add voxels ``s:e`` to their bins (``counts``, cleared), each axis a run of voxels of one bin at a time.

    A large node's voxels lie near their neighbours in the array, so most voxels fall in the bin of the one
    before.  Adding each to its bin chains every add to the last through memory: 15 ns a voxel, where the runs
    take 3.  A small node's voxels change bins from one to the next, and the runs' branches then cost more.
    """
    x0, x1, x2 = np.uint64(0), np.uint64(1), np.uint64(2)
    shift = np.uint64(_BIN_SHIFT)
    b0, b1, b2 = np.uint64(0), np.uint64(0), np.uint64(0)
    r0 = r1 = r2 = 0
    for i in range(np.uint64(s), np.uint64(e)):
        n0 = ((np.uint64(P[i, x0]) - c0) * m0) >> shift
        n1 = ((np.uint64(P[i, x1]) - c1) * m1) >> shift
        n2 = ((np.uint64(P[i, x2]) - c2) * m2) >> shift
        if n0 != b0:
            counts[x0, b0] += r0
            b0, r0 = n0, 0
        if n1 != b1:
            counts[x1, b1] += r1
            b1, r1 = n1, 0
        if n2 != b2:
            counts[x2, b2] += r2
            b2, r2 = n2, 0
        r0 += 1
        r1 += 1
        r2 += 1
    counts[x0, b0] += r0
    counts[x1, b1] += r1
    counts[x2, b2] += r2


@nb.njit(cache=True)
def sah_split(P, s, e, tight, cell, counts, rule):
    """(axis, plane, cost) of the lowest-cost binned-SAH split of voxels ``s:e`` in ``cell``.

    The candidates on each axis are the boundaries of ``min(32, extent)``
    equal bins over the cell (every integer plane where the cell is shorter
    than 32), and the voxels' bounds ``tight[k]`` and ``tight[3 + k] + 1``,
    all strictly inside the cell.  A bound plane leaves one side without
    voxels, which is how a node cuts off empty space.  The cost is that of
    ``rule`` (see the module docstring): for SURFACE, ``A_below N_below +
    A_above N_above``, times ``1 - b`` where one side holds no voxels, to be
    divided by the cell's area; for VOLUME ``V_below N_below + V_above
    N_above``.  Ties go to the lower axis,
    then the lower plane: per axis the candidates are evaluated from low to
    high, because a bin boundary below the lower bound (above the upper one)
    costs more than that bound.

    A cell holding more than one voxel is longer than 1 on some axis, so there
    is a candidate; a 1 x 1 x 1 cell has none (axis -1).  ``counts`` is (3, 32)
    int64 scratch.
    """
    # Scalars and loops, not arrays and slices: an array made or a view taken per node costs
    # about as much as binning a small node.
    m0, m1, m2 = _bin_multiplier(cell, 0), _bin_multiplier(cell, 1), _bin_multiplier(cell, 2)
    # Unsigned indices spare numba's negative-index wrap-around in the loop.
    c0, c1, c2 = np.uint64(cell[0]), np.uint64(cell[1]), np.uint64(cell[2])
    x0, x1, x2 = np.uint64(0), np.uint64(1), np.uint64(2)
    shift = np.uint64(_BIN_SHIFT)
    for k in range(3):
        for j in range(min(N_BINS, cell[3 + k] - cell[k])):
            counts[k, j] = 0
    if e - s < _RUN_VOXELS:
        for i in range(np.uint64(s), np.uint64(e)):
            counts[x0, ((np.uint64(P[i, x0]) - c0) * m0) >> shift] += 1
            counts[x1, ((np.uint64(P[i, x1]) - c1) * m1) >> shift] += 1
            counts[x2, ((np.uint64(P[i, x2]) - c2) * m2) >> shift] += 1
    else:
        _count_runs(P, s, e, c0, c1, c2, m0, m1, m2, counts)
    n = e - s
    best_cost = np.inf
    best_axis = -1
    best_plane = 0
    for k in range(3):
        lo, hi = cell[k], cell[3 + k]
        ext = hi - lo
        if ext < 2:
            continue
        nbins = min(N_BINS, ext)
        # Cell volumes and areas are integers below 2**53, exact in float64 whatever the order of the product.
        cross = np.int64(1)
        around = np.int64(0)
        for q in range(3):
            if q != k:
                cross *= cell[3 + q] - cell[q]
                around += cell[3 + q] - cell[q]
        if lo < tight[k]:
            cost = _cost(rule, cross, around, tight[k] - lo, hi - tight[k], 0, n)
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, tight[k]
        below = 0
        # Plane j (the smallest coordinate whose bin is >= j) is lo + ceil(j * ext / nbins), stepped
        # without a division: ext = step * nbins + rest (step 1 and rest 0 where nbins is ext; else nbins is 32).
        step, rest = (1, 0) if ext <= N_BINS else (ext // N_BINS, ext % N_BINS)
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
            cost = _cost(rule, cross, around, plane - lo, hi - plane, below, n - below)
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, plane
        if tight[3 + k] + 1 < hi:
            plane = tight[3 + k] + 1
            cost = _cost(rule, cross, around, plane - lo, hi - plane, n, 0)
            if cost < best_cost:
                best_cost, best_axis, best_plane = cost, k, plane
    return best_axis, best_plane, best_cost
