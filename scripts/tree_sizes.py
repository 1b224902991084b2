"""Every structure's size over the same voxels: interior nodes, buffer bytes and mean leaf depth.

    python scripts/tree_sizes.py [--scenes DIR] SCENE:RES ...

Each SCENE:RES is voxelised (a scene name of ``--scenes``, a mesh or scene file, or ``builtin:NAME``) and
every structure of :data:`accel.builders.trees.STRUCTURES` built over it.  Prints a Markdown row per scene
and structure: interior nodes, interior and leaf buffers in MiB, the total against the binary BVH's
(wide BVHs) or the octree's (the DAG), and the mean leaf depth.
"""

import argparse

from accel.builders.trees import STRUCTURES, build_tree
from experiments.scene_input import resolve_scene

MIB = 2**20
BESIDE = {"bvh4": "bvh", "bvh8": "bvh", "svdag": "octree"}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", help="folder of the real scenes")
    p.add_argument("cells", nargs="+", metavar="SCENE:RES")
    args = p.parse_args(argv)
    print("| scene | structure | interior nodes | interior MiB | leaf MiB | MiB | against | leaf depth |")
    print("|---|---|---|---|---|---|---|---|")
    for cell in args.cells:
        spec, res = cell.rsplit(":", 1)
        src = resolve_scene(spec, int(res), args.scenes)
        total = {}
        for structure in STRUCTURES:
            s = build_tree(src.grid, structure).stats
            total[structure] = s["interior_buffer_bytes"] + s["leaf_buffer_bytes"]
            base = BESIDE.get(structure)
            against = f"{total[structure] / total[base]:.1%} of {base}" if base else ""
            print(f"| {src.name} {res} | {structure} | {s['interior_nodes']:,} | {s['interior_buffer_bytes'] / MIB:.1f} | "
                  f"{s['leaf_buffer_bytes'] / MIB:.1f} | {total[structure] / MIB:.1f} | {against} | "
                  f"{s['leaf_depth_mean']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
