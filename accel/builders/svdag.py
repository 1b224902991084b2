"""Sparse voxel DAG (Kämpe, Sintorn & Assarsson 2013): the octree with its identical subtrees merged.

Merging needs subtrees that are equal wherever they lie, which the octree's
leaves are: they store their voxels relative to the lower corner of their
cell (:mod:`accel.builders.octree`).  Bottom-up (the octree's nodes are depth
first, so every child comes after its parent), each leaf is keyed by its
words and each node by its eight child references after its children were
merged, and equal keys become one leaf or one node (open-addressing hash
tables, their entries compared whole on a collision: no merge rests on a
hash alone).  A leaf may then be shared by cells of different sizes, and a
node by cells of different levels: the positions fit the smallest of them.

The DAG keeps the octree's node layout (:data:`~accel.builders.layouts.OCTREE_NODE`,
eight child references) and its leaf format; each node is numbered at its
first visit in a depth-first walk from the root (node 0), octant 0 first,
and the leaves are laid out in the order of their first reference (a shared
node may come before a parent that a later octant reaches it from).  A ray
meets the same cells in it as in the octree, in the same order, and the
octree's kernel, which knows each cell's corner, traces it: only the
addresses it reads differ.
"""
from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG, OCTREE_NODE

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


@dataclass(frozen=True)
class SparseVoxelDAG:
    """A merged octree (:func:`build_svdag`).

    Attributes
    ----------
    nodes : (I,) array of :data:`~accel.builders.layouts.OCTREE_NODE` dtype
        Distinct interior nodes; a child reference may be shared by several parents.
    leaves : (W,) uint16
        Distinct leaves: ``count`` and ``count`` cell-relative positions ``x, y, z``.
    root : int
        Child reference of the root.
    """

    nodes: np.ndarray
    leaves: np.ndarray
    root: int

    def statistics(self, octree_nodes, octree_leaves):
        """Node and leaf counts and bytes beside the octree's it was made from (its ``nodes`` and ``leaves``)."""
        return {
            "nodes": len(self.nodes), "octree_nodes": len(octree_nodes),
            "leaf_words": len(self.leaves), "octree_leaf_words": len(octree_leaves),
            "bytes": self.nodes.nbytes + self.leaves.nbytes,
            "octree_bytes": octree_nodes.nbytes + octree_leaves.nbytes,
        }


@nb.njit(cache=True, inline="always")
def _mix(h, v):
    return (h ^ np.uint64(v)) * _GOLDEN


@nb.njit(cache=True)
def _merge_leaves(child, words, root_words):
    """Every leaf of ``child`` (and a leaf root of ``root_words`` words) merged.

    Returns the merged words and, per leaf reference of the octree (by its word
    offset), the merged leaf's reference.
    """
    n_refs = 0
    for i in range(child.shape[0]):
        for o in range(8):
            c = child[i, o]
            n_refs += c != EMPTY_CHILD and (c & LEAF_FLAG) != 0
    out = np.empty(words.shape[0], dtype=np.uint16)
    new_ref = np.full(words.shape[0], EMPTY_CHILD, dtype=np.uint32)
    size = 1
    while size < 2 * max(n_refs, 1):
        size *= 2
    table = np.full(size, -1, dtype=np.int64)
    n_out = 0
    for i in range(-1 if root_words else 0, child.shape[0]):
        for o in range(8 if i >= 0 else 1):
            if i < 0:
                w = np.int64(0)
            else:
                c = child[i, o]
                if c == EMPTY_CHILD or not c & LEAF_FLAG:
                    continue
                w = np.int64(c & ~LEAF_FLAG)
            n = 1 + 3 * np.int64(words[w])
            h = np.uint64(0)
            for k in range(n):
                h = _mix(h, words[w + k])
            slot = np.int64(h >> np.uint64(32)) & (size - 1)
            while table[slot] >= 0:
                at = table[slot]
                same = True
                k = 0
                while same and k < n:
                    same = out[at + k] == words[w + k]
                    k += 1
                if same:
                    break
                slot = (slot + 1) & (size - 1)
            if table[slot] < 0:
                table[slot] = n_out
                out[n_out:n_out + n] = words[w:w + n]
                n_out += n
            new_ref[w] = LEAF_FLAG | np.uint32(table[slot])
    return out[:n_out], new_ref


@nb.njit(cache=True)
def _merge_nodes(child, leaf_ref):
    """The nodes of ``child`` merged bottom-up: (distinct nodes' child references in merge ids, merge id of
    each octree node).  Children come after their parents in ``child``, so a reversed pass meets them first."""
    n = child.shape[0]
    size = 1
    while size < 2 * max(n, 1):
        size *= 2
    table = np.full(size, -1, dtype=np.int64)
    unique = np.empty((n, 8), dtype=np.uint32)
    canon = np.empty(n, dtype=np.int64)
    key = np.empty(8, dtype=np.uint32)
    n_unique = 0
    for i in range(n - 1, -1, -1):
        h = np.uint64(0)
        for o in range(8):
            c = child[i, o]
            if c == EMPTY_CHILD:
                key[o] = c
            elif c & LEAF_FLAG:
                key[o] = leaf_ref[c & ~LEAF_FLAG]
            else:
                key[o] = np.uint32(canon[c])
            h = _mix(h, key[o])
        slot = np.int64(h >> np.uint64(32)) & (size - 1)
        while table[slot] >= 0:
            at = table[slot]
            same = True
            for o in range(8):
                same = same and unique[at, o] == key[o]
            if same:
                break
            slot = (slot + 1) & (size - 1)
        if table[slot] < 0:
            table[slot] = n_unique
            unique[n_unique] = key
            n_unique += 1
        canon[i] = table[slot]
    return unique[:n_unique], canon


@nb.njit(cache=True)
def _depth_first(unique, root, leaf_words):
    """``unique`` renumbered in the depth-first order of first visits from ``root`` (octant 0 first), and the
    leaves in the order of their first visit: (child references, leaf words)."""
    n = unique.shape[0]
    index = np.full(n, -1, dtype=np.int64)
    leaf_at = np.full(leaf_words.shape[0], -1, dtype=np.int64)
    out = np.empty((n, 8), dtype=np.uint32)
    words = np.empty(leaf_words.shape[0], dtype=np.uint16)
    n_words = 0
    order = np.empty(n, dtype=np.int64)
    # Preorder by an explicit stack: a node's octants pushed last-first, so octant 0 is visited next.
    stack = np.empty(8 * n + 1, dtype=np.int64)
    stack[0] = root
    top, n_seen = 1, 0
    while top:
        top -= 1
        u = stack[top]
        if index[u] >= 0:
            continue
        index[u] = n_seen
        order[n_seen] = u
        n_seen += 1
        for o in range(7, -1, -1):
            c = unique[u, o]
            if c != EMPTY_CHILD and not c & LEAF_FLAG and index[c] < 0:
                stack[top] = c
                top += 1
    for j in range(n_seen):
        u = order[j]
        for o in range(8):
            c = unique[u, o]
            if c == EMPTY_CHILD:
                out[j, o] = c
            elif c & LEAF_FLAG:
                w = np.int64(c & ~LEAF_FLAG)
                if leaf_at[w] < 0:
                    leaf_at[w] = n_words
                    count = 1 + 3 * np.int64(leaf_words[w])
                    words[n_words:n_words + count] = leaf_words[w:w + count]
                    n_words += count
                out[j, o] = LEAF_FLAG | np.uint32(leaf_at[w])
            else:
                out[j, o] = np.uint32(index[c])
    return out[:n_seen], words[:n_words]


def build_svdag(nodes, leaves, root):
    """Merge the identical subtrees of an octree.

    Parameters
    ----------
    nodes : (I,) array of :data:`~accel.builders.layouts.OCTREE_NODE` dtype
    leaves : (W,) uint16
    root : int
        The octree's buffers and root reference (:func:`~accel.builders.octree.build_octree`).

    Returns
    -------
    SparseVoxelDAG
    """
    child = np.ascontiguousarray(nodes["child"], dtype=np.uint32).reshape(-1, 8)
    words = np.ascontiguousarray(leaves, dtype=np.uint16)
    leaf_root = root != EMPTY_CHILD and bool(root & LEAF_FLAG)
    merged, leaf_ref = _merge_leaves(child, words, leaf_root)
    if leaf_root:
        return SparseVoxelDAG(OCTREE_NODE.pack(child=child[:0]), merged, int(LEAF_FLAG))
    unique, canon = _merge_nodes(child, leaf_ref)
    out, out_words = _depth_first(unique, canon[0], merged)
    return SparseVoxelDAG(OCTREE_NODE.pack(child=out), out_words, 0)
