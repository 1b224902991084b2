"""The sparse voxel DAG (``accel/builders/svdag.py``): the octree with identical subtrees merged.

Oracle: both trees unfolded from the root by a plain recursive walk, a leaf's cell-relative voxels put back at
its cell's corner, are the same tree: the same cells, the same leaves, the same voxels.
"""

import numpy as np
from hypothesis import given, settings, strategies as st

from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG
from accel.builders.octree import build_octree, octree_levels
from accel.builders.svdag import build_svdag


def unfolded(nodes, leaves, root, levels, relative):
    """The tree below ``root`` as nested tuples: None (empty), a frozenset of grid positions (a leaf), or the
    eight children of a node.  ``relative``: leaves hold positions from their cell's corner."""
    child = nodes["child"].reshape(-1, 8)

    def walk(ref, corner, side):
        if ref == EMPTY_CHILD:
            return None
        if ref & LEAF_FLAG:
            w = ref & ~LEAF_FLAG
            count = int(leaves[w])
            p = leaves[w + 1:w + 1 + 3 * count].astype(np.int64).reshape(-1, 3)
            return frozenset(map(tuple, (p + corner if relative else p).tolist()))
        half = side // 2
        return tuple(walk(int(child[ref, o]), corner + half * np.array([o & 1, o >> 1 & 1, o >> 2 & 1]), half)
                     for o in range(8))

    return walk(int(root), np.zeros(3, dtype=np.int64), 1 << levels)


def check_dag(positions, dims):
    """Build the octree and its DAG over ``positions``; check them against each other; return both."""
    levels = octree_levels(dims)
    nodes, leaves, root, _, _ = build_octree(positions, dims)
    dag = build_svdag(nodes, leaves, root, levels)
    assert unfolded(dag.nodes, dag.leaves, dag.root, levels, True) == \
        unfolded(nodes, leaves, root, levels, False)
    # Merged whole: no two nodes, and no two leaves, alike.
    assert len({row.tobytes() for row in dag.nodes}) == len(dag.nodes)
    starts, w = [], 0
    while w < len(dag.leaves):
        starts.append(dag.leaves[w:w + 1 + 3 * int(dag.leaves[w])].tobytes())
        w += 1 + 3 * int(dag.leaves[w])
    assert len(set(starts)) == len(starts)
    assert len(dag.nodes) <= len(nodes) and len(dag.leaves) <= len(leaves)
    return (nodes, leaves), dag


def cube(side, offset=(0, 0, 0)):
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return (g + np.array(offset)).astype(np.uint16)


def test_a_dense_cube_is_one_node_a_level_and_one_leaf():
    # Side 16: leaves are the 2 x 2 x 2 cells (8 voxels each); nodes at sides 16, 8 and 4, each level alike.
    octree, dag = check_dag(cube(16), (16, 16, 16))
    assert len(octree[0]) == 1 + 8 + 64
    assert len(dag.nodes) == 3
    assert dag.leaves[0] == 8 and len(dag.leaves) == 1 + 3 * 8
    assert set(map(tuple, dag.leaves[1:].reshape(-1, 3).tolist())) == set(map(tuple, cube(2).tolist()))


def test_eight_copies_of_a_shape_at_cell_corners_merge_to_the_shape_and_one_node():
    rng = np.random.default_rng(3)
    shape = np.unique(rng.integers(0, 16, (300, 3)), axis=0).astype(np.uint16)
    _, alone = check_dag(shape, (16, 16, 16))
    copies = np.concatenate([shape + 16 * np.array([o & 1, o >> 1 & 1, o >> 2 & 1], dtype=np.uint16)
                             for o in range(8)])
    octree, dag = check_dag(copies, (32, 32, 32))
    assert len(dag.nodes) == 1 + len(alone.nodes)
    assert len(dag.leaves) == len(alone.leaves)
    assert len(octree[0]) > 8 * len(alone.nodes)


def test_a_leaf_root_stays_a_leaf():
    positions = np.array([[1, 2, 3], [5, 5, 5]], dtype=np.uint16)
    _, dag = check_dag(positions, (8, 8, 8))
    assert dag.root == LEAF_FLAG and len(dag.nodes) == 0


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(*[st.integers(0, 40)] * 3), min_size=1, max_size=300, unique=True),
       st.integers(0, 3))
def test_any_voxels_unfold_to_their_octree(points, period):
    positions = np.array(points, dtype=np.uint16)
    if period:
        # Repeats, so that subtrees merge: the points copied a power of two apart.
        step = 8 << period
        positions = np.unique(np.concatenate([positions % step + step * k for k in range(3)]), axis=0)
    check_dag(positions, tuple(int(v) + 1 for v in positions.max(axis=0)))
