"""Property-based corruptions (issue 11): random damage to valid voxel and tree files and random scene
descriptions give an InputError naming the file, or a valid, finite result; never another exception."""

import json
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from accel.files.tree_files import load_tree, save_tree
from accel.files.voxel_files import load_voxels, save_voxels
from accel.util.errors import InputError

# Derandomised: the same examples on every run, so CI is as reproducible as the rest of the suite.
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
JSON = st.recursive(st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=8),
                    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=5), kids, max_size=4),
                    max_leaves=20)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from accel.builders.trees import build_tree
    from accel.scenes.description import load_scene
    from accel.voxels.voxelize import voxelize

    folder = tmp_path_factory.mktemp("valid")
    grid = voxelize(load_scene("builtin:blob").mesh(), 12)
    save_voxels(grid, folder / "v.parquet")
    save_tree(build_tree(grid, "kd"), folder / "t.parquet")
    return folder


def check_grid(grid):
    assert np.isfinite(grid.grid_to_world).all() and grid.grid_to_world.shape == (4, 4)
    assert len(grid.dims) == 3 and (grid.dims >= 1).all()
    assert len(grid) == 0 or (grid.positions.max(axis=0) < grid.dims).all()


def check_tree(tree):
    assert np.isfinite(tree.grid_to_world).all() and tree.grid_to_world.shape == (4, 4)
    assert len(tree.dims) == 3 and isinstance(tree.stats, dict)


def load_or_input_error(load, check, path):
    try:
        result = load(path)
    except InputError as err:
        assert str(path.name) in str(err) and "\n" not in str(err)
        return
    check(result)


def damage(data, edits):
    data = bytearray(data)
    for pos, value in edits:
        data[pos % len(data)] = value
    return bytes(data)


FILES = {"voxels": ("v.parquet", load_voxels, check_grid), "tree": ("t.parquet", load_tree, check_tree)}


@pytest.mark.parametrize("kind", FILES)
@SETTINGS
@given(edits=st.lists(st.tuples(st.integers(0, 2**20), st.integers(0, 255)), min_size=1, max_size=8),
       cut=st.none() | st.integers(0, 4000))
def test_damaged_file_bytes(files, kind, edits, cut):
    name, load, check = FILES[kind]
    data = damage((files / name).read_bytes(), edits)
    path = files / f"damaged-{name}"
    path.write_bytes(data if cut is None else data[:cut])
    load_or_input_error(load, check, path)


def rewrite(src, dst, key, value):
    table = pq.read_table(src)
    meta = dict(table.schema.metadata)
    meta[f"voxtrace.{key}".encode()] = value if isinstance(value, bytes) else json.dumps(value).encode()
    pq.write_table(table.replace_schema_metadata(meta), dst)


METADATA_KEYS = {
    "voxels": ["format", "format_version", "resolution", "dims", "grid_to_world", "source", "triangles",
               "degenerate_dropped", "digest"],
    "tree": ["format", "format_version", "structure", "node_layout", "buffer_bytes", "root", "root_cell", "dims",
             "grid_to_world", "stats", "digest"],
}


@pytest.mark.parametrize("kind", FILES)
@SETTINGS
@given(data=st.data(), value=JSON | st.binary(max_size=12))
def test_random_metadata(files, kind, data, value):
    name, load, check = FILES[kind]
    key = data.draw(st.sampled_from(METADATA_KEYS[kind]), label="key")
    rewrite(files / name, files / f"meta-{name}", key, value)
    load_or_input_error(load, check, files / f"meta-{name}")


TOML_VALUE = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False), st.text(max_size=6), st.booleans(),
                       st.lists(st.floats(allow_nan=False, width=32) | st.integers(-9, 9), max_size=4))


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if np.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    return str(v)


@SETTINGS
@given(camera=st.dictionaries(st.sampled_from(["eye", "target", "up", "fov", "width", "height", "zoom"]),
                              TOML_VALUE, max_size=7),
       top=st.dictionaries(st.sampled_from(["name", "resolutions", "colour"]), TOML_VALUE, max_size=2),
       light=st.dictionaries(st.sampled_from(["corner", "edge_u", "edge_v"]), TOML_VALUE, max_size=3))
def test_random_scene_descriptions(files, camera, top, light):
    from accel.scenes.description import load_scene
    from traversal.camera import make_view

    folder = files
    (folder / "tetra.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    lines = ['mesh = "tetra.obj"'] + [f"{k} = {toml_value(v)}" for k, v in top.items()]
    lines += ["[camera]"] + [f"{k} = {toml_value(v)}" for k, v in camera.items()]
    if light:
        lines += ["[area_light]"] + [f"{k} = {toml_value(v)}" for k, v in light.items()]
    path = folder / "random.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        scene = load_scene(str(path))
        view = make_view(scene, np.eye(4), np.array([8, 8, 8]), 16, 12)
    except InputError as err:
        assert "random.toml" in str(err) or "tetra" in str(err) or "image" in str(err), str(err)
        return
    for name in ("eye", "cam_u", "cam_v", "cam_w", "light", "area_corner", "area_u", "area_v"):
        assert np.isfinite(getattr(view, name)).all()
