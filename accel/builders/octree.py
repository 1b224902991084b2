"""Octree builder: 2x2x2 subdivision of Morton-sorted voxels, built in one linear pass.

The root cell is the cube of side ``2**L`` (the smallest power of two that
holds the grid) at the origin.  A node becomes a leaf as soon as it holds at
most :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels, so leaves may sit high up
in sparse space; empty octants get :data:`~accel.builders.layouts.EMPTY_CHILD`, so
there are no empty nodes.  Nodes are laid out depth first, octant 0 first.

Because the voxels are sorted by Morton code, every cell's voxels are one
contiguous run, and a depth-first walk meets the voxels in their stored
order.  So the build walks the voxels once, keeping the path of open cells
from the root.  Two voxels share the cell of level ``l`` (side ``2**l``)
exactly when the OR of their coordinates' XORs is below ``2**l``, so no
Morton code is computed.  Voxel ``i`` starts a cell below the deepest open
cell that holds voxel ``i - 1`` too; that cell holds more than
``MAX_LEAF_VOXELS`` voxels exactly when voxel ``i + MAX_LEAF_VOXELS`` shares
it (a node, opened and descended into), and otherwise is a leaf of the
voxels that share it (at most ``MAX_LEAF_VOXELS`` compared).  Every node and
every leaf costs O(1), so the walk is linear in the voxels.  A first walk
counts the nodes and leaves (and checks the order), so that the second
writes into arrays of their exact sizes.
"""

import numba as nb
import numpy as np

from accel.builders.common import NodeRecords, box_area
from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG, MAX_LEAF_VOXELS, OCTREE_NODE
from accel.voxels.morton import morton_decode, morton_encode


@nb.njit(cache=True, inline="always")
def _apart(P, i, j):
    """OR of the coordinate differences (XOR) of voxels ``i`` and ``j``: they share the cell of level
    ``l`` (side ``2**l``) exactly when this is below ``2**l``."""
    return (np.int64(P[i, 0] ^ P[j, 0]) | np.int64(P[i, 1] ^ P[j, 1])) | np.int64(P[i, 2] ^ P[j, 2])


@nb.njit(cache=True, inline="always")
def _below_msb(p, q):
    """Whether the highest set bit of ``p`` is below that of ``q``."""
    return p < q and p < (p ^ q)


@nb.njit(cache=True, inline="always")
def _morton_before(P, i, j):
    """Whether voxel ``i``'s Morton code is below voxel ``j``'s.

    Two positions compare as their codes do on the axis whose coordinates
    differ in the highest bit (z before y before x on a tie, as the codes
    interleave them), so no code is computed.
    """
    k = 2
    d = P[i, 2] ^ P[j, 2]
    dy = P[i, 1] ^ P[j, 1]
    if _below_msb(d, dy):
        k, d = 1, dy
    dx = P[i, 0] ^ P[j, 0]
    if _below_msb(d, dx):
        k, d = 0, dx
    return d != 0 and P[i, k] < P[j, k]


@nb.njit(cache=True)
def _walk(P, levels, write, child, in_depth, in_area, words, lf_depth, lf_count, lf_area):
    """The linear walk (see the module docstring); returns ``(nodes, leaves, root)``.

    With ``write`` False only counts, and checks that the voxels are in
    strictly increasing Morton order (each consecutive pair once): nodes is
    -1 where they are not.  With ``write`` True fills the arrays,
    which must have the sizes a counting walk returned: ``child`` (I, 8),
    ``in_depth`` and ``in_area`` (I,), ``words`` (3 N + L,), ``lf_depth``,
    ``lf_count`` and ``lf_area`` (L,).
    """
    n = P.shape[0]
    m = MAX_LEAF_VOXELS
    if n <= m:
        # The whole grid in one leaf, at the root.
        for i in range(1, n):
            if not write and not _morton_before(P, i - 1, i):
                return -1, 0, np.uint32(0)
        if write:
            side = np.int64(1) << levels
            words[0] = n
            for i in range(n):
                for k in range(3):
                    words[1 + 3 * i + k] = P[i, k]
            lf_depth[0] = 0
            lf_count[0] = n
            lf_area[0] = box_area(0, 0, 0, side, side, side)
        return 0, 1, np.uint32(LEAF_FLAG)
    # The open cells from the root down to the parent of the last leaf: node index and level.
    st_node = np.empty(levels + 1, dtype=np.int64)
    st_level = np.empty(levels + 1, dtype=np.int64)
    st_node[0] = 0
    st_level[0] = levels
    top = 0
    n_nodes = 1
    n_leaves = 0
    wpos = 0
    if write:
        child[0, :] = EMPTY_CHILD
        side = np.int64(1) << levels
        in_depth[0] = 0
        in_area[0] = box_area(0, 0, 0, side, side, side)
    i = 0
    while i < n:
        # Voxel i starts a cell below the deepest open cell that holds voxel i - 1 too.
        if i > 0:
            if not write and not _morton_before(P, i - 1, i):
                return -1, 0, np.uint32(0)
            d = _apart(P, i - 1, i)
            while (d >> st_level[top]) != 0:
                top -= 1
        ahead = _apart(P, i, i + m) if i + m < n else np.int64(-1)
        node = st_node[top]
        level = st_level[top] - 1
        # Cells holding voxels i..i+m hold more than m voxels: nodes.
        while level > 0 and ahead >= 0 and (ahead >> level) == 0:
            if write:
                child[node, _octant(P, i, level)] = n_nodes
                child[n_nodes, :] = EMPTY_CHILD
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
        while j < end and (_apart(P, i, j) >> level) == 0:
            if not write and not _morton_before(P, j - 1, j):
                return -1, 0, np.uint32(0)
            j += 1
        if write:
            child[node, _octant(P, i, level)] = LEAF_FLAG | wpos
            side = np.int64(1) << level
            words[wpos] = j - i
            for v in range(i, j):
                w = wpos + 1 + 3 * (v - i)
                words[w] = P[v, 0]
                words[w + 1] = P[v, 1]
                words[w + 2] = P[v, 2]
            lf_depth[n_leaves] = levels - level
            lf_count[n_leaves] = j - i
            lf_area[n_leaves] = box_area(0, 0, 0, side, side, side)
        wpos += 1 + 3 * (j - i)
        n_leaves += 1
        i = j
    return n_nodes, n_leaves, np.uint32(0)


@nb.njit(cache=True, inline="always")
def _octant(P, i, level):
    """Octant of voxel ``i`` in its cell of level ``level + 1``: bit 0 = +x half, bit 1 = +y, bit 2 = +z."""
    return ((P[i, 0] >> level) & 1) | (((P[i, 1] >> level) & 1) << 1) | (((P[i, 2] >> level) & 1) << 2)


def _arrays(n_nodes, n_leaves, n_voxels):
    """The output arrays of :func:`_walk` for a tree of that many nodes, leaves and voxels."""
    return (np.empty((n_nodes, 8), dtype=np.uint32), np.empty(n_nodes, dtype=np.int32),
            np.empty(n_nodes, dtype=np.float64), np.empty(3 * n_voxels + n_leaves, dtype=np.uint16),
            np.empty(n_leaves, dtype=np.int32), np.empty(n_leaves, dtype=np.int32),
            np.empty(n_leaves, dtype=np.float64))


def octree_levels(dims):
    """Levels ``L`` of the octree over a grid: the root cell has side ``2**L >= max(dims)``."""
    return int(np.ceil(np.log2(max(int(max(dims)), 1))))


def build_octree(positions, dims):
    """Build an octree over voxels.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1, in any order (they are Morton-sorted
        here if they are not already, as voxel files and
        :func:`~accel.voxels.voxelize.voxelize` store them).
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
    root_cell : (6,) int64
        The power-of-two cube at the origin.
    """
    P = np.ascontiguousarray(positions, dtype=np.uint16)
    levels = octree_levels(dims)
    n_nodes, n_leaves, _ = _walk(P, levels, False, *_arrays(0, 0, 0))
    if n_nodes < 0:
        P = morton_decode(np.sort(morton_encode(P)))
        n_nodes, n_leaves, _ = _walk(P, levels, False, *_arrays(0, 0, 0))
    child, in_depth, in_area, words, lf_depth, lf_count, lf_area = _arrays(n_nodes, n_leaves, P.shape[0])
    _, _, root = _walk(P, levels, True, child, in_depth, in_area, words, lf_depth, lf_count, lf_area)
    side = 1 << levels
    records = NodeRecords(in_depth, in_area, lf_depth, lf_count, lf_area, box_area(0, 0, 0, side, side, side))
    root_cell = np.array([0, 0, 0, side, side, side], dtype=np.int64)
    return OCTREE_NODE.pack(child=child), words, int(root), records, root_cell
