"""The ``voxtrace`` command line: the voxelise-then-build path, and clean failures."""

import json

import numpy as np
import pytest

from accel.files.tree_files import load_tree
from accel.files.voxel_files import load_voxels
from experiments.cli import main


def test_voxelize_then_build_each_structure(tmp_path, capsys):
    vox = tmp_path / "blob.parquet"
    assert main(["voxelize", "builtin:blob", "--res", "48", "-o", str(vox)]) == 0
    grid = load_voxels(vox)
    assert grid.resolution == 48 and max(grid.dims) == 48 and len(grid) > 100
    for structure in ("bvh", "kd", "octree"):
        out = tmp_path / f"{structure}.parquet"
        capsys.readouterr()
        assert main(["build", str(vox), "--structure", structure, "-o", str(out), "--json"]) == 0
        stats = json.loads(capsys.readouterr().out)
        assert stats["voxels"] == len(grid)
        stats.pop("build_seconds")
        assert load_tree(out).stats == stats


@pytest.mark.parametrize("argv, message", [
    (["voxelize", "missing.obj", "--res", "32"], "missing.obj"),
    (["voxelize", "builtin:blob", "--res", "0"], "resolution 0"),
    (["voxelize", "builtin:nope", "--res", "8"], "nope"),
    (["build", "missing.parquet", "--structure", "bvh"], "missing.parquet"),
    (["weights", "--target", "gfx9000"], "unknown target 'gfx9000'"),
])
def test_user_mistakes_exit_2_with_a_message_and_no_output(tmp_path, capsys, argv, message):
    out = tmp_path / "out.parquet"
    assert main(argv + ["-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("voxtrace: error:") and message in err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_render_writes_image_rays_and_timings(tmp_path, capsys):
    import pyarrow.parquet as pq
    from skimage.io import imread

    out = tmp_path / "render"
    argv = ["render", "builtin:room", "--res", "64", "--structure", "kd", "--rays", "ao", "--spp", "3",
            "--width", "48", "--height", "32", "--repeats", "1", "-o", str(out)]
    assert main(argv) == 0
    assert imread(out / "image.png").shape == (32, 48)
    report = json.loads((out / "render.json").read_text())
    assert report["structure"] == "kd" and report["spp"] == 3 and len(report["seconds"]) == 1
    assert report["device"] and report["rays_per_second"] > 0
    rays = pq.read_table(out / "rays.parquet")
    assert rays.num_rows == report["rays_traced"]
    assert set(rays.column_names) >= {"pixel", "sample", "origin_x", "direction_z", "hit_x", "t"}
    assert rays.column("sample").to_numpy().max() == 2

    # Another lane map: built with its define, the same image and rays.
    other = tmp_path / "render-wg16"
    assert main(argv[:-1] + [str(other), "--lane-map", "wg16"]) == 0
    report = json.loads((other / "render.json").read_text())
    assert report["lane_map"] == "wg16" and "-DVX_LANE_MAP_WG16" in report["build_options"]
    assert (other / "image.png").read_bytes() == (out / "image.png").read_bytes()
    assert pq.read_table(other / "rays.parquet").equals(rays)


def test_simulate_with_a_lane_map_partitions_its_datasets_by_it(tmp_path, capsys):
    import pyarrow.parquet as pq

    out = tmp_path / "sim"
    base = ["simulate", "builtin:blob", "--res", "16", "--width", "40", "--height", "8", "--structure", "bvh",
            "--rays", "primary", "--simd", "64", "--quiet", "-o", str(out)]
    assert main(base + ["--lane-map", "scanline"]) == 0
    assert "lane map: scanline" in capsys.readouterr().out
    lanes = out / "lanes" / "scene=blob" / "resolution=16" / "structure=bvh" / "rays=primary" / "lane_map=scanline"
    assert any(lanes.glob("*.parquet"))
    # Without --lane-map, into the same folder: refused, since replacing its partition would delete the run
    # inside it (it had, unsaid); the default named keeps both.
    files = sorted(out.rglob("*.parquet"))
    assert main(base) == 2
    assert "would replace: give it --lane-map morton8 (the default) to keep them" in capsys.readouterr().err
    assert sorted(out.rglob("*.parquet")) == files
    assert main(base + ["--lane-map", "morton8"]) == 0
    assert any(lanes.parent.joinpath("lane_map=morton8").glob("*.parquet")) and any(lanes.glob("*.parquet"))
    # Without --lane-map: the default map, and the paths of before lane maps.
    plain = tmp_path / "sim-plain"
    assert main(base[:-1] + [str(plain)]) == 0
    assert "lane map: morton8" in capsys.readouterr().out
    assert any(plain.joinpath(*lanes.parent.relative_to(out).parts).glob("*.parquet"))
    # A named loop variant, even the default one, is the next partition; the summary reads whole.
    named = tmp_path / "sim-loop"
    assert main(base[:-1] + [str(named), "--lane-map", "scanline", "--loop", "if-if"]) == 0
    assert any(named.joinpath(*lanes.relative_to(out).parts, "loop=if-if").glob("*.parquet"))
    summary = pq.read_table(named / "summary").to_pylist()
    assert [(r["lane_map"], r["loop"], r["width"]) for r in summary] == [("scanline", "if-if", 64)]


def test_the_loop_variant_goes_from_the_command_line_to_the_kernels_and_the_graph(tmp_path, capsys):
    import pyarrow.parquet as pq

    from traversal.cfg import kernel_cfg

    frame = ["builtin:room", "--res", "32", "--structure", "octree", "--rays", "soft", "--spp", "2", "--width",
             "16", "--height", "8"]
    renders = {}
    for loop in ("if-if", "persistent-while-while"):
        out = tmp_path / f"render-{loop}"
        assert main(["render", *frame, "--repeats", "1", "--loop", loop, "-o", str(out)]) == 0
        renders[loop] = json.loads((out / "render.json").read_text())
        assert renders[loop]["loop"] == loop
        sim = tmp_path / f"sim-{loop}"
        assert main(["simulate", *frame, "--loop", loop, "--simd", "32", "--quiet", "-o", str(sim)]) == 0
        assert f"loop: {loop}; lane map: morton8; weights: gfx701" in capsys.readouterr().out
        assert pq.read_table(sim / "cfg").column("name").to_pylist() == list(kernel_cfg(loop).names)
        assert pq.read_table(sim / "summary").column("loop").to_pylist() == [loop]
    assert "-DVX_PERSISTENT" in renders["persistent-while-while"]["build_options"]
    assert "-DVX_LOOP_WHILE" in renders["persistent-while-while"]["build_options"]
    assert not any("LOOP" in o or "PERSISTENT" in o for o in renders["if-if"]["build_options"])
    assert renders["if-if"]["rays_traced"] == renders["persistent-while-while"]["rays_traced"]


def test_render_rejects_a_bad_device_without_output(tmp_path, capsys):
    out = tmp_path / "render"
    argv = ["render", "builtin:room", "--res", "32", "--structure", "bvh", "--rays", "primary",
            "--device", "no-such-device", "-o", str(out)]
    assert main(argv) == 2
    assert "no-such-device" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("argv", [
    ["render", "builtin:room", "--structure", "bvh", "--rays", "primary", "--width", "0"],
    ["render", "builtin:room", "--structure", "bvh", "--rays", "primary", "--repeats", "0"],
    ["render", "builtin:room", "--structure", "bvh", "--rays", "primary", "--seed", str(2**32)],
    ["simulate", "builtin:room", "--structure", "bvh", "--rays", "primary", "--simd", "2000"],
    ["simulate", "builtin:room", "--structure", "bvh", "--rays", "primary", "--preset", "nosuch"],
    ["simulate", "builtin:room", "--structure", "bvh", "--rays", "primary", "--loop", "whilst"],
    ["simulate", "builtin:room", "--res", "16", "--width", "8", "--height", "8", "--structure", "bvh", "--rays",
     "primary", "--loop", "persistent", "--simd", "48", "--quiet"],
    ["render", "builtin:room", "--structure", "bvh", "--rays", "primary", "--loop", "if"],
    ["simulate", "builtin:room", "--structure", "bvh", "--rays", "primary", "--sample", "0"],
    ["simulate", "builtin:room", "--structure", "bvh", "--rays", "primary", "--sample", "1.5"],
    ["simulate", "builtin:room", "--structure", "bvh", "--rays", "primary", "--sample", "nan"],
    ["simulate", "builtin:room", "--structure", "bvh", "--rays", "primary", "--sample", "0.5", "--sample-design",
     "windows", "--simd", "96"],
])
def test_out_of_range_options_are_usage_errors(tmp_path, capsys, argv):
    assert main(argv + ["-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_bad_inputs_of_the_frame_commands_are_one_line_errors(tmp_path, capsys):
    from accel.files.voxel_files import save_voxels
    from accel.voxels.voxelize import VoxelGrid

    empty = tmp_path / "empty.parquet"
    save_voxels(VoxelGrid(np.zeros((0, 3), np.uint16), np.array([4, 4, 4]), np.eye(4), 4), empty)
    outside = tmp_path / "outside.parquet"
    save_voxels(VoxelGrid(np.array([[70, 0, 0]], np.uint16), np.array([4, 4, 4]), np.eye(4), 4), outside)
    cases = [
        (["render", str(empty), "--structure", "bvh", "--rays", "primary"], "holds no voxels"),
        (["render", str(outside), "--structure", "bvh", "--rays", "primary"], "outside the grid"),
        (["simulate", "builtin:blob", "--res", "16", "--width", "16", "--height", "8", "--structure", "bvh",
          "--rays", "primary", "--lane-events", "999", "--quiet"], "work-group 999 is outside"),
        (["voxelize", "builtin:blob", "--res", "8"], "is a folder"),
    ]
    for argv, message in cases:
        out = tmp_path / "folder"
        out.mkdir(exist_ok=True)
        assert main(argv + ["-o", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err


def test_the_kd_builder_is_chosen_on_the_command_line_and_recorded_in_the_tree_file(tmp_path, capsys, room_tree):
    vox = room_tree.parent / "room.parquet"
    for builder in ("sah", "volume", "volume-box"):
        out = tmp_path / f"{builder}.parquet"
        capsys.readouterr()
        assert main(["build", str(vox), "--structure", "kd", "--kd-builder", builder, "-o", str(out)]) == 0
        assert f"kd ({builder})" in capsys.readouterr().out
        assert load_tree(out).stats["builder"] == builder
    assert load_tree(room_tree).stats["builder"] == "sah"
    # A tree file is built already: a builder given with it is refused in one line, before anything is written.
    capsys.readouterr()
    argv = ["render", str(room_tree), "--rays", "primary", "--kd-builder", "volume", "-o", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "is a tree file, built already: --kd-builder does not apply" in err and "Traceback" not in err, err
    assert not (tmp_path / "r").exists()
    # A KD builder for another structure is a mistake, not a no-op.
    assert main(["build", str(vox), "--structure", "bvh", "--kd-builder", "volume", "-o", str(tmp_path / "b.pq")]) == 2
    assert "--kd-builder builds KD trees: it does not apply to --structure bvh" in capsys.readouterr().err


@pytest.fixture(scope="module")
def room_tree(tmp_path_factory):
    """A kd tree file of builtin:room at 32, as ``voxtrace voxelize`` then ``voxtrace build`` write it."""
    folder = tmp_path_factory.mktemp("tree")
    assert main(["voxelize", "builtin:room", "--res", "32", "-o", str(folder / "room.parquet")]) == 0
    assert main(["build", str(folder / "room.parquet"), "--structure", "kd", "-o", str(folder / "kd.parquet")]) == 0
    return folder / "kd.parquet"


def test_a_tree_file_renders_like_its_scene(tmp_path, room_tree):
    from skimage.io import imread

    frame = ["--rays", "primary", "--width", "32", "--height", "24", "--repeats", "1"]
    assert main(["render", "builtin:room", "--res", "32", "--structure", "kd"] + frame
                + ["-o", str(tmp_path / "a")]) == 0
    # With --scene: the scene's camera, so the very same image; the structure is the tree's.
    assert main(["render", str(room_tree), "--scene", "builtin:room"] + frame + ["-o", str(tmp_path / "b")]) == 0
    np.testing.assert_array_equal(imread(tmp_path / "a" / "image.png"), imread(tmp_path / "b" / "image.png"))
    a, b = (json.loads((tmp_path / d / "render.json").read_text()) for d in "ab")
    assert (b["scene"], b["structure"], b["resolution"], b["voxels"]) == ("room", "kd", 32, a["voxels"])
    # Without: the default camera of the grid's box, and the file's name.
    assert main(["render", str(room_tree)] + frame + ["-o", str(tmp_path / "c")]) == 0
    c = json.loads((tmp_path / "c" / "render.json").read_text())
    assert c["scene"] == "kd" and c["structure"] == "kd" and c["rays_traced"] == 32 * 24


def test_a_tree_file_simulates_and_validates_like_its_scene(tmp_path, room_tree):
    import pyarrow.parquet as pq

    frame = ["--rays", "ao", "--spp", "2", "--width", "16", "--height", "16"]
    assert main(["simulate", "builtin:room", "--res", "32", "--structure", "kd", "--quiet"] + frame
                + ["-o", str(tmp_path / "a")]) == 0
    assert main(["simulate", str(room_tree), "--scene", "builtin:room", "--quiet"] + frame
                + ["-o", str(tmp_path / "b")]) == 0
    a, b = (pq.read_table(tmp_path / d / "summary").to_pydict() for d in "ab")
    for column in ("scene", "resolution", "structure", "efficiency", "steps", "l1_hit_rate"):
        assert a[column] == b[column], column
    assert main(["validate", str(room_tree), "--scene", "builtin:room", "--repeats", "1", "--rays", "primary",
                 "--width", "16", "--height", "16", "-o", str(tmp_path / "v")]) == 0
    report = json.loads((tmp_path / "v" / "validate.json").read_text())
    assert [(r["structure"], r["rays"]) for r in report["runs"]] == [("kd", "primary")]


def test_tree_file_mistakes_are_one_line_errors(tmp_path, capsys, room_tree):
    frame = ["--rays", "primary", "--width", "8", "--height", "8"]
    cases = [
        (["render", str(room_tree), "--structure", "bvh"] + frame, "is a kd tree file"),
        (["simulate", str(room_tree), "--structure", "octree", "--quiet"] + frame, "is a kd tree file"),
        (["validate", str(room_tree), "--structure", "bvh"] + frame, "is a kd tree file"),
        (["render", str(room_tree), "--res", "64", "--structure", "kd"] + frame, "--res does not apply"),
        (["render", str(room_tree), "--scene", "builtin:blob"] + frame, "--scene must name the scene"),
        (["render", "builtin:room", "--res", "32", "--scene", "builtin:room", "--structure", "kd"] + frame,
         "only a tree file"),
        (["render", "builtin:room", "--res", "32"] + frame, "--structure is required"),
    ]
    for argv, message in cases:
        out = tmp_path / "out"
        assert main(argv + ["-o", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists()
