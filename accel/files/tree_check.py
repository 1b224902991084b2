"""The check a tree is put through when it is loaded: one pass over its nodes from the root (numba).

A tree file is uploaded to a device as it is, and the kernels follow its
references without bounds checks: a reference past a buffer's end reads
another process's memory or crashes, and one that points back up never ends.
So a loaded tree must be one the builders could have made (see
:mod:`accel.builders.layouts`):

- every child reference is an interior node in range or a leaf whose header
  and voxels lie in the leaf buffer (the octree's empty octants are
  ``EMPTY_CHILD``);
- every interior node is reached exactly once from the root (a tree: no
  cycle, no sharing, nothing unreachable); the sparse voxel DAG's nodes at
  least once, and shared ones are checked again wherever they lie in a
  smaller cell than before (a cycle then runs past the depth rule below);
- a leaf holds 1 to :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels
  (the KD tree's empty leaves 0), each inside the grid and inside the region
  of the node that holds it (the BVH's box stored in its parent, the KD
  tree's, octree's and DAG's cell, whose corner the latter two's positions
  are relative to), as the kernels' box and cell tests assume (a DAG's node
  is walked again only where it lies deeper than before, so its leaves are
  checked against the grid at those places only: every place would unfold
  the DAG, so a forged DAG may make a hit outside the grid, though nothing
  is read out of bounds);
- split axes are 0, 1 or 2 and a KD split lies strictly inside its cell;
- the octree's and the DAG's root cell is a power-of-two cube and no interior node lies
  deeper than its side allows (each level halves the cell; the kernel shifts
  by the level); no wide BVH's interior node lies deeper than its kernel's
  restart trail holds, and no scale exponent passes 16 (a box corner is then
  below 2**24, exact as the kernel's float).

The first rule broken names the node (or the root) and what is wrong.  Page
checksums and the file's digest (:mod:`accel.files.tree_files`) catch damage
that leaves a valid tree; this pass catches the rest, forged or written by
other code.
"""

import numba as nb
import numpy as np

from accel.builders.layouts import EMPTY_CHILD, LAYOUTS, LEAF_FLAG, MAX_LEAF_VOXELS
from accel.builders.wide_bvh import TRAIL_LEVELS, WIDE_STRUCTURES

_STRUCTURE = {"bvh": 0, "kd": 1, "octree": 2, "svdag": 3, "bvh4": 4, "bvh8": 8}
"""The walk's code of each structure: a wide BVH's is its width."""

# Error codes of _walk, and the words of each (the node, the slot, the value are filled in).
(_OK, _REF, _SHARED, _LEAF_WORDS, _LEAF_COUNT, _VOXEL_GRID, _VOXEL_REGION, _AXIS, _SPLIT, _DEPTH, _ORPHAN, _TRAIL,
 _EXPONENT) = range(13)
_MESSAGES = {
    _REF: "child {slot} refers to node {value}, past the {n_nodes} interior nodes",
    _SHARED: "child {slot} refers to node {value}, reached before from another node (a tree's nodes have one parent)",
    _LEAF_WORDS: "child {slot} is a leaf at word {value}, whose voxels run past the {n_words} words of the leaf buffer",
    _LEAF_COUNT: "child {slot} is a leaf of {value} voxels; a leaf holds {least} to 8",
    _VOXEL_GRID: "child {slot} is a leaf holding voxel {value}, outside the {dims} grid",
    _VOXEL_REGION: "child {slot} is a leaf holding voxel {value}, outside the region of its node",
    _AXIS: "split axis {value}; expected 0, 1 or 2",
    _SPLIT: "split plane {value} is not strictly inside the node's cell",
    _DEPTH: "child {slot} at depth {value} lies deeper than the root cell's side allows",
    _ORPHAN: "is not reached from the root",
    _TRAIL: "child {slot} at depth {value} lies deeper than the kernel's restart trail holds",
    _EXPONENT: "scale exponent {value}; at most 16",
}


@nb.njit(cache=True)
def _leaf(leaves, ref, kd, relative, lo, hi, dims):
    """``(code, value)`` of a leaf reference whose voxels must lie in ``lo .. hi`` (exclusive) and the grid;
    ``relative``: its positions are from ``lo`` (the voxel named is then the grid position)."""
    w = np.int64(ref & ~LEAF_FLAG)
    if w >= leaves.shape[0]:
        return _LEAF_WORDS, w
    count = np.int64(leaves[w])
    if count > MAX_LEAF_VOXELS or (count == 0 and not kd):
        return _LEAF_COUNT, count
    if w + 1 + 3 * count > leaves.shape[0]:
        return _LEAF_WORDS, w
    for v in range(count):
        inside_grid = True
        inside = True
        packed = np.int64(0)
        for k in range(3):
            c = np.int64(leaves[w + 1 + 3 * v + k]) + (lo[k] if relative else 0)
            inside_grid &= c < dims[k]
            inside &= lo[k] <= c < hi[k]
            packed = (packed << 16) | (c & 0xFFFF)
        if not inside_grid:
            return _VOXEL_GRID, packed
        if not inside:
            return _VOXEL_REGION, packed
    return _OK, 0


@nb.njit(cache=True)
def _walk(structure, words, halves, bytes_, size, n_nodes, leaves, root, root_cell, dims, max_depth):
    """``(code, node, slot, value)`` of the first rule broken (node -1: the root reference), or ``_OK``.

    ``words``, ``halves`` and ``bytes_`` are the interior buffer as uint32, uint16 and uint8, ``size`` a node's
    bytes.  Leaves are checked where their parent names them; interior nodes wait on a stack of (reference,
    depth, region lo x, y, z, hi x, y, z).  ``seen`` holds one more than the deepest depth a node was met at.
    """
    kd = structure == 1
    cells = structure == 2 or structure == 3
    dag = structure == 3
    width = structure if structure >= 4 else 8 if cells else 2
    region = np.empty(6, dtype=np.int64)
    if root & LEAF_FLAG:
        code, value = _leaf(leaves, root, kd, cells, root_cell[:3], root_cell[3:], dims)
        if code == _OK and n_nodes > 0:
            # A leaf root reaches no interior node: any there are hang off nothing.
            return _ORPHAN, 0, 0, 0
        return code, -1, 0, value
    if root >= n_nodes:
        return _REF, -1, 0, root
    seen = np.zeros(n_nodes, dtype=np.uint8)
    seen[root] = 1
    stack = np.empty((64, 8), dtype=np.int64)
    stack[0, 0], stack[0, 1] = root, 0
    stack[0, 2:] = root_cell
    top = 1
    lo, hi = np.empty(3, dtype=np.int64), np.empty(3, dtype=np.int64)
    while top > 0:
        top -= 1
        node, depth = stack[top, 0], stack[top, 1]
        # Copied into arrays made once: an array made per node costs more than the node's checks.
        for k in range(3):
            lo[k], hi[k] = stack[top, 2 + k], stack[top, 5 + k]
        base = node * size
        axis = np.int64(0)
        split = np.int64(0)
        if width > 2:
            if depth + 1 > max_depth:
                return _DEPTH if cells else _TRAIL, node, 0, depth + 1
            for k in range(3 if not cells else 0):
                if bytes_[base + 4 * width + 6 + k] > 16:
                    return _EXPONENT, node, k, np.int64(bytes_[base + 4 * width + 6 + k])
        else:
            axis = np.int64(bytes_[base + (32 if structure == 0 else 10)])
            if axis > 2:
                return _AXIS, node, 0, axis
            if kd:
                split = np.int64(halves[(base + 8) // 2])
                if not lo[axis] < split < hi[axis]:
                    return _SPLIT, node, 0, split
        for c in range(width):
            child = np.int64(words[base // 4 + c])
            if width > 2 and child == EMPTY_CHILD:
                continue
            # The child's region: the box its parent stores (BVH, inclusive bounds; a wide BVH's, in its frame),
            # or its part of the cell.
            for k in range(3):
                region[k], region[3 + k] = lo[k], hi[k]
            if structure == 0:
                for k in range(6):
                    region[k] = np.int64(halves[(base + 8) // 2 + 6 * c + k]) + (1 if k >= 3 else 0)
            elif kd:
                region[3 + axis if c == 0 else axis] = split
            elif not cells:
                for k in range(3):
                    origin, e = np.int64(halves[(base + 4 * width) // 2 + k]), np.int64(bytes_[base + 4 * width + 6 + k])
                    region[k] = origin + (np.int64(bytes_[base + 4 * width + 9 + 3 * c + k]) << e)
                    region[3 + k] = origin + (np.int64(bytes_[base + 7 * width + 9 + 3 * c + k]) << e)
            else:
                half = (hi[0] - lo[0]) // 2
                for k in range(3):
                    region[k] = lo[k] + half * ((c >> k) & 1)
                    region[3 + k] = region[k] + half
            if child & LEAF_FLAG:
                code, value = _leaf(leaves, child, kd, cells, region[:3], region[3:], dims)
                if code != _OK:
                    return code, node, c, value
                continue
            if child >= n_nodes:
                return _REF, node, c, child
            if seen[child] and not dag:
                return _SHARED, node, c, child
            # A DAG's node met before in a cell as small or smaller: its leaves fit this one.
            if seen[child] >= depth + 2:
                continue
            seen[child] = np.uint8(depth + 2)
            if top == stack.shape[0]:
                grown = np.empty((2 * top, 8), dtype=np.int64)
                grown[:top] = stack
                stack = grown
            stack[top, 0], stack[top, 1] = child, depth + 1
            for k in range(6):
                stack[top, 2 + k] = region[k]
            top += 1
    for node in range(n_nodes):
        if not seen[node]:
            return _ORPHAN, node, 0, 0
    return _OK, 0, 0, 0


def check_tree(tree, shown):
    """Raise :class:`~accel.util.errors.InputError` naming ``shown`` (the file) and the first node that breaks
    a rule of the module docstring; return ``tree`` if none does.

    Parameters
    ----------
    tree : accel.builders.trees.Tree
    shown : str
        The file as the message names it.
    """
    from accel.util.errors import InputError

    layout = LAYOUTS[tree.structure]
    raw = np.ascontiguousarray(tree.nodes).view(np.uint8).reshape(-1)
    cell = np.asarray(tree.root_cell, dtype=np.int64)
    dims = np.asarray(tree.dims, dtype=np.int64)
    max_depth = TRAIL_LEVELS.get(WIDE_STRUCTURES.get(tree.structure), 0)
    if tree.structure in ("octree", "svdag"):
        side = cell[3] - cell[0]
        if np.any(cell[:3] != 0) or np.any(cell[3:] != side) or side < 1 or side & (side - 1):
            raise InputError(f"{shown}: root_cell {cell.tolist()} is not a power-of-two cube at the origin, as an "
                             "octree's is")
        max_depth = int(side).bit_length() - 1
    code, node, slot, value = _walk(_STRUCTURE[tree.structure], raw.view(np.uint32), raw.view(np.uint16), raw,
                                    layout.size, len(tree.nodes), np.asarray(tree.leaves, dtype=np.uint16),
                                    np.int64(tree.root), cell, dims, max_depth)
    if code == _OK:
        return tree
    if code in (_VOXEL_GRID, _VOXEL_REGION):
        value = f"({value >> 32}, {(value >> 16) & 0xFFFF}, {value & 0xFFFF})"
    text = _MESSAGES[code].format(slot=slot, value=value, n_nodes=len(tree.nodes), n_words=len(tree.leaves),
                                  least=0 if tree.structure == "kd" else 1, dims=" x ".join(map(str, dims)))
    where = "the root reference" if node < 0 else f"interior node {node}"
    if node < 0:
        text = text.replace("child 0 ", "").replace("child 0", "")
    raise InputError(f"{shown}: a damaged {tree.structure} tree: {where}: {text}")
