"""numba helpers shared by the three builders: leaf output, partitioning, node records.

Builders work on a private copy of the voxel positions that they permute in
place, and record for every node its depth and surface area (grid units) so
that :mod:`accel.builders.statistics` can compute the statistics without walking
the finished buffers.
"""

from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.builders.layouts import LEAF_FLAG
from accel.util.arrays import grow


@nb.njit(cache=True)
def leaves_guess(n):
    """Initial capacity of the leaf records for ``n`` voxels (grown on demand).

    Leaves hold 1..8 voxels, so there are between n/8 and n of them, plus
    the KD tree's empty leaves (records only: they share one leaf); surface
    voxels fill leaves well, and starting small keeps the peak memory low.
    """
    return n // 4 + 1


@nb.njit(cache=True)
def leaf_words_guess(n):
    """Initial capacity of the leaf buffer: three words per voxel and a header per leaf."""
    return 3 * n + leaves_guess(n) + 1


@nb.njit(cache=True)
def emit_leaf(words, wpos, positions, s, e):
    """Write voxels ``s:e`` as a leaf at word ``wpos``; return (child reference, next word)."""
    words[wpos] = e - s
    w = wpos + 1
    for i in range(s, e):
        words[w] = positions[i, 0]
        words[w + 1] = positions[i, 1]
        words[w + 2] = positions[i, 2]
        w += 3
    return np.uint32(LEAF_FLAG | wpos), w


@nb.njit(cache=True)
def record_leaf(depths, counts, areas, n_leaves, depth, count, area0, area1):
    """Append a leaf's record, growing the arrays as needed.

    Returns ``(depths, counts, areas, leaves)``; ``areas`` has two columns,
    for builders that record two kinds of area.
    """
    if n_leaves == depths.shape[0]:
        depths = grow(depths, n_leaves + 1)
        counts = grow(counts, n_leaves + 1)
        areas = grow(areas, n_leaves + 1)
    depths[n_leaves] = depth
    counts[n_leaves] = count
    areas[n_leaves, 0] = area0
    areas[n_leaves, 1] = area1
    return depths, counts, areas, n_leaves + 1


@nb.njit(cache=True)
def add_leaf(words, wpos, depths, counts, areas, n_leaves, positions, s, e, depth, area0, area1):
    """Append voxels ``s:e`` as a leaf and its record (:func:`record_leaf`), growing the arrays as needed.

    Returns ``(reference, words, next word, depths, counts, areas, leaves)``.
    """
    words = grow(words, wpos + 1 + 3 * (e - s))
    ref, wpos = emit_leaf(words, wpos, positions, s, e)
    depths, counts, areas, n_leaves = record_leaf(depths, counts, areas, n_leaves, depth, e - s, area0, area1)
    return ref, words, wpos, depths, counts, areas, n_leaves


@nb.njit(cache=True)
def bounds_of(positions, s, e):
    """Inclusive voxel bounds (lo x, y, z, hi x, y, z) of positions ``s:e``."""
    b = np.empty(6, dtype=np.int64)
    b[:3] = 65535
    b[3:] = 0
    for i in range(s, e):
        for k in range(3):
            v = np.int64(positions[i, k])
            b[k] = min(b[k], v)
            b[3 + k] = max(b[3 + k], v)
    return b


@nb.njit(cache=True)
def partition(positions, s, e, axis, split, lo_bounds, hi_bounds):
    """Move voxels with ``positions[:, axis] < split`` to the front of ``s:e``.

    Fills ``lo_bounds`` and ``hi_bounds`` (6 entries each, as
    :func:`bounds_of`) with the bounds of the two sides in the same pass.
    Returns the index of the first voxel of the upper side.
    """
    for k in range(3):
        lo_bounds[k] = 65535
        hi_bounds[k] = 65535
        lo_bounds[3 + k] = 0
        hi_bounds[3 + k] = 0
    i = s
    j = e - 1
    while i <= j:
        if positions[i, axis] < split:
            for k in range(3):
                v = np.int64(positions[i, k])
                lo_bounds[k] = min(lo_bounds[k], v)
                lo_bounds[3 + k] = max(lo_bounds[3 + k], v)
            i += 1
        else:
            for k in range(3):
                t = positions[i, k]
                positions[i, k] = positions[j, k]
                positions[j, k] = t
                v = np.int64(t)
                hi_bounds[k] = min(hi_bounds[k], v)
                hi_bounds[3 + k] = max(hi_bounds[3 + k], v)
            j -= 1
    return i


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
