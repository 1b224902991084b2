"""numba helpers shared by the builders: the partition, surface areas, node records.

The binary builders work on a private copy of the voxel positions that they
permute in place, and every builder records every node's depth and sums the
nodes' surface areas (grid units), so that :mod:`accel.builders.statistics`
can compute the statistics without walking the finished buffers.
"""

from dataclasses import dataclass

import numba as nb
import numpy as np


@nb.njit(cache=True)
def partition_voxels(flat, s, e, axis, split, bounds, lo_row, hi_row, col):
    """Move voxels with a coordinate ``< split`` on ``axis`` to the front of ``s:e``.

    ``flat`` is the positions flattened, x, y, z of one voxel after another
    (the caller makes the view once: making it in each call costs about as
    much as partitioning a small node).  Writes the inclusive bounds (lo x,
    y, z, hi x, y, z) of the two sides to ``bounds[lo_row, col:col + 6]``
    and ``bounds[hi_row, col:col + 6]``; a side without voxels gets lo 65535
    and hi 0.  Returns the index of the first voxel of the upper side.

    The order the voxels are left in is part of the trees' bytes (it is the
    order of the voxels in the leaves): that of a single pass in which a
    voxel of the upper side at the front is swapped with the last unexamined
    voxel, which is examined next (see :func:`_split_in_place`).
    """
    m = _split_in_place(flat, s, e, axis, split, bounds, hi_row, col)
    _bounds_into(flat, s, m, bounds, lo_row, col)
    return m


@nb.njit(cache=True)
def _split_in_place(flat, s, e, axis, split, bounds, hi_row, col):
    """Reorder voxels ``s:e`` of the flat positions as :func:`partition_voxels` does; the split index.

    Writes the bounds of the upper side as :func:`partition_voxels` does.

    Read as a whole, the single pass moves voxels thus.  Let ``p_1 < p_2 < ...``
    be the upper voxels it examines from the front (those in front of the
    split index ``m``, and the one at ``m`` if it is upper) and ``q_1 > q_2 > ...``
    the lower voxels behind ``m``.  ``q_k`` lands at ``p_k``, ``p_k`` at
    ``q_{k-1} - 1`` (``q_0 = e``), and every upper voxel behind ``m`` one slot
    below where it was.  So this loop scans for the pairs with one compare per
    voxel, stores ``p_{k+1}`` at ``q_k`` and shifts the upper side down by one
    at the end, where the single pass moved every upper voxel on its own: a
    pass of few moves and predictable branches in long runs.  The shift bounds
    the upper side on its way.
    """
    # Unsigned indices spare numba's negative-index wrap-around in the loops; j is exclusive.
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    end = np.uint64(e)
    i, j = np.uint64(s), end
    a = np.uint64(axis)
    plane = np.uint16(split)
    # Where the next p goes before the shift; at ``end`` it is held in x, y, z until the shift frees e - 1.
    slot = end
    x = y = z = np.uint16(0)
    while True:
        while i < j and flat[three * i + a] < plane:
            i += one
        if i >= j:
            break
        p = three * i
        if slot == end:
            x, y, z = flat[p], flat[p + one], flat[p + two]
        else:
            q = three * slot
            flat[q], flat[q + one], flat[q + two] = flat[p], flat[p + one], flat[p + two]
        j -= one
        while j > i and flat[three * j + a] >= plane:
            j -= one
        if j <= i:
            break
        q = three * j
        flat[p], flat[p + one], flat[p + two] = flat[q], flat[q + one], flat[q + two]
        slot = j
        i += one
    if i == end:
        _bounds_into(flat, i, i, bounds, hi_row, col)
        return np.int64(i)
    l0, l1, l2, u0, u1, u2 = x, y, z, x, y, z
    for k in range(i, end - one):
        q = three * k
        v0, v1, v2 = flat[q + three], flat[q + three + one], flat[q + three + two]
        flat[q], flat[q + one], flat[q + two] = v0, v1, v2
        l0, l1, l2 = min(l0, v0), min(l1, v1), min(l2, v2)
        u0, u1, u2 = max(u0, v0), max(u1, v1), max(u2, v2)
    q = three * (end - one)
    flat[q], flat[q + one], flat[q + two] = x, y, z
    bounds[hi_row, col], bounds[hi_row, col + 1], bounds[hi_row, col + 2] = l0, l1, l2
    bounds[hi_row, col + 3], bounds[hi_row, col + 4], bounds[hi_row, col + 5] = u0, u1, u2
    return np.int64(i)


@nb.njit(cache=True)
def _bounds_into(flat, s, e, out, row, col):
    """Inclusive bounds of voxels ``s:e`` of the flat positions to ``out[row, col:col + 6]``; lo 65535, hi 0 if none."""
    l0 = l1 = l2 = np.uint16(65535)
    u0 = u1 = u2 = np.uint16(0)
    # Unsigned indices let LLVM vectorise the loop.
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    for i in range(np.uint64(s), np.uint64(e)):
        x, y, z = flat[three * i], flat[three * i + one], flat[three * i + two]
        l0, l1, l2 = min(l0, x), min(l1, y), min(l2, z)
        u0, u1, u2 = max(u0, x), max(u1, y), max(u2, z)
    out[row, col], out[row, col + 1], out[row, col + 2] = l0, l1, l2
    out[row, col + 3], out[row, col + 4], out[row, col + 5] = u0, u1, u2


@nb.njit(cache=True)
def bounds_of(positions):
    """Inclusive voxel bounds (lo x, y, z, hi x, y, z) of all positions, (6,) int64."""
    b = np.empty((1, 6), dtype=np.int64)
    _bounds_into(positions.reshape(-1), 0, positions.shape[0], b, 0, 0)
    return b[0]


@nb.njit(cache=True)
def box_area(lo0, lo1, lo2, hi0, hi1, hi2):
    """Surface area of the box from corner ``lo`` to corner ``hi`` (grid units)."""
    a = float(hi0 - lo0)
    b = float(hi1 - lo1)
    c = float(hi2 - lo2)
    return 2.0 * (a * b + b * c + c * a)


@dataclass(frozen=True)
class NodeRecords:
    """Per-node depths and leaf voxel counts, and the sums of node areas, that a builder returns beside its buffers.

    Depth 0 is the root.  Areas are in grid units: a BVH node's box, a KD or
    octree node's cell.  The areas are summed rather than kept per node: the
    surface-area cost needs only the sums, and a per-node float64 is the
    largest record of a deep tree (8 bytes a node where a depth takes 2).
    Every area is a whole number of grid units, so sums below 2**53 are exact
    whatever the order of the additions.

    Attributes
    ----------
    interior_depth : (I,) integer array
    leaf_depth, leaf_count : (L,) integer arrays
        uint16 and uint8 from the binary builder.
    interior_area_sum : float
        The sum of the interior nodes' areas.
    leaf_cost_sum : float
        The sum over leaves of area times voxel count.
    root_area : float
    """

    interior_depth: np.ndarray
    leaf_depth: np.ndarray
    leaf_count: np.ndarray
    interior_area_sum: float
    leaf_cost_sum: float
    root_area: float
