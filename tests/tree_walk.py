"""A plain-Python walk of tree buffers: the slow, obviously correct reading the tests compare against."""

import numpy as np

from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG


def leaf_voxels(tree, ref):
    """Voxel positions of the leaf behind a child reference, as a list of tuples."""
    w = ref & ~LEAF_FLAG
    count = int(tree.leaves[w])
    flat = tree.leaves[w + 1:w + 1 + 3 * count].astype(int)
    return [tuple(flat[3 * i:3 * i + 3]) for i in range(count)]


def children(tree, node):
    """Child references of interior node ``node`` (empty octants left out, with their octant)."""
    refs = tree.nodes[node]["child"]
    return [(k, int(r)) for k, r in enumerate(np.atleast_1d(refs)) if int(r) != EMPTY_CHILD]


def walk(tree, visit, start=None):
    """Depth-first walk from ``start`` (default: the root) calling ``visit(ref, depth, voxels, kids)``
    on every node, children first.

    ``voxels`` are the voxels below the node, ``kids`` the list of
    ``(slot, ref, voxels)`` of an interior node (empty for a leaf).
    Returns the root's voxels.
    """
    def rec(ref, depth):
        if ref & LEAF_FLAG:
            vox = leaf_voxels(tree, ref)
            visit(ref, depth, vox, [])
            return vox
        kids = [(k, r, rec(r, depth + 1)) for k, r in children(tree, ref)]
        vox = [v for _, _, vs in kids for v in vs]
        visit(ref, depth, vox, kids)
        return vox

    return rec(tree.root if start is None else start, 0)
