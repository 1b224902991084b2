"""Tree files checked on load: forged trees refused naming the first bad node, any changed byte refused or
harmless, every built tree accepted."""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from accel.builders.layouts import EMPTY_CHILD, LEAF_FLAG
from accel.builders.trees import BuildOptions, build_tree
from accel.files.tree_check import check_tree
from accel.files.tree_files import load_tree, save_tree
from accel.scenes.description import load_scene
from accel.util.errors import InputError
from accel.voxels.voxelize import voxelize
from experiments.cli import main
from flips import flipped


@pytest.fixture(scope="module")
def grid():
    return voxelize(load_scene("builtin:room").mesh(), 24)


@pytest.fixture(scope="module")
def trees(grid):
    return {name: build_tree(grid, s, BuildOptions(kd=kd) if kd else None) for name, s, kd in (
        ("bvh", "bvh", None), ("kd", "kd", "sah"), ("kd-volume-box", "kd", "volume-box"), ("octree", "octree", None))}


def test_every_built_tree_passes_and_loads_as_it_was_saved(trees, tmp_path):
    for name, tree in trees.items():
        assert check_tree(tree, name) is tree
        save_tree(tree, tmp_path / f"{name}.parquet")
        back = load_tree(tmp_path / f"{name}.parquet")
        assert back.nodes.tobytes() == tree.nodes.tobytes() and back.leaves.tobytes() == tree.leaves.tobytes()


def forged(tree, **changes):
    """The tree with its buffers edited (copies): what a file written by other code could hold."""
    nodes, leaves = tree.nodes.copy(), tree.leaves.copy()
    edit = changes.pop("edit", None)
    if edit:
        edit(nodes, leaves)
    return dataclasses.replace(tree, nodes=nodes, leaves=leaves, **changes)


def first_leaf_child(tree):
    """(node, slot, word) of a leaf child holding voxels."""
    for i, node in enumerate(tree.nodes):
        for k, c in enumerate(node["child"]):
            c = int(c)
            if c != EMPTY_CHILD and c & LEAF_FLAG and tree.leaves[c & ~LEAF_FLAG] > 0:
                return i, k, c & ~LEAF_FLAG
    raise AssertionError("no leaf")


def set_child(i, k, value):
    def edit(nodes, leaves):
        nodes["child"][i, k] = value
    return edit


def set_leaf(word, value):
    def edit(nodes, leaves):
        leaves[word] = value
    return edit


@pytest.mark.parametrize("name", ["bvh", "kd", "octree"])
def test_forged_references_are_refused_naming_the_node(trees, name):
    tree = trees[name]
    n = len(tree.nodes)
    i, k, word = first_leaf_child(tree)
    cases = [
        (set_child(0, 0, n + 5), f"interior node 0: child 0 refers to node {n + 5}, past the {n} interior nodes"),
        (set_child(n - 1, 0, 0), f"interior node {n - 1}: child 0 refers to node 0, reached before from another"),
        (set_child(i, k, LEAF_FLAG | (len(tree.leaves) + 2)), f"interior node {i}: child {k} is a leaf at word"),
        (set_leaf(word, 9), f"interior node {i}: child {k} is a leaf of 9 voxels"),
        (set_leaf(word + 1, 60000), f"interior node {i}: child {k} is a leaf holding voxel (60000, "),
    ]
    for edit, message in cases:
        with pytest.raises(InputError, match=f"^t.parquet: a damaged {name} tree: " + message.replace("(", r"\(")):
            check_tree(forged(tree, edit=edit), "t.parquet")
    with pytest.raises(InputError, match="the root reference: refers to node"):
        check_tree(forged(tree, root=n), "t.parquet")


def test_forged_geometry_is_refused(trees):
    kd, bvh, octree = trees["kd"], trees["bvh"], trees["octree"]

    def field(name, i, value):
        def edit(nodes, leaves):
            nodes[name][i] = value
        return edit

    with pytest.raises(InputError, match="interior node 0: split axis 3"):
        check_tree(forged(bvh, edit=field("axis", 0, 3)), "b")
    with pytest.raises(InputError, match="interior node 0: split plane 0 is not strictly inside"):
        check_tree(forged(kd, edit=field("split", 0, 0)), "k")
    # A BVH box that misses its voxels: the kernel's box test would pass them by.
    i, k, _ = first_leaf_child(bvh)

    def shrink(nodes, leaves):
        box = nodes["box"][i, 6 * k:6 * k + 6]
        nodes["box"][i, 6 * k + 3:6 * k + 6] = box[:3]
        nodes["box"][i, 6 * k:6 * k + 3] = box[:3]
    tree = forged(bvh, edit=shrink)
    assert np.any(tree.nodes["box"] != bvh.nodes["box"])
    with pytest.raises(InputError, match="outside the region of its node"):
        check_tree(tree, "b")
    with pytest.raises(InputError, match="not a power-of-two cube"):
        check_tree(forged(octree, root_cell=np.r_[0, 0, 0, 24, 24, 24]), "o")
    # The same nodes under a cube half as wide: the deepest nodes lie deeper than its side allows.
    side = int(octree.root_cell[3])
    with pytest.raises(InputError, match="deeper than the root cell's side allows|outside the"):
        check_tree(forged(octree, root_cell=np.r_[0, 0, 0, [side // 4] * 3]), "o")


def test_an_unreachable_node_is_refused(trees):
    tree = trees["kd"]
    extra = np.zeros(len(tree.nodes) + 1, dtype=tree.nodes.dtype)
    extra[:-1], extra[-1] = tree.nodes, tree.nodes[-1]
    with pytest.raises(InputError, match=f"interior node {len(tree.nodes)}: is not reached from the root"):
        check_tree(dataclasses.replace(tree, nodes=extra), "k")


def test_interior_nodes_under_a_leaf_root_are_refused(trees):
    # A root that is a leaf reaches none of the interior nodes a forged file may still carry.
    tree = trees["bvh"]
    _, _, word = first_leaf_child(tree)
    with pytest.raises(InputError, match="interior node 0: is not reached from the root"):
        check_tree(dataclasses.replace(tree, root=LEAF_FLAG | word), "b")


def test_a_forged_file_is_refused_by_render_in_one_line(trees, tmp_path, capsys):
    tree = trees["octree"]
    path = tmp_path / "forged.parquet"
    save_tree(forged(tree, edit=set_child(0, 0, 0)), path)
    out = tmp_path / "r"
    assert main(["render", str(path), "--rays", "primary", "--width", "8", "--height", "8", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "forged.parquet: a damaged octree tree: interior node 0: child 0 refers to node 0" in err
    assert err.count("\n") == 1 and not out.exists()


@pytest.fixture(scope="module")
def saved(trees, tmp_path_factory):
    folder = tmp_path_factory.mktemp("saved")
    for name in ("bvh", "kd", "octree"):
        save_tree(trees[name], folder / f"{name}.parquet")
    return folder


def _flip_and_load(saved, trees, name, at, bit, folder):
    """Load the saved ``name`` tree with bit ``bit`` of byte ``at`` flipped: refused in one line naming the
    file, or accepted with everything the kernels read unchanged (a flip in the statistics, say)."""
    path = flipped(saved / f"{name}.parquet", at, bit, folder / f"flipped-{name}.parquet")
    try:
        tree = load_tree(path)
    except InputError as err:
        assert "flipped" in str(err) and "\n" not in str(err)
        return
    want = trees[name]
    assert tree.nodes.tobytes() == want.nodes.tobytes() and tree.leaves.tobytes() == want.leaves.tobytes()
    assert (tree.structure, tree.root) == (want.structure, want.root)
    for a, b in ((tree.root_cell, want.root_cell), (tree.dims, want.dims), (tree.grid_to_world, want.grid_to_world)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", ["bvh", "kd", "octree"])
@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(at=st.integers(0, 2**30), bit=st.integers(0, 7))
def test_any_bit_changed_in_a_tree_file_is_refused_or_changes_nothing_the_kernels_read(saved, trees, name, at, bit,
                                                                                       tmp_path_factory):
    _flip_and_load(saved, trees, name, at, bit, tmp_path_factory.getbasetemp())


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bvh", "kd", "octree"])
def test_every_bit_changed_in_a_tree_file_is_refused_or_changes_nothing_the_kernels_read(saved, trees, name,
                                                                                         tmp_path):
    # Every one, not a sample: a few bytes of the footer once made pyarrow abort the process (a C++
    # exception thrown through its metadata accessors), and 150 samples of 6,000 bytes missed them.
    for at in range(len((saved / f"{name}.parquet").read_bytes())):
        for bit in range(8):
            _flip_and_load(saved, trees, name, at, bit, tmp_path)
