"""Wide BVHs with quantised child boxes (``accel/builders/wide_bvh.py``), against slow references.

Oracles: a recursive Python collapse of the binary BVH by the greedy rule of the module docstring, written
from that text; the voxels below each child, found by walking the leaves; the byte layout's accessors are
checked with the other layouts (``tests/test_layouts.py``).
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from accel.builders.bvh import build_bvh
from accel.builders.layouts import BVH4_NODE, BVH8_NODE, EMPTY_CHILD, LEAF_FLAG
from accel.builders.statistics import tree_statistics
from accel.builders.wide_bvh import WIDE_LAYOUTS, build_wide_bvh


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
