"""Voxel and tree files: round trips, metadata any Parquet reader sees, atomic writes, clear rejections."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from accel.util.errors import InputError
from accel.files import tree_files
from accel.files.tree_files import load_tree, save_tree
from accel.builders.trees import STRUCTURES, build_tree
from accel.files.voxel_files import load_voxels, save_voxels
from accel.voxels.voxelize import VoxelGrid
from flips import flipped


@pytest.fixture
def grid():
    rng = np.random.default_rng(4)
    positions = np.unique(rng.integers(0, 50, (2000, 3)), axis=0).astype(np.uint16)
    transform = np.array([[0.5, 0, 0, -1], [0, 0.5, 0, 2], [0, 0, 0.5, 3], [0, 0, 0, 1.0]])
    return VoxelGrid(positions, np.array([50, 50, 50]), transform, 50,
                     {"source": "test", "source_sha256": "ab" * 32})


def test_voxel_file_round_trip_and_plain_parquet_view(grid, tmp_path):
    path = tmp_path / "v.parquet"
    save_voxels(grid, path)
    back = load_voxels(path)
    np.testing.assert_array_equal(back.positions, grid.positions)
    np.testing.assert_array_equal(back.grid_to_world, grid.grid_to_world)
    assert back.resolution == 50 and list(back.dims) == [50, 50, 50]
    assert back.metadata == grid.metadata
    table = pq.read_table(path)
    assert [table.schema.field(a).type for a in "xyz"] == [pa.uint16()] * 3
    meta = {k.decode(): json.loads(v) for k, v in table.schema.metadata.items() if k.startswith(b"voxtrace.")}
    assert meta["voxtrace.format_version"] == 2
    assert meta["voxtrace.resolution"] == 50
    assert meta["voxtrace.source_sha256"] == "ab" * 32
    assert np.allclose(meta["voxtrace.grid_to_world"], grid.grid_to_world)


def test_a_voxel_moved_to_another_free_cell_is_refused_by_the_digest(grid, tmp_path):
    # Still unique, in the grid, and files need not be in Morton order: only the digest tells.
    save_voxels(grid, tmp_path / "v.parquet")
    table = pq.read_table(tmp_path / "v.parquet")
    x = table.column("x").to_numpy().copy()
    taken = {tuple(p) for p in grid.positions.tolist()}
    y0, z0 = int(grid.positions[0, 1]), int(grid.positions[0, 2])
    x[0] = next(v for v in range(50) if (v, y0, z0) not in taken)
    moved = table.set_column(0, "x", pa.array(x, pa.uint16())).replace_schema_metadata(table.schema.metadata)
    pq.write_table(moved, tmp_path / "moved.parquet")
    with pytest.raises(InputError, match=r"moved\.parquet: its voxels or fields differ .*voxtrace\.digest"):
        load_voxels(tmp_path / "moved.parquet")


def _flip_and_load(saved, grid, at, bit, folder):
    """Load ``saved`` (``grid``'s file) with one bit flipped: refused in one line naming the file, or accepted
    with the same voxels in the same grid (a flip in the source's name, say)."""
    path = flipped(saved, at, bit, folder / "flipped.parquet")
    try:
        back = load_voxels(path)
    except InputError as err:
        assert "flipped" in str(err) and "\n" not in str(err)
        return
    np.testing.assert_array_equal(back.positions, grid.positions)
    np.testing.assert_array_equal(back.dims, grid.dims)
    np.testing.assert_array_equal(back.grid_to_world, grid.grid_to_world)
    assert back.resolution == grid.resolution


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(at=st.integers(0, 2**30), bit=st.integers(0, 7))
def test_any_bit_changed_in_a_voxel_file_is_refused_or_changes_no_voxel(grid, tmp_path, at, bit):
    # tmp_path is the test's, not an example's: the file is saved by the first example.
    if not (tmp_path / "saved.parquet").exists():
        save_voxels(grid, tmp_path / "saved.parquet")
    _flip_and_load(tmp_path / "saved.parquet", grid, at, bit, tmp_path)


@pytest.mark.slow
def test_every_bit_changed_in_a_voxel_file_is_refused_or_changes_no_voxel(grid, tmp_path):
    # Every one: before the digest, a flipped bit in the positions' pages gave other voxels, loaded silently.
    save_voxels(grid, tmp_path / "saved.parquet")
    for at in range(len((tmp_path / "saved.parquet").read_bytes())):
        for bit in range(8):
            _flip_and_load(tmp_path / "saved.parquet", grid, at, bit, tmp_path)


def test_same_input_gives_the_same_bytes(grid, tmp_path):
    save_voxels(grid, tmp_path / "a.parquet")
    save_voxels(grid, tmp_path / "b.parquet")
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_failed_write_leaves_nothing_behind(grid, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(InputError, match="v.parquet: cannot write"):
        save_voxels(grid, tmp_path / "v.parquet")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("chunk", [None, 1000], ids=["one chunk", "many chunks"])
@pytest.mark.parametrize("structure", STRUCTURES)
def test_tree_file_round_trip(grid, structure, chunk, tmp_path, monkeypatch):
    if chunk:
        # Chunks of 1000 bytes (of 64 MiB in a file): buffers of several row groups, split inside nodes.
        monkeypatch.setattr(tree_files, "_CHUNK", chunk)
    tree = build_tree(grid, structure)
    assert not chunk or tree.nodes.nbytes > 2 * chunk and tree.leaves.nbytes > 2 * chunk
    save_tree(tree, tmp_path / "t.parquet")
    back = load_tree(tmp_path / "t.parquet")
    assert back.nodes.tobytes() == tree.nodes.tobytes()
    assert back.leaves.tobytes() == tree.leaves.tobytes()
    assert back.root == tree.root and back.structure == structure
    np.testing.assert_array_equal(back.root_cell, tree.root_cell)
    assert back.stats == {k: v for k, v in tree.stats.items() if k != "build_seconds"}
    # The same voxels give the same bytes: the build time stays out of the file.
    save_tree(build_tree(grid, structure), tmp_path / "again.parquet")
    assert (tmp_path / "again.parquet").read_bytes() == (tmp_path / "t.parquet").read_bytes()


def test_a_tree_file_of_another_writer_loads_the_same(grid, tmp_path, monkeypatch):
    """Rows in any order, several to a row group, dictionary-encoded data: the reader goes by the chunk
    numbers, reads a group once for all its chunks, and does not rely on voxtrace's own row groups."""
    import pyarrow.parquet as pq

    monkeypatch.setattr(tree_files, "_CHUNK", 1000)
    tree = build_tree(grid, "bvh")
    save_tree(tree, tmp_path / "t.parquet")
    table = pq.read_table(tmp_path / "t.parquet")
    order = np.random.default_rng(0).permutation(table.num_rows)
    pq.write_table(table.take(order), tmp_path / "other.parquet", row_group_size=3, use_dictionary=True)
    back = load_tree(tmp_path / "other.parquet")
    assert back.nodes.tobytes() == tree.nodes.tobytes()
    assert back.leaves.tobytes() == tree.leaves.tobytes()


def test_wrong_files_are_named_in_the_error(grid, tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_voxels(tmp_path / "missing.parquet")
    junk = tmp_path / "junk.parquet"
    junk.write_text("not parquet")
    with pytest.raises(InputError, match="junk.parquet: not a readable Parquet file"):
        load_voxels(junk)
    save_voxels(grid, tmp_path / "v.parquet")
    with pytest.raises(InputError, match="not a voxtrace tree file"):
        load_tree(tmp_path / "v.parquet")
    other = tmp_path / "other.parquet"
    pq.write_table(pa.table({"x": [1]}), other)
    with pytest.raises(InputError, match="not a voxtrace voxels file"):
        load_voxels(other)
