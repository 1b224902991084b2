"""Wide BVHs with quantised child boxes (``accel/builders/wide_bvh.py``, ``wide_bvh_traverse.h``).

Oracles: a recursive Python collapse of the binary BVH by the greedy rule of the module docstring, written
from that text; the voxels below each child, found by walking the leaves; the 0-1 principle for the kernel's
sorting networks; the DDA for the traversal where quantised siblings overlap and the stack restarts.  The byte
layout's accessors are checked with the other layouts (``tests/test_layouts.py``), and the kernels' DDA
agreement on every ray type with the other structures (``tests/test_kernels.py``).
"""

import itertools
import re
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from accel.builders.bvh import build_bvh
from accel.builders.layouts import BVH4_NODE, BVH8_NODE, EMPTY_CHILD, LEAF_FLAG
from accel.builders.statistics import tree_statistics
from accel.builders.trees import build_tree
from accel.builders.wide_bvh import WIDE_LAYOUTS, build_wide_bvh
from accel.files.tree_check import check_tree
from accel.util.errors import InputError
from accel.voxels.voxelize import VoxelGrid
from traversal.program import KERNEL_DIR


def binary(positions):
    positions = np.asarray(positions, dtype=np.uint16)
    dims = positions.max(axis=0).astype(np.int64) + 1
    return build_bvh(positions, dims)


def area(lo, hi):
    a, b, c = (np.asarray(hi) - np.asarray(lo)).astype(float)
    return 2 * (a * b + b * c + c * a)


def reference_collapse(nodes, root, width):
    """The wide tree by the docstring's rule, recursively: a list of (binary node, child references) in
    depth-first order, child 0 first."""
    def box(node, c):
        b = nodes[node]["box"][6 * c:6 * c + 6].astype(int)
        return b[:3], b[3:] + 1

    out = []

    def make(b):
        kids = [(int(nodes[b]["child"][c]), *box(b, c)) for c in range(2)]
        while len(kids) < width:
            inner = [i for i, (r, lo, hi) in enumerate(kids) if not r & LEAF_FLAG]
            if not inner:
                break
            i = max(inner, key=lambda i: (area(kids[i][1], kids[i][2]), -i))
            r = kids[i][0]
            kids[i:i + 1] = [(int(nodes[r]["child"][c]), *box(r, c)) for c in range(2)]
        out.append((b, [r for r, _, _ in kids]))
        for r, _, _ in kids:
            if not r & LEAF_FLAG:
                make(r)

    make(root)
    return out


def leaf_positions(leaves, ref):
    w = ref & ~LEAF_FLAG
    return leaves[w + 1:w + 1 + 3 * int(leaves[w])].astype(np.int64).reshape(-1, 3)


def check_wide(positions, width):
    """Build the binary BVH and its wide collapse; check the collapse against the references; return both."""
    nodes, leaves, root, records, cell = binary(positions)
    wide = build_wide_bvh(nodes, leaves, root, cell, width)
    assert wide.nodes.dtype == WIDE_LAYOUTS[width].dtype
    assert wide.leaves is leaves
    if root & LEAF_FLAG:
        assert wide.root == root and len(wide.nodes) == 0
        return wide
    expected = reference_collapse(nodes, root, width)
    assert len(wide.nodes) == len(expected)
    index = {b: k for k, (b, _) in enumerate(expected)}
    below = {}

    def voxels(k):
        """Every voxel below wide node k; checks each child's quantised box on the way."""
        node = wide.nodes[k]
        refs = [int(r) for r in node["child"]]
        _, want = expected[k]
        assert refs[:len(want)] == [r if r & LEAF_FLAG else index[r] for r in want]
        assert all(r == EMPTY_CHILD for r in refs[len(want):])
        assert not node["lo"][3 * len(want):].any() and not node["hi"][3 * len(want):].any()
        origin, step = node["origin"].astype(np.int64), 1 << node["exponent"].astype(np.int64)
        found = []
        for c, r in enumerate(refs[:len(want)]):
            p = leaf_positions(wide.leaves, r) if r & LEAF_FLAG else voxels(r)
            lo = origin + node["lo"][3 * c:3 * c + 3].astype(np.int64) * step
            hi = origin + node["hi"][3 * c:3 * c + 3].astype(np.int64) * step
            # Conservative: the box holds every voxel below the child, and exceeds their bounds by less
            # than a step on each side.
            assert np.all(p >= lo) and np.all(p + 1 <= hi), (k, c)
            assert np.all(p.min(axis=0) - lo < step) and np.all(hi - (p.max(axis=0) + 1) < step), (k, c)
            found.append(p)
        p = np.concatenate(found)
        # The node's frame: its origin is its voxels' lower bounds, and its extent spans at most 255 steps.
        np.testing.assert_array_equal(origin, p.min(axis=0))
        extent = p.max(axis=0) + 1 - origin
        assert np.all(-(-extent // step) <= 255)
        assert np.all((step == 1) | (-(-extent // np.maximum(step // 2, 1)) > 255))
        below[k] = p
        return p

    every = voxels(0)
    assert sorted(map(tuple, every.tolist())) == sorted(map(tuple, np.asarray(positions, np.int64).tolist()))
    return wide


@pytest.mark.parametrize("width", [4, 8])
def test_a_wide_node_takes_the_largest_interior_child_apart_until_it_is_full(width):
    rng = np.random.default_rng(width)
    # Clusters of dense voxels spread over 4000 voxels: coarse steps high up, exact boxes low down.
    centres = rng.integers(0, 4000, (20, 3))
    wide = check_wide(np.unique((centres[:, None] + rng.integers(0, 30, (20, 200, 3))).reshape(-1, 3), axis=0),
                      width)
    children = (wide.nodes["child"] != EMPTY_CHILD).sum(axis=1)
    assert children.min() >= 2 and children.max() == width
    assert wide.nodes["exponent"].max() >= 3 and (wide.nodes["exponent"] == 0).all(axis=1).any()


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(*[st.integers(0, 3000)] * 3), min_size=1, max_size=400, unique=True),
       st.sampled_from([4, 8]), st.integers(0, 2))
def test_quantised_boxes_hold_their_voxels(points, width, cluster):
    positions = np.array(points, dtype=np.int64)
    if cluster:
        # Clusters far apart: nodes spanning thousands of voxels (coarse steps) above nodes spanning a few.
        positions = np.unique(np.concatenate([positions // (50 * cluster), positions // (50 * cluster) + 2900]),
                              axis=0)
    check_wide(positions, width)


@pytest.mark.parametrize("width", [4, 8])
def test_the_records_are_the_wide_trees_depths_and_the_statistics_follow(width):
    rng = np.random.default_rng(7)
    positions = np.unique(rng.integers(0, 500, (3000, 3)), axis=0)
    nodes, leaves, root, records, cell = binary(positions)
    wide = build_wide_bvh(nodes, leaves, root, cell, width)
    depths = []

    def walk(k, d):
        for r in wide.nodes[k]["child"]:
            r = int(r)
            if r == EMPTY_CHILD:
                continue
            if r & LEAF_FLAG:
                depths.append((d + 1, int(wide.leaves[r & ~LEAF_FLAG])))
            else:
                walk(r, d + 1)

    walk(0, 0)
    assert sorted(zip(wide.records.leaf_depth.tolist(), wide.records.leaf_count.tolist())) == sorted(depths)
    assert len(depths) == len(records.leaf_depth)
    layout = {4: BVH4_NODE, 8: BVH8_NODE}[width]
    stats = tree_statistics(f"bvh{width}", layout, wide.nodes, wide.leaves, wide.records, 0.0, "collapsed")
    assert stats["interior_buffer_bytes"] == len(wide.nodes) * layout.size
    assert stats["leaf_depth_mean"] == pytest.approx(np.mean([d for d, _ in depths]))
    assert stats["leaf_depth_mean"] < records.leaf_depth.mean()
    assert stats["voxels"] == len(positions)


def test_a_grid_of_one_leaf_is_a_leaf_root():
    wide = check_wide([[1, 2, 3], [4, 4, 4]], 8)
    assert wide.root & LEAF_FLAG


def network(width):
    """The compare-exchanges of the kernel's sorting network for ``width`` children, read from its source."""
    text = (KERNEL_DIR / "wide_bvh_traverse.h").read_text()
    eight, four = text.split("#if VX_WIDTH == 8")[1].split("#else")[:2]
    body = eight if width == 8 else four.split("#endif")[0]
    return [tuple(map(int, m)) for m in re.findall(r"VX_CMPX\((\d), (\d)\)", body)]


@pytest.mark.parametrize("width, comparators", [(4, 5), (8, 19)])
def test_the_kernels_sorting_networks_sort_every_input(width, comparators):
    # The 0-1 principle: a comparator network that sorts every sequence of 0s and 1s sorts every sequence.
    pairs = network(width)
    assert len(pairs) == comparators and all(a < b < width for a, b in pairs)
    for bits in itertools.product((0, 1), repeat=width):
        v = list(bits)
        for a, b in pairs:
            v[a], v[b] = min(v[a], v[b]), max(v[a], v[b])
        assert v == sorted(bits), bits


def spread_grid():
    """Uniform voxels over 700 x 30 x 500: nodes high up span more than 255 voxels, so their child boxes are
    rounded, and abutting siblings overlap."""
    rng = np.random.default_rng(5)
    dims = np.array([700, 30, 500])
    flat = rng.choice(int(np.prod(dims)), size=20000, replace=False)
    return VoxelGrid(np.stack(np.unravel_index(flat, dims), -1).astype(np.uint16), dims, np.eye(4), 700)


def overlapping_siblings(tree):
    n, width = tree.nodes, tree.nodes["child"].shape[1]
    step = (1 << n["exponent"].astype(np.int64))[:, None, :]
    lo = n["origin"][:, None, :] + n["lo"].reshape(-1, width, 3) * step
    hi = n["origin"][:, None, :] + n["hi"].reshape(-1, width, 3) * step
    used = n["child"] != EMPTY_CHILD
    return sum(bool(used[k, a] and used[k, b] and np.all(np.minimum(hi[k, a], hi[k, b]) > np.maximum(lo[k, a], lo[k, b])))
               for k in range(len(n)) for a in range(width) for b in range(a + 1, width))


@pytest.mark.parametrize("structure", ["bvh4", "bvh8"])
def test_overlapping_quantised_siblings_and_restarts_keep_the_nearest_hit(structure):
    pytest.importorskip("pyopencl")
    from test_kernels import assert_agrees, random_rays
    from traversal.tracer import Tracer

    grid = spread_grid()
    tree = build_tree(grid, structure)
    assert overlapping_siblings(tree) > 0
    tracer = Tracer(tree)
    origins, dirs = random_rays(8, grid.dims, n=6000)
    tmax = np.full(len(dirs), np.inf, np.float32)
    # A one-entry stack restarts along the trail again and again; every stack size gives the same hits.
    (voxel, t, counts), *others = [tracer.trace_rays(origins, dirs, 0.0, tmax, stack_size=k, counters=True)
                                   for k in (1, 3, 8)]
    for v, d, _ in others:
        np.testing.assert_array_equal(v, voxel)
        np.testing.assert_array_equal(d, t)
    assert counts[:, -1].sum() > 100
    lattice = np.all(origins == np.floor(origins), axis=1)
    assert_agrees(grid, origins[~lattice], dirs[~lattice], 0.0, tmax[~lattice], voxel[~lattice], t[~lattice])


def test_a_tree_deeper_than_the_restart_trail_is_refused(monkeypatch):
    from accel.builders import wide_bvh

    grid = spread_grid()
    monkeypatch.setitem(wide_bvh.TRAIL_LEVELS, 8, 3)
    with pytest.raises(InputError, match=r"the bvh8 tree of this grid has \d+ levels of interior nodes, more than "
                                         "the 3 its kernel's restart trail holds"):
        build_tree(grid, "bvh8")


@pytest.mark.parametrize("structure", ["bvh4", "bvh8"])
def test_the_tree_check_refuses_a_voxel_outside_its_quantised_box_and_a_coarse_exponent(structure):
    tree = build_tree(spread_grid(), structure)
    assert check_tree(tree, "tree") is tree
    # A leaf child whose box is cut to below its voxels' upper bound on some axis.
    k, c = next((k, c) for k in range(len(tree.nodes)) for c, r in enumerate(tree.nodes[k]["child"])
                if r != EMPTY_CHILD and r & LEAF_FLAG)
    nodes = tree.nodes.copy()
    p = leaf_positions(tree.leaves, int(nodes[k]["child"][c]))
    step = 1 << nodes[k]["exponent"].astype(np.int64)
    nodes[k]["lo"][3 * c:3 * c + 3] = (p.max(axis=0) - nodes[k]["origin"].astype(np.int64)) // step + 1
    nodes[k]["hi"][3 * c:3 * c + 3] = np.maximum(nodes[k]["lo"][3 * c:3 * c + 3], nodes[k]["hi"][3 * c:3 * c + 3])
    with pytest.raises(InputError, match=rf"tree: a damaged {structure} tree: interior node {k}: child {c} is a leaf "
                                         r"holding voxel \(\d+, \d+, \d+\), outside the region of its node"):
        check_tree(replace(tree, nodes=nodes), "tree")
    nodes = tree.nodes.copy()
    nodes[0]["exponent"][1] = 17
    with pytest.raises(InputError, match=f"a damaged {structure} tree: interior node 0: scale exponent 17; at most 16"):
        check_tree(replace(tree, nodes=nodes), "tree")
