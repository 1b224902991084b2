"""Octree builder: recursive 2x2x2 subdivision of Morton-sorted voxels.

The root cell is the cube of side ``2**L`` (the smallest power of two that
holds the grid) at the origin.  A node becomes a leaf as soon as it holds at
most :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels, so leaves may sit high up
in sparse space; empty octants get :data:`~accel.builders.layouts.EMPTY_CHILD`, so
there are no empty nodes.  Because the voxels are sorted by Morton code, every
cell's voxels are one contiguous run and its octants are found by binary
search on the codes.  Nodes are laid out depth first, octant 0 first.
"""

import numba as nb
import numpy as np

from accel.builders.common import NodeRecords, add_leaf, box_area, leaf_words_guess, leaves_guess
from accel.util.arrays import grow
from accel.builders.layouts import EMPTY_CHILD, MAX_LEAF_VOXELS, OCTREE_NODE
from accel.voxels.morton import morton_decode, morton_encode


@nb.njit(cache=True)
def _build(codes, P, levels):
    n = P.shape[0]
    cap = max(n // MAX_LEAF_VOXELS, 1)
    child = np.empty((cap, 8), dtype=np.uint32)
    in_depth = np.empty(cap, dtype=np.int32)
    in_area = np.empty(cap, dtype=np.float64)
    words = np.empty(leaf_words_guess(n), dtype=np.uint16)
    lf_depth = np.empty(leaves_guess(n), dtype=np.int32)
    lf_count = np.empty(leaves_guess(n), dtype=np.int32)
    lf_area = np.empty((leaves_guess(n), 2), dtype=np.float64)

    # Stack entries: voxel range, Morton code of the cell's first cell, level, slot.
    st = np.empty((8 * (levels + 2), 5), dtype=np.int64)
    st[0] = (0, n, 0, levels, -1)
    top = 1
    n_nodes = 0
    n_leaves = 0
    wpos = 0
    root = np.uint32(0)
    bounds = np.empty(9, dtype=np.int64)
    while top > 0:
        top -= 1
        s, e, base, level, slot = st[top]
        side = np.int64(1) << level
        area = box_area(0, 0, 0, side, side, side)
        if e - s <= MAX_LEAF_VOXELS:
            ref, words, wpos, lf_depth, lf_count, lf_area, n_leaves = add_leaf(
                words, wpos, lf_depth, lf_count, lf_area, n_leaves, P, s, e, levels - level, area, area)
        else:
            if n_nodes == child.shape[0]:
                child = grow(child, n_nodes + 1)
                in_depth = grow(in_depth, n_nodes + 1)
                in_area = grow(in_area, n_nodes + 1)
            node = n_nodes
            n_nodes += 1
            ref = np.uint32(node)
            in_depth[node] = levels - level
            in_area[node] = area
            octant = np.uint64(1) << np.uint64(3 * (level - 1))
            bounds[0] = s
            for o in range(1, 8):
                bounds[o] = s + np.searchsorted(codes[s:e], np.uint64(base) + np.uint64(o) * octant)
            bounds[8] = e
            # Reverse order on the stack so that octant 0 is built first.
            for o in range(7, -1, -1):
                if bounds[o] == bounds[o + 1]:
                    child[node, o] = EMPTY_CHILD
                else:
                    st[top] = (bounds[o], bounds[o + 1], base + o * np.int64(octant), level - 1, 8 * node + o)
                    top += 1
        if slot < 0:
            root = ref
        else:
            child[slot // 8, slot % 8] = ref
    return (child[:n_nodes], in_depth[:n_nodes], in_area[:n_nodes], words[:wpos], root,
            lf_depth[:n_leaves], lf_count[:n_leaves], lf_area[:n_leaves])


def octree_levels(dims):
    """Levels ``L`` of the octree over a grid: the root cell has side ``2**L >= max(dims)``."""
    return int(np.ceil(np.log2(max(int(max(dims)), 1))))


def build_octree(positions, dims):
    """Build an octree over voxels.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1, in any order (they are Morton-sorted
        here if they are not already).
    dims : (3,) int
        Grid size.

    Returns
    -------
    nodes : (I,) array of :data:`~accel.builders.layouts.OCTREE_NODE` dtype
    leaves : (W,) uint16 leaf buffer
    root : int
        Child reference of the root.
    records : NodeRecords
        Depths, and areas of the nodes' cells.
    """
    codes = morton_encode(positions)
    if np.any(codes[1:] < codes[:-1]):
        codes = np.sort(codes)
    P = morton_decode(codes)
    levels = octree_levels(dims)
    child, idep, iarea, words, root, ldep, lcnt, larea = _build(codes, P, levels)
    side = 1 << levels
    records = NodeRecords(idep, iarea, ldep, lcnt, larea[:, 0], box_area(0, 0, 0, side, side, side))
    return OCTREE_NODE.pack(child=child), words, int(root), records
