"""The top-down builder shared by the BVH and the KD tree.

Both structures split a node's voxels in two by an axis-aligned plane and
differ only in how they choose it (:mod:`accel.builders.split_rules`), so one numba
loop builds both.  The rule is picked once per node by an integer code; the
per-voxel work (binning, partitioning) runs in the rules and in
:func:`~accel.builders.common.partition_voxels`.

The loop is iterative (an explicit stack, so no recursion limit), permutes a
private copy of the positions in place, and lays nodes out depth first with
child 0 directly after its parent.  For each interior node it records the
tight bounds of both children (what a BVH node stores) and the split plane
(what a KD node stores); the partition writes them straight into the
children's stack entries.  The order the partition leaves the voxels in is
the order of the voxels in the leaves, so it is part of the trees' bytes.

Each level of the tree costs one pass over its voxels for the BVH (the
partition, which also bounds both sides) and two for the KD tree (binning,
then the partition), except where a KD plane lies at the voxels' bounds and
cuts off empty space: the partition's outcome is known without looking at
the voxels there (:func:`_cut_empty_side`).

Nodes with more than :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels are split, and the
surface-area KD rule splits smaller ones where its cost says so.
The KD rules may leave a side without voxels; that side becomes an empty leaf,
and the other side's cell is strictly smaller than its parent's (the plane lies
strictly inside the cell) while holding the same voxels.  Cells are integer
boxes that hold at least one voxel, so such cuts can not go on forever, and the
build terminates.
"""

from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.builders.common import NodeRecords, bounds_of, box_area, partition_voxels
from accel.builders.layouts import BVH_NODE, KD_NODE, LEAF_FLAG, MAX_LEAF_VOXELS
from accel.builders.split_rules import MIDDLE, SURFACE, TRAVERSAL_COST, middle_split, sah_split
from accel.util.arrays import grown

# Columns of a stack entry: voxel range, slot in the parent (2 * parent + side, -1 for the root),
# depth, the voxels' tight bounds, the node's cell.
_S, _E, _SLOT, _DEPTH, _TIGHT, _CELL, _WIDTH = 0, 1, 2, 3, 4, 10, 16


@nb.njit(cache=True)
def _cut_empty_side(P, s, e, all_above, tight, st, lo_row, hi_row):
    """:func:`~accel.builders.common.partition_voxels` by a plane at the voxels' bounds, without looking at them.

    A plane at ``tight[axis]`` puts every voxel above it, a plane at
    ``tight[3 + axis] + 1`` every voxel below; the partition would leave the
    voxels in place below, and rotate them by one above (each voxel it
    examines is swapped with the last unexamined one).  Returns the split
    index.
    """
    full, empty = (hi_row, lo_row) if all_above else (lo_row, hi_row)
    for k in range(3):
        st[full, _TIGHT + k] = tight[k]
        st[full, _TIGHT + 3 + k] = tight[3 + k]
        st[empty, _TIGHT + k] = 65535
        st[empty, _TIGHT + 3 + k] = 0
    if not all_above:
        return e
    x, y, z = P[s, 0], P[s, 1], P[s, 2]
    for i in range(s, e - 1):
        P[i, 0] = P[i + 1, 0]
        P[i, 1] = P[i + 1, 1]
        P[i, 2] = P[i + 1, 2]
    P[e - 1, 0], P[e - 1, 1], P[e - 1, 2] = x, y, z
    return s


# Entries of the build's state (see _build_from), and of its area sums.
_TOP, _NODES, _LEAVES, _WPOS, _ROOT, _EMPTY = range(6)
_INTERIOR_AREA, _LEAF_COST = range(2)

# The largest depth a record holds (uint16).
_MAX_DEPTH = 65535

# Position words of the largest leaf.
_LEAF_WORDS = 3 * MAX_LEAF_VOXELS


@nb.njit(cache=True)
def _build_from(P, rule, state, sums, st, n8, n16, n32, at, in_depth, words, lf_depth, lf_count, counts):
    """Go on with the build from ``state`` until the stack is empty (True) or an array may be full (False).

    ``n8``, ``n16`` and ``n32`` are the nodes' bytes as rows of uint8, uint16
    and uint32, ``at`` the fields' offsets in them (see :func:`_node_views`).
    ``sums`` holds the interior nodes' areas summed and the leaves' areas times
    their voxel counts summed (:class:`~accel.builders.common.NodeRecords`).
    Kept apart from the growing of the arrays (:func:`_build`): numba
    compiles a loop that may replace an array it writes into far slower.
    """
    top, n_nodes, n_leaves = state[_TOP], state[_NODES], state[_LEAVES]
    wpos, root, empty_ref = state[_WPOS], state[_ROOT], state[_EMPTY]
    at_child, at_box, at_split, at_axis = at[_CHILD], at[_BOX], at[_SPLIT], at[_AXIS]
    flat = P.reshape(-1)
    tight = np.empty(6, dtype=np.int64)
    cell = np.empty(6, dtype=np.int64)
    while top > 0 and top < st.shape[0] and n_nodes < n32.shape[0] and n_leaves < lf_depth.shape[0]:
        top -= 1
        s, e = st[top, _S], st[top, _E]
        slot, depth = st[top, _SLOT], st[top, _DEPTH]
        for k in range(6):
            tight[k] = st[top, _TIGHT + k]
        if rule != MIDDLE:
            for k in range(6):
                cell[k] = st[top, _CELL + k]
        # The bounds of an empty side are not a box (lo 65535, hi 0); it adds its area times 0 voxels to the sums.
        if rule == MIDDLE:
            area = box_area(tight[0], tight[1], tight[2], tight[3] + 1, tight[4] + 1, tight[5] + 1)
        else:
            area = box_area(cell[0], cell[1], cell[2], cell[3], cell[4], cell[5])
        if depth > _MAX_DEPTH:
            raise ValueError("the tree is deeper than the 65535 levels its node records hold")
        split = e - s > MAX_LEAF_VOXELS
        # A split costs a step more than testing one voxel: a node of one voxel is a leaf without a search.
        if split or rule == SURFACE and e - s > 1:
            if rule == MIDDLE:
                a, plane = middle_split(tight)
            else:
                a, plane, cost = sah_split(P, s, e, tight, cell, counts, rule)
                # The surface-area rule splits a small node too where a step and its children's voxel tests
                # cost less than testing its voxels.
                split = split or a >= 0 and TRAVERSAL_COST + cost / area < e - s
        if not split:
            lf_depth[n_leaves] = depth
            lf_count[n_leaves] = e - s
            sums[_LEAF_COST] += area * (e - s)
            n_leaves += 1
            if e == s and empty_ref >= 0:
                # An empty side of a SAH split: a leaf of its own in the records, the one
                # count-0 leaf of the buffer (accel.builders.layouts) as reference.
                ref = empty_ref
            else:
                ref = LEAF_FLAG | wpos
                if e == s:
                    empty_ref = ref
                words[wpos] = e - s
                # The leaf's voxels lie one after another in the flat positions, as in the leaf.  Copying
                # as many as the largest leaf holds spares the loop a trip count that changes from leaf to
                # leaf; the words past this leaf are written again by the next one, or lie past the last
                # leaf, outside the buffer the build returns.
                w, v = np.uint64(wpos + 1), np.uint64(3 * s)
                if 3 * s + _LEAF_WORDS <= flat.shape[0] and wpos + 1 + _LEAF_WORDS <= words.shape[0]:
                    for k in range(np.uint64(_LEAF_WORDS)):
                        words[w + k] = flat[v + k]
                else:
                    for k in range(np.uint64(3 * (e - s))):
                        words[w + k] = flat[v + k]
                wpos += 1 + 3 * (e - s)
        else:
            node = n_nodes
            n_nodes += 1
            ref = node
            # Child 1 goes below child 0 on the stack so that child 0 is built next.
            if rule != MIDDLE and (plane == tight[a] or plane == tight[3 + a] + 1):
                m = _cut_empty_side(P, s, e, plane == tight[a], tight, st, top + 1, top)
            else:
                m = partition_voxels(flat, s, e, a, plane, st, top + 1, top, _TIGHT)
            n8[node, at_axis] = a
            if rule == MIDDLE:
                for k in range(6):
                    n16[node, at_box + k] = st[top + 1, _TIGHT + k]
                    n16[node, at_box + 6 + k] = st[top, _TIGHT + k]
            else:
                n16[node, at_split] = plane
            in_depth[node] = depth
            sums[_INTERIOR_AREA] += area
            for side in range(2):
                row = top + 1 - side
                st[row, _S] = s if side == 0 else m
                st[row, _E] = m if side == 0 else e
                st[row, _SLOT] = 2 * node + side
                st[row, _DEPTH] = depth + 1
                if rule != MIDDLE:
                    for k in range(6):
                        st[row, _CELL + k] = cell[k]
                    st[row, _CELL + a + 3 * (1 - side)] = plane
            top += 2
        if slot < 0:
            root = ref
        else:
            n32[slot >> 1, at_child + (slot & 1)] = ref
    state[_TOP], state[_NODES], state[_LEAVES] = top, n_nodes, n_leaves
    state[_WPOS], state[_ROOT], state[_EMPTY] = wpos, root, empty_ref
    return top == 0


# Entries of a node layout's field offsets (see _node_views).
_CHILD, _BOX, _SPLIT, _AXIS = range(4)


def _node_views(nodes):
    """The nodes' bytes as (I, size) uint8, (I, size / 2) uint16 and (I, size / 4) uint32 rows.

    Sizes are multiples of 4 (:class:`~accel.builders.layouts.NodeLayout`), so
    each field is whole scalars of its own kind in one of them.
    """
    raw = nodes.view(np.uint8).reshape(nodes.shape[0], nodes.dtype.itemsize)
    return raw, raw.view(np.uint16), raw.view(np.uint32)


def _field_offsets(layout):
    """The offsets of a layout's fields in units of their own scalars (0 where it has no such field)."""
    fields = layout.dtype.fields
    at = np.zeros(4, dtype=np.int64)
    for entry, name in ((_CHILD, "child"), (_BOX, "box"), (_SPLIT, "split"), (_AXIS, "axis")):
        if name in fields:
            dtype, offset = fields[name][:2]
            at[entry] = offset // dtype.base.itemsize
    return at


def _grown_nodes(nodes, rows):
    """A copy of ``nodes`` with ``rows`` rows, the first of them ``nodes``', the padding zero."""
    out = np.zeros(rows, dtype=nodes.dtype)
    out[:nodes.shape[0]] = nodes
    return out


def _build(P, root_cell, rule, cap):
    """The build; ``cap`` is the first size of the nodes' and leaves' arrays and of the stack (grown on demand).

    The arrays are numpy's (see :func:`accel.util.arrays.grown`).  Growing
    one holds the old and the new copy at once, so the first size should
    rather be too large: memory the build does not write is never resident.
    """
    n = P.shape[0]
    # Leaves hold at most MAX_LEAF_VOXELS voxels and one count-0 leaf serves all empty ones, so
    # the leaf buffer holds at most four words per voxel and one: made that large, it is only
    # resident where written.  The nodes are written in their layout's bytes, zeroed so that the
    # padding is.
    layout = BVH_NODE if rule == MIDDLE else KD_NODE
    at = _field_offsets(layout)
    nodes = np.zeros(cap, dtype=layout.dtype)
    in_depth = np.empty(cap, dtype=np.uint16)
    words = np.empty(4 * n + 1, dtype=np.uint16)
    lf_depth = np.empty(cap + 1, dtype=np.uint16)
    lf_count = np.empty(cap + 1, dtype=np.uint8)
    sums = np.zeros(2, dtype=np.float64)
    counts = np.empty((3, 32), dtype=np.int64)
    st = np.empty((min(cap, 64) + 1, _WIDTH), dtype=np.int64)
    root_tight = bounds_of(P)
    st[0, [_S, _E, _SLOT, _DEPTH]] = 0, n, -1, 0
    st[0, _TIGHT:_TIGHT + 6] = root_tight
    st[0, _CELL:_CELL + 6] = root_cell
    state = np.zeros(6, dtype=np.int64)
    state[_TOP] = 1
    state[_EMPTY] = -1
    while not _build_from(P, rule, state, sums, st, *_node_views(nodes), at, in_depth, words, lf_depth, lf_count,
                          counts):
        if state[_TOP] >= st.shape[0]:
            st = grown(st, 2 * st.shape[0])
        if state[_NODES] >= nodes.shape[0]:
            rows = 2 * nodes.shape[0]
            nodes = _grown_nodes(nodes, rows)
            in_depth = grown(in_depth, rows)
        if state[_LEAVES] >= lf_depth.shape[0]:
            rows = 2 * lf_depth.shape[0]
            lf_depth, lf_count = grown(lf_depth, rows), grown(lf_count, rows)
    n_nodes, n_leaves, wpos = state[_NODES], state[_LEAVES], state[_WPOS]
    return (nodes[:n_nodes], in_depth[:n_nodes], words[:wpos], int(state[_ROOT]), lf_depth[:n_leaves],
            lf_count[:n_leaves], sums, root_tight)


@dataclass(frozen=True)
class BinaryBuild:
    """The arrays of a finished binary build (see :func:`build_binary`).

    ``nodes`` (I,) of :data:`~accel.builders.layouts.BVH_NODE` dtype for
    MIDDLE (both children's inclusive bounds, the axis) and of
    :data:`~accel.builders.layouts.KD_NODE` dtype for the KD rules (the split plane,
    the axis), the leaf buffer ``words``, the ``root`` reference, the node
    ``records`` and ``tight``, the voxels' inclusive bounds (6,) int64 (lo x,
    y, z, hi x, y, z).
    """

    nodes: np.ndarray
    words: np.ndarray
    root: int
    records: NodeRecords
    tight: np.ndarray


def build_binary(positions, root_cell, rule, capacity=None):
    """Run the shared top-down build.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1.
    root_cell : (6,) int
        The root's cell, corners ``lo x, y, z, hi x, y, z``.
    rule : {split_rules.MIDDLE, split_rules.VOLUME, split_rules.SURFACE}
        The split rule.  The node records sum the areas of the voxels'
        bounds for MIDDLE (a BVH node's box) and of the nodes' cells for the KD rules
        (a KD node's cell); an empty leaf adds nothing.
    capacity : int, optional
        First size of the arrays that grow during the build (default N for
        the BVH, which has at most N leaves, and 2 N for the KD tree, whose
        empty leaves and cuts make up to about N of each on the real scenes);
        any size gives the same tree.

    Returns
    -------
    BinaryBuild
    """
    P = np.array(positions, dtype=np.uint16, order="C")
    cell = np.asarray(root_cell, dtype=np.int64)
    if capacity is None:
        capacity = P.shape[0] if rule == MIDDLE else 2 * P.shape[0]
    nodes, idep, words, root, ldep, lcnt, sums, tight = _build(P, cell, rule, max(int(capacity), 1))
    root_area = box_area(*tight[:3], *(tight[3:] + 1)) if rule == MIDDLE else box_area(*cell)
    records = NodeRecords(idep, ldep, lcnt, float(sums[_INTERIOR_AREA]), float(sums[_LEAF_COST]), root_area)
    return BinaryBuild(nodes, words, int(root), records, tight)
