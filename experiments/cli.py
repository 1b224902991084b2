"""The ``voxtrace`` command line.

Every subcommand is a thin layer over a library function.  A user mistake
(:class:`accel.util.errors.InputError`) prints one line naming what is wrong and
exits with status 2, writing no output file; any other exception is a bug and
keeps its traceback.
"""

import argparse
import contextlib
import json
import os
import signal
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

from accel.util.atomic import check_output_dir, check_output_file, display
from accel.util.errors import InputError, OptionError
from accel.util.limits import NO_LIMITS_FLAG

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143

FLAGS = {
    "cluster": "--cluster", "scenes": "--scenes", "scene": "--scene", "resolution": "--res",
    "profile_format": "--profile-format", "repeat": "--repeat", "peer_res": "--peer-res",
    "min_voxels": "--min-voxels", "spp": "--spp", "stack_size": "--stack", "seed": "--seed",
    "lane_map": "--lane-map", "loop": "--loop", "widths": "--simd", "preset": "--preset", "sample": "--sample",
    "repack": "--repack", "repack_policy": "--repack-policy", "lane_events": "--lane-events",
    "step_datasets": "--steps", "weights": "--weights", "weighing": "--weighing", "image": "--width/--height",
    "structure": "--structure", "rays": "--rays", "device": "--device", "sample_design": "--sample-design",
    "samples_per_pixel": "--samples-per-pixel", "sample_seed": "--sample-seed", "profile": "--profile",
    "backend": "--backend", "kd_builder": "--kd-builder", "light": "--light", "soft_light": "--soft-light",
    "section": "--section",
}
"""The flag of each option field that the library's :class:`~accel.util.errors.OptionError` names."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like SIGINT's KeyboardInterrupt so that finally-blocks (a study's report) run."""


def _on_sigterm(signum, frame):
    raise Terminated()


class _Parser(argparse.ArgumentParser):
    """Argparse with one-line errors: ``voxtrace: error: ...`` and status 2."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"voxtrace: error: {self.prog}: {message} (see {self.prog} --help)\n")


def _ranged(low, high, what):
    """An argparse type: an integer in low..high."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}: expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{what} {value} is outside {low}..{high}")
        return value
    return parse


SEED = _ranged(0, 2**32 - 1, "seed")
RES = _ranged(1, 65535, "resolution")
SPP = _ranged(1, 1024, "samples per pixel")
STACK = _ranged(1, 64, "stack size")
REPEATS = _ranged(1, 100, "repeats")
SIMD = _ranged(1, 1024, "SIMD width")
PIXELS = _ranged(1, 16384, "image size")


def _fraction(text):
    """An argparse type: a fraction in (0, 1] (``--sample``)."""
    from simt.sampling import check_sample

    try:
        return check_sample(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction in (0, 1], got {text!r}") from None


def _image(args):
    """The --width/--height pair for the frame commands; None keeps the scene camera's size."""
    return None if args.width is None and args.height is None else (args.width, args.height)


def _frame(args):
    """The :class:`traversal.frame.FrameOptions` of a frame command's options."""
    from traversal.frame import FrameOptions

    frame = FrameOptions(args.rays, args.spp, args.stack, args.loop, args.lane_map, args.seed, _image(args),
                         args.light, args.soft_light)
    if frame.image is not None and None not in frame.image:
        # Before the scene is voxelised; an image of the scene camera's size is checked when the scene is read.
        _check_work(args, frame.rays, frame.spp, frame.image)
    return frame


def _check_work(args, rays, spp, image, ray_file=False, where=""):
    """Refuse a frame of ``rays`` at ``spp`` over ``image`` (width, height) past this machine's memory or, with
    ``ray_file``, the free disk of --output for the rays ``render`` writes (:mod:`accel.util.limits`); the
    message starts with ``where``.  --no-limits skips it."""
    from accel.util.limits import check_work
    from traversal.frame import frame_label, frame_work
    from traversal.outputs import RAY_ROW_BYTES

    if args.no_limits:
        return
    work = frame_work(*image, spp, rays)
    check_work(where + frame_label(*image, spp), memory=work.memory,
               disk=work.measured_rays * RAY_ROW_BYTES if ray_file else 0, output=args.output)


def _view_image(image, src):
    """The image a frame is traced at: ``image`` (width, height, either None), the scene camera's size where
    it is None, as :func:`traversal.camera.make_view` takes it."""
    camera = src.scene.camera
    width, height = image or (None, None)
    return (camera.width if width is None else width, camera.height if height is None else height)


def _build(args):
    """The :class:`accel.builders.trees.BuildOptions` of --kd-builder; None where it is not given."""
    from accel.builders.trees import BuildOptions

    structures = args.structure if isinstance(args.structure, list) else [args.structure]
    if args.kd_builder is not None and None not in structures and "kd" not in structures:
        raise InputError(f"--kd-builder builds KD trees: it does not apply to --structure {structures[0]}")
    return None if args.kd_builder is None else BuildOptions(kd=args.kd_builder)


def _structure(args, src):
    """--structure of render and simulate: required for a scene or voxels; for a tree file, its own (or omitted)."""
    if src.tree is not None:
        return src.tree_for(args.structure or src.tree.structure).structure
    if args.structure is None:
        raise InputError("--structure is required unless SCENE is a tree file")
    return args.structure


def cmd_voxelize(args):
    from accel.scenes.description import load_scene
    from accel.files.voxel_files import save_voxels
    from accel.voxels.voxelize import voxelize

    check_output_file(args.output)
    scene = load_scene(args.scene, scene_dir=args.scenes, seed=args.seed)
    # Only the scene says which files it reads (a description names its mesh).
    check_output_file(args.output, reads=scene.files)
    mesh = scene.mesh()
    t0 = time.perf_counter()
    grid = voxelize(mesh, args.res)
    seconds = time.perf_counter() - t0
    save_voxels(grid, args.output)
    nx, ny, nz = (int(d) for d in grid.dims)
    print(f"{mesh.source}: {mesh.faces.shape[0]} triangles ({mesh.n_degenerate} degenerate dropped)")
    print(f"{len(grid)} voxels in a {nx} x {ny} x {nz} grid, {seconds:.2f} s -> {args.output}")


def cmd_build(args):
    from accel.files.tree_files import save_tree
    from accel.builders.statistics import format_statistics
    from accel.builders.trees import build_tree
    from accel.files.voxel_files import load_voxels

    check_output_file(args.output, reads=[args.voxels])
    tree = build_tree(load_voxels(args.voxels), args.structure, _build(args))
    save_tree(tree, args.output)
    if args.json:
        print(json.dumps(tree.stats, indent=2))
    else:
        print(format_statistics(tree.stats))
        print(f"-> {args.output}")


def cmd_bench_trace(args):
    from experiments.bench_trace import run_trace_benchmark

    run_trace_benchmark(args.scene, args.res, args.width, args.height, args.spp, args.repeats, args.device,
                        args.scenes, lane_map=args.lane_map)


def cmd_bench_simulate(args):
    from experiments.bench_simulate import run_simulate_benchmark

    ao_image = (args.ao_width, args.ao_height) if args.ao_width and args.ao_height else None
    run_simulate_benchmark(args.scene, args.res, args.width, args.height, args.structure, args.repeats,
                           args.ao_spp, ao_image)


def cmd_bench_sampling(args):
    from accel.builders.trees import STRUCTURES
    from experiments.bench_sampling import DESIGNS, run_sampling_benchmark
    from traversal.ray_types import RAY_TYPES

    run_sampling_benchmark(args.scene, args.res, (args.width, args.height), args.spp, args.sample, args.seeds,
                           tuple(sorted(set(args.simd or (16, 32, 64)))), tuple(args.structure or STRUCTURES),
                           tuple(args.rays or RAY_TYPES), args.scenes, tuple(args.design or DESIGNS))


def cmd_bench(args):
    from experiments.bench_build import run_build_benchmark

    run_build_benchmark(
        scene=args.scene, res=args.res, scenes=args.scenes, repeat=args.repeat,
        min_voxels=args.min_voxels, peer_res=args.peer_res,
    )


def cmd_render(args):
    from experiments.scene_input import resolve_scene
    from experiments.single_frame import RENDER_FILES, render_frame

    frame = _frame(args)
    check_output_dir(args.output, owned=RENDER_FILES)
    src = resolve_scene(args.scene, args.res, args.scenes, args.seed, args.tree_scene, _build(args))
    structure = _structure(args, src)
    _check_work(args, frame.rays, frame.spp, _view_image(frame.image, src), ray_file=True)
    out = Path(args.output)
    report = render_frame(src, structure, frame, out, args.repeats, args.device)
    seconds = report["median_seconds"]
    rate = f"{report['rays_per_second'] / 1e6:.2f} Mrays/s" if report["rays_per_second"] else "rate n/a"
    print(f"{src.name} {structure} {args.rays}: {report['rays_traced']} rays in {seconds * 1e3:.1f} ms "
          f"({rate}) on {report['device']} -> {display(out)}")


def cmd_simulate(args):
    from tqdm import tqdm

    from accel.util.atomic import folder_lock
    from experiments.scene_input import resolve_scene
    from experiments.single_frame import summary_table
    from simt.datasets import run_scratch
    from simt.options import Repacking, SimulationOptions
    from simt.run import simulate_frame
    from simt.sampling import Sampling

    frame = _frame(args)
    if args.repack_policy and args.repack is None:
        raise InputError("--repack-policy needs --repack P (warps per pool)")
    repack = None if args.repack is None else Repacking(args.repack, args.repack_policy or "dwf")
    # A lane map or loop variant the user names partitions the datasets.
    named = tuple(k for k in ("lane_map", "loop") if getattr(args, k) is not None)
    sampling = Sampling(args.sample, args.sample_design, args.samples_per_pixel, args.sample_seed)
    options = SimulationOptions(sorted(set(args.simd or [64])), args.preset, sampling, repack, args.weights,
                                args.weighing, args.steps, args.lane_events, named)
    options.check_frame(frame)
    check_output_dir(args.output)
    src = resolve_scene(args.scene, args.res, args.scenes, args.seed, args.tree_scene, _build(args))
    structure = _structure(args, src)
    _check_work(args, frame.rays, frame.spp, _view_image(frame.image, src))
    bars = []

    def progress(done, total):
        # Made at the first progress: a frame refused before it traces prints no bar before its error.
        if not bars:
            bars.append(tqdm(total=total, unit="work-items", disable=args.quiet, desc=f"simulate {structure} "
                                                                                        f"{args.rays}"))
        bar = bars[0]
        bar.total = total
        bar.update(done - bar.n)

    with folder_lock(args.output), run_scratch(args.output, src.name, src.resolution, structure,
                                               args.rays, args.lane_map, args.loop) as scratch:
        rows = simulate_frame(src, structure, frame, options, out=scratch, device=args.device, progress=progress)
    for bar in bars:
        bar.close()
    print("\n".join(summary_table(rows)))
    print(f"-> {display(args.output)}")


def cmd_run(args):
    from experiments.cluster import parse_cluster
    from experiments.study import load_study
    from experiments.study_runner import run_study

    # Checked also with --dry-run, which does not use it: a mistyped value is told before a long run is planned.
    cluster = parse_cluster(args.cluster) if args.cluster is not None else None
    study = load_study(args.study, scenes=args.scenes)
    out = Path("reports") / study.name if args.output is None else args.output
    # A dry run too: its plan is of the folder the run would fill.
    check_output_dir(out)
    if args.dry_run:
        from experiments.estimate import format_plan, plan

        # Reads the cells only: no lock, no manifest, no folder made.
        planned = plan(study, out, args.scenes)
        calibration = None
        if args.calibrate and any(p.seconds is None for p in planned):
            from experiments.estimate import calibrate

            calibration = calibrate(study, args.scenes)
        print(format_plan(study, display(out), planned, calibration))
        return
    if args.calibrate:
        raise InputError("--calibrate goes with --dry-run")
    from traversal.ray_types import samples_for

    for rays in study.rays:
        _check_work(args, rays, samples_for(rays, study.samples), study.image,
                    where=f"{display(args.study)}: {rays} frames of ")
    run_study(study, out, scenes=args.scenes, quiet=args.quiet, cluster=cluster)


def cmd_beyond(args):
    from experiments.beyond import run_beyond

    check_output_dir(args.output)
    run_beyond(args.output, scenes=args.scenes, sections=args.section, scene_names=args.scene, quiet=args.quiet)


def cmd_model(args):
    from experiments.model import run_model

    check_output_dir(args.output)
    run_model(args.output, scenes=args.scenes, chosen=args.section, quiet=args.quiet)


def cmd_validate(args):
    from experiments.scene_input import resolve_scene
    from experiments.measured_vs_simulated import ValidationOptions, run_validate
    from traversal.ray_types import samples_for

    if args.light != "scene" or args.soft_light != "area":
        raise InputError("validate traces primary and AO rays only: --light and --soft-light do not apply")
    # Checked before the scene is voxelised; the structures follow from it.
    options = ValidationOptions((), tuple(args.rays or ("primary", "ao")), args.spp, args.stack, args.seed,
                                args.lane_map, _image(args), args.simd, args.preset, args.profile,
                                args.profile_format, args.repeats, args.backend, args.device)
    src = resolve_scene(args.scene, args.res, args.scenes, args.seed, args.tree_scene, _build(args))
    for rays in options.rays:
        _check_work(args, rays, samples_for(rays, options.spp), _view_image(options.image, src))
    structures = args.structure or ([src.tree.structure] if src.tree is not None else ["bvh", "kd", "octree"])
    options = replace(options, structures=tuple(structures))
    if src.tree is not None:
        # A structure the tree file is not is refused before anything is traced or written.
        for structure in structures:
            src.tree_for(structure)
    report = run_validate(src, options, args.output)
    print(f"device {report['device']}, W = {report['width']}, preset {report['preset']}")
    print(f"probe: {report['probe'] or 'not available'} ({report['probe_note']})")
    for run in report["runs"]:
        measured = run["probe"].get("efficiency")
        m = f"{measured:.3f}" if measured is not None else "n/a"
        print(f"  {run['structure']:7s} {run['rays']:8s} simulated {run['simulated']['efficiency']:.3f}  "
              f"measured {m}  ({run['milliseconds']:.2f} ms)")
    print(f"-> {Path(args.output) / 'validate.md'}")


def cmd_weights(args):
    from accel.util.atomic import atomic_path
    from traversal.compiled import CompilerMissing
    from traversal.weights import weight_tables

    try:
        text = weight_tables(args.target, args.loop).to_toml()
    except CompilerMissing as err:
        raise InputError(str(err)) from None
    if args.output is None:
        sys.stdout.write(text)
        return
    with atomic_path(Path(args.output)) as tmp:
        tmp.write_text(text)
    print(f"{args.target} {args.loop} -> {args.output}")


def cmd_devices(args):
    from traversal.devices import choose_device, list_devices

    try:
        _, default = choose_device()
    except InputError as err:
        # Listing the devices is how a user finds the right name: list them anyway.
        print(f"voxtrace: note: {err}", file=sys.stderr)
        default = None
    for info in list_devices():
        mark = "*" if info == default else " "
        print(f"{mark} {info.label}  [{info.kind}, {info.compute_units} compute units, {info.version}]")


def cmd_scenes(args):
    from accel.scenes.builtin import BUILTIN_NAMES
    from accel.scenes.description import shipped_scenes

    for name in BUILTIN_NAMES:
        print(f"builtin:{name}")
    for name, path in shipped_scenes().items():
        print(f"{name:24s} {path}")


SCENE_HELP = "builtin:NAME, shipped scene, .toml, mesh file, voxel .parquet or tree .parquet ('voxtrace build')"
LOOP_HELP = ("kernel loop variant: the traversal loop (if-if, while-while), with persistent threads fetching "
             "the work-group's rays or not (default if-if)")
SCENES_HELP = "folder holding scene meshes (default: $VOXTRACE_SCENES, then ../shared/scenes)"


def _lane_map_option(p):
    from traversal.lane_maps import DEFAULT_LANE_MAP, LANE_MAPS

    p.add_argument("--lane-map", choices=list(LANE_MAPS),
                   help=f"which pixel each work-item traces, so which pixels share a warp (default "
                        f"{DEFAULT_LANE_MAP}: 8x8 Morton tiles; traversal/lane_maps.py)")


def _light(text):
    """--light: a named place of the point light, or a world position ``x,y,z``."""
    from traversal.frame import LIGHT_PLACES

    if text in LIGHT_PLACES:
        return text
    try:
        position = tuple(float(v) for v in text.split(","))
    except ValueError:
        position = ()
    if len(position) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {', '.join(LIGHT_PLACES)} or a world position x,y,z")
    return position


def _kd_builder_option(p):
    from accel.builders.kd import DEFAULT_KD_BUILDER, KD_BUILDERS

    p.add_argument("--kd-builder", choices=list(KD_BUILDERS),
                   help=f"how KD trees are built (default {DEFAULT_KD_BUILDER}: surface area x voxels with an "
                        "empty-space bonus over the grid's cube; volume: sub-volume x voxels over the cube; "
                        "volume-box: that over the grid's box; accel/builders/split_rules.py)")


def _frame_options(p):
    """The options of the commands that trace a frame: scene, image, kernel build, lane map and device."""
    from traversal.devices import DEVICE_ENV

    p.add_argument("--res", type=RES, help="voxelisation resolution (default: the scene's first)")
    p.add_argument("--width", type=PIXELS, help="image width (default: the scene camera's)")
    p.add_argument("--height", type=PIXELS, help="image height (default: the scene camera's)")
    p.add_argument("--spp", type=SPP, help="rays per pixel of soft shadows and AO, 1..1024 (default 36)")
    p.add_argument("--stack", type=STACK, default=8, help="short-stack entries, 1..64 (default 8)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of random rays and built-in scenes")
    _lane_map_option(p)
    _kd_builder_option(p)
    p.add_argument("--light", type=_light, default="scene", metavar="scene|eye|X,Y,Z",
                   help="the point light of shadow rays (and of --soft-light hemisphere): the scene's (default), at "
                        "the camera, or at a world position")
    p.add_argument("--soft-light", choices=("area", "hemisphere"), default="area",
                   help="how soft shadows sample the light: points of the scene's area light (default), or a "
                        "cosine-weighted hemisphere about the direction to the point light (the reference "
                        "study's words)")
    p.add_argument("--device", help=f"OpenCL device name (default: ${DEVICE_ENV}, then PoCL's CPU)")
    p.add_argument("--scenes", help=SCENES_HELP)
    p.add_argument("--scene", dest="tree_scene", metavar="SCENE",
                   help="with a tree file as SCENE: the scene it was built from, for its camera, lights and name "
                        "(default: the default camera of the tree's grid box)")
    p.add_argument(NO_LIMITS_FLAG, action="store_true",
                   help="start a frame whose estimate passes this machine's memory or the output's free disk "
                        "(default: refused before anything runs, naming what it would need)")


def _add_voxelize(sub):
    v = sub.add_parser("voxelize", help="six-separating voxelisation of a mesh or scene to Parquet")
    v.add_argument("scene", metavar="MESH|SCENE", help="mesh file, scene description, shipped scene or builtin:NAME")
    v.add_argument("--res", type=RES, required=True, help="voxels along the longest axis, 1..65535")
    v.add_argument("-o", "--output", required=True, help="output voxel file (.parquet)")
    v.add_argument("--scenes", help=SCENES_HELP)
    v.add_argument("--seed", type=SEED, default=0, help="seed of a built-in scene (default 0)")
    v.set_defaults(func=cmd_voxelize)


def _add_build(sub):
    from accel.builders.trees import STRUCTURES

    b = sub.add_parser("build", help="build a BVH, KD tree or octree from a voxel file")
    b.add_argument("voxels", help="voxel file written by 'voxtrace voxelize'")
    b.add_argument("--structure", required=True, choices=STRUCTURES)
    b.add_argument("-o", "--output", required=True, help="output tree file (.parquet)")
    b.add_argument("--json", action="store_true", help="print the statistics as JSON")
    _kd_builder_option(b)
    b.set_defaults(func=cmd_build)


def _add_bench(sub):
    bench = sub.add_parser("bench", help="benchmarks that print ratios against floors measured in the same run")
    bsub = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    _add_bench_build(bsub)
    _add_bench_trace(bsub)
    _add_bench_simulate(bsub)
    _add_bench_sampling(bsub)


def _add_bench_build(bsub):
    bb = bsub.add_parser("build", help="voxeliser and builders against np.sort and trimesh; peak memory per stage")
    bb.add_argument("--scene", default="builtin:courtyard", help="scene or mesh file (default builtin:courtyard)")
    bb.add_argument("--res", "--resolution", dest="res", type=RES, default=2048,
                    help="resolution of the voxeliser and builder measurements (default 2048)")
    bb.add_argument("--min-voxels", type=int, default=5_000_000, help="refuse smaller benchmark scenes")
    bb.add_argument("--peer-res", type=int, default=256,
                    help="resolution of the trimesh comparison, 0 for none (trimesh's voxeliser needs minutes "
                         "and tens of GB beyond 512)")
    bb.add_argument("--repeat", type=REPEATS, default=3, help="runs per measurement (the median is kept)")
    bb.add_argument("--scenes", help=SCENES_HELP)
    bb.set_defaults(func=cmd_bench)


def _add_bench_trace(bsub):
    bt = bsub.add_parser("trace", help="kernels' rays/s per structure and ray type against Embree and the DDA")
    bt.add_argument("--scene", default="builtin:courtyard")
    bt.add_argument("--res", type=int, default=512)
    bt.add_argument("--width", type=PIXELS, default=640)
    bt.add_argument("--height", type=PIXELS, default=360)
    bt.add_argument("--spp", type=int, default=8, help="rays per pixel of soft shadows and AO")
    bt.add_argument("--repeats", type=REPEATS, default=3)
    bt.add_argument("--device", help="OpenCL device name")
    _lane_map_option(bt)
    bt.add_argument("--scenes", help=SCENES_HELP)
    bt.set_defaults(func=cmd_bench_trace)


def _add_bench_simulate(bsub):
    from accel.builders.trees import STRUCTURES

    bs = bsub.add_parser("simulate", help="traced-and-simulated time against the plain kernel; AO-frame memory")
    bs.add_argument("--scene", default="builtin:courtyard")
    bs.add_argument("--res", type=int, default=512)
    bs.add_argument("--width", type=PIXELS, default=1280)
    bs.add_argument("--height", type=PIXELS, default=720)
    bs.add_argument("--structure", default="bvh", choices=STRUCTURES)
    bs.add_argument("--repeats", type=REPEATS, default=3)
    bs.add_argument("--ao-spp", type=int, default=36)
    bs.add_argument("--ao-width", type=PIXELS, help="AO frame width (default: --width)")
    bs.add_argument("--ao-height", type=PIXELS, help="AO frame height (default: --height)")
    bs.set_defaults(func=cmd_bench_simulate)


def _add_bench_sampling(bsub):
    from accel.builders.trees import STRUCTURES
    from traversal.ray_types import RAY_TYPES

    bp = bsub.add_parser("sampling", help="sampled frames against the whole frame: errors, coverage, cost per design")
    bp.add_argument("--scene", default="builtin:room")
    bp.add_argument("--res", type=RES, default=128)
    bp.add_argument("--width", type=PIXELS, default=320)
    bp.add_argument("--height", type=PIXELS, default=180)
    bp.add_argument("--spp", type=SPP, default=16, help="rays per pixel of soft shadows and AO")
    bp.add_argument("--sample", type=_fraction, default=0.05, metavar="F", help="fraction of the rays (default 0.05)")
    bp.add_argument("--seeds", type=REPEATS, default=5, help="sample seeds of the one frame (default 5)")
    bp.add_argument("--simd", type=SIMD, action="append", help="SIMD width (repeat; default 16, 32, 64)")
    bp.add_argument("--structure", action="append", choices=STRUCTURES, help="repeat for several (default all)")
    bp.add_argument("--rays", action="append", choices=RAY_TYPES, help="repeat for several (default all)")
    bp.add_argument("--design", action="append", choices=("work-groups", "samples", "windows"),
                    help="repeat for several (default all)")
    bp.add_argument("--scenes", help=SCENES_HELP)
    bp.set_defaults(func=cmd_bench_sampling)


def _add_render(sub):
    from accel.builders.trees import STRUCTURES
    from traversal.cfg import DEFAULT_LOOP, LOOPS
    from traversal.ray_types import RAY_TYPES

    r = sub.add_parser("render", help="trace one ray type with one structure; write image, rays and timings")
    r.add_argument("scene", metavar="SCENE", help=SCENE_HELP)
    r.add_argument("--structure", choices=STRUCTURES, help="required unless SCENE is a tree file (its structure)")
    r.add_argument("--rays", required=True, choices=RAY_TYPES)
    r.add_argument("--loop", choices=LOOPS, default=DEFAULT_LOOP, help=LOOP_HELP)
    _frame_options(r)
    r.add_argument("--repeats", type=REPEATS, default=3, help="timed runs after a warm-up; the median is reported")
    r.add_argument("-o", "--output", required=True, help="output folder")
    r.set_defaults(func=cmd_render)


def _add_simulate(sub):
    from accel.builders.trees import STRUCTURES
    from simt.presets import PRESETS
    from simt.options import WEIGHINGS
    from simt.repack import MAX_POOL, POLICIES
    from simt.sampling import DESIGNS
    from traversal.cfg import LOOPS
    from traversal.ray_types import RAY_TYPES

    m = sub.add_parser("simulate", help="trace a frame and replay its warps at SIMD widths; write Parquet datasets")
    m.add_argument("scene", metavar="SCENE", help=SCENE_HELP)
    m.add_argument("--structure", choices=STRUCTURES, help="required unless SCENE is a tree file (its structure)")
    m.add_argument("--rays", required=True, choices=RAY_TYPES)
    m.add_argument("--loop", choices=LOOPS,
                   help=LOOP_HELP + "; persistent threads take widths that divide 64 or are multiples of it; "
                   "when given, the datasets are partitioned by it (loop=NAME)")
    m.add_argument("--simd", type=SIMD, action="append", help="SIMD width, 1..1024 (repeat for several; default 64)")
    m.add_argument("--preset", default="gcn-w9100", choices=list(PRESETS), help="cache preset")
    m.add_argument("--steps", action="store_true", help="also write warp_steps, a row per warp step (large; the "
                   "cache model then holds its resident warps' steps whole, several times the memory)")
    m.add_argument("--lane-events", help="also write lane_events and cache_trace: all, work-group numbers (0,5,9; "
                                         "8x8 tiles by default), or a rate (0.1)")
    m.add_argument("--sample", type=_fraction, default=1.0, metavar="F",
                   help="trace and simulate a seeded fraction F in (0, 1] of the frame's rays and give every ratio a "
                        "95 %% interval (default 1: the whole frame; simt/sampling.py)")
    m.add_argument("--sample-design", choices=list(DESIGNS), default=DESIGNS[0],
                   help="work-groups: runs of work-groups spread over the image and, for soft shadows and AO, every "
                        "m-th sample of each pixel (default); windows: dispatch windows, each after a warm-up window")
    m.add_argument("--samples-per-pixel", type=SPP, metavar="K",
                   help="with --sample-design work-groups: the samples each drawn pixel of soft shadows and AO "
                        "traces, a divisor of --spp (default: chosen with F)")
    m.add_argument("--sample-seed", type=SEED, metavar="S",
                   help="seed of the sample's draws: another sample of the same frame (default: --seed)")
    m.add_argument("--weights", help="TOML with [weights.STRUCTURE] (every ray type) or [weights.STRUCTURE.RAYS] "
                                     "tables overriding the block weights (default: the table of the preset's "
                                     "target, traversal/kernels/weights/)")
    m.add_argument("--weighing", choices=list(WEIGHINGS), default=WEIGHINGS[0],
                   help="per-branch: the code between two blocks is charged to the lanes that go from one to the "
                        "other (default); per-block: to every lane of the first, a block charged whole")
    m.add_argument("--repack", type=_ranged(1, MAX_POOL, "re-packing pool"), metavar="P",
                   help="re-pack rays at the traversal-loop head in pools of P warps (P = 1: no re-packing); "
                        "runs no cache model")
    m.add_argument("--repack-policy", choices=list(POLICIES),
                   help="dwf: dynamic warp formation, partial warps regroup, lanes keep their SIMD slot (default); "
                        "compact: the same, lanes take any slot; "
                        "wavefront: every iteration, lanes compacted into any slot")
    _frame_options(m)
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.add_argument("-o", "--output", required=True, help="output folder of the datasets")
    m.set_defaults(func=cmd_simulate)


def _add_run(sub):
    run = sub.add_parser("run", help="run a study (default: quick) cell by cell, resumably, and write its report")
    run.add_argument("study", nargs="?", default="quick", help="shipped study (quick, paper) or a study .toml")
    run.add_argument("-o", "--output", help="output folder (default: reports/NAME)")
    run.add_argument("--scenes", help=SCENES_HELP)
    run.add_argument("--quiet", action="store_true", help="no progress bars or summary line")
    run.add_argument(NO_LIMITS_FLAG, action="store_true",
                     help="start a study whose frames' estimate passes this machine's memory (default: refused)")
    run.add_argument("--dry-run", action="store_true",
                     help="list the jobs still to run with their time estimated from the jobs done; write nothing")
    run.add_argument("--calibrate", action="store_true",
                     help="with --dry-run and no job done: time the jobs on every scene at the smallest "
                          "resolution and a 64th and a 16th of the image, and estimate from that")
    run.add_argument("--cluster", metavar="local[:N]|tcp://HOST:PORT",
                     help="run the jobs as Dask tasks: on N worker processes of this machine (local: one per core) "
                          "or on the workers of a running dask scheduler (default: one after another in this "
                          "process)")
    run.set_defaults(func=cmd_run)


def _add_beyond(sub):
    by = sub.add_parser("beyond", help="warp shapes, loop variants and re-packing across SIMD widths, and every "
                                       "structure on GCN and RDNA 3: cells and a report (experiments/beyond.py)")
    by.add_argument("-o", "--output", default="reports/beyond", help="output folder (default: reports/beyond)")
    by.add_argument("--scenes", help=SCENES_HELP)
    by.add_argument("--section", action="append", help="only this section (repeat for several)")
    by.add_argument("--scene", action="append", help="only this scene, by name (repeat for several)")
    by.add_argument("--quiet", action="store_true", help="no progress lines")
    by.set_defaults(func=cmd_beyond)


def _add_model(sub):
    from experiments.model import sections

    mo = sub.add_parser("model", help="each modelling choice against the study's description, one at a time, on "
                                      "the Conference room: cells and a report (experiments/model.py)")
    mo.add_argument("-o", "--output", default="reports/model", help="output folder (default: reports/model)")
    mo.add_argument("--scenes", help=SCENES_HELP)
    mo.add_argument("--section", action="append", choices=list(sections()),
                    help="only this section (repeat for several; the default's cells are always made)")
    mo.add_argument("--quiet", action="store_true", help="no progress lines")
    mo.set_defaults(func=cmd_model)


def _add_validate(sub):
    from accel.builders.trees import STRUCTURES
    from simt.presets import PRESETS
    from traversal.ray_types import RAY_TYPES

    va = sub.add_parser("validate", help="measured counters (probes, profiler files) beside the simulator")
    va.add_argument("scene", metavar="SCENE", help=SCENE_HELP)
    va.add_argument("--structure", action="append", choices=STRUCTURES,
                    help="repeat for several (default all; a tree file's own)")
    va.add_argument("--rays", action="append", choices=RAY_TYPES, help="repeat for several (default primary, ao)")
    _frame_options(va)
    va.add_argument("--repeats", type=REPEATS, default=3)
    va.add_argument("--simd", type=SIMD, help="simulated width (default: the device's native width, else 64)")
    va.add_argument("--preset", choices=list(PRESETS), help="cache preset (default: by vendor)")
    va.add_argument("--profile", help="profiler CSV to import")
    va.add_argument("--profile-format", choices=["ncu", "rocprof", "gpa"])
    va.add_argument("--backend", choices=["opencl", "cuda"], default="opencl",
                    help="run the timed and probed kernels through OpenCL (default) or the CUDA driver "
                         "(PTX from clang; --device is then a CUDA ordinal)")
    va.add_argument("-o", "--output", required=True)
    va.set_defaults(func=cmd_validate)


def _add_weights(sub):
    from traversal.cfg import DEFAULT_LOOP, LOOPS
    from traversal.compiled import TARGETS

    wt = sub.add_parser("weights", help="count the compiled kernels' instructions per block: a weight table (TOML)")
    wt.add_argument("--target", required=True,
                    help=f"clang GPU target: {', '.join(TARGETS)} (needs clang-19 and libclc-19)")
    wt.add_argument("--loop", choices=LOOPS, default=DEFAULT_LOOP, help=f"loop variant (default {DEFAULT_LOOP})")
    wt.add_argument("-o", "--output", help="output TOML (default: standard output)")
    wt.set_defaults(func=cmd_weights)


def _add_listings(sub):
    d = sub.add_parser("devices", help="list OpenCL devices (* marks the default)")
    d.set_defaults(func=cmd_devices)
    s = sub.add_parser("scenes", help="list built-in and shipped scenes")
    s.set_defaults(func=cmd_scenes)


def _parser():
    p = _Parser(
        prog="voxtrace",
        description="Acceleration structures for voxel ray tracing: voxelise, build, trace on OpenCL, "
                    "simulate SIMT warps, run studies.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # In this order in --help.
    for add in (_add_voxelize, _add_build, _add_bench, _add_render, _add_simulate, _add_run, _add_beyond,
                _add_model, _add_validate, _add_weights, _add_listings):
        add(sub)
    return p


def main(argv=None):
    """Entry point of the ``voxtrace`` console script.

    Exit status: 0 done, 2 a user mistake or an unwritable output (one line
    ``voxtrace: error: ...`` on stderr), 130 SIGINT, 143 SIGTERM; any other
    exception is a bug and keeps its traceback.
    """
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else EXIT_USAGE
    import threading

    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        with warnings.catch_warnings():
            # Overflow in a huge mesh is refused with one line; no screenful of numpy warnings first.
            warnings.simplefilter("ignore", RuntimeWarning)
            # Told whatever the scenes: a built-in scene never reads the folder, and had let a mistyped one pass.
            if getattr(args, "scenes", None) is not None and not Path(args.scenes).expanduser().is_dir():
                raise OptionError("{scenes} {folder}: not a folder", folder=args.scenes)
            args.func(args)
    except InputError as err:
        text = err.render(FLAGS) if isinstance(err, OptionError) else err
        print(f"voxtrace: error: {text}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as err:
        # A path the user gave that can not be read or written (a folder, no permission, a full disk).
        name = display(err.filename) if err.filename else "output"
        print(f"voxtrace: error: {name}: {err.strerror or err}", file=sys.stderr)
        return EXIT_USAGE
    except Terminated:
        print("voxtrace: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print("voxtrace: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    return 0


def entry():
    """The ``voxtrace`` console script: :func:`main`, then the process ends with its exit status at once.

    Native libraries keep threads of their own (PoCL's device and compiler,
    Arrow's thread pool, the OpenMP runtime numba's parallel loops run on),
    and a C++ thread that a static destructor meets still running at
    interpreter exit aborts the process ("terminate called without an active
    exception", status 134) after the command is done: a refused ``build``
    exited 2 or 134 by luck (which library did it was not reproduced here).
    When :func:`main` returns, every output is whole and closed, so the exit
    skips the interpreter's teardown and those destructors with it.
    """
    import logging

    status = main()
    logging.shutdown()
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        pass
    except (OSError, ValueError) as err:
        # What the interpreter's exit would have said, and more plainly (a full disk under a redirect).
        print(f"voxtrace: error: standard output: {getattr(err, 'strerror', None) or err}", file=sys.stderr)
        status = status or EXIT_USAGE
    with contextlib.suppress(OSError, ValueError):
        sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":
    entry()
