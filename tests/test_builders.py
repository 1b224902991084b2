"""The three builders: every voxel in exactly one leaf, node geometry, the split rules, empty leaves, statistics."""

import numpy as np
import pytest

from accel.util.errors import InputError
from accel.builders.binary import build_binary
from accel.builders.layouts import LEAF_FLAG, MAX_LEAF_VOXELS
from accel.builders.octree import build_octree
from accel.builders.split_rules import EMPTY_BONUS, MIDDLE, SURFACE, TRAVERSAL_COST
from accel.builders.trees import STRUCTURES, BuildOptions, build_tree
from accel.voxels.voxelize import VoxelGrid
from tree_walk import leaf_voxels, walk


def grid_of(positions, dims):
    positions = np.asarray(positions, dtype=np.uint16).reshape(-1, 3)
    return VoxelGrid(positions, np.asarray(dims), np.eye(4), int(max(dims)))


def random_grid(n, dims, seed):
    rng = np.random.default_rng(seed)
    flat = rng.choice(int(np.prod(dims)), size=n, replace=False)
    return grid_of(np.stack(np.unravel_index(flat, dims), -1), dims)


def sparse_clusters():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 20, (400, 3))
    b = rng.integers(0, 30, (600, 3)) + [8000, 100, 6000]
    return grid_of(np.unique(np.concatenate([a, b]), axis=0), (8192, 8192, 8192))


def voxel_line():
    return grid_of(np.stack([np.zeros(5000), np.zeros(5000), np.arange(5000)], -1), (1, 1, 5000))


def dense_block():
    return grid_of(np.stack(np.unravel_index(np.arange(16**3), (16, 16, 16)), -1), (16, 16, 16))


def sphere_shell():
    g = np.stack(np.meshgrid(*[np.arange(64)] * 3, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(g + 0.5 - 32, axis=1)
    return grid_of(g[(r > 27) & (r < 28.2)], (64, 64, 64))


GRIDS = {
    "random": lambda: random_grid(3000, (40, 37, 29), 1),
    "sparse": sparse_clusters,
    "line": voxel_line,
    "dense": dense_block,
    "shell": sphere_shell,
    "one": lambda: grid_of([[5, 6, 7]], (10, 10, 10)),
    "eight": lambda: random_grid(8, (4, 4, 4), 2),
    "nine": lambda: random_grid(9, (4, 4, 4), 2),
}


KINDS = {"bvh": ("bvh", None), "kd": ("kd", "sah"), "kd-volume": ("kd", "volume"),
         "kd-volume-box": ("kd", "volume-box"), "octree": ("octree", None)}
"""Every builder: a structure, and the KD builder where it has several."""

KD_BUILDERS = [k for k, (structure, _) in KINDS.items() if structure == "kd"]


def build(grid, kind):
    structure, kd = KINDS[kind]
    return build_tree(grid, structure, BuildOptions(kd=kd) if kd else None)


@pytest.fixture(scope="module", params=list(GRIDS))
def grid(request):
    return GRIDS[request.param]()


@pytest.mark.parametrize("kind", KINDS)
def test_every_voxel_is_in_exactly_one_leaf(grid, kind):
    tree = build(grid, kind)
    structure = tree.structure
    leaves = {}
    walk(tree, lambda ref, depth, vox, kids: leaves.setdefault(ref, len(vox)) if not kids else None)
    found = walk(tree, lambda *a: None)
    assert sorted(found) == sorted(map(tuple, grid.positions.astype(int)))
    # Only the KD tree has empty leaves (one shared count-0 leaf).
    least = 0 if structure == "kd" else 1
    assert all(least <= n <= MAX_LEAF_VOXELS for n in leaves.values())
    assert list(leaves.values()).count(0) <= 1
    # The leaf buffer holds exactly the reachable leaves: a header word and three words per voxel.
    assert tree.leaves.size == len(leaves) + 3 * len(grid)


@pytest.mark.parametrize("kind", KINDS)
def test_interior_nodes_are_never_empty_and_all_reachable(grid, kind):
    tree = build(grid, kind)
    structure = tree.structure
    interior = []

    def visit(ref, depth, vox, kids):
        if kids:
            interior.append(ref)
            # The surface-area KD builder splits small nodes where that is cheaper (tested below).
            assert len(vox) > (MAX_LEAF_VOXELS if kind != "kd" else 0)
            # A KD child without voxels is an empty leaf, never an interior node.
            assert all(len(v) > 0 or (structure == "kd" and r & LEAF_FLAG) for _, r, v in kids)
        else:
            assert ref & LEAF_FLAG

    walk(tree, visit)
    assert sorted(interior) == list(range(len(tree.nodes)))


def test_bvh_boxes_are_tight_and_split_at_the_middle_of_the_longest_axis(grid):
    tree = build_tree(grid, "bvh")
    np.testing.assert_array_equal(tree.root_cell[:3], grid.positions.min(axis=0))
    np.testing.assert_array_equal(tree.root_cell[3:], grid.positions.max(axis=0).astype(int) + 1)

    def visit(ref, depth, vox, kids):
        if not kids:
            return
        node = tree.nodes[ref]
        lo, hi = np.min(vox, axis=0), np.max(vox, axis=0)
        axis = int(np.argmax(hi - lo))
        split = (lo[axis] + hi[axis] + 1) // 2
        assert node["axis"] == axis
        for k, _, v in kids:
            box = node["box"][6 * k:6 * k + 6]
            np.testing.assert_array_equal(box[:3], np.min(v, axis=0))
            np.testing.assert_array_equal(box[3:], np.max(v, axis=0))
            coords = np.asarray(v)[:, axis]
            assert np.all(coords < split) if k == 0 else np.all(coords >= split)

    walk(tree, visit)


def kd_cells(tree):
    """``(reference, depth, cell)`` of every node of a KD tree, parents first, cells from the split planes."""
    out = []

    def rec(ref, depth, cell):
        out.append((ref, depth, cell))
        if ref & LEAF_FLAG:
            return
        node = tree.nodes[ref]
        axis, split = int(node["axis"]), int(node["split"])
        for k, child in enumerate(node["child"]):
            sub = cell.copy()
            sub[axis + 3 * (1 - k)] = split
            rec(int(child), depth + 1, sub)

    rec(tree.root, 0, tree.root_cell.copy())
    return out


@pytest.mark.parametrize("kind", KD_BUILDERS)
def test_kd_splits_separate_the_children_inside_their_cells(grid, kind):
    tree = build(grid, kind)
    for ref, _, cell in kd_cells(tree):
        if ref & LEAF_FLAG:
            vox = np.asarray(leaf_voxels(tree, ref)).reshape(-1, 3)
            assert np.all((vox >= cell[:3]) & (vox < cell[3:]))
        else:
            node = tree.nodes[ref]
            axis, split = int(node["axis"]), int(node["split"])
            assert cell[axis] < split < cell[3 + axis]

    def inside(ref, depth, vox, kids):
        if not kids:
            return
        node = tree.nodes[ref]
        for k, _, v in kids:
            coords = np.asarray(v).reshape(-1, 3)[:, node["axis"]]
            assert np.all(coords < node["split"]) if k == 0 else np.all(coords >= node["split"])

    walk(tree, inside)


@pytest.mark.parametrize("kind", KD_BUILDERS)
@pytest.mark.parametrize("name", ["sparse", "shell"])
def test_kd_trees_over_empty_space_have_empty_leaves_that_hold_no_voxel(name, kind):
    grid = GRIDS[name]()
    tree = build(grid, kind)
    p = grid.positions.astype(int)
    found, empty = [], set()
    for ref, _, cell in kd_cells(tree):
        if ref & LEAF_FLAG:
            vox = leaf_voxels(tree, ref)
            found += vox
            if not vox:
                empty.add(ref)
                # Nothing of the grid lies in an empty leaf's cell.
                assert not np.any(np.all((p >= cell[:3]) & (p < cell[3:]), axis=1))
    assert tree.stats["empty_leaves"] > 0 and len(empty) == 1
    assert sorted(found) == sorted(map(tuple, p))


def test_kd_root_cuts_off_the_empty_space_beside_voxels_in_a_corner():
    small = random_grid(300, (10, 12, 9), 7)
    grid = grid_of(small.positions, (128, 128, 128))
    p = grid.positions.astype(int)
    tight = np.r_[p.min(axis=0), p.max(axis=0) + 1]
    tree = build_tree(grid, "kd")
    nodes = dict((ref, cell) for ref, _, cell in kd_cells(tree))
    # The voxels start at 0 on every axis: three planes at their upper bounds, each with an empty
    # leaf above it, take the root's cell down to the voxels' bounds.
    ref = tree.root
    for _ in range(3):
        node = tree.nodes[ref]
        axis, split = int(node["axis"]), int(node["split"])
        below, above = (int(c) for c in node["child"])
        assert split == tight[3 + axis]
        assert above & LEAF_FLAG and tree.leaves[above & ~LEAF_FLAG] == 0
        ref = below
    np.testing.assert_array_equal(tight[:3], 0)
    np.testing.assert_array_equal(nodes[ref], tight)


def test_kd_sah_cost_is_the_cost_of_the_cells():
    tree = build_tree(GRIDS["shell"](), "kd")

    def area(c):
        a, b, d = (c[3:] - c[:3]).astype(float)
        return 2 * (a * b + b * d + d * a)

    total = sum(area(cell) * (len(leaf_voxels(tree, ref)) if ref & LEAF_FLAG else 1)
                for ref, _, cell in kd_cells(tree))
    assert tree.stats["empty_leaves"] > 0
    assert tree.stats["sah_cost"] == pytest.approx(total / area(tree.root_cell))


def _children_cost(p, cell, axis, plane, surface):
    """The cost of splitting voxels ``p`` in ``cell`` at ``plane`` on ``axis``, written out from the definitions:
    ``(1 - b)(A_below N_below + A_above N_above) / A`` (surface) or ``V_below N_below + V_above N_above``."""
    below_cell, above_cell = cell.copy(), cell.copy()
    below_cell[3 + axis] = above_cell[axis] = plane
    n_below = int(np.count_nonzero(p[:, axis] < plane))
    n_above = len(p) - n_below

    def measure(c):
        a, b, d = (c[3:] - c[:3]).astype(float)
        return 2 * (a * b + b * d + d * a) if surface else a * b * d

    cost = measure(below_cell) * n_below + measure(above_cell) * n_above
    if surface:
        cost *= (1 - EMPTY_BONUS) if n_below == 0 or n_above == 0 else 1
        cost /= measure(cell)
    return cost


def _best_cost(p, cell, surface):
    """The least cost over every integer plane strictly inside ``cell`` (the binned rule's candidates where the
    cell is shorter than 32 on every axis)."""
    return min(_children_cost(p, cell, axis, plane, surface)
               for axis in range(3) for plane in range(cell[axis] + 1, cell[3 + axis]))


@pytest.mark.parametrize("kind", KD_BUILDERS)
@pytest.mark.parametrize("corner", [0, 3], ids=["full", "offset"])
def test_kd_root_split_minimises_its_cost_when_every_plane_is_a_candidate(corner, kind):
    # Cell sides below 32: each integer plane inside the cell is a bin boundary, so the binned SAH is exact.
    # Offset voxels leave empty space below and above them, where a bound plane may win.
    grid = random_grid(500, (24, 20, 17), 5)
    if corner:
        grid = grid_of(grid.positions.astype(int) + corner, np.asarray(grid.dims) + 2 * corner)
    tree = build(grid, kind)
    p = grid.positions.astype(int)
    dims = np.asarray(grid.dims)
    cube = np.r_[0, 0, 0, [dims.max()] * 3]
    np.testing.assert_array_equal(tree.root_cell, np.r_[0, 0, 0, dims] if kind == "kd-volume-box" else cube)
    node = tree.nodes[tree.root]
    surface = kind == "kd"
    got = _children_cost(p, tree.root_cell, int(node["axis"]), int(node["split"]), surface)
    assert got == pytest.approx(_best_cost(p, tree.root_cell, surface), rel=1e-12)


def test_kd_small_nodes_are_split_where_a_step_and_the_childrens_tests_cost_less_than_the_voxels():
    # The surface-area builder's leaf rule, K_T + cost < K_I N (K_I = 1), checked at every node of at most
    # eight voxels against every integer plane of its cell (all sides below 32).
    tree = build(random_grid(150, (24, 20, 17), 4), "kd")
    small = split = 0
    for ref, _, cell in kd_cells(tree):
        vox = np.asarray(leaf_voxels(tree, ref) if ref & LEAF_FLAG else walk(tree, lambda *a: None, start=ref))
        if not 0 < len(vox) <= MAX_LEAF_VOXELS:
            continue
        small += 1
        planes = any(cell[3 + k] - cell[k] > 1 for k in range(3))
        cheaper = planes and TRAVERSAL_COST + _best_cost(vox.reshape(-1, 3), cell, True) < len(vox)
        assert cheaper == (not ref & LEAF_FLAG)
        split += cheaper
    assert small > 20 and 0 < split < small


def test_kd_statistics_count_the_cuts_of_empty_space_and_the_levels_made_of_them():
    # Voxels in a corner of a large cube: three planes at their upper bounds come first, then splits of voxels.
    grid = grid_of(random_grid(300, (10, 12, 9), 7).positions, (128, 128, 128))
    for kind in KD_BUILDERS:
        tree = build(grid, kind)
        by_depth = {}
        for ref, depth, _ in kd_cells(tree):
            if not ref & LEAF_FLAG:
                kids = [int(c) for c in tree.nodes[ref]["child"]]
                cuts = any(c & LEAF_FLAG and not leaf_voxels(tree, c) for c in kids)
                by_depth.setdefault(depth, []).append(cuts)
        levels = next(d for d in range(len(by_depth) + 1) if d not in by_depth or not all(by_depth[d]))
        assert tree.stats["empty_cuts"] == sum(map(sum, by_depth.values()))
        assert tree.stats["empty_cut_levels"] == levels
        assert tree.stats["builder"] == KINDS[kind][1]
    assert build(grid, "kd").stats["empty_cut_levels"] >= 3 and build(grid, "bvh").stats["empty_cuts"] == 0


def test_kd_builders_are_named_and_an_unknown_one_is_refused():
    with pytest.raises(InputError, match="unknown KD builder 'sha'; choose one of sah, volume, volume-box"):
        BuildOptions(kd="sha")
    assert BuildOptions().kd == "sah" and BuildOptions().builder("bvh") == "middle"


def test_octree_cells_hold_their_voxels_and_leaves_stop_at_eight(grid):
    tree = build_tree(grid, "octree")
    side = int(tree.root_cell[3])
    assert side >= max(grid.dims) and side & (side - 1) == 0

    def check(ref, lo, size):
        if ref & LEAF_FLAG:
            return
        half = size // 2
        for octant, child in enumerate(tree.nodes[ref]["child"]):
            offset = np.array([(octant >> k) & 1 for k in range(3)]) * half
            if int(child) != 0xFFFFFFFF:
                check(int(child), lo + offset, half)
                below = walk(tree, lambda *a: None, start=int(child), corner=lo + offset, side=half)
                assert np.all((np.asarray(below) >= lo + offset) & (np.asarray(below) < lo + offset + half))

    check(tree.root, np.zeros(3, dtype=int), side)

    def visit(ref, depth, vox, kids):
        assert (len(vox) <= MAX_LEAF_VOXELS) == (not kids)

    walk(tree, visit)


@pytest.mark.parametrize("kind", KINDS)
def test_statistics_agree_with_a_walk_of_the_buffers(grid, kind):
    tree = build(grid, kind)
    depths, counts = [], []
    walk(tree, lambda ref, d, vox, kids: (depths.append(d), counts.append(len(vox))) if not kids else None)
    s = tree.stats
    assert s["leaves"] == len(depths)
    assert s["interior_nodes"] == len(tree.nodes)
    assert s["voxels"] == len(grid)
    assert s["leaf_depth_mean"] == pytest.approx(np.mean(depths))
    assert s["leaf_depth_variance"] == pytest.approx(np.var(depths))
    assert s["max_depth"] == max(depths)
    assert s["voxels_per_leaf"] == {str(k): counts.count(k) for k in range(0, 9)}
    assert s["empty_leaves"] == counts.count(0)
    occupied = [d for d, n in zip(depths, counts) if n]
    assert s["occupied_leaf_depth_mean"] == pytest.approx(np.mean(occupied))
    assert s["occupied_leaf_depth_variance"] == pytest.approx(np.var(occupied))
    assert s["interior_buffer_bytes"] == len(tree.nodes) * tree.layout.size
    assert s["leaf_buffer_bytes"] == 2 * tree.leaves.size
    assert s["sah_cost"] > 0


def test_a_grid_of_at_most_eight_voxels_is_a_single_leaf():
    # Not with the surface-area KD builder, whose leaves follow its cost (tested above).
    for kind in set(KINDS) - {"kd"}:
        tree = build(GRIDS["eight"](), kind)
        assert tree.root & LEAF_FLAG and len(tree.nodes) == 0
        assert tree.stats["max_depth"] == 0


def test_builds_are_deterministic():
    grid = GRIDS["random"]()
    for kind in KINDS:
        a, b = build(grid, kind), build(grid, kind)
        assert a.nodes.tobytes() == b.nodes.tobytes() and a.leaves.tobytes() == b.leaves.tobytes()


# The DAG's merge sizes its tables once (tests/test_svdag.py).
@pytest.mark.parametrize("structure", [s for s in STRUCTURES if s != "svdag"])
def test_a_build_that_grows_its_arrays_gives_the_same_tree(grid, structure):
    # One-row first arrays: every growable array grows many times, and the build resumes after each.
    dims = np.asarray(grid.dims)
    if structure == "octree":
        (nodes_a, leaves_a, root_a, rec_a, _), (nodes_b, leaves_b, root_b, rec_b, _) = (
            build_octree(grid.positions, dims, capacity=c) for c in (None, 1))
    else:
        rule = MIDDLE if structure == "bvh" else SURFACE
        a, b = (build_binary(grid.positions, np.r_[0, 0, 0, dims], rule, capacity=c) for c in (None, 1))
        nodes_a, nodes_b = a.nodes, b.nodes
        leaves_a, root_a, rec_a, leaves_b, root_b, rec_b = a.words, a.root, a.records, b.words, b.root, b.records
    assert nodes_a.tobytes() == nodes_b.tobytes() and leaves_a.tobytes() == leaves_b.tobytes()
    assert root_a == root_b
    for field in ("interior_depth", "leaf_depth", "leaf_count"):
        np.testing.assert_array_equal(getattr(rec_a, field), getattr(rec_b, field))
    assert (rec_a.interior_area_sum, rec_a.leaf_cost_sum) == (rec_b.interior_area_sum, rec_b.leaf_cost_sum)


def test_a_plane_at_the_voxels_bounds_moves_them_as_the_partition_does():
    from accel.builders.binary import _TIGHT, _cut_empty_side
    from accel.builders.common import bounds_of, partition_voxels

    rng = np.random.default_rng(8)
    for _ in range(50):
        P = rng.integers(0, 30, (int(rng.integers(1, 40)), 3)).astype(np.uint16)
        tight, axis = bounds_of(P), int(rng.integers(0, 3))
        for plane in (tight[axis], tight[3 + axis] + 1):
            a, b = P.copy(), P.copy()
            want, got = np.zeros((2, 16), np.int64), np.zeros((2, 16), np.int64)
            m = partition_voxels(a.reshape(-1), 0, len(P), axis, plane, want, 1, 0, _TIGHT)
            assert _cut_empty_side(b, 0, len(P), plane == tight[axis], tight, got, 1, 0) == m
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(want, got)


def single_pass_partition(positions, s, e, axis, split):
    """The partition's order by its definition, one voxel at a time; (split index, bounds below, bounds above)."""
    P = [list(map(int, v)) for v in positions]
    i, j = s, e
    while i < j:
        if P[i][axis] < split:
            i += 1
        else:
            j -= 1
            P[i], P[j] = P[j], P[i]
    sides = []
    for side in (P[s:i], P[i:e]):
        lo = [min(v[k] for v in side) if side else 65535 for k in range(3)]
        sides.append(lo + [max(v[k] for v in side) if side else 0 for k in range(3)])
    return np.array(P, dtype=np.uint16), i, sides


def test_the_partition_leaves_the_voxels_in_the_order_of_the_single_pass():
    from accel.builders.common import partition_voxels

    rng = np.random.default_rng(11)
    for trial in range(400):
        n = int(rng.integers(0, 300 if trial % 8 == 0 else 30))
        P = rng.integers(0, int(rng.integers(1, 20)), (n + 4, 3)).astype(np.uint16)
        s = int(rng.integers(0, 3))
        e = s + n
        axis, split = int(rng.integers(0, 3)), int(rng.integers(0, 22))
        want, m_want, sides = single_pass_partition(P, s, e, axis, split)
        bounds = np.zeros((2, 8), np.int64)
        m = partition_voxels(P.reshape(-1), s, e, axis, split, bounds, 1, 0, 2)
        assert m == m_want
        np.testing.assert_array_equal(P, want)
        np.testing.assert_array_equal(bounds[1, 2:], sides[0])
        np.testing.assert_array_equal(bounds[0, 2:], sides[1])


def test_octree_accepts_voxels_in_any_order():
    grid = GRIDS["random"]()
    shuffled = grid_of(np.random.default_rng(0).permutation(grid.positions), grid.dims)
    a, b = build_tree(grid, "octree"), build_tree(shuffled, "octree")
    assert a.nodes.tobytes() == b.nodes.tobytes() and a.leaves.tobytes() == b.leaves.tobytes()


def test_empty_grid_and_unknown_structure_are_rejected():
    with pytest.raises(InputError, match="empty"):
        build_tree(grid_of(np.empty((0, 3)), (4, 4, 4)), "bvh")
    with pytest.raises(InputError, match="bvh, kd, octree"):
        build_tree(GRIDS["one"](), "grid")


def test_octree_leaves_sit_high_in_sparse_space():
    tree = build_tree(sparse_clusters(), "octree")
    depths = []
    walk(tree, lambda ref, d, vox, kids: depths.append(d) if not kids else None)
    assert min(depths) < max(depths)
