"""numba helpers shared by the builders: the partition, surface areas, node records.

The binary builders work on a private copy of the voxel positions that they
permute in place, and every builder records for every node its depth and
surface area (grid units) so that :mod:`accel.builders.statistics` can
compute the statistics without walking the finished buffers.
"""

from dataclasses import dataclass

import numba as nb
import numpy as np


@nb.njit(cache=True)
def partition_voxels(positions, s, e, axis, split, bounds, lo_row, hi_row, col):
    """Move voxels with ``positions[:, axis] < split`` to the front of ``s:e``.

    Writes the inclusive bounds (lo x, y, z, hi x, y, z) of the two sides
    to ``bounds[lo_row, col:col + 6]`` and ``bounds[hi_row, col:col + 6]`` in
    the same pass; a side without voxels gets lo 65535 and hi 0.  Returns the index of the
    first voxel of the upper side.

    The order the voxels are left in is part of the trees' bytes (it is the
    order of the voxels in the leaves): a voxel of the upper side at the
    front is swapped with the last unexamined voxel, which is examined next.
    """
    l0 = l1 = l2 = h0 = h1 = h2 = np.uint16(65535)
    u0 = u1 = u2 = g0 = g1 = g2 = np.uint16(0)
    # Unsigned indices spare numba's negative-index wrap-around in the loop; j is exclusive.
    i = np.uint64(s)
    j = np.uint64(e)
    a = np.uint64(axis)
    x0, x1, x2 = np.uint64(0), np.uint64(1), np.uint64(2)
    plane = np.uint16(split)
    while i < j:
        x = positions[i, x0]
        y = positions[i, x1]
        z = positions[i, x2]
        if positions[i, a] < plane:
            l0, l1, l2 = min(l0, x), min(l1, y), min(l2, z)
            u0, u1, u2 = max(u0, x), max(u1, y), max(u2, z)
            i += x1
        else:
            j -= x1
            positions[i, x0] = positions[j, x0]
            positions[i, x1] = positions[j, x1]
            positions[i, x2] = positions[j, x2]
            positions[j, x0] = x
            positions[j, x1] = y
            positions[j, x2] = z
            h0, h1, h2 = min(h0, x), min(h1, y), min(h2, z)
            g0, g1, g2 = max(g0, x), max(g1, y), max(g2, z)
    bounds[lo_row, col], bounds[lo_row, col + 1], bounds[lo_row, col + 2] = l0, l1, l2
    bounds[lo_row, col + 3], bounds[lo_row, col + 4], bounds[lo_row, col + 5] = u0, u1, u2
    bounds[hi_row, col], bounds[hi_row, col + 1], bounds[hi_row, col + 2] = h0, h1, h2
    bounds[hi_row, col + 3], bounds[hi_row, col + 4], bounds[hi_row, col + 5] = g0, g1, g2
    return np.int64(i)


@nb.njit(cache=True)
def bounds_of(positions):
    """Inclusive voxel bounds (lo x, y, z, hi x, y, z) of all positions, (6,) int64."""
    b = np.empty(6, dtype=np.int64)
    l0 = l1 = l2 = np.uint16(65535)
    u0 = u1 = u2 = np.uint16(0)
    for i in range(positions.shape[0]):
        x, y, z = positions[i, 0], positions[i, 1], positions[i, 2]
        l0, l1, l2 = min(l0, x), min(l1, y), min(l2, z)
        u0, u1, u2 = max(u0, x), max(u1, y), max(u2, z)
    b[0], b[1], b[2], b[3], b[4], b[5] = l0, l1, l2, u0, u1, u2
    return b


@nb.njit(cache=True)
def box_area(lo0, lo1, lo2, hi0, hi1, hi2):
    """Surface area of the box from corner ``lo`` to corner ``hi`` (grid units)."""
    a = float(hi0 - lo0)
    b = float(hi1 - lo1)
    c = float(hi2 - lo2)
    return 2.0 * (a * b + b * c + c * a)


@dataclass(frozen=True)
class NodeRecords:
    """Per-node depth and surface area that a builder returns beside its buffers.

    Depth 0 is the root.  Areas are in grid units: a BVH node's box, a KD or
    octree node's cell.

    Attributes
    ----------
    interior_depth, interior_area : (I,) arrays
    leaf_depth, leaf_count, leaf_area : (L,) arrays
    root_area : float
    """

    interior_depth: np.ndarray
    interior_area: np.ndarray
    leaf_depth: np.ndarray
    leaf_count: np.ndarray
    leaf_area: np.ndarray
    root_area: float
