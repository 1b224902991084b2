"""The sparse voxel DAG (``accel/builders/svdag.py``): the octree with identical subtrees merged.

Oracle: both trees unfolded from the root by a plain recursive walk, a leaf's cell-relative voxels put back at
its cell's corner, are the same tree: the same cells, the same leaves, the same voxels, those of the grid.
Traced, the DAG gives the octree's hits and, warp for warp, its SIMD efficiency: one kernel reads both, and
a ray meets the same cells in the same order.
"""

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings, strategies as st

from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG, OCTREE_NODE
from accel.builders.octree import build_octree, octree_levels
from accel.builders.svdag import build_svdag
from accel.builders.trees import Tree, build_tree
from accel.files.tree_check import check_tree
from accel.util.errors import InputError
from accel.voxels.voxelize import VoxelGrid
from experiments.scene_input import resolve_scene
from frames import simulate
from traversal.camera import make_view
from traversal.frame import FrameOptions
from traversal.tracer import Tracer
from tree_walk import walk


def unfolded(nodes, leaves, root, levels):
    """The tree below ``root`` as nested tuples: None (empty), a frozenset of grid positions (a leaf), or the
    eight children of a node."""
    child = nodes["child"].reshape(-1, 8)

    def unfold(ref, corner, side):
        if ref == EMPTY_CHILD:
            return None
        if ref & LEAF_FLAG:
            w = ref & ~LEAF_FLAG
            count = int(leaves[w])
            p = leaves[w + 1:w + 1 + 3 * count].astype(np.int64).reshape(-1, 3)
            return frozenset(map(tuple, (p + corner).tolist()))
        half = side // 2
        return tuple(unfold(int(child[ref, o]), corner + half * np.array([o & 1, o >> 1 & 1, o >> 2 & 1]), half)
                     for o in range(8))

    return unfold(int(root), np.zeros(3, dtype=np.int64), 1 << levels)


def voxels_of(tree):
    """The grid positions a tree unfolded holds."""
    if tree is None or isinstance(tree, frozenset):
        return set(tree or ())
    return set().union(*map(voxels_of, tree))


def check_dag(positions, dims):
    """Build the octree and its DAG over ``positions``; check them against each other; return both."""
    levels = octree_levels(dims)
    nodes, leaves, root, _, _ = build_octree(positions, dims)
    dag = build_svdag(nodes, leaves, root)
    octree = unfolded(nodes, leaves, root, levels)
    assert voxels_of(octree) == set(map(tuple, np.asarray(positions, dtype=np.int64).tolist()))
    assert unfolded(dag.nodes, dag.leaves, dag.root, levels) == octree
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


def grid_of(positions, dims):
    return VoxelGrid(np.asarray(positions, dtype=np.uint16), np.asarray(dims), np.eye(4), int(max(dims)))


def copies_grid():
    """Eight copies of a random shape, one at each corner of the cube: subtrees that merge."""
    rng = np.random.default_rng(3)
    shape = np.unique(rng.integers(0, 16, (300, 3)), axis=0)
    return grid_of(np.concatenate([shape + 16 * np.array([o & 1, o >> 1 & 1, o >> 2 & 1]) for o in range(8)]),
                   (32, 32, 32))


def test_the_svdag_structure_is_the_merged_octree_with_the_octrees_depths_and_its_own_bytes():
    grid = copies_grid()
    octree, dag = build_tree(grid, "octree"), build_tree(grid, "svdag")
    merged = build_svdag(octree.nodes, octree.leaves, octree.root)
    assert dag.nodes.tobytes() == merged.nodes.tobytes() and dag.leaves.tobytes() == merged.leaves.tobytes()
    np.testing.assert_array_equal(dag.root_cell, octree.root_cell)
    depths = []
    found = walk(dag, lambda ref, d, vox, kids: depths.append(d) if not kids else None)
    assert sorted(found) == sorted(map(tuple, grid.positions.astype(int).tolist()))
    s, o = dag.stats, octree.stats
    assert s["leaves"] == o["leaves"] == len(depths)
    assert s["leaf_depth_mean"] == pytest.approx(np.mean(depths)) == o["leaf_depth_mean"]
    assert s["interior_nodes"] == len(dag.nodes) < o["interior_nodes"] == s["octree_interior_nodes"]
    assert s["leaf_buffer_bytes"] == dag.leaves.nbytes < o["leaf_buffer_bytes"]
    assert s["octree_bytes"] == o["interior_buffer_bytes"] + o["leaf_buffer_bytes"]
    assert check_tree(dag, "dag") is dag


def handmade(structure, child_rows, leaves, dims=(8, 8, 8)):
    """A tree of ``structure`` over the 8-cube with the given octants (rows of 8 references) and leaf words."""
    nodes = OCTREE_NODE.pack(child=np.array(child_rows, dtype=np.uint32).reshape(-1, 8))
    return Tree(structure, nodes, np.array(leaves, dtype=np.uint16), 0, np.array([0, 0, 0, 8, 8, 8]),
                np.asarray(dims), np.eye(4), {})


E = EMPTY_CHILD


def test_the_tree_check_lets_a_dag_share_a_node_and_refuses_what_does_not_fit_or_loops():
    leaf = LEAF_FLAG | 0
    # The root's octants 0 and 1 both lead to node 1, a node of one leaf of voxel (1, 1, 1) from its corner.
    shared = [[1, 1, E, E, E, E, E, E], [leaf, E, E, E, E, E, E, E]]
    words = [1, 1, 1, 1]
    check_tree(handmade("svdag", shared, words), "dag")
    with pytest.raises(InputError, match="reached before from another node"):
        check_tree(handmade("octree", shared, words), "tree")
    # Node 1 met again one level down (under node 2): its leaf's cell has side 1 there, too small for (1, 1, 1).
    deeper = [[1, 2, E, E, E, E, E, E], [leaf, E, E, E, E, E, E, E], [1, E, E, E, E, E, E, E]]
    with pytest.raises(InputError, match=r"dag: a damaged svdag tree: interior node 1: child 0 is a leaf holding "
                                         r"voxel \(5, 1, 1\), outside the region of its node"):
        check_tree(handmade("svdag", deeper, words), "dag")
    check_tree(handmade("svdag", deeper, [1, 0, 0, 0]), "dag")
    # A node that leads back to the root runs past the depth the root cell allows.
    loop = [[1, E, E, E, E, E, E, E], [0, leaf, E, E, E, E, E, E]]
    with pytest.raises(InputError, match="lies deeper than the root cell's side allows"):
        check_tree(handmade("svdag", loop, words), "dag")


@pytest.fixture(scope="module")
def room():
    return resolve_scene("builtin:room", 64)


@pytest.mark.parametrize("rays", ["primary", "shadow", "soft", "ao"])
def test_the_dag_gives_the_octrees_hits_and_counts_ray_for_ray(room, rays):
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 48, 32)
    frame = FrameOptions(rays, spp=4 if rays in ("soft", "ao") else None, seed=2)
    octree, dag = (Tracer(build_tree(room.grid, s)).trace(view, frame, repeats=0, counters=True)
                   for s in ("octree", "svdag"))
    assert len(room.tree_for("svdag").nodes) < len(room.tree_for("octree").nodes)
    for name in ("primary_voxel", "primary_t", "voxel", "t", "counters"):
        a, b = getattr(octree, name), getattr(dag, name)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b, err_msg=name)


def warps_of(folder):
    """The ``warps`` dataset's rows, width by width and warp by warp (the structure, a partition key, left out)."""
    table = pq.read_table(folder / "warps", columns=["width", "warp", "steps", "efficiency", "restarts",
                                                    "active_histogram"])
    return sorted(map(tuple, zip(*(table.column(c).to_pylist() for c in table.column_names))))


def test_the_dags_simd_efficiency_equals_the_octrees_warp_for_warp(room, tmp_path):
    rows = {s: simulate(room, s, "ao", [32, 64], out=tmp_path / s, spp=4, image=(48, 32))
            for s in ("octree", "svdag")}
    octree = warps_of(tmp_path / "octree")
    assert len(octree) > 2 and octree == warps_of(tmp_path / "svdag")
    for a, b in zip(*rows.values()):
        for column in ("steps", "events", "efficiency", "efficiency_unweighted", "efficiency_loop",
                       "memory_requests", "block_steps", "block_lanes", "weights"):
            assert a[column] == b[column], column
