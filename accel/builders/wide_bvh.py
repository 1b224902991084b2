"""Wide BVHs (BVH4, BVH8) with quantised child boxes, collapsed from the binary voxel BVH.

The collapse is greedy, not SAH-optimal (Ylitie, Karras & Laine 2017 choose
each node's children by dynamic programming over the SAH): a wide node starts
from a binary node's two children and, while it has fewer than ``width`` and
one of them is an interior node, replaces the interior child of the largest
box surface (the first such in child order on a tie) by its two children, in
its place.  Leaves stay the binary BVH's, word for word, in its leaf buffer.
Wide nodes are numbered depth first from the root (node 0), child 0 first.

Every child box is stored in the node's local frame, as in the 2017 paper:
the node's box has lower corner ``origin`` (the voxels' lower bounds, grid
units), and per axis a scale ``2**exponent``, the smallest power of two at
which the node's extent spans at most 255 steps; a child's box is
``origin + lo * scale`` to ``origin + hi * scale`` (exclusive), ``lo`` rounded
down and ``hi`` up, 8 bits each.  So a quantised box always holds its
child's voxels (conservative), and exceeds the exact box by less than one
step per side; where the node spans at most 255 voxels on an axis, it is
exact on that axis.  Unused child slots hold
:data:`~accel.builders.layouts.EMPTY_CHILD` and zero planes.

Siblings' exact boxes are separated by the binary splits between them, but
rounding may make quantised siblings overlap: the first leaf hit need not be
the nearest, and a distance does not tell what is done, so the kernel keeps
the nearest hit and restarts by a trail (``wide_bvh_traverse.h``).
"""

from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.builders.common import NodeRecords, box_area
from accel.builders.layouts import BVH4_NODE, BVH8_NODE, EMPTY_CHILD, LEAF_FLAG
from accel.util.errors import InputError

WIDE_STRUCTURES = {"bvh4": 4, "bvh8": 8}
"""The wide BVHs' structure names and widths."""

WIDE_LAYOUTS = {4: BVH4_NODE, 8: BVH8_NODE}
"""The node layout of each width."""

TRAIL_LEVELS = {w: 63 // (w - 1).bit_length() for w in WIDE_LAYOUTS}
"""Interior levels the kernel's restart trail holds (``wide_bvh_traverse.h``: a child's place in
``log2(width)`` bits a level, in 63 bits): 31 for BVH4, 21 for BVH8."""

_STEPS = 255


@dataclass(frozen=True)
class WideBVH:
    """A wide BVH (:func:`build_wide_bvh`).

    Attributes
    ----------
    nodes : (I,) array of ``WIDE_LAYOUTS[width]`` dtype
    leaves : (W,) uint16
        The binary BVH's leaf buffer, unchanged.
    root : int
        Child reference of the root.
    records : NodeRecords
        Depths in the wide tree and sums of the quantised boxes' areas (the root's: the exact voxel bounds).
    """

    nodes: np.ndarray
    leaves: np.ndarray
    root: int
    records: NodeRecords


@nb.njit(cache=True)
def _exponent(extent):
    """The smallest ``e >= 0`` with ``ceil(extent / 2**e) <= 255``."""
    e = 0
    while (extent + (1 << e) - 1) >> e > _STEPS:
        e += 1
    return e


@nb.njit(cache=True)
def _collapse(child, box, root, width):
    """The wide tree of a binary BVH, its nodes in depth-first order.

    ``child`` (I, 2) and ``box`` (I, 12) are the binary nodes' child references and inclusive child bounds,
    ``root`` an interior binary node.  Returns per wide node its
    children as binary references, their exact boxes (lo, hi exclusive), its depth, and the binary node it
    was made from.
    """
    n = child.shape[0]
    refs = np.full((n, width), EMPTY_CHILD, dtype=np.int64)
    boxes = np.zeros((n, width, 6), dtype=np.int64)
    depth = np.zeros(n, dtype=np.int64)
    made_from = np.zeros(n, dtype=np.int64)
    # Pending binary nodes: (binary index, depth).
    stack = np.empty((n + 1, 2), dtype=np.int64)
    stack[0, 0], stack[0, 1] = root, 0
    top, k = 1, 0
    while top:
        top -= 1
        b = stack[top, 0]
        made_from[k], depth[k] = b, stack[top, 1]
        for c in range(2):
            refs[k, c] = child[b, c]
            for j in range(3):
                boxes[k, c, j] = box[b, 6 * c + j]
                boxes[k, c, 3 + j] = box[b, 6 * c + 3 + j] + 1
        count = 2
        while count < width:
            best, best_area = -1, -1.0
            for c in range(count):
                if not refs[k, c] & LEAF_FLAG:
                    a = box_area(boxes[k, c, 0], boxes[k, c, 1], boxes[k, c, 2], boxes[k, c, 3], boxes[k, c, 4],
                                 boxes[k, c, 5])
                    if a > best_area:
                        best, best_area = c, a
            if best < 0:
                break
            g = refs[k, best]
            # Its two children take its place: the later siblings move up one slot.
            for c in range(count, best + 1, -1):
                refs[k, c] = refs[k, c - 1]
                boxes[k, c] = boxes[k, c - 1]
            for c in range(2):
                refs[k, best + c] = child[g, c]
                for j in range(3):
                    boxes[k, best + c, j] = box[g, 6 * c + j]
                    boxes[k, best + c, 3 + j] = box[g, 6 * c + 3 + j] + 1
            count += 1
        # Interior children wait their turn, the first on top.
        for c in range(count - 1, -1, -1):
            if not refs[k, c] & LEAF_FLAG:
                stack[top, 0], stack[top, 1] = refs[k, c], depth[k] + 1
                top += 1
        k += 1
    return refs[:k], boxes[:k], depth[:k], made_from[:k]


@nb.njit(cache=True)
def _quantise(refs, boxes, depth, made_from, n_binary, leaf_words, root_area):
    """The wide nodes' fields (child references, origins, exponents, planes) and the records' arrays."""
    m, width = refs.shape[0], refs.shape[1]
    wide = np.full(n_binary, -1, dtype=np.int64)
    for k in range(m):
        wide[made_from[k]] = k
    origin = np.zeros((m, 3), dtype=np.uint16)
    exponent = np.zeros((m, 3), dtype=np.uint8)
    lo = np.zeros((m, width * 3), dtype=np.uint8)
    hi = np.zeros((m, width * 3), dtype=np.uint8)
    out = np.full((m, width), EMPTY_CHILD, dtype=np.uint32)
    in_area = np.empty(m, dtype=np.float64)
    in_area[0] = root_area
    n_leaves = 0
    for k in range(m):
        for c in range(width):
            n_leaves += refs[k, c] != EMPTY_CHILD and (refs[k, c] & LEAF_FLAG) != 0
    lf_depth = np.empty(n_leaves, dtype=np.int32)
    lf_count = np.empty(n_leaves, dtype=np.int32)
    lf_area = np.empty(n_leaves, dtype=np.float64)
    corner = np.empty(6, dtype=np.float64)
    leaf = 0
    for k in range(m):
        for j in range(3):
            lo_k, hi_k = np.int64(1) << 40, np.int64(0)
            for c in range(width):
                if refs[k, c] != EMPTY_CHILD:
                    lo_k = min(lo_k, boxes[k, c, j])
                    hi_k = max(hi_k, boxes[k, c, 3 + j])
            origin[k, j] = lo_k
            exponent[k, j] = _exponent(hi_k - lo_k)
        for c in range(width):
            r = refs[k, c]
            if r == EMPTY_CHILD:
                continue
            for j in range(3):
                e = np.int64(exponent[k, j])
                o = np.int64(origin[k, j])
                a, z = (boxes[k, c, j] - o) >> e, (boxes[k, c, 3 + j] - o + (np.int64(1) << e) - 1) >> e
                lo[k, 3 * c + j], hi[k, 3 * c + j] = a, z
                corner[j], corner[3 + j] = o + (a << e), o + (z << e)
            area = box_area(corner[0], corner[1], corner[2], corner[3], corner[4], corner[5])
            if r & LEAF_FLAG:
                out[k, c] = r
                lf_depth[leaf], lf_count[leaf], lf_area[leaf] = depth[k] + 1, leaf_words[r & ~LEAF_FLAG], area
                leaf += 1
            else:
                out[k, c] = wide[r]
                in_area[wide[r]] = area
    return out, origin, exponent, lo, hi, in_area, lf_depth, lf_count, lf_area


def build_wide_bvh(nodes, leaves, root, root_cell, width):
    """Collapse a binary voxel BVH into a ``width``-wide one with quantised child boxes (module docstring).

    Parameters
    ----------
    nodes : (I,) array of :data:`~accel.builders.layouts.BVH_NODE` dtype
    leaves : (W,) uint16
    root : int
    root_cell : (6,) int64
        The binary BVH's buffers, root reference and root box (:func:`~accel.builders.bvh.build_bvh`).
    width : {4, 8}

    Returns
    -------
    WideBVH

    Raises
    ------
    InputError
        If the tree is deeper than :data:`TRAIL_LEVELS` allows.
    """
    layout = WIDE_LAYOUTS[width]
    root_cell = np.asarray(root_cell, dtype=np.int64)
    root_area = box_area(*root_cell)
    if root & LEAF_FLAG:
        count = int(leaves[root & ~LEAF_FLAG])
        records = NodeRecords(np.zeros(0, np.int32), np.zeros(1, np.int32), np.array([count], np.int32), 0.0,
                              root_area * count, root_area)
        return WideBVH(np.zeros(0, dtype=layout.dtype), leaves, int(root), records)
    child = np.ascontiguousarray(nodes["child"], dtype=np.int64).reshape(-1, 2)
    box = np.ascontiguousarray(nodes["box"], dtype=np.int64).reshape(-1, 12)
    refs, boxes, depth, made_from = _collapse(child, box, int(root), width)
    if depth.max() >= TRAIL_LEVELS[width]:
        raise InputError(f"the bvh{width} tree of this grid has {depth.max() + 1} levels of interior nodes, more "
                         f"than the {TRAIL_LEVELS[width]} its kernel's restart trail holds; lower the resolution")
    out, origin, exponent, lo, hi, in_area, lf_depth, lf_count, lf_area = _quantise(
        refs, boxes, depth, made_from, len(child), np.ascontiguousarray(leaves, dtype=np.uint16), root_area)
    packed = layout.pack(child=out, origin=origin, exponent=exponent, lo=lo, hi=hi)
    records = NodeRecords(depth.astype(np.int32), lf_depth, lf_count, float(in_area.sum()),
                          float((lf_area * lf_count).sum()), root_area)
    return WideBVH(packed, leaves, 0, records)
