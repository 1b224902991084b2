"""Octree builder: 2x2x2 subdivision of Morton-sorted voxels, built in one linear pass.

The root cell is the cube of side ``2**L`` (the smallest power of two that
holds the grid) at the origin.  A node becomes a leaf as soon as it holds at
most :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels, so leaves may sit high up
in sparse space; empty octants get :data:`~accel.builders.layouts.EMPTY_CHILD`, so
there are no empty nodes.  Nodes are laid out depth first, octant 0 first.
A leaf stores its voxels relative to its cell's lower corner (the kernel
adds the corner, which the traversal knows): then a subtree's buffers do not
depend on where it lies, and :mod:`accel.builders.svdag` can merge equal ones.

Because the voxels are sorted by Morton code, every cell's voxels are one
contiguous run, and a depth-first walk meets the voxels in their stored
order.  So the build walks the voxels once, keeping the path of open cells
from the root.  Two voxels share the cell of level ``l`` (side ``2**l``)
exactly when the OR of their coordinates' XORs is below ``2**l``, so the walk
computes no Morton code.  Voxel ``i`` starts a cell below the deepest open
cell that holds voxel ``i - 1`` too; that cell holds more than
``MAX_LEAF_VOXELS`` voxels exactly when voxel ``i + MAX_LEAF_VOXELS`` shares
it (a node, opened and descended into), and otherwise is a leaf of the
voxels that share it (at most ``MAX_LEAF_VOXELS`` compared).  Every node and
every leaf costs O(1), so the walk is linear in the voxels.  Voxels that are
not in strictly increasing Morton order (checked in a pass of its own) are
sorted first.
"""

import numba as nb
import numpy as np

from accel.builders.common import NodeRecords, box_area
from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG, MAX_LEAF_VOXELS, OCTREE_NODE
from accel.util.arrays import grown
from accel.voxels.morton import morton_decode, morton_encode, morton_increasing


@nb.njit(cache=True, inline="always")
def _apart(F, i, j):
    """OR of the coordinate XORs of voxels ``i`` and ``j`` (``F`` the flat positions): they share the
    cell of level ``l`` (side ``2**l``) exactly when this is below ``2**l``."""
    return (np.int64(F[3 * i] ^ F[3 * j]) | np.int64(F[3 * i + 1] ^ F[3 * j + 1])) | np.int64(F[3 * i + 2] ^ F[3 * j + 2])


@nb.njit(cache=True, inline="always")
def _octant(F, i, level):
    """Octant of voxel ``i`` in its cell of level ``level + 1``: bit 0 = +x half, bit 1 = +y, bit 2 = +z."""
    return ((F[3 * i] >> level) & 1) | (((F[3 * i + 1] >> level) & 1) << 1) | (((F[3 * i + 2] >> level) & 1) << 2)


# Entries of the walk's state (see _walk_from).
_I, _TOP, _NODES, _LEAVES, _WORDS = range(5)


@nb.njit(cache=True)
def _walk_from(F, levels, state, st_node, st_level, child, in_depth, in_area, words, lf_depth, lf_count, lf_area):
    """Go on with the walk from ``state`` until the voxels are done (True) or ``child`` may be full (False).

    Kept apart from the growing of the node arrays (:func:`_walk`): numba
    compiles a loop that may replace an array it writes into far slower.
    """
    n = F.shape[0] // 3
    m = MAX_LEAF_VOXELS
    i, top, n_nodes, n_leaves, wpos = state[_I], state[_TOP], state[_NODES], state[_LEAVES], state[_WORDS]
    while i < n and n_nodes + levels <= child.shape[0]:
        # Voxel i starts a cell below the deepest open cell that holds voxel i - 1 too.
        if i > 0:
            d = _apart(F, i - 1, i)
            while (d >> st_level[top]) != 0:
                top -= 1
        ahead = _apart(F, i, i + m) if i + m < n else np.int64(-1)
        node = st_node[top]
        level = st_level[top] - 1
        # Cells holding voxels i..i+m hold more than m voxels: nodes (at most `levels` of them).
        while level > 0 and ahead >= 0 and (ahead >> level) == 0:
            child[node, _octant(F, i, level)] = n_nodes
            for o in range(8):
                child[n_nodes, o] = EMPTY_CHILD
            side = np.int64(1) << level
            in_depth[n_nodes] = levels - level
            in_area[n_nodes] = box_area(0, 0, 0, side, side, side)
            top += 1
            st_node[top] = n_nodes
            st_level[top] = level
            node = n_nodes
            n_nodes += 1
            level -= 1
        j = i + 1
        end = min(i + m, n)
        while j < end and (_apart(F, i, j) >> level) == 0:
            j += 1
        child[node, _octant(F, i, level)] = LEAF_FLAG | wpos
        side = np.int64(1) << level
        words[wpos] = j - i
        for w in range(3 * (j - i)):
            words[wpos + 1 + w] = F[3 * i + w] & (side - 1)
        lf_depth[n_leaves] = levels - level
        lf_count[n_leaves] = j - i
        lf_area[n_leaves] = box_area(0, 0, 0, side, side, side)
        wpos += 1 + 3 * (j - i)
        n_leaves += 1
        i = j
    state[_I], state[_TOP], state[_NODES], state[_LEAVES], state[_WORDS] = i, top, n_nodes, n_leaves, wpos
    return i == n


def _walk(F, levels, cap):
    """The linear walk over Morton-sorted voxels (``F`` the flat positions; see the module docstring).

    Returns ``(child, in_depth, in_area, words, lf_depth, lf_count, lf_area, root)``.  Leaves
    are at most one per voxel and their words at most four per voxel: those arrays are made that
    large and only the part written is ever touched (resident); the nodes start at ``cap`` and grow
    on demand.  The arrays are numpy's (see :func:`accel.util.arrays.grown`).
    """
    n = F.shape[0] // 3
    words = np.empty(4 * n, dtype=np.uint16)
    lf_depth = np.empty(n, dtype=np.int32)
    lf_count = np.empty(n, dtype=np.int32)
    lf_area = np.empty(n, dtype=np.float64)
    cap = max(cap, levels + 1)
    child = np.empty((cap, 8), dtype=np.uint32)
    in_depth = np.empty(cap, dtype=np.int32)
    in_area = np.empty(cap, dtype=np.float64)
    side = 1 << levels
    if n <= MAX_LEAF_VOXELS:
        # The whole grid in one leaf, at the root.
        words[0] = n
        words[1:1 + 3 * n] = F
        lf_depth[0], lf_count[0], lf_area[0] = 0, n, box_area(0, 0, 0, side, side, side)
        return (child[:0], in_depth[:0], in_area[:0], words[:1 + 3 * n], lf_depth[:1], lf_count[:1], lf_area[:1],
                LEAF_FLAG)
    # The open cells from the root down to the parent of the last leaf: node index and level.
    st_node = np.zeros(levels + 1, dtype=np.int64)
    st_level = np.full(levels + 1, levels, dtype=np.int64)
    child[0] = EMPTY_CHILD
    in_depth[0], in_area[0] = 0, box_area(0, 0, 0, side, side, side)
    state = np.zeros(5, dtype=np.int64)
    state[_NODES] = 1
    while not _walk_from(F, levels, state, st_node, st_level, child, in_depth, in_area, words, lf_depth, lf_count,
                         lf_area):
        rows = child.shape[0] + max(child.shape[0], levels)
        child, in_depth, in_area = grown(child, rows), grown(in_depth, rows), grown(in_area, rows)
    n_nodes, n_leaves, wpos = state[_NODES], state[_LEAVES], state[_WORDS]
    return (child[:n_nodes], in_depth[:n_nodes], in_area[:n_nodes], words[:wpos], lf_depth[:n_leaves],
            lf_count[:n_leaves], lf_area[:n_leaves], 0)


def octree_levels(dims):
    """Levels ``L`` of the octree over a grid: the root cell has side ``2**L >= max(dims)``."""
    return int(np.ceil(np.log2(max(int(max(dims)), 1))))


def build_octree(positions, dims, capacity=None):
    """Build an octree over voxels.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1, in any order (they are Morton-sorted
        here if they are not already, as voxel files and
        :func:`~accel.voxels.voxelize.voxelize` store them).
    dims : (3,) int
        Grid size.
    capacity : int, optional
        First size of the node arrays, grown on demand (default N / 8);
        any size gives the same tree.

    Returns
    -------
    nodes : (I,) array of :data:`~accel.builders.layouts.OCTREE_NODE` dtype
    leaves : (W,) uint16 leaf buffer
    root : int
        Child reference of the root.
    records : NodeRecords
        Depths, and sums of the nodes' cell areas.
    root_cell : (6,) int64
        The power-of-two cube at the origin.
    """
    P = np.ascontiguousarray(positions, dtype=np.uint16)
    if not morton_increasing(P):
        P = morton_decode(np.sort(morton_encode(P)))
    levels = octree_levels(dims)
    cap = P.shape[0] // 8 if capacity is None else int(capacity)
    child, in_depth, in_area, words, lf_depth, lf_count, lf_area, root = _walk(P.reshape(-1), levels, cap)
    side = 1 << levels
    records = NodeRecords(in_depth, lf_depth, lf_count, float(in_area.sum()), float((lf_area * lf_count).sum()),
                          box_area(0, 0, 0, side, side, side))
    root_cell = np.array([0, 0, 0, side, side, side], dtype=np.int64)
    return OCTREE_NODE.pack(child=child), words, int(root), records, root_cell
