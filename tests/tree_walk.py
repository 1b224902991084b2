"""A plain-Python walk of tree buffers: the slow, obviously correct reading the tests compare against."""

import numpy as np

from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG

CELL_RELATIVE = ("octree", "svdag")
"""Structures whose leaves hold positions from their cell's lower corner."""


def leaf_voxels(tree, ref, corner=(0, 0, 0)):
    """Voxel positions of the leaf behind a child reference, as a list of tuples; ``corner`` is the leaf's
    cell's lower corner where the structure's positions are cell-relative."""
    w = ref & ~LEAF_FLAG
    count = int(tree.leaves[w])
    flat = tree.leaves[w + 1:w + 1 + 3 * count].astype(int)
    shift = np.asarray(corner, dtype=int) if tree.structure in CELL_RELATIVE else np.zeros(3, dtype=int)
    return [tuple(int(v) for v in flat[3 * i:3 * i + 3] + shift) for i in range(count)]


def children(tree, node):
    """Child references of interior node ``node`` (empty octants left out, with their octant)."""
    refs = tree.nodes[node]["child"]
    return [(k, int(r)) for k, r in enumerate(np.atleast_1d(refs)) if int(r) != EMPTY_CHILD]


def walk(tree, visit, start=None, corner=(0, 0, 0), side=None):
    """Depth-first walk from ``start`` (default: the root) calling
    ``visit(ref, depth, voxels, kids)`` on every node, children first (a DAG's shared nodes once a place).

    ``voxels`` are the voxels below the node, ``kids`` the list of
    ``(slot, ref, voxels)`` of an interior node (empty for a leaf).
    ``corner`` and ``side`` are the cell of ``start`` (default the root's) where leaves are cell-relative.
    Returns the root's voxels.
    """
    cells = tree.structure in CELL_RELATIVE

    def rec(ref, depth, lo, side):
        if ref & LEAF_FLAG:
            vox = leaf_voxels(tree, ref, lo)
            visit(ref, depth, vox, [])
            return vox
        half = side // 2
        kids = [(k, r, rec(r, depth + 1, lo + half * np.array([k & 1, k >> 1 & 1, k >> 2 & 1]) if cells else lo,
                           half))
                for k, r in children(tree, ref)]
        vox = [v for _, _, vs in kids for v in vs]
        visit(ref, depth, vox, kids)
        return vox

    side = int(tree.root_cell[3] - tree.root_cell[0]) if side is None else side
    return rec(tree.root if start is None else start, 0, np.asarray(corner, dtype=int), side)
