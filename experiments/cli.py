"""The ``voxtrace`` command line.

Every subcommand is a thin layer over a library function.  A user mistake
(:class:`accel.errors.InputError`) prints one line naming what is wrong and
exits with status 2, writing no output file; any other exception is a bug and
keeps its traceback.
"""

import argparse
import json
import sys
import time

from accel.errors import InputError

EXIT_USAGE = 2


def cmd_voxelize(args):
    from accel.scene import load_scene
    from accel.voxel_io import save_voxels
    from accel.voxelize import voxelize

    mesh = load_scene(args.scene, scene_dir=args.scenes, seed=args.seed).mesh()
    t0 = time.perf_counter()
    grid = voxelize(mesh, args.res)
    seconds = time.perf_counter() - t0
    save_voxels(grid, args.output)
    nx, ny, nz = (int(d) for d in grid.dims)
    print(f"{mesh.source}: {mesh.faces.shape[0]} triangles ({mesh.n_degenerate} degenerate dropped)")
    print(f"{len(grid)} voxels in a {nx} x {ny} x {nz} grid, {seconds:.2f} s -> {args.output}")


def cmd_build(args):
    from accel.tree_io import save_tree
    from accel.tree_statistics import format_statistics
    from accel.trees import build_tree
    from accel.voxel_io import load_voxels

    tree = build_tree(load_voxels(args.voxels), args.structure)
    save_tree(tree, args.output)
    if args.json:
        print(json.dumps(tree.stats, indent=2))
    else:
        print(format_statistics(tree.stats))
        print(f"-> {args.output}")


def cmd_bench(args):
    from experiments.bench_build import run_build_benchmark

    run_build_benchmark(
        scene=args.scene, res=args.res, scenes=args.scenes, repeat=args.repeat,
        min_voxels=args.min_voxels, peer_res=args.peer_res,
    )


def cmd_scenes(args):
    from accel.builtin_scenes import BUILTIN_NAMES
    from accel.scene import shipped_scenes

    for name in BUILTIN_NAMES:
        print(f"builtin:{name}")
    for name, path in shipped_scenes().items():
        print(f"{name:24s} {path}")


def _parser():
    from accel.trees import STRUCTURES

    p = argparse.ArgumentParser(prog="voxtrace", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    scenes_help = "folder holding scene meshes (default: $VOXTRACE_SCENES, then ../shared/scenes)"

    v = sub.add_parser("voxelize", help="six-separating voxelisation of a mesh or scene to Parquet")
    v.add_argument("scene", metavar="MESH|SCENE", help="mesh file, scene description, shipped scene or builtin:NAME")
    v.add_argument("--res", type=int, required=True, help="voxels along the longest axis, 1..65535")
    v.add_argument("-o", "--output", required=True, help="output voxel file (.parquet)")
    v.add_argument("--scenes", help=scenes_help)
    v.add_argument("--seed", type=int, default=0, help="seed of a built-in scene (default 0)")
    v.set_defaults(func=cmd_voxelize)

    b = sub.add_parser("build", help="build a BVH, KD tree or octree from a voxel file")
    b.add_argument("voxels", help="voxel file written by 'voxtrace voxelize'")
    b.add_argument("--structure", required=True, choices=STRUCTURES)
    b.add_argument("-o", "--output", required=True, help="output tree file (.parquet)")
    b.add_argument("--json", action="store_true", help="print the statistics as JSON")
    b.set_defaults(func=cmd_build)

    bench = sub.add_parser("bench", help="benchmarks that print ratios against floors measured in the same run")
    bsub = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    bb = bsub.add_parser("build", help="voxeliser and builders against np.sort and trimesh")
    bb.add_argument("--scene", default="builtin:courtyard")
    bb.add_argument("--res", type=int, default=2048, help="resolution of the builder benchmark")
    bb.add_argument("--min-voxels", type=int, default=5_000_000, help="refuse smaller benchmark scenes")
    bb.add_argument("--peer-res", type=int, default=256,
                    help="resolution of the trimesh comparison (trimesh's voxeliser needs minutes and "
                         "tens of GB beyond 512)")
    bb.add_argument("--repeat", type=int, default=3, help="runs per measurement (the median is kept)")
    bb.add_argument("--scenes", help=scenes_help)
    bb.set_defaults(func=cmd_bench)

    s = sub.add_parser("scenes", help="list built-in and shipped scenes")
    s.set_defaults(func=cmd_scenes)
    return p


def main(argv=None):
    """Entry point of the ``voxtrace`` console script."""
    args = _parser().parse_args(argv)
    try:
        args.func(args)
    except InputError as err:
        print(f"voxtrace: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("voxtrace: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
