"""The bad-input and fault campaign (issue 11): no traceback, no wrong result, no partial output.

Every case asserts the exit status, a one-line message naming the path or
field, no traceback, and that no output (not even a hidden temporary one) is
left.  Stages: meshes, scene TOML, voxel Parquet, tree Parquet, study TOML,
CLI option ranges, output paths, signals, stale and concurrent outputs,
non-finite geometry.  Property-based corruptions are in
``tests/test_bad_input_properties.py``.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from accel.files.tree_files import VERSION as TREE_VERSION, load_tree, save_tree
from accel.files.voxel_files import load_voxels, save_voxels
from accel.util.errors import InputError
from experiments.cli import main

ROOT = Path(__file__).resolve().parents[1]
TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
FRAME = ["--width", "16", "--height", "12", "--repeats", "1"]


def cli(argv, capsys, status=2, message=None):
    """Run the CLI in-process; check status, one line naming ``message``, no traceback."""
    code = main([str(a) if not isinstance(a, bytes) else os.fsdecode(a) for a in argv])
    err = capsys.readouterr().err
    assert code == status, err
    if status != 0:
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1, err
        assert lines[0].startswith("voxtrace: "), err
        if message is not None:
            assert message in lines[0], err
    assert "Traceback" not in err
    return err


def leftovers(folder):
    """Every file and folder under ``folder`` (hidden temporaries included)."""
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*"))


@pytest.fixture(scope="module")
def voxel_file(tmp_path_factory):
    from accel.scenes.description import load_scene
    from accel.voxels.voxelize import voxelize

    path = tmp_path_factory.mktemp("vox") / "blob.parquet"
    save_voxels(voxelize(load_scene("builtin:blob").mesh(), 16), path)
    return path


@pytest.fixture(scope="module")
def tree_file(voxel_file, tmp_path_factory):
    from accel.builders.trees import build_tree

    path = tmp_path_factory.mktemp("tree") / "bvh.parquet"
    save_tree(build_tree(load_voxels(voxel_file), "bvh"), path)
    return path


def rewrite_meta(src, dst, **changes):
    """Copy a voxtrace Parquet file with metadata keys changed (None: removed; bytes: raw)."""
    table = pq.read_table(src)
    meta = dict(table.schema.metadata)
    for key, value in changes.items():
        k = f"voxtrace.{key}".encode()
        if value is None:
            meta.pop(k, None)
        else:
            meta[k] = value if isinstance(value, bytes) else json.dumps(value).encode()
    pq.write_table(table.replace_schema_metadata(meta), dst)
    return dst


# ----------------------------------------------------------------------------------------------- meshes

MESHES = {
    "empty": ("empty.obj", ""),
    "garbage": ("garbage.obj", "this is not an obj\x00\x01\x02"),
    "nan-vertex": ("nan.obj", TETRA.replace("v 1 0 0", "v nan 0 0")),
    "inf-vertex": ("inf.obj", TETRA.replace("v 1 0 0", "v inf 0 0")),
    "degenerate": ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"),
    "huge": ("huge.obj", TETRA.replace("v 1 0 0", "v 1e300 0 0").replace("v 0 1 0", "v 0 -1e300 0")),
    "unknown-suffix": ("mesh.xyz", TETRA),
    "no-suffix": ("mesh", TETRA),
    # OBJ counts from 1: an index of 0 (of a vertex, or of its texture coordinate) is no vertex.
    "index-0": ("zero.obj", TETRA.replace("f 1 2 3", "f 0 2 3")),
    "texture-index-0": ("zero-vt.obj", "vt 0 0\n" + TETRA.replace("f 1 2 4", "f 1/1 2/0 4/1")),
    "index-minus-0": ("minus-zero.obj", TETRA.replace("f 1 2 3", "f 1 -0 3")),
    "index-0-continued": ("continued.obj", TETRA.replace("f 1 2 3", "f 1 2 \\\n0")),
}


@pytest.mark.parametrize("case", sorted(MESHES))
def test_bad_mesh(case, tmp_path, capsys):
    name, text = MESHES[case]
    mesh = tmp_path / name
    mesh.write_text(text)
    out = tmp_path / "out"
    cli(["voxelize", mesh, "--res", 8, "-o", out / "v.parquet"], capsys, message=str(mesh))
    assert not out.exists()


def test_obj_zeros_outside_face_indices_are_no_error(tmp_path, capsys):
    # A 0 in a comment, in a vertex, or as a digit of an index (10) is not an index of 0.
    mesh = tmp_path / "fine.obj"
    mesh.write_text("# f 0 0 0\n" + TETRA.replace("v 0 0 0", "v 0.0 0 0") + "v 0 0 2\n" * 6 + "f 10 2 3\n")
    cli(["voxelize", mesh, "--res", 8, "-o", tmp_path / "v.parquet"], capsys, status=0)


def test_obj_text_in_latin_1_is_read_and_bytes_no_encoding_explains_are_refused(tmp_path, capsys):
    plain, latin = tmp_path / "plain.obj", tmp_path / "latin.obj"
    plain.write_text(TETRA)
    latin.write_bytes("# mod\xe8le export\xe9 par Caf\xe9 3D\no t\xeate\n".encode("cp1252") + TETRA.encode())
    for mesh in (plain, latin):
        cli(["voxelize", mesh, "--res", 8, "-o", tmp_path / f"{mesh.stem}.parquet"], capsys, status=0)
    a, b = (load_voxels(tmp_path / f"{m}.parquet") for m in ("plain", "latin"))
    np.testing.assert_array_equal(a.positions, b.positions)
    # 0x81 and 0x8d are no character of Windows-1252, and are not UTF-8 either.
    garbled = tmp_path / "garbled.obj"
    garbled.write_bytes(b"# \x81\x8d\n" + TETRA.encode())
    cli(["voxelize", garbled, "--res", 8, "-o", tmp_path / "g.parquet"], capsys, message="not text in any of")
    assert not (tmp_path / "g.parquet").exists()


def test_mesh_missing_and_folder(tmp_path, capsys):
    cli(["voxelize", tmp_path / "nope.obj", "--res", 8, "-o", tmp_path / "v.parquet"], capsys, message="nope.obj")
    (tmp_path / "dir.obj").mkdir()
    cli(["voxelize", tmp_path / "dir.obj", "--res", 8, "-o", tmp_path / "v.parquet"], capsys, message="dir.obj")
    assert leftovers(tmp_path) == ["dir.obj"]


def test_huge_mesh_prints_one_line_not_warnings(tmp_path):
    mesh = tmp_path / "huge.obj"
    mesh.write_text(MESHES["huge"][1])
    proc = subprocess.run([sys.executable, "-W", "default", "-m", "experiments.cli", "voxelize", str(mesh),
                           "--res", "8", "-o", str(tmp_path / "v.parquet")], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "RuntimeWarning" not in proc.stderr, proc.stderr


def test_non_utf8_mesh_name_is_read(tmp_path, capsys):
    mesh = Path(os.fsdecode(bytes(tmp_path) + b"/t\xe9tra.obj"))
    mesh.write_text(TETRA)
    cli(["voxelize", mesh, "--res", 8, "-o", tmp_path / "v.parquet"], capsys, status=0)
    assert len(load_voxels(tmp_path / "v.parquet")) > 0


# -------------------------------------------------------------------------------------------- scene TOML

def scene_toml(tmp_path, body):
    (tmp_path / "tetra.obj").write_text(TETRA)
    path = tmp_path / "scene.toml"
    path.write_text(textwrap.dedent(body))
    return path


GOOD_CAMERA = '[camera]\neye = [3, 3, 3]\ntarget = [0, 0, 0]\nfov = 60\nwidth = 16\nheight = 12\n'
SCENES = {
    "not-toml": ('mesh = "tetra.obj"\n[camera\n', "scene.toml"),
    "no-mesh-key": (GOOD_CAMERA, "mesh"),
    "missing-mesh": ('mesh = "gone.obj"\n' + GOOD_CAMERA, "gone.obj"),
    "no-camera": ('mesh = "tetra.obj"\n', "camera"),
    "fov-text": ('mesh = "tetra.obj"\n' + GOOD_CAMERA.replace("fov = 60", 'fov = "wide"'), "fov"),
    "fov-180": ('mesh = "tetra.obj"\n' + GOOD_CAMERA.replace("fov = 60", "fov = 180"), "fov"),
    "eye-2-vector": ('mesh = "tetra.obj"\n' + GOOD_CAMERA.replace("eye = [3, 3, 3]", "eye = [3, 3]"), "eye"),
    "eye-nan": ('mesh = "tetra.obj"\n' + GOOD_CAMERA.replace("eye = [3, 3, 3]", "eye = [nan, 3, 3]"), "eye"),
    "up-parallel": ('mesh = "tetra.obj"\n' + GOOD_CAMERA + "up = [1, 1, 1]\n", "up"),
    "unknown-key": ('mesh = "tetra.obj"\ncolour = 3\n' + GOOD_CAMERA, "colour"),
    "resolution-0": ('mesh = "tetra.obj"\nresolutions = [0]\n' + GOOD_CAMERA, "resolutions"),
    "width-0": ('mesh = "tetra.obj"\n' + GOOD_CAMERA.replace("width = 16", "width = 0"), "width"),
}


@pytest.mark.parametrize("case", sorted(SCENES))
def test_bad_scene_description(case, tmp_path, capsys):
    body, message = SCENES[case]
    path = scene_toml(tmp_path, body)
    cli(["voxelize", path, "--res", 8, "-o", tmp_path / "out" / "v.parquet"], capsys, message=message)
    assert not (tmp_path / "out").exists()


def test_camera_far_beyond_float32_is_refused_before_tracing(tmp_path, capsys):
    path = scene_toml(tmp_path, 'mesh = "tetra.obj"\n' + GOOD_CAMERA.replace("eye = [3, 3, 3]", "eye = [1e300, 3, 3]"))
    cli(["render", path, "--res", 8, "--structure", "bvh", "--rays", "primary", *FRAME, "-o", tmp_path / "r"],
        capsys, message="not finite")
    assert not (tmp_path / "r").exists()


# --------------------------------------------------------------------------------------- voxel Parquet

VOXEL_META = {
    "dims-text": ({"dims": "big"}, "voxtrace.dims"),
    "dims-2-vector": ({"dims": [16, 16]}, "voxtrace.dims"),
    "dims-zero": ({"dims": [0, 16, 16]}, "voxtrace.dims"),
    "dims-float": ({"dims": [16.5, 16, 16]}, "voxtrace.dims"),
    "dims-beyond-resolution": ({"dims": [60000, 16, 16]}, "voxtrace.dims"),
    "dims-missing": ({"dims": None}, "voxtrace.dims"),
    "resolution-text": ({"resolution": "abc"}, "voxtrace.resolution"),
    "resolution-zero": ({"resolution": 0}, "voxtrace.resolution"),
    "resolution-bool": ({"resolution": True}, "voxtrace.resolution"),
    "resolution-missing": ({"resolution": None}, "voxtrace.resolution"),
    "g2w-2x2": ({"grid_to_world": [[1, 0], [0, 1]]}, "voxtrace.grid_to_world"),
    "g2w-singular": ({"grid_to_world": [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]]},
                     "voxtrace.grid_to_world"),
    "g2w-nan": ({"grid_to_world": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
                "voxtrace.grid_to_world"),
    "g2w-not-affine": ({"grid_to_world": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]]},
                       "voxtrace.grid_to_world"),
    "g2w-text": ({"grid_to_world": "identity"}, "voxtrace.grid_to_world"),
    "g2w-missing": ({"grid_to_world": None}, "voxtrace.grid_to_world"),
    "format-wrong": ({"format": "tree", "format_version": TREE_VERSION}, "voxtrace.format"),
    "format-missing": ({"format": None}, "voxtrace.format"),
    "version-1": ({"format_version": 1}, "version"),
    "digest-other": ({"digest": "0" * 32}, "voxtrace.digest"),
    "digest-missing": ({"digest": None}, "voxtrace.digest"),
    "version-bool": ({"format_version": True}, "version"),
    "meta-not-json": ({"dims": b"[16, 16"}, "voxtrace.dims"),
    "triangles-negative": ({"triangles": -4}, "voxtrace.triangles"),
    "source-number": ({"source": 5}, "voxtrace.source"),
}


@pytest.mark.parametrize("case", sorted(VOXEL_META))
def test_bad_voxel_metadata(case, voxel_file, tmp_path, capsys):
    changes, message = VOXEL_META[case]
    if case == "g2w-nan":
        # JSON has no NaN literal but Python's json writes one; readers decode it.
        changes = {"grid_to_world": b"[[NaN, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"}
    bad = rewrite_meta(voxel_file, tmp_path / "bad.parquet", **changes)
    # render takes tree files too: a file that says it is one is read as one, and lacks a tree's keys.
    render_message = "voxtrace.structure" if case == "format-wrong" else message
    for argv, expected in ((["build", bad, "--structure", "bvh", "-o", tmp_path / "out" / "t.parquet"], message),
                           (["render", bad, "--structure", "bvh", "--rays", "primary", *FRAME,
                             "-o", tmp_path / "out" / "r"], render_message)):
        err = cli(argv, capsys, message=expected)
        assert "bad.parquet" in err
    assert not (tmp_path / "out").exists()


def voxel_table_cases(voxel_file):
    table = pq.read_table(voxel_file)
    meta = table.schema.metadata
    x = table.column("x").to_numpy()
    return {
        "column-int32": table.set_column(0, "x", pa.array(x.astype(np.int32))),
        "column-missing": table.drop_columns(["z"]),
        "column-nulls": table.set_column(0, "x", pa.array([None] + list(x[1:]), pa.uint16())),
        "outside-grid": table.set_column(0, "x", pa.array(np.full_like(x, 1000), pa.uint16())),
        "duplicated": pa.concat_tables([table, table]),
        "one-repeated": pa.concat_tables([table, table.slice(3, 1)]),
    }, meta


@pytest.mark.parametrize("case", ["column-int32", "column-missing", "column-nulls", "outside-grid", "duplicated",
                                  "one-repeated"])
def test_bad_voxel_table(case, voxel_file, tmp_path, capsys):
    tables, meta = voxel_table_cases(voxel_file)
    bad = tmp_path / "bad.parquet"
    pq.write_table(tables[case].replace_schema_metadata(meta), bad)
    cli(["build", bad, "--structure", "kd", "-o", tmp_path / "t.parquet"], capsys, message="bad.parquet")
    assert leftovers(tmp_path) == ["bad.parquet"]


@pytest.mark.parametrize("case", ["truncated", "empty-file", "text", "folder"])
def test_unreadable_voxel_file(case, voxel_file, tmp_path, capsys):
    bad = tmp_path / "bad.parquet"
    if case == "truncated":
        bad.write_bytes(voxel_file.read_bytes()[: voxel_file.stat().st_size // 2])
    elif case == "empty-file":
        bad.write_bytes(b"")
    elif case == "text":
        bad.write_text("x,y,z\n1,2,3\n")
    else:
        bad.mkdir()
    cli(["build", bad, "--structure", "octree", "-o", tmp_path / "t.parquet"], capsys, message="bad.parquet")
    cli(["render", bad, "--structure", "bvh", "--rays", "primary", *FRAME, "-o", tmp_path / "r"], capsys,
        message="bad.parquet")
    assert leftovers(tmp_path) == ["bad.parquet"]


def test_nan_transform_never_traces(voxel_file, tmp_path):
    """Before: a NaN grid_to_world traced a flat grey image with status 0."""
    bad = rewrite_meta(voxel_file, tmp_path / "nan.parquet",
                       grid_to_world=b"[[NaN, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]")
    with pytest.raises(InputError, match="grid_to_world"):
        load_voxels(bad)


# ---------------------------------------------------------------------------------------- tree Parquet

TREE_META = {
    "structure-unknown": ({"structure": "quadtree"}, "structure"),
    "structure-missing": ({"structure": None}, "structure"),
    "layout-other": ({"node_layout": {"name": "x", "size": 3}}, "node layout"),
    "root-text": ({"root": "top"}, "voxtrace.root"),
    "root-outside": ({"root": 10**6}, "the root reference: refers to node 1000000, past the"),
    "root-negative": ({"root": -1}, "voxtrace.root must be an integer in 0..4294967295"),
    # A field the walk accepts, changed: the digest of what the kernels read says so.
    "root-cell-moved": ({"root_cell": [0, 0, 0, 64, 64, 64]}, "differ from those it was written with"),
    "dims-2-vector": ({"dims": [4, 4]}, "voxtrace.dims"),
    "root-cell-text": ({"root_cell": "all"}, "voxtrace.root_cell"),
    "g2w-singular": ({"grid_to_world": [[1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
                     "voxtrace.grid_to_world"),
    "stats-list": ({"stats": [1, 2]}, "voxtrace.stats"),
    "format-voxels": ({"format": "voxels"}, "voxtrace.format"),
    "version-2": ({"format_version": 2}, "version"),
    "buffer-bytes-missing": ({"buffer_bytes": None}, "voxtrace.buffer_bytes"),
    "buffer-bytes-list": ({"buffer_bytes": [64, 64]}, "voxtrace.buffer_bytes must map"),
    "buffer-bytes-negative": ({"buffer_bytes": {"interior": -1, "leaves": 2}}, "voxtrace.buffer_bytes must map"),
    "buffer-bytes-short": ({"buffer_bytes": {"interior": 0, "leaves": 0}}, "larger than metadata voxtrace.buffer"),
    "buffer-bytes-long": ({"buffer_bytes": {"interior": 36 * 10**5, "leaves": 10**6}},
                          "where metadata voxtrace.buffer"),
    # Not allocated: the file holds one chunk a buffer, not the 2**40 its size would take.
    "buffer-bytes-huge": ({"buffer_bytes": {"interior": 36 << 40, "leaves": 2}}, "expected 0 to"),
    "buffer-bytes-part-node": ({"buffer_bytes": {"interior": 35, "leaves": 2}}, "whole bvh_node nodes"),
    "digest-missing": ({"digest": None}, "voxtrace.digest"),
}


@pytest.mark.parametrize("case", sorted(TREE_META))
def test_bad_tree_metadata(case, tree_file, tmp_path):
    changes, message = TREE_META[case]
    bad = rewrite_meta(tree_file, tmp_path / "bad.parquet", **changes)
    with pytest.raises(InputError, match=message) as err:
        load_tree(bad)
    assert "bad.parquet" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("case", ["truncated", "chunk-missing", "odd-size", "column-type", "unknown-buffer"])
def test_bad_tree_table(case, tree_file, tmp_path):
    table = pq.read_table(tree_file)
    meta = table.schema.metadata
    bad = tmp_path / "bad.parquet"
    if case == "truncated":
        bad.write_bytes(tree_file.read_bytes()[:-100])
    else:
        if case == "chunk-missing":
            table = table.filter(pa.compute.equal(table.column("buffer"), "interior"))
        elif case == "odd-size":
            data = [d[:-1] for d in table.column("data").to_pylist()]
            table = table.set_column(2, "data", pa.array(data, pa.large_binary()))
        elif case == "column-type":
            table = table.set_column(1, "chunk", pa.array([float(c) for c in table.column("chunk").to_pylist()]))
        else:
            table = table.set_column(0, "buffer", pa.array(["nodes"] * table.num_rows))
        pq.write_table(table.replace_schema_metadata(meta), bad)
    with pytest.raises(InputError, match="bad.parquet"):
        load_tree(bad)


# ----------------------------------------------------------------------------------------- study TOML

STUDY = textwrap.dedent("""\
    name = "tiny"
    scenes = ["builtin:blob"]
    resolutions = [16]
    structures = ["bvh"]
    rays = ["primary"]
    samples = 2
    image = [16, 12]
    simd = [8]
    hardware_width = 8
    presets = ["gcn-w9100"]
    stack = 8
    seed = 0
    repeats = 1
    """)

STUDIES = {
    "not-toml": ("name = [", "study.toml"),
    "unknown-structure": (STUDY.replace('["bvh"]', '["quadtree"]'), "quadtree"),
    "simd-zero": (STUDY.replace("simd = [8]", "simd = [0]"), "simd"),
    "image-text": (STUDY.replace("image = [16, 12]", 'image = "hd"'), "image"),
    "unknown-key": (STUDY + "colour = 1\n", "colour"),
    "unknown-rays": (STUDY.replace('["primary"]', '["xray"]'), "xray"),
}


@pytest.mark.parametrize("case", sorted(STUDIES))
def test_bad_study(case, tmp_path, capsys):
    body, message = STUDIES[case]
    path = tmp_path / "study.toml"
    path.write_text(body)
    cli(["run", path, "--quiet", "-o", tmp_path / "out"], capsys, message=message)
    assert not (tmp_path / "out").exists()


def test_missing_study(tmp_path, capsys):
    cli(["run", tmp_path / "none.toml", "--quiet", "-o", tmp_path / "out"], capsys, message="none.toml")


def test_a_dry_run_into_a_file_is_refused_as_the_run_is(tmp_path, capsys):
    study, out = tmp_path / "tiny.toml", tmp_path / "out.txt"
    study.write_text(STUDY)
    out.write_text("notes")
    for dry in ([], ["--dry-run"]):
        cli(["run", study, "--quiet", "-o", out, *dry], capsys, message="out.txt: exists and is not a folder")
    assert out.read_text() == "notes"


def test_the_cuda_backend_without_its_package_is_one_line_before_any_scene_is_built(tmp_path, capsys, monkeypatch):
    import sys

    import accel.voxels.voxelize as vox

    # As on a machine without the optional cuda-bindings (None in sys.modules fails the import).
    monkeypatch.setitem(sys.modules, "cuda", None)
    monkeypatch.setattr(vox, "voxelize_triangles", lambda *a: pytest.fail("voxelised before the check"))
    cli(["validate", "builtin:blob", "--res", 8, "--structure", "bvh", "--rays", "primary", "--backend", "cuda",
         "-o", tmp_path / "v"], capsys, message="--backend cuda: cuda-bindings is not importable (")
    assert not (tmp_path / "v").exists()


# ---------------------------------------------------------------------------------- CLI option ranges

SCENE_ARGS = ["builtin:blob", "--structure", "bvh", "--rays", "ao"]
OPTIONS = {
    "res-0": (["voxelize", "builtin:blob", "--res", "0"], "resolution 0"),
    "res-text": (["voxelize", "builtin:blob", "--res", "abc"], "resolution"),
    "res-70000": (["voxelize", "builtin:blob", "--res", "70000"], "70000"),
    "seed-negative": (["voxelize", "builtin:blob", "--res", "8", "--seed", "-1"], "seed"),
    "structure-bad": (["build", "x.parquet", "--structure", "quad"], "--structure"),
    "res-missing": (["voxelize", "builtin:blob"], "--res"),
    "command-unknown": (["paint"], "paint"),
    "width-0": (["render", *SCENE_ARGS, "--width", "0"], "image size 0"),
    "height-huge": (["render", *SCENE_ARGS, "--height", "20000"], "20000"),
    "spp-0": (["render", *SCENE_ARGS, "--spp", "0"], "samples per pixel 0"),
    # 16384 x 16384 x 1024 AO rays: 10 TiB of results, refused with its size before anything is traced.
    "frame-beyond-memory": (["render", *SCENE_ARGS, "--width", "16384", "--height", "16384", "--spp", "1024"],
                            "16384 x 16384 at 1024 samples a pixel: the frame's results take 10250.0 GiB"),
    "spp-2000": (["render", *SCENE_ARGS, "--spp", "2000"], "2000"),
    "stack-0": (["render", *SCENE_ARGS, "--stack", "0"], "stack size 0"),
    "stack-65": (["render", *SCENE_ARGS, "--stack", "65"], "stack size 65"),
    "repeats-0": (["render", *SCENE_ARGS, "--repeats", "0"], "repeats 0"),
    "rays-bad": (["render", "builtin:blob", "--structure", "bvh", "--rays", "gamma"], "--rays"),
    "spp-with-primary": (["render", "builtin:blob", "--structure", "bvh", "--rays", "primary", "--spp", "4"],
                         "--spp 4"),
    "spp-with-shadow": (["simulate", "builtin:blob", "--structure", "kd", "--rays", "shadow", "--spp", "4"],
                        "--spp 4"),
    "simd-0": (["simulate", *SCENE_ARGS, "--simd", "0"], "SIMD width 0"),
    "simd-2000": (["simulate", *SCENE_ARGS, "--simd", "2000"], "2000"),
    "preset-bad": (["simulate", *SCENE_ARGS, "--preset", "vax"], "--preset"),
    "lane-events-bad": (["simulate", *SCENE_ARGS, "--lane-events", "sometimes"], "--lane-events"),
    # Refused once the frame is known, inside the folder's lock: still no folder, and no progress bar first.
    "lane-events-outside": (["simulate", *SCENE_ARGS, "--lane-events", "999999"], "work-group 999999 is outside"),
    "lane-map-bad": (["simulate", *SCENE_ARGS, "--lane-map", "hilbert"], "--lane-map"),
    "lane-map-bad-render": (["render", *SCENE_ARGS, "--lane-map", "zigzag"], "--lane-map"),
    "repack-0": (["simulate", *SCENE_ARGS, "--repack", "0"], "re-packing pool 0"),
    "repack-2000": (["simulate", *SCENE_ARGS, "--repack", "2000"], "2000"),
    "repack-policy-bad": (["simulate", *SCENE_ARGS, "--repack", "2", "--repack-policy", "swap"], "--repack-policy"),
    "repack-policy-alone": (["simulate", *SCENE_ARGS, "--repack-policy", "dwf"], "--repack-policy needs --repack"),
    "repack-with-steps": (["simulate", *SCENE_ARGS, "--repack", "2", "--steps"], "--steps"),
    "repack-with-lane-events": (["simulate", *SCENE_ARGS, "--repack", "2", "--lane-events", "all"], "--lane-events"),
    "repack-with-sample": (["simulate", *SCENE_ARGS, "--repack", "2", "--sample", "0.5"], "--sample can not go"),
    "repack-with-persistent": (["simulate", *SCENE_ARGS, "--repack", "2", "--loop", "persistent"],
                               "--loop persistent deals rays from work-group queues"),
    "repack-with-persistent-while-while": (["simulate", *SCENE_ARGS, "--repack", "2", "--loop",
                                            "persistent-while-while"], "--loop persistent-while-while"),
    "persistent-width-of-wg16": (["simulate", *SCENE_ARGS, "--loop", "persistent", "--lane-map", "wg16", "--simd",
                                  "48"], "SIMD width 48: persistent threads share a work-group's queue of 256"),
    "persistent-width-sampled": (["simulate", *SCENE_ARGS, "--loop", "persistent", "--sample", "0.5", "--simd",
                                  "96"], "SIMD width 96: persistent threads"),
    "res-with-voxel-file": (None, "--res"),
    # The library names the field (scenes, scene); the command line its flag.
    "scenes-not-a-folder": (["voxelize", "absent.obj", "--res", "8", "--scenes", "/absent-scenes"],
                            "--scenes /absent-scenes: not a folder"),
    "scene-without-tree-file": (["render", *SCENE_ARGS, "--scene", "builtin:room"],
                                "--scene builtin:room: only a tree file takes a scene"),
    # A built-in scene reads no folder: a mistyped one had passed unsaid.
    "scenes-not-a-folder-builtin": (["simulate", *SCENE_ARGS, "--scenes", "/absent-scenes"],
                                    "--scenes /absent-scenes: not a folder"),
    # A name that matches no section or scene had run nothing and written an empty report, at status 0.
    "beyond-section-unknown": (["beyond", "--section", "loop"],
                               "--section 'loop': choose from lane_maps, loops, repacking, structures"),
    "beyond-scene-unknown": (["beyond", "--section", "loops", "--scene", "bunny"],
                             "--scene 'bunny': choose from courtyard, room, conference"),
}


@pytest.mark.parametrize("case", sorted(OPTIONS))
def test_option_out_of_range_is_one_line_before_any_work(case, tmp_path, capsys, voxel_file):
    argv, message = OPTIONS[case]
    if argv is None:
        argv = ["render", voxel_file, "--res", "8", "--structure", "bvh", "--rays", "primary"]
    out = tmp_path / "out"
    cli(argv + (["-o", str(out)] if case != "command-unknown" else []), capsys, message=message)
    assert not out.exists()


def test_devices_lists_devices_when_the_environment_names_none(monkeypatch, capsys):
    monkeypatch.setenv("VOXTRACE_DEVICE", "no-such-device")
    assert main(["devices"]) == 0
    captured = capsys.readouterr()
    assert "no-such-device" in captured.err and captured.out.strip()


# --------------------------------------------------------------------------------------- output paths

def test_output_that_is_a_folder_is_named_and_refused_before_work(tmp_path, capsys, monkeypatch):
    import accel.voxels.voxelize as vox

    out = tmp_path / "existdir"
    out.mkdir()
    monkeypatch.setattr(vox, "voxelize_triangles", lambda *a: pytest.fail("voxelised before checking the output"))
    err = cli(["voxelize", "builtin:blob", "--res", 8, "-o", out], capsys, message=str(out))
    assert ".tmp" not in err
    assert leftovers(tmp_path) == ["existdir"]


def test_build_output_that_is_a_folder(voxel_file, tmp_path, capsys):
    cli(["build", voxel_file, "--structure", "bvh", "-o", tmp_path], capsys, message=str(tmp_path))
    assert leftovers(tmp_path) == []


def test_render_output_that_is_a_file(voxel_file, tmp_path, capsys):
    out = tmp_path / "file"
    out.write_text("keep me")
    cli(["render", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME, "-o", out], capsys,
        message=str(out))
    assert out.read_text() == "keep me"


def test_render_output_folder_of_other_files_is_not_replaced(voxel_file, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    cli(["render", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME, "-o", tmp_path], capsys,
        message="notes.txt")
    assert leftovers(tmp_path) == ["notes.txt"]


def test_output_below_a_file(voxel_file, tmp_path, capsys):
    (tmp_path / "f").write_text("")
    cli(["build", voxel_file, "--structure", "bvh", "-o", tmp_path / "f" / "t.parquet"], capsys, message="f")
    assert leftovers(tmp_path) == ["f"]


def test_output_name_not_utf8(voxel_file, tmp_path, capsys):
    out = os.fsdecode(bytes(tmp_path) + b"/caf\xe9.parquet")
    cli(["build", voxel_file, "--structure", "bvh", "-o", out], capsys, message="UTF-8")
    cli(["simulate", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME[:4], "--quiet", "-o",
         os.fsdecode(bytes(tmp_path) + b"/d\xe9")], capsys, message="UTF-8")
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("command", ["voxelize", "build", "render", "simulate", "run"])
def test_an_empty_output_name_is_refused_not_taken_for_the_current_folder(command, voxel_file, tmp_path, capsys,
                                                                          monkeypatch):
    # "" had named the current folder (render: "the folder holds other files"), and run's default folder.
    monkeypatch.chdir(tmp_path)
    study = tmp_path / "study.toml"
    study.write_text(STUDY)
    argv = {"voxelize": ["voxelize", "builtin:blob", "--res", 8], "build": ["build", voxel_file, "--structure", "bvh"],
            "render": ["render", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME],
            "simulate": ["simulate", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME[:4]],
            "run": ["run", study]}[command]
    cli([*argv, "-o", ""], capsys, message="the output name is empty")
    assert leftovers(tmp_path) == ["study.toml"]


@pytest.fixture
def small_mount(tmp_path):
    """A 1 MiB tmpfs (the full disk); read-only with ``remount``; skipped where it can not be mounted."""
    folder = tmp_path / "mnt"
    folder.mkdir()
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a small tmpfs (a full disk)")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(folder)],
                      capture_output=True).returncode:
        pytest.skip("mount -t tmpfs failed here")
    yield folder
    # Lazily: a file the failed write left open (until the garbage collector closes it) keeps the mount busy.
    subprocess.run(["umount", "-l", str(folder)], check=False)


def test_read_only_folder(voxel_file, small_mount, capsys):
    subprocess.run(["mount", "-o", "remount,ro", str(small_mount)], check=True)
    for argv in (["build", voxel_file, "--structure", "bvh", "-o", small_mount / "t.parquet"],
                 ["render", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME, "-o",
                  small_mount / "r"]):
        cli(argv, capsys, message=str(small_mount))
    assert leftovers(small_mount) == []


def fill(folder, leave=16 * 1024):
    """Leave about ``leave`` bytes free on the tmpfs."""
    st = os.statvfs(folder)
    with open(folder / "ballast", "wb") as f:
        f.write(b"\0" * max(0, st.f_bavail * st.f_frsize - leave))


def test_full_disk_voxelize_names_the_path(small_mount, capsys):
    fill(small_mount)
    out = small_mount / "v.parquet"
    cli(["voxelize", "builtin:blob", "--res", 64, "-o", out], capsys, message=str(out))
    assert leftovers(small_mount) == ["ballast"]


def test_full_disk_render_leaves_no_partial_folder(voxel_file, small_mount, capsys):
    fill(small_mount)
    out = small_mount / "r"
    # Past the estimate's refusal, so that the disk fills while the folder is written.
    cli(["render", voxel_file, "--structure", "bvh", "--rays", "ao", "--spp", 8, *FRAME, "-o", out, "--no-limits"],
        capsys, message=str(out))
    assert leftovers(small_mount) == ["ballast"]


def test_a_render_past_the_free_disk_is_refused_before_tracing_with_what_it_needs(voxel_file, small_mount, capsys,
                                                                                   monkeypatch):
    from traversal.tracer import Tracer

    fill(small_mount)
    monkeypatch.setattr(Tracer, "trace", lambda *a, **k: pytest.fail("traced"))
    out = small_mount / "r"
    # 16 x 12 x 8 AO rays, 50 bytes each in rays.parquet before compression: 75 KiB, against 16 KiB free.
    err = cli(["render", voxel_file, "--structure", "bvh", "--rays", "ao", "--spp", 8, *FRAME, "-o", out], capsys,
              message=f"{out}: the frame's outputs take about 75.0 KiB, more than the ")
    assert "--no-limits" in err
    assert leftovers(small_mount) == ["ballast"]


@pytest.mark.parametrize("command", ["render", "simulate"])
def test_a_scene_cameras_frame_past_the_machines_memory_is_refused_once_the_scene_is_read(command, tmp_path, capsys,
                                                                                          monkeypatch):
    from traversal.tracer import Tracer

    monkeypatch.setattr(Tracer, "trace", lambda *a, **k: pytest.fail("traced"))
    monkeypatch.setattr(Tracer, "traced_pass", lambda *a, **k: pytest.fail("traced"))
    camera = GOOD_CAMERA.replace("width = 16", "width = 16384").replace("height = 12", "height = 16384")
    path = scene_toml(tmp_path, 'mesh = "tetra.obj"\n' + camera)
    cli([command, path, "--res", 8, "--structure", "bvh", "--rays", "ao", "--spp", 1024, "-o", tmp_path / "o"],
        capsys, message="16384 x 16384 at 1024 samples a pixel: the frame's results take 10250.0 GiB")
    assert not (tmp_path / "o").exists()


def test_an_image_size_given_on_one_axis_is_checked_at_the_size_traced(tmp_path, capsys, monkeypatch):
    from traversal.tracer import Tracer

    # --width alone: 16384 x the camera's 12 rows, at 1024 AO samples a pixel: 7.5 GiB of results, past 4 (the
    # camera's own 16 x 12 would pass: the check had taken the camera's size where only one axis was given).
    monkeypatch.setattr(Tracer, "trace", lambda *a, **k: pytest.fail("traced"))
    monkeypatch.setattr("accel.util.limits.machine_memory", lambda: 4 * 2**30)
    path = scene_toml(tmp_path, 'mesh = "tetra.obj"\n' + GOOD_CAMERA)
    cli(["render", path, "--res", 8, "--structure", "bvh", "--rays", "ao", "--spp", 1024, "--width", 16384, "-o",
         tmp_path / "o"], capsys, message="16384 x 12 at 1024 samples a pixel: the frame's results take 7.5 GiB, "
        "more than this machine's 4.0 GiB of memory")


def test_validate_checks_its_frames_before_tracing(voxel_file, tmp_path, capsys):
    cli(["validate", voxel_file, "--structure", "bvh", "--width", 16384, "--height", 16384, "--spp", 1024, "-o",
         tmp_path / "v"], capsys, message="16384 x 16384 at 1024 samples a pixel: the frame's results take")
    assert not (tmp_path / "v").exists()


def test_a_study_of_frames_past_the_machines_memory_is_refused_before_anything_runs(tmp_path, capsys):
    study = tmp_path / "big.toml"
    study.write_text(STUDY.replace("image = [16, 12]", "image = [16384, 16384]").replace('["primary"]', '["ao"]')
                     .replace("samples = 2", "samples = 1024"))
    out = tmp_path / "out"
    cli(["run", study, "-o", out], capsys, message="big.toml: ao frames of 16384 x 16384 at 1024 samples a pixel: "
        "the frame's results take 10250.0 GiB")
    assert not out.exists()


def test_full_disk_simulate_leaves_no_partial_dataset(voxel_file, small_mount, capsys):
    fill(small_mount)
    out = small_mount / "s"
    cli(["simulate", voxel_file, "--structure", "bvh", "--rays", "ao", "--spp", 4, *FRAME[:4], "--quiet",
         "-o", out], capsys, message=str(out))
    assert [p for p in leftovers(small_mount) if p not in ("ballast", "s", "s/.lock")] == []


# ---------------------------------------------------------------------------------------------- signals

def kill_self_on(monkeypatch, module, name, sig, after=0):
    """Make ``module.name`` send ``sig`` to this process on its call number ``after``."""
    original = getattr(module, name)
    calls = []

    def wrapped(*args, **kwargs):
        calls.append(1)
        if len(calls) > after:
            os.kill(os.getpid(), sig)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_render_leaves_no_output(sig, status, voxel_file, tmp_path, capsys, monkeypatch):
    import experiments.single_frame as single_frame

    kill_self_on(monkeypatch, single_frame, "save_json", sig)
    monkeypatch.setattr("experiments.cli.signal.signal", signal.signal)
    cli(["render", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME, "-o", tmp_path / "r"], capsys,
        status=status)
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_simulate_leaves_no_partition(sig, status, voxel_file, tmp_path, capsys, monkeypatch):
    from simt.datasets import DatasetWriter

    kill_self_on(monkeypatch, DatasetWriter, "write", sig, after=1)
    cli(["simulate", voxel_file, "--structure", "bvh", "--rays", "primary", *FRAME[:4], "--quiet", "-o",
         tmp_path / "s"], capsys, status=status)
    # The folder the run made, with nothing but its lock, goes too.
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_run_writes_the_report_of_finished_cells(sig, status, tmp_path, capsys, monkeypatch):
    import experiments.study_runner as study_runner

    study = tmp_path / "study.toml"
    study.write_text(STUDY.replace('["primary"]', '["primary", "shadow"]'))
    kill_self_on(monkeypatch, study_runner, "run_job", sig, after=1)
    out = tmp_path / "out"
    cli(["run", study, "--quiet", "-o", out], capsys, status=status)
    report = (out / "REPORT.md").read_text()
    assert report
    assert not (out / ".scratch").exists()
    cells = [p for p in out.rglob("*.json") if "cells" in p.parts]
    assert len(cells) == 1


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_while_the_report_is_written_lets_it_finish(sig, status, tmp_path, capsys, monkeypatch):
    # Sent from another thread, as the kernel may deliver a process's signal to any of its threads.
    import threading

    import experiments.report as report

    original = report.write_study_report

    def signalled(*args, **kwargs):
        sender = threading.Thread(target=os.kill, args=(os.getpid(), sig))
        sender.start()
        sender.join()
        return original(*args, **kwargs)

    monkeypatch.setattr(report, "write_study_report", signalled)
    study = tmp_path / "study.toml"
    study.write_text(STUDY)
    out = tmp_path / "out"
    cli(["run", study, "--quiet", "-o", out], capsys, status=status)
    assert "cells done" in (out / "REPORT.md").read_text()


def test_sigterm_from_outside_ends_run_like_sigint(tmp_path):
    """A real scheduler's SIGTERM to a `voxtrace run` process: status 143 and the report is written."""
    study = tmp_path / "study.toml"
    # Enough cells that the run is still going when the signal comes, however loaded the machine.
    study.write_text(STUDY.replace("resolutions = [16]", "resolutions = [16, 20, 24, 28, 32, 36, 40, 44, 48]")
                     .replace('rays = ["primary"]', 'rays = ["primary", "shadow", "ao"]'))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "experiments.cli", "run", str(study), "--quiet", "-o", str(out)],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)
    import time

    deadline = time.time() + 120
    # Only cells/ is walked: the run removes its .scratch folder while a walk of out/ could be inside it.
    while time.time() < deadline and not ((out / "cells").is_dir() and list((out / "cells").rglob("*.json"))):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert (out / "REPORT.md").exists()


# ----------------------------------------------------------------------------- stale and concurrent outputs

def summary_rows(folder):
    import pyarrow.dataset as ds

    return ds.dataset(folder / "summary", partitioning="hive", format="parquet").to_table().to_pylist()


def test_simulate_again_replaces_the_runs_partitions(voxel_file, tmp_path, capsys):
    """Before: the old width=8 partition stayed beside the new width=16 one, and summary mixed spp 2 and 3."""
    out = tmp_path / "s"
    base = ["simulate", voxel_file, "--structure", "bvh", "--rays", "ao", *FRAME[:4], "--quiet", "-o", out]
    cli(base + ["--simd", 8, "--spp", 2, "--lane-events", "all"], capsys, status=0)
    cli(base + ["--simd", 16, "--spp", 3], capsys, status=0)
    rows = summary_rows(out)
    assert {r["width"] for r in rows} == {16} and {r["spp"] for r in rows} == {3}
    assert not (out / "lane_events").exists() or not any((out / "lane_events").rglob("*.parquet"))
    assert not [p for p in leftovers(out) if Path(p).name.startswith(".") and p != ".lock"]


def test_a_second_run_on_a_locked_study_folder_stops_at_once(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from accel.util.atomic import folder_lock
        with folder_lock({str(out)!r}):
            print("locked", flush=True)
            time.sleep(60)
        """)], cwd=ROOT, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert holder.stdout.readline().strip() == "locked"
        study = tmp_path / "study.toml"
        study.write_text(STUDY)
        cli(["run", study, "--quiet", "-o", out], capsys, message=f"process {holder.pid}")
        assert leftovers(out) == [".lock"]
    finally:
        holder.kill()
        holder.wait()


def test_lock_is_released_and_a_dead_holder_leaves_none(tmp_path):
    from accel.util.atomic import folder_lock

    with folder_lock(tmp_path):
        with pytest.raises(InputError, match=str(os.getpid())):
            with folder_lock(tmp_path):
                pass
    with folder_lock(tmp_path):
        pass
    subprocess.run([sys.executable, "-c", f"import os; from accel.util.atomic import folder_lock\n"
                    f"with folder_lock({str(tmp_path)!r}): os._exit(0)"], cwd=ROOT, check=True,
                   env={**os.environ, "PYTHONPATH": str(ROOT)})
    with folder_lock(tmp_path):
        pass


# ------------------------------------------------------------------------------------ non-finite geometry

def test_huge_scene_never_traces_garbage(tmp_path):
    """Before: coordinates near 1e300 voxelised, the default camera overflowed and every ray 'hit' (0,0,0)."""
    from experiments.scene_input import resolve_scene

    mesh = tmp_path / "huge.obj"
    mesh.write_text(MESHES["huge"][1])
    with pytest.raises(InputError, match="huge.obj"):
        resolve_scene(str(mesh), 8)


def test_view_with_non_finite_lights_is_refused(voxel_file):
    from dataclasses import replace

    from experiments.scene_input import resolve_scene
    from accel.scenes.base import PointLight
    from traversal.camera import make_view

    src = resolve_scene(str(voxel_file))
    scene = replace(src.scene, point_light=PointLight((1e300, 0.0, 0.0)))
    with pytest.raises(InputError, match="light"):
        make_view(scene, src.grid.grid_to_world * np.r_[1e-30, 1e-30, 1e-30, 1][:, None], src.grid.dims)
    with pytest.raises(InputError, match="invertible"):
        make_view(src.scene, np.diag([0.0, 1.0, 1.0, 1.0]), src.grid.dims)


def test_nan_kernel_output_is_refused():
    from types import SimpleNamespace

    from traversal.outputs import check_finite

    with pytest.raises(InputError, match="NaN"):
        check_finite(SimpleNamespace(primary_t=np.array([1.0, np.nan], np.float32), t=None), "scene")
    check_finite(SimpleNamespace(primary_t=np.array([1.0, np.inf], np.float32), t=None), "scene")


@pytest.mark.parametrize("link", ["same", "hard", "symbolic"])
def test_no_command_writes_over_a_file_it_reads(link, voxel_file, tmp_path, capsys):
    # build's voxels, voxelize's mesh and a description's mesh: named as they are, or through a link.
    mesh = tmp_path / "tetra.obj"
    mesh.write_text(TETRA)
    voxels = tmp_path / "in.parquet"
    voxels.write_bytes(voxel_file.read_bytes())
    desc = tmp_path / "scene.toml"
    desc.write_text('name = "tetra"\nmesh = "tetra.obj"\n' + GOOD_CAMERA)

    def output(target):
        if link == "same":
            return target
        alias = tmp_path / f"alias-{target.name}"
        alias.unlink(missing_ok=True)
        (os.link if link == "hard" else os.symlink)(target, alias)
        return alias

    cases = [(["build", voxels, "--structure", "bvh", "-o"], voxels), (["voxelize", mesh, "--res", "8", "-o"], mesh),
             (["voxelize", desc, "--res", "8", "-o"], mesh), (["voxelize", desc, "--res", "8", "-o"], desc)]
    for argv, target in cases:
        before = target.read_bytes()
        out = output(target)
        cli(argv + [out], capsys, message="(the same file); name another output file")
        assert target.read_bytes() == before
    # Another name is fine.
    cli(["build", voxels, "--structure", "bvh", "-o", tmp_path / "tree.parquet"], capsys, status=0)


def test_a_name_at_the_file_systems_limit_is_written_whole(voxel_file, tmp_path, capsys):
    # The temporary sibling's name must fit too: the limit is the user's name's, not the user's less the affixes.
    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    for suffix, argv in ((".parquet", ["build", voxel_file, "--structure", "octree", "-o"]),
                         ("", ["render", "builtin:blob", "--res", "16", "--rays", "primary", "--structure", "bvh",
                               *FRAME, "-o"])):
        out = tmp_path / ("n" * (limit - len(suffix)) + suffix)
        cli(argv + [out], capsys, status=0)
        assert out.exists() and leftovers(tmp_path) == sorted(
            str(p.relative_to(tmp_path)) for p in [out, *(out.rglob("*") if out.is_dir() else [])])
        if out.is_dir():
            shutil.rmtree(out)
        else:
            out.unlink()


# A soak of 20 processes (about a minute on two cores), under -m slow: the other refusal tests check each status once.
@pytest.mark.slow
def test_a_refusal_exits_2_in_every_one_of_20_fresh_processes(voxel_file):
    # The campaign's refused build exited 2 134 134 2 2: "terminate called without an active exception" after
    # its error line, a native thread torn down at interpreter exit (experiments.cli.entry ends the process first).
    # Four at a time: each process is its own, as in sequence, and the cores are kept busy.
    argv = [sys.executable, "-m", "experiments.cli", "build", str(voxel_file), "--structure", "bvh", "-o",
            str(voxel_file)]
    with ThreadPoolExecutor(4) as pool:
        runs = list(pool.map(lambda _: subprocess.run(argv, capture_output=True, text=True), range(20)))
    assert [r.returncode for r in runs] == [2] * 20, [r.stderr for r in runs if r.returncode != 2][:1]
    assert all(r.stderr.splitlines() == [runs[0].stderr.splitlines()[0]] for r in runs)
    assert "the same file" in runs[0].stderr


def test_a_standard_output_that_can_not_be_written_is_an_error_not_a_silent_success(small_mount):
    # Redirected to a file on a full disk: the console script ends the process itself (experiments.cli.entry),
    # so what the interpreter's exit would have flushed, and failed loudly on, it flushes and reports itself.
    fill(small_mount, leave=0)
    # Buffered, as a shell's redirect is (unless PYTHONUNBUFFERED): the short listing waits in the buffer.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    with open(small_mount / "devices.txt", "w") as listing:
        run = subprocess.run([sys.executable, "-m", "experiments.cli", "devices"], stdout=listing,
                             stderr=subprocess.PIPE, text=True, env=env)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip() == "voxtrace: error: standard output: No space left on device"
