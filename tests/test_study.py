"""``voxtrace run``: study files checked before anything runs, resumable cells, the report."""

import json
import re
from pathlib import Path

import pytest

from accel.util.errors import InputError
from experiments.cli import main
from experiments.study import STUDIES_DIR, load_study
from experiments.cells import Job, cell_path, settings_key, study_jobs
from traversal.cfg import kernel_cfg
from frames import simulate
from traversal.frame import FrameOptions

TINY = """
name = "tiny"
scenes = ["builtin:blob"]
resolutions = [32]
structures = ["bvh", "octree"]
rays = ["primary", "ao"]
samples = 2
image = [32, 16]
simd = [8, 64]
hardware_width = 64
presets = ["gcn-w9100"]
repeats = 1
"""


def write(tmp_path, text, name="study.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_shipped_studies_are_valid():
    quick = load_study("quick")
    assert quick.hardware_width == 64 and set(quick.structures) == {"bvh", "kd", "octree"}
    # Reports name a shipped study by its name, not by a path of the machine they were made on.
    assert quick.source == "quick" and load_study(str(STUDIES_DIR / "quick.toml")).source == "quick"
    assert len(study_jobs(quick)) == 4 * 2 * 3 * 4


def test_sample_rays_samples_only_the_frames_of_those_ray_types(tmp_path):
    text = TINY + 'sample = 0.5\nsample_rays = ["ao"]\n'
    study = load_study(str(write(tmp_path, text)))
    assert study.sampling("primary").fraction == 1.0 and study.sampling("ao").fraction == 0.5
    out = tmp_path / "out"
    from experiments.study_runner import run_study

    run_study(study, out, quiet=True)
    for job in study_jobs(study):
        row = json.loads(cell_path(out, job, 64).read_text())["summary"][0]
        assert (row["traced_rays"] < row["frame_rays"]) == (job.rays == "ao")
    report = (out / "REPORT.md").read_text()
    assert "each frame of ao rays (primary: whole frames) asked for a fraction 0.5" in report
    # The sampled AO frames are timed on the samples their runs trace (1 of the 2 here), the time scaled to the frame.
    for job in study_jobs(study):
        cell = json.loads(cell_path(out, job, 64).read_text())
        timing, row = cell["timing"], cell["summary"][0]
        stride = 2 if job.rays == "ao" else 1
        assert timing["sample_stride"] == stride == row["spp"] // row["samples_traced"]
        assert timing["frame_seconds"] == pytest.approx(timing["median_seconds"] * stride)
    assert "timed on as many samples as their sampled runs trace, 1 in 2 of each pixel's" in report
    # A study that samples every ray type keeps the key of studies from before sample_rays.
    every = load_study(str(write(tmp_path, TINY + 'sample = 0.5\nsample_rays = ["primary", "ao"]\n', "b.toml")))
    before = load_study(str(write(tmp_path, TINY + 'sample = 0.5\n', "c.toml")))
    assert settings_key(every) == settings_key(before) != settings_key(study)


@pytest.mark.parametrize("change, message", [
    ('colour = "red"', "colour: unknown key"),
    ('samples = "many"', "samples: expected int"),
    ('simd = [8, 2000]', "simd: 2000 is outside 1..1024"),
    ('structures = ["bvh", "grid"]', "structures: unknown 'grid'"),
    ('scenes = ["missing/scene.toml"]', "scenes:"),
    ('hardware_width = 32', "hardware_width: 32 is not one of simd"),
    ('resolutions = [0]', "resolutions:"),
    ('loops = ["if-if", "whilst"]', "loops: unknown 'whilst'; choose from if-if, while-while, persistent, "
                                    "persistent-while-while"),
    ('loops = ["while-while", "while-while"]', "loops: .* names 'while-while' more than once; name each entry once"),
    # Every list refuses a repeated entry (a job would run twice, and the report have its rows twice).
    ('structures = ["bvh", "octree", "bvh"]', "structures: .* names 'bvh' more than once"),
    ('rays = ["ao", "primary", "ao"]', "rays: .* names 'ao' more than once"),
    ('resolutions = [32, 32]', "resolutions: .* names 32 more than once"),
    ('simd = [8, 64, 8]', "simd: .* names 8 more than once"),
    ('presets = ["gcn-w9100", "gcn-w9100"]', "presets: .* names 'gcn-w9100' more than once"),
    ('scenes = ["builtin:blob", "builtin:blob"]', "scenes: .* would share the name 'blob'"),
    ('loops = []', "loops: expected a non-empty list"),
    # The key of studies from before the loop axis: one line saying what to write instead.
    ('loop = "while-while"', 'loop: .* write loops = \\["while-while"\\] instead$'),
    ('simd = [8, 48, 64]\nloops = ["if-if", "persistent"]',
     "loops: persistent: SIMD width 48: persistent threads share"),
    ('lane_maps = ["morton8", "hilbert"]', "lane_maps: unknown 'hilbert'; choose from morton8, rows8, wg16, scanline"),
    ('lane_maps = ["wg16", "wg16"]', "lane_maps: .* names 'wg16' more than once"),
    ('lane_maps = []', "lane_maps: expected a non-empty list"),
    ('scenes = []', "scenes: expected a non-empty list"),
    ('resolutions = []', "resolutions: expected a non-empty list"),
    ('light = [1, 2]', "light: .*expected scene, eye or a world position x, y, z"),
    ('light = 3', "light: expected str or list, got int 3"),
    ('name = "../escape"', "name: '../escape' names the study's folder, reports/NAME: give one name, without /"),
    ('name = "a\\\\b"', "name: .* names the study's folder"),
    ('name = ".."', "name: '..' names the study's folder"),
    ('name = ""', "name: '' names the study's folder"),
    ('soft_light = "cone"', "soft_light: 'cone': use area, hemisphere"),
    ('kd_builder = "median"', "kd_builder: unknown KD builder 'median'; choose one of sah, volume, volume-box"),
    ('kd_builder = ["sah"]', "kd_builder: expected str, got list"),
    ('sample_rays = ["ao", "glints"]', "sample_rays: unknown 'glints'; choose from primary, shadow, soft, ao"),
    ('sample = 0', "sample: 0: expected a fraction of the frame's rays in \\(0, 1\\]"),
    ('sample = 1.5', "sample: 1.5: expected a fraction"),
    ('sample = "all"', "sample: expected a number, got str 'all'"),
    ('sample = 0.5\nsample_design = "windows"\nsimd = [8, 48, 64]',
     "simd: SIMD width 48 does not divide the 112640 work-items"),
    ('sample_design = "pixels"', "sample_design: 'pixels': use work-groups, windows"),
    ('sample = 0.5\nsamples_per_pixel = 3', "samples_per_pixel: 3: does not divide the frame's 2 samples per pixel"),
    ('sample_design = "windows"\nsamples_per_pixel = 1',
     "samples_per_pixel: goes with sample_design work-groups, not windows"),
])
def test_a_bad_study_is_rejected_before_anything_runs(tmp_path, change, message):
    keys = [line.split(" =")[0] for line in change.splitlines()]
    lines = [line for line in TINY.strip().splitlines() if line.split(" =")[0] not in keys]
    path = write(tmp_path, "\n".join(lines + [change]))
    with pytest.raises(InputError, match=message):
        load_study(str(path))
    out = tmp_path / "out"
    assert main(["run", str(path), "-o", str(out), "--quiet"]) == 2
    assert not out.exists()


def test_a_study_of_loop_variants_agrees_ray_for_ray_and_reports_efficiency_by_loop(tmp_path):
    import numpy as np
    import pyarrow.parquet as pq

    from accel.builders.trees import build_tree
    from experiments.scene_input import resolve_scene
    from experiments.study_runner import run_study
    from traversal.camera import make_view
    from traversal.tracer import Tracer

    loops = ["if-if", "while-while"]
    text = (TINY.replace('structures = ["bvh", "octree"]', 'structures = ["octree"]')
            + 'loops = ["if-if", "while-while"]\n')
    study = load_study(str(write(tmp_path, text)))
    jobs = study_jobs(study)
    assert [(j.rays, j.loop) for j in jobs] == [(r, v) for r in ("primary", "ao") for v in loops]
    out = tmp_path / "out"
    assert run_study(study, out, quiet=True) == (4, 0)

    src = resolve_scene("builtin:blob", 32)
    tracer = Tracer(build_tree(src.grid, "octree"))
    view = make_view(src.scene, src.grid.grid_to_world, src.grid.dims, *study.image)
    report = (out / "REPORT.md").read_text()
    section = report.split("## Traversal-loop variants")[1].split("\n## ")[0]
    table = {tuple(c.strip() for c in line.split("|")[3:6]): [c.strip() for c in line.split("|")[6:-2]]
             for line in section.splitlines() if line.startswith("| blob | 32 |")}
    part = Path("scene=blob", "resolution=32", "structure=octree")
    for rays in ("primary", "ao"):
        spp = 2 if rays == "ao" else None
        # The variants trace the same rays and find the same hits, ray for ray.
        want = tracer.trace(view, FrameOptions(rays, spp=spp, seed=study.seed, loop="if-if"), repeats=0)
        got = tracer.trace(view, FrameOptions(rays, spp=spp, seed=study.seed, loop="while-while"), repeats=0)
        np.testing.assert_array_equal(got.primary_voxel, want.primary_voxel)
        if rays != "primary":
            np.testing.assert_array_equal(got.voxel, want.voxel)
            np.testing.assert_array_equal(got.t.view(np.uint32), want.t.view(np.uint32))
        per_pixel = {}
        for loop in loops:
            job = Job("builtin:blob", 32, "octree", rays, None, loop)
            # Each variant's cells and datasets in a partition of its own.
            assert cell_path(out, job, 8).parent == out / "cells" / part / f"rays={rays}" / f"loop={loop}"
            lanes = pq.read_table(out / "data" / "lanes" / part / f"rays={rays}" / f"loop={loop}",
                                  columns=["x", "y", "samples", "hits"])
            x, y, samples, hits = (lanes.column(k).to_numpy() for k in ("x", "y", "samples", "hits"))
            order = np.lexsort((x, y))
            order = order[x[order] >= 0]
            assert len(order) == 32 * 16
            per_pixel[loop] = np.stack([x, y, samples, hits])[:, order]
            # Each cell's efficiency is what the simulator gives for that variant, asked directly.
            direct = simulate(src, "octree", rays, study.simd, spp=2 if rays == "ao" else None, seed=study.seed,
                                    image=study.image, tracer=tracer, loop=loop)
            for row in direct:
                cell = json.loads(cell_path(out, job, row["width"]).read_text())
                assert cell["summary"][0]["efficiency"] == row["efficiency"]
                assert len(cell["summary"][0]["block_steps"]) == len(kernel_cfg(loop).names)
            assert table[("octree", rays, loop)] == [f"{row['efficiency']:.3f}" for row in direct]
        np.testing.assert_array_equal(per_pixel["while-while"], per_pixel["if-if"])
    # The loop lives in the path of every dataset, so the datasets read whole as Hive partitions.
    summary = pq.read_table(out / "data" / "summary", columns=["loop", "width"])
    assert sorted(set(summary.column("loop").to_pylist())) == loops
    assert (out / "loops.png").stat().st_size > 0
    assert "![efficiency against SIMD width per loop variant](loops.png)" in section
    assert "`while-while`: each work-item traces its own rays with the while-while traversal loop." in section
    # The other tables are of the first variant.
    assert "tables without a loop column are of `if-if`" in report
    assert "loop variant `if-if`" in report.split("## Model")[1].split("##")[0]


def test_run_writes_the_report_and_resumes(tmp_path, capsys):
    path = write(tmp_path, TINY)
    out = tmp_path / "out"
    assert main(["run", str(path), "-o", str(out), "--quiet"]) == 0
    report = (out / "REPORT.md").read_text()
    for heading in ("Coherency", "Execution time", "Cache hit rates", "Tree statistics", "SIMD width",
                    "heatmaps", "Renders"):
        assert heading in report
    # The coherency table: ISA-weighted / unweighted / loop-only per cell, with the weight table named.
    assert "weight table `gfx701`" in report
    assert re.search(r"\| \d\.\d{3} / \d\.\d{3} / \d\.\d{3} \|", report)
    for figure in ("efficiency_vs_width.png", "heatmaps.png", "renders.png"):
        assert (out / figure).stat().st_size > 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["study_text"] == TINY and manifest["libraries"]["numpy"]
    study = load_study(str(path))
    cells = {job: [cell_path(out, job, w) for w in study.simd] for job in study_jobs(study)}
    assert all(p.exists() for paths in cells.values() for p in paths)
    # The other width's table, each job's cost as its cells recorded it, and the commit that made them.
    assert "### SIMD efficiency at W = 8 (ISA-weighted)" in report
    costs = report.split("## Cost of each cell")[1].split("\n## ")[0]
    assert "for 4 jobs" in costs
    for job in study_jobs(study):
        cell = json.loads(cell_path(out, job, 64).read_text())
        trace, replay = (sum(r[k] for r in cell["summary"]) for k in ("trace_seconds", "simulate_seconds"))
        row = next(line for line in costs.splitlines() if line.startswith("| blob | 32 |"))
        column = 3 + [(s, r) for s in study.structures for r in study.rays].index((job.structure, job.rays))
        assert row.split("|")[column].strip() == \
            f"{trace:.1f} + {replay:.1f} + {sum(cell['timing']['seconds']):.1f}"
    commit = json.loads(cell_path(out, job, 64).read_text())["code"]["commit"]
    sha, plus, rest = (commit or "").partition("+")
    assert commit is None or f"by commit {sha[:10]}{plus}{rest}." in report

    # A killed run loses only the cell in progress: remove one cell, and only its job runs again.
    victim = next(iter(cells))
    mtimes = {p: p.stat().st_mtime_ns for paths in cells.values() for p in paths}
    cells[victim][0].unlink()
    from experiments.study_runner import run_study

    ran, skipped = run_study(study, out, quiet=True)
    assert (ran, skipped) == (1, len(cells) - 1)
    for job, paths in cells.items():
        if job != victim:
            assert all(p.stat().st_mtime_ns == mtimes[p] for p in paths)
    assert run_study(study, out, quiet=True) == (0, len(cells))

    # Cells of a study without a lane-map axis keep the paths and job of before lane maps, and such cells
    # (no lane_map in their job) make the same report.
    report = (out / "REPORT.md").read_text()
    job = Job("builtin:blob", 32, "bvh", "primary")
    assert job in cells
    assert cell_path(out, job, 64) == out / "cells/scene=blob/resolution=32/structure=bvh/rays=primary/width=64.json"
    for paths in cells.values():
        for p in paths:
            cell = json.loads(p.read_text())
            assert cell["job"].pop("lane_map") is None and cell["job"].pop("loop") is None
            p.write_text(json.dumps(cell))
    from experiments.report import write_study_report

    write_study_report(study, out)
    assert (out / "REPORT.md").read_text() == report
    assert "lane map" not in report.split("## Model")[0] and not (out / "lane_maps.png").exists()
    assert "Traversal-loop variants" not in report and not (out / "loops.png").exists()


def test_a_study_of_lane_maps_reports_efficiency_by_lane_map_and_width(tmp_path):
    from experiments.study_runner import run_study

    text = (TINY.replace('structures = ["bvh", "octree"]', 'structures = ["kd"]').replace("image = [32, 16]", "image = [64, 16]")
            + 'lane_maps = ["rows8", "scanline"]\n')
    study = load_study(str(write(tmp_path, text)))
    jobs = study_jobs(study)
    assert [j.lane_map for j in jobs] == ["rows8", "scanline"] * 2
    out = tmp_path / "out"
    assert run_study(study, out, quiet=True) == (4, 0)
    for job in jobs:
        assert cell_path(out, job, 8).parent.name == f"lane_map={job.lane_map}"
        lanes = out / "data" / "lanes" / "scene=blob" / "resolution=32" / "structure=kd" / f"rays={job.rays}"
        assert (lanes / f"lane_map={job.lane_map}").is_dir()
    report = (out / "REPORT.md").read_text()
    section = report.split("## Efficiency by lane map and SIMD width")[1].split("##")[0]
    rows = [line.split("|")[1:-1] for line in section.splitlines() if line.startswith("| kd")]
    assert [(r[1].strip(), r[2].strip()) for r in rows] == [(k, m) for k in ("primary", "ao")
                                                            for m in ("rows8", "scanline")]
    # At W = 8 both maps make warps of the same 8x1 runs of a row (64 pixels wide: no work-item outside the
    # image), in another order: the same warps, the same efficiency.
    assert all(rows[i][3] == rows[i + 1][3] for i in (0, 2))
    assert (out / "lane_maps.png").stat().st_size > 0
    assert "4 of 4 cells done" in report and "tables without a lane-map column are of `rows8`" in report
    # The heatmaps and the other tables are of the first lane map.
    assert "lane map `rows8`" in report.split("## Model")[1].split("##")[0]


def test_the_cells_key_follows_the_code(tmp_path):
    # A copy of the code packages: changing a kernel, the graph or a builder changes the digest; a README does not.
    import shutil

    from experiments.code_version import CODE_PACKAGES, _ROOT, code_digest

    for package in CODE_PACKAGES:
        if (_ROOT / package).is_file():
            (tmp_path / package).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(_ROOT / package, tmp_path / package)
        else:
            shutil.copytree(_ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    base = code_digest(tmp_path)
    assert base == code_digest(_ROOT)
    (tmp_path / "notes.md").write_text("not code")
    assert code_digest.__wrapped__(tmp_path) == base
    for changed in ("traversal/kernels/cfg.toml", "traversal/kernels/vx_leaf.h", "accel/builders/layouts.py",
                    "experiments/study_runner.py"):
        path = tmp_path / changed
        original = path.read_bytes()
        path.write_bytes(original + b"\n")
        assert code_digest.__wrapped__(tmp_path) != base, changed
        path.write_bytes(original)
    assert code_digest.__wrapped__(tmp_path) == base


def test_a_second_run_loads_the_cached_voxels_and_trees(tmp_path, monkeypatch):
    import experiments.study_files as study_files
    from experiments.cells import read_cell, study_keys
    from experiments.study_runner import run_study

    study = load_study(str(write(tmp_path, TINY)))
    out = tmp_path / "out"
    run_study(study, out, quiet=True)
    voxels = sorted((out / "cache" / "voxels").iterdir())
    trees = sorted((out / "cache" / "trees").iterdir())
    assert [p.name.rsplit("-", 1)[0] for p in voxels] == ["blob-32"]
    assert [p.name.rsplit("-", 1)[0] for p in trees] == ["blob-32-bvh-middle", "blob-32-octree-morton"]
    key = study_keys(study)[study.scenes[0]]
    before = {p: read_cell(p, key)["summary"] for p in (out / "cells").rglob("*.json")}
    for p in before:
        p.unlink()

    def refuse(*args):
        raise AssertionError("voxelised or built again")

    monkeypatch.setattr(study_files, "voxelize", refuse)
    monkeypatch.setattr(study_files, "build_tree", refuse)
    assert run_study(study, out, quiet=True) == (len(study_jobs(study)), 0)
    for p, summary in before.items():
        again = read_cell(p, key)["summary"]
        strip = [{k: v for k, v in row.items() if "seconds" not in k} for row in summary]
        assert [{k: v for k, v in row.items() if "seconds" not in k} for row in again] == strip, p

    # A damaged file is made again (and only that one).
    from accel.builders.trees import build_tree

    built = []

    def counted(grid, structure, options):
        built.append(structure)
        return build_tree(grid, structure, options)

    monkeypatch.setattr(study_files, "build_tree", counted)
    trees[0].write_bytes(b"not parquet")
    # Writing it removes the bvh of other builder versions, and nothing else.
    stale, other = (out / "cache" / "trees" / name for name in (
        "blob-32-bvh-middle-0123456789abcdef.parquet", "blob-32-bvhx-middle-0123456789abcdef.parquet"))
    stale.write_bytes(b"old")
    other.write_bytes(b"other")
    for p in (out / "cells").rglob("*.json"):
        p.unlink()
    run_study(study, out, quiet=True)
    assert built == ["bvh"] and sorted((out / "cache" / "trees").iterdir()) == sorted(trees + [other])


def test_estimates_scale_by_samples_from_the_most_alike_jobs_of_the_same_scene_first():
    from experiments.cells import Job
    from experiments.estimate import estimate

    study = load_study("quick")  # 128 x 72 pixels, 4 samples of soft and AO rays
    done = [(Job("builtin:blob", 64, "bvh", "primary"), 6.0), (Job("builtin:blob", 64, "kd", "ao"), 100.0)]
    assert estimate(study, Job("builtin:room", 64, "bvh", "primary"), done) == pytest.approx(6.0)
    # Four samples a pixel; the resolution does not scale the cost.
    assert estimate(study, Job("builtin:room", 128, "bvh", "ao"), done) == pytest.approx(6.0 * 4)
    assert estimate(study, Job("builtin:room", 64, "octree", "primary"), done) == pytest.approx((6.0 + 25.0) / 2)
    assert estimate(study, Job("builtin:room", 64, "octree", "primary"), []) is None
    # A job of the scene itself outweighs the others: the same structure and rays, then the same structure and
    # rays of another loop variant, before another scene's of the same loop variant.
    room = done + [(Job("builtin:room", 32, "bvh", "primary"), 2.0),
                   (Job("builtin:room", 32, "bvh", "primary", loop="while-while"), 4.0)]
    assert estimate(study, Job("builtin:room", 128, "bvh", "primary"), room) == pytest.approx(2.0)
    assert estimate(study, Job("builtin:room", 128, "bvh", "primary", loop="persistent"), room) == \
        pytest.approx(3.0)
    assert estimate(study, Job("builtin:blob", 128, "bvh", "primary", loop="while-while"), room) == \
        pytest.approx(6.0)
    assert estimate(study, Job("builtin:courtyard", 128, "bvh", "primary", loop="while-while"), room) == \
        pytest.approx(4.0)
    assert estimate(study, Job("builtin:courtyard", 128, "bvh", "primary", loop="persistent"), room) == \
        pytest.approx((6.0 + 2.0 + 4.0) / 3)
    # A sampled frame traces its fraction of the rays: half of the AO rays here, primary frames whole.
    from dataclasses import replace

    half = replace(study, sample=0.5, sample_rays=("ao",))
    assert estimate(half, Job("builtin:room", 128, "bvh", "ao"), done) == pytest.approx(6.0 * 4 * 0.5)
    assert estimate(half, Job("builtin:room", 64, "bvh", "primary"), done) == pytest.approx(6.0)


def test_dry_run_lists_the_jobs_to_run_and_writes_nothing(tmp_path, capsys):
    path = write(tmp_path, TINY)
    out = tmp_path / "out"
    assert main(["run", str(path), "-o", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "4 of 4 jobs to run" in text and "no estimate yet" in text
    assert not out.exists()

    assert main(["run", str(path), "-o", str(out), "--quiet"]) == 0
    study = load_study(str(path))
    jobs = study_jobs(study)
    for w in study.simd:
        cell_path(out, jobs[0], w).unlink()
    cell_path(out, jobs[1], 64).unlink()
    snapshot = {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in out.rglob("*")}
    capsys.readouterr()
    assert main(["run", str(path), "-o", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    lines = text.strip().splitlines()
    assert "2 of 4 jobs to run" in lines[0]
    assert lines[1].split()[:4] == ["blob", "32", jobs[0].structure, jobs[0].rays] and "W = 8, 64" in lines[1]
    assert lines[2].split()[:4] == ["blob", "32", jobs[1].structure, jobs[1].rays] and "W = 64" in lines[2]
    assert re.match(r"estimated \d+ s in all, from 2 jobs done", lines[3]), text
    assert {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in out.rglob("*")} == snapshot


def test_a_calibration_scales_only_the_cost_that_grows_with_size():
    from experiments.estimate import extrapolate

    # 2 s fixed and 0.01 s a pixel: 3 s at 100 pixels, 6 s at 400, 18 s at 1,600.
    assert extrapolate((100, 400), (3.0, 6.0), 1600) == pytest.approx(18.0)
    # The smaller run the dearer (noise): nothing is seen to grow, the larger run stands for every size.
    assert extrapolate((100, 400), (5.0, 4.0), 1600) == pytest.approx(4.0)
    # A line that would cost less than nothing at no size: no fixed cost, the larger run in proportion.
    assert extrapolate((100, 400), (1.0, 10.0), 1600) == pytest.approx(40.0)
    # One size timed twice: in proportion to the larger run.
    assert extrapolate((100, 100), (2.0, 3.0), 1600) == pytest.approx(48.0)


def test_a_calibrated_dry_run_estimates_every_job_from_shrunk_frames_of_its_scene_and_writes_nothing(
        tmp_path, capsys, monkeypatch):
    import simt.run

    path = write(tmp_path, TINY.replace('scenes = ["builtin:blob"]', 'scenes = ["builtin:blob", "builtin:room"]'))
    out = tmp_path / "out"
    frames = []
    original = simt.run.simulate_frame

    def recorded(src, structure, frame, options, **kwargs):
        frames.append((src.name, frame.image))
        args = (src, structure, frame, options)
        return original(*args, **kwargs)

    monkeypatch.setattr(simt.run, "simulate_frame", recorded)
    assert main(["run", str(path), "-o", str(out), "--dry-run", "--calibrate"]) == 0
    text = capsys.readouterr().out
    study = load_study(str(path))
    lines = text.strip().splitlines()
    assert "8 of 8 jobs to run" in lines[0] and "no estimate" not in text
    assert all(re.search(r"\d+ s$", line) for line in lines[1:9]), text
    assert "from a calibration on blob, room at 32" in lines[9] and "at 16 and" in lines[9], text
    # Three shrunk frames per job and preset, of each scene: a warm-up and the first timed at an eighth of each
    # side, the second at a quarter, 8 pixels at least.
    eighth, quarter = ((max(8, study.image[0] // k), max(8, study.image[1] // k)) for k in (8, 4))
    per_job = [f for f in (eighth, eighth, quarter) for _ in study.presets]
    jobs = [j for j in study_jobs(study) if j.scene == "builtin:blob"]
    assert frames == [(name, f) for name in ("blob", "room") for f in per_job * len(jobs)]
    assert not out.exists()
    assert main(["run", str(path), "-o", str(out), "--calibrate"]) == 2
    assert "--calibrate goes with --dry-run" in capsys.readouterr().err


def test_cells_of_a_changed_scene_are_made_again(tmp_path):
    # The same file name with other geometry: its cells must not count as done.
    import trimesh

    from experiments.study_runner import run_study

    mesh = tmp_path / "thing.obj"
    trimesh.creation.icosphere(subdivisions=2).export(mesh)
    text = TINY.replace('scenes = ["builtin:blob"]', f"scenes = [{str(mesh)!r}]")
    study = load_study(str(write(tmp_path, text)))
    out = tmp_path / "out"
    jobs = len(study_jobs(study))
    assert run_study(study, out, quiet=True) == (jobs, 0)
    assert run_study(study, out, quiet=True) == (0, jobs)
    trimesh.creation.box(extents=(1.0, 0.5, 0.8)).export(mesh)
    assert run_study(load_study(str(write(tmp_path, text))), out, quiet=True) == (jobs, 0)


def test_the_report_shows_only_the_studys_cells(tmp_path):
    from experiments.study_runner import run_study

    out = tmp_path / "out"
    run_study(load_study(str(write(tmp_path, TINY))), out, quiet=True)
    fewer = load_study(str(write(tmp_path, TINY.replace('structures = ["bvh", "octree"]', 'structures = ["bvh"]'))))
    assert run_study(fewer, out, quiet=True) == (0, len(study_jobs(fewer)))
    report = (out / "REPORT.md").read_text()
    assert f"{len(study_jobs(fewer))} of {len(study_jobs(fewer))} cells done" in report
    assert "octree" not in report.split("## Tree statistics")[1].split("##")[0]


def test_a_sampled_study_prints_intervals_and_keys_its_cells_by_the_fraction(tmp_path):
    from experiments.cells import settings_key
    from experiments.study_runner import run_study
    from simt.sampling import half_width

    # 1024 x 704 is seven gcn-w9100 dispatch windows: five of them sampled at one half.
    text = TINY.replace('structures = ["bvh", "octree"]', 'structures = ["bvh"]').replace(
        'rays = ["primary", "ao"]', 'rays = ["primary"]').replace("image = [32, 16]", "image = [1024, 704]").replace(
        "simd = [8, 64]", "simd = [64]")
    study = load_study(str(write(tmp_path, text + 'sample = 0.5\nsample_design = "windows"\n')))
    assert study.sample == 0.5 and settings_key(study) != settings_key(load_study(str(write(tmp_path, text))))
    out = tmp_path / "out"
    run_study(study, out, quiet=True)
    (job,) = study_jobs(study)
    row = json.loads(cell_path(out, job, 64).read_text())["summary"][0]
    assert (row["sample"], row["units_sampled"], row["units"]) == (0.5, 5, 7)
    lo, hi = row["efficiency_ci"]
    assert lo < row["efficiency"] < hi
    report = (out / "REPORT.md").read_text()
    assert f"{row['efficiency']:.3f} ± {half_width(row['efficiency'], row['efficiency_ci']):.3f} / " in report
    assert f"{row['l1_hit_rate']:.2f} ± {half_width(row['l1_hit_rate'], row['l1_hit_rate_ci']):.2f} / " in report
    assert "5 of 7 units" in report and "dispatch windows" in report


def test_a_study_builds_its_kd_trees_with_its_kd_builder(tmp_path):
    from experiments.study_runner import run_study
    from accel.files.tree_files import load_tree

    text = TINY.replace('structures = ["bvh", "octree"]', 'structures = ["kd"]').replace(
        'rays = ["primary", "ao"]', 'rays = ["primary"]')
    default = load_study(str(write(tmp_path, text, "a.toml")))
    study = load_study(str(write(tmp_path, text + 'kd_builder = "volume-box"\n', "b.toml")))
    assert default.build.kd == "sah" and study.build.kd == "volume-box"
    assert settings_key(study) != settings_key(default)
    out = tmp_path / "out"
    run_study(study, out, quiet=True)
    (tree_file,) = (out / "cache" / "trees").iterdir()
    assert tree_file.name.startswith("blob-32-kd-volume-box-")
    tree = load_tree(tree_file)
    assert tree.stats["builder"] == "volume-box"
    # The builder over the grid's box: the root cell is the grid, not its cube.
    assert list(tree.root_cell[3:]) == list(tree.dims)


def test_the_report_gives_the_depth_ratios_beside_the_studys_ranges():
    from experiments.report import _depth_ratios

    trees = {("room", 64, "bvh"): {"leaf_depth_mean": 10.0}, ("room", 64, "octree"): {"leaf_depth_mean": 4.0},
             ("room", 64, "kd"): {"leaf_depth_mean": 15.0, "empty_cut_levels": 2, "empty_cuts": 40},
             ("blob", 32, "bvh"): {"leaf_depth_mean": 6.0}}
    text, table = _depth_ratios(trees)
    assert "KD / BVH 1.38–1.92, BVH / octree 2.20–2.70" in text
    assert "| room | 64 | 1.50 | 2.50 | 2 | 40 |" in table and "| blob | 32 | – | – | – | – |" in table
    assert _depth_ratios({("blob", 32, "bvh"): {"leaf_depth_mean": 6.0}}) == []


def test_a_studys_light_and_soft_shadow_sampling_reach_the_frames_they_apply_to(tmp_path):
    text = TINY.replace('rays = ["primary", "ao"]', 'rays = ["primary", "shadow", "soft", "ao"]')
    default = load_study(str(write(tmp_path, text, "a.toml")))
    study = load_study(str(write(tmp_path, text + 'light = [1.0, 2.5, -3]\nsoft_light = "hemisphere"\n', "b.toml")))
    frames = {r: study.frame(Job("builtin:blob", 32, "bvh", r)) for r in study.rays}
    assert frames["shadow"].light == frames["soft"].light == (1.0, 2.5, -3.0)
    assert frames["primary"].light == frames["ao"].light == "scene"
    assert frames["soft"].soft_light == "hemisphere" and frames["shadow"].soft_light == "area"
    assert settings_key(study) != settings_key(default)
    # The light alone, with soft shadows of the area light: it reaches the shadow rays only.
    lit = load_study(str(write(tmp_path, text + 'light = "eye"\n', "c.toml")))
    assert lit.frame(Job("builtin:blob", 32, "bvh", "soft")).light == "scene"
    assert lit.frame(Job("builtin:blob", 32, "bvh", "shadow")).light == "eye"


def test_a_damaged_data_partition_makes_its_job_again(tmp_path):
    from experiments.study_runner import run_study

    study = load_study(str(write(tmp_path, TINY.replace('rays = ["primary", "ao"]', 'rays = ["primary"]'))))
    out = tmp_path / "out"
    assert run_study(study, out, quiet=True) == (2, 0)
    files = sorted(p for p in (out / "data").rglob("*.parquet") if "structure=octree" in str(p))
    assert files
    whole = files[0].read_bytes()
    files[0].write_bytes(whole[: len(whole) // 2])
    # The octree's job only: its cells recorded what it wrote, and a truncated file is not it.
    assert run_study(study, out, quiet=True) == (1, 1)
    assert files[0].read_bytes() == whole
    files[0].unlink()
    assert run_study(study, out, quiet=True) == (1, 1)
    assert run_study(study, out, quiet=True) == (0, 2)


def test_cells_kept_without_their_datasets_resume(tmp_path):
    """Cells are committed and ``data/`` is not: a run in a fresh clone resumes from them, and makes only the
    cells that are missing."""
    import shutil

    from experiments.study_runner import run_study

    study = load_study(str(write(tmp_path, TINY.replace('rays = ["primary", "ao"]', 'rays = ["primary"]'))))
    out = tmp_path / "out"
    assert run_study(study, out, quiet=True) == (2, 0)
    made = {p: p.read_bytes() for p in (out / "cells").rglob("*.json")}
    clone = tmp_path / "clone"
    clone.mkdir()
    shutil.copytree(out / "cells", clone / "cells")
    (clone / "manifest.json").write_bytes((out / "manifest.json").read_bytes())
    octree = [p for p in (clone / "cells").rglob("*.json") if "structure=octree" in str(p)]
    for p in octree:
        p.unlink()
    # The BVH's job stands on its cells; the octree's is made, with its datasets.
    assert run_study(study, clone, quiet=True) == (1, 1)
    for p, content in made.items():
        if "structure=bvh" in str(p):
            assert (clone / p.relative_to(out)).read_bytes() == content
    assert not any("structure=bvh" in str(p) for p in (clone / "data").rglob("*.parquet"))
    assert any("structure=octree" in str(p) for p in (clone / "data").rglob("*.parquet"))
    report = (clone / "REPORT.md").read_text()
    assert "1 of the 2 jobs here have their cells without their datasets" in report
    # The heatmaps are drawn from the job whose datasets are here.
    assert "## Per-pixel heatmaps" in report
    assert run_study(study, clone, quiet=True) == (0, 2)
