"""The sparse voxel DAG of octree tree files beside the octree: nodes, leaf words, bytes and the merge's time.

    python scripts/svdag_sizes.py TREE.parquet ...

Each TREE an octree file of ``voxtrace build --structure octree`` (a study keeps them in ``OUT/cache/trees``).
Prints a Markdown row per file: the octree's nodes, the DAG's nodes (and their share), the leaf buffers in MiB,
the trees' bytes, and the merge's seconds against ``np.sort`` of as many shuffled keys as the tree has voxels,
timed just before it in the same process.
"""

import sys
import time

import numpy as np

from accel.builders.octree import build_octree
from accel.builders.svdag import build_svdag
from accel.files.tree_files import load_tree

MIB = 2**20


def main(paths):
    # numba's compilation, on a small octree, before anything is timed.
    build_svdag(*build_octree(np.unique(np.random.default_rng(0).integers(0, 64, (500, 3)), axis=0)
                              .astype(np.uint16), (64, 64, 64))[:3])
    print("| tree | octree nodes | DAG nodes | octree leaves MiB | DAG leaves MiB | octree MiB | DAG MiB | merge | "
          "merge / sort |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in paths:
        tree = load_tree(path)
        if tree.structure != "octree":
            sys.exit(f"{path}: a {tree.structure} tree; give octree files")
        keys = np.random.default_rng(0).permutation(np.arange(int(tree.stats["voxels"]), dtype=np.uint64))
        t0 = time.process_time()
        np.sort(keys)
        sort_s = time.process_time() - t0
        t0 = time.process_time()
        dag = build_svdag(tree.nodes, tree.leaves, tree.root)
        merge_s = time.process_time() - t0
        s = dag.statistics(tree.nodes, tree.leaves)
        name = path.rsplit("/", 1)[-1].rsplit(".", 1)[0]
        print(f"| {name} | {s['octree_nodes']:,} | {s['nodes']:,} ({s['nodes'] / s['octree_nodes']:.0%}) | "
              f"{s['octree_leaf_words'] * 2 / MIB:.1f} | {s['leaf_words'] * 2 / MIB:.1f} | "
              f"{s['octree_bytes'] / MIB:.1f} | {s['bytes'] / MIB:.1f} ({s['bytes'] / s['octree_bytes']:.1%}) | "
              f"{merge_s:.2f} s | {merge_s / sort_s:.1f}x |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
