"""The top-down builder shared by the BVH and the KD tree.

Both structures split a node's voxels in two by an axis-aligned plane and
differ only in how they choose it (:mod:`accel.builders.split_rules`), so one numba
loop builds both.  The rule is picked once per node by an integer code; the
per-voxel work (binning, partitioning) runs in the rules and in
:func:`~accel.builders.common.partition`.

The loop is iterative (an explicit stack, so no recursion limit), permutes a
private copy of the positions in place, and lays nodes out depth first with
child 0 directly after its parent.  For each interior node it records the
tight bounds of both children (what a BVH node stores) and the split plane
(what a KD node stores).

Nodes with more than :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels are split.
The SAH rule may leave a side without voxels; that side becomes an empty leaf,
and the other side's cell is strictly smaller than its parent's (the plane lies
strictly inside the cell) while holding the same voxels.  Cells are integer
boxes that hold at least one voxel, so such cuts can not go on forever, and the
build terminates.
"""

from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.builders.common import (
    NodeRecords,
    add_leaf,
    bounds_of,
    box_area,
    emit_leaf,
    leaf_words_guess,
    leaves_guess,
    partition,
    record_leaf,
)
from accel.util.arrays import grow
from accel.builders.layouts import MAX_LEAF_VOXELS
from accel.builders.split_rules import MIDDLE, middle_split, sah_split


@nb.njit(cache=True)
def _build(P, root_cell, rule):
    n = P.shape[0]
    cap = max(n // MAX_LEAF_VOXELS, 1)
    child = np.empty((cap, 2), dtype=np.uint32)
    box = np.empty((cap, 2, 6), dtype=np.uint16)
    split = np.empty(cap, dtype=np.uint16)
    axis = np.empty(cap, dtype=np.uint8)
    in_depth = np.empty(cap, dtype=np.int32)
    in_area = np.empty((cap, 2), dtype=np.float64)
    words = np.empty(leaf_words_guess(n), dtype=np.uint16)
    lf_depth = np.empty(leaves_guess(n), dtype=np.int32)
    lf_count = np.empty(leaves_guess(n), dtype=np.int32)
    lf_area = np.empty((leaves_guess(n), 2), dtype=np.float64)

    st_range = np.empty((64, 2), dtype=np.int64)
    st_slot = np.empty(64, dtype=np.int64)
    st_depth = np.empty(64, dtype=np.int32)
    st_tight = np.empty((64, 6), dtype=np.int64)
    st_cell = np.empty((64, 6), dtype=np.int64)
    st_range[0, 0] = 0
    st_range[0, 1] = n
    st_slot[0] = -1
    st_depth[0] = 0
    st_tight[0] = bounds_of(P, 0, n)
    st_cell[0] = root_cell
    top = 1
    n_nodes = 0
    n_leaves = 0
    wpos = 0
    root = np.uint32(0)
    have_empty = False
    empty_ref = np.uint32(0)
    lb = np.empty(6, dtype=np.int64)
    hb = np.empty(6, dtype=np.int64)
    tight = np.empty(6, dtype=np.int64)
    cell = np.empty(6, dtype=np.int64)
    while top > 0:
        top -= 1
        s, e = st_range[top, 0], st_range[top, 1]
        slot, depth = st_slot[top], st_depth[top]
        tight[:] = st_tight[top]
        cell[:] = st_cell[top]
        # The bounds of an empty side are not a box (lo 65535, hi 0); its record says 0.
        tight_area = box_area(tight[0], tight[1], tight[2], tight[3] + 1, tight[4] + 1, tight[5] + 1)
        cell_area = box_area(cell[0], cell[1], cell[2], cell[3], cell[4], cell[5])
        if e == s:
            # An empty side of a SAH split: a leaf of its own in the records,
            # the one count-0 leaf of the buffer (accel.builders.layouts) as reference.
            if not have_empty:
                words = grow(words, wpos + 1)
                empty_ref, wpos = emit_leaf(words, wpos, P, s, e)
                have_empty = True
            ref = empty_ref
            lf_depth, lf_count, lf_area, n_leaves = record_leaf(
                lf_depth, lf_count, lf_area, n_leaves, depth, 0, 0.0, cell_area)
        elif e - s <= MAX_LEAF_VOXELS:
            ref, words, wpos, lf_depth, lf_count, lf_area, n_leaves = add_leaf(
                words, wpos, lf_depth, lf_count, lf_area, n_leaves, P, s, e, depth, tight_area, cell_area)
        else:
            if n_nodes == child.shape[0]:
                child = grow(child, n_nodes + 1)
                box = grow(box, n_nodes + 1)
                split = grow(split, n_nodes + 1)
                axis = grow(axis, n_nodes + 1)
                in_depth = grow(in_depth, n_nodes + 1)
                in_area = grow(in_area, n_nodes + 1)
            node = n_nodes
            n_nodes += 1
            ref = np.uint32(node)
            if rule == MIDDLE:
                a, plane = middle_split(P, s, e, tight, cell)
            else:
                a, plane = sah_split(P, s, e, tight, cell)
            m = partition(P, s, e, a, plane, lb, hb)
            axis[node] = a
            split[node] = plane
            for k in range(6):
                box[node, 0, k] = lb[k]
                box[node, 1, k] = hb[k]
            in_depth[node] = depth
            in_area[node, 0] = tight_area
            in_area[node, 1] = cell_area
            if top + 2 > st_range.shape[0]:
                st_range = grow(st_range, top + 2)
                st_slot = grow(st_slot, top + 2)
                st_depth = grow(st_depth, top + 2)
                st_tight = grow(st_tight, top + 2)
                st_cell = grow(st_cell, top + 2)
            # Child 1 goes below child 0 on the stack so that child 0 is built next.
            for side, lo_s, hi_s, bnd in ((1, m, e, hb), (0, s, m, lb)):
                st_range[top, 0], st_range[top, 1] = lo_s, hi_s
                st_slot[top] = 2 * node + side
                st_depth[top] = depth + 1
                st_tight[top] = bnd
                st_cell[top] = cell
                st_cell[top, a + 3 * (1 - side)] = plane
                top += 1
        if slot < 0:
            root = ref
        else:
            child[slot // 2, slot % 2] = ref
    return (child[:n_nodes], box[:n_nodes], split[:n_nodes], axis[:n_nodes], in_depth[:n_nodes],
            in_area[:n_nodes], words[:wpos], root, lf_depth[:n_leaves], lf_count[:n_leaves], lf_area[:n_leaves])


@dataclass(frozen=True)
class BinaryBuild:
    """The arrays of a finished binary build (see :func:`build_binary`).

    ``child`` (I, 2) uint32, ``box`` (I, 12) uint16 (both children's
    inclusive bounds), ``split`` (I,) uint16, ``axis`` (I,) uint8, the leaf
    buffer ``words``, the ``root`` reference and the node ``records``.
    """

    child: np.ndarray
    box: np.ndarray
    split: np.ndarray
    axis: np.ndarray
    words: np.ndarray
    root: int
    records: NodeRecords


def build_binary(positions, root_cell, rule):
    """Run the shared top-down build.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1.
    root_cell : (6,) int
        The root's cell, corners ``lo x, y, z, hi x, y, z``.
    rule : {split_rules.MIDDLE, split_rules.SAH}
        The split rule.  The node records carry the areas of the voxels'
        bounds for MIDDLE (a BVH node's box) and of the nodes' cells for SAH
        (a KD node's cell); an empty leaf's box area is 0.

    Returns
    -------
    BinaryBuild
    """
    P = np.array(positions, dtype=np.uint16, order="C")
    cell = np.asarray(root_cell, dtype=np.int64)
    child, box, split, axis, idep, iarea, words, root, ldep, lcnt, larea = _build(P, cell, rule)
    col = 0 if rule == MIDDLE else 1
    if rule == MIDDLE:
        lo, hi = positions.min(axis=0).astype(np.int64), positions.max(axis=0).astype(np.int64) + 1
        root_area = box_area(*lo, *hi)
    else:
        root_area = box_area(*cell)
    records = NodeRecords(idep, iarea[:, col], ldep, lcnt, larea[:, col], root_area)
    return BinaryBuild(child, box.reshape(-1, 12), split, axis, words, int(root), records)
