"""Statistics of a built tree, from the node records its builder returned.

``leaf_depth_mean`` and ``leaf_depth_variance`` are over leaves (each leaf
counts once, root depth 0), the depth metric of the reference study.  The KD
tree's empty leaves count: they are leaves of the tree, each a node a ray
visits, even though they share one count-0 leaf in the buffer
(:mod:`accel.builders.layouts`).  ``empty_leaves`` says how many there are, and
``occupied_leaf_depth_mean`` and ``occupied_leaf_depth_variance`` are over
the leaves that hold voxels (the same as the plain figures for the BVH and
the octree, which have no empty leaves), the depth at which voxels are found.
``voxels_per_leaf`` counts leaves by voxel count, 0 to 8.  ``sah_cost`` is
the surface-area cost with unit traversal and voxel-test costs, ``(sum of
interior areas + sum of leaf area * leaf voxels) / root area``, using the
node boxes for the BVH and the node cells for the KD tree and the octree (an
empty leaf costs nothing).  ``builder`` names the builder
(:meth:`accel.builders.trees.BuildOptions.builder`).  ``empty_cuts`` counts
the KD tree's interior nodes one of whose children is an empty leaf (they cut
off empty space only), and ``empty_cut_levels`` the levels from the root
down in which every node does (the reference study: "the first six levels of
the KD tree ... are the global bounds of the scene"); both are 0 for the BVH
and the octree, whose empty space is in no node.
"""

import numba as nb
import numpy as np

from accel.builders.layouts import LEAF_FLAG, MAX_LEAF_VOXELS


@nb.njit(cache=True)
def _empty_cuts_by_depth(child, leaves, depth, levels):
    """Interior nodes, and those with an empty leaf child, at each depth: two (levels,) int64 arrays.

    ``child`` (I, 2) are the nodes' child references, ``depth`` (I,) their depths.
    """
    nodes = np.zeros(levels, dtype=np.int64)
    cuts = np.zeros(levels, dtype=np.int64)
    flag = np.uint32(LEAF_FLAG)
    for i in range(child.shape[0]):
        d = depth[i]
        nodes[d] += 1
        for k in range(2):
            ref = child[i, k]
            if ref & flag and leaves[ref & ~flag] == 0:
                cuts[d] += 1
                break
    return nodes, cuts


def _empty_cuts(structure, nodes, leaves, records):
    """``(empty_cuts, empty_cut_levels)`` of the module docstring."""
    if structure != "kd" or not len(nodes):
        return 0, 0
    depth = records.interior_depth
    per_level, cuts = _empty_cuts_by_depth(nodes["child"], leaves, depth, int(depth.max()) + 1)
    # Levels whose every node cuts empty space, from the root down: those before the first depth with one
    # that does not.
    full = per_level == cuts
    return int(cuts.sum()), int(full.size if full.all() else np.argmin(full))


def tree_statistics(structure, layout, nodes, leaves, records, build_seconds, builder):
    """Summarise a tree.

    Parameters
    ----------
    structure : str
    layout : accel.builders.layouts.NodeLayout
    nodes : (I,) structured array
    leaves : (W,) uint16
    records : accel.builders.common.NodeRecords
    build_seconds : float
    builder : str

    Returns
    -------
    dict
        JSON-serialisable statistics (see the module docstring).
    """
    # numpy sums and averages integers in float64, as it did their float64 copies: the depths stay in their
    # records' small type (the variance still makes one float64 temporary).
    depth = records.leaf_depth
    occupied = depth[records.leaf_count > 0]
    hist = np.bincount(records.leaf_count, minlength=MAX_LEAF_VOXELS + 1)
    sah = (records.interior_area_sum + records.leaf_cost_sum) / records.root_area
    max_depth = int(max(depth.max(initial=0), records.interior_depth.max(initial=0)))
    empty_cuts, empty_cut_levels = _empty_cuts(structure, nodes, leaves, records)
    return {
        "structure": structure,
        "builder": builder,
        "voxels": int(records.leaf_count.sum(dtype=np.int64)),
        "interior_nodes": int(nodes.shape[0]),
        "leaves": int(records.leaf_count.shape[0]),
        "empty_leaves": int(hist[0]),
        "node_bytes": layout.size,
        "node_payload_bytes": layout.payload,
        "interior_buffer_bytes": int(nodes.nbytes),
        "leaf_buffer_bytes": int(leaves.nbytes),
        "leaf_depth_mean": float(depth.mean()),
        "leaf_depth_variance": float(depth.var()),
        "occupied_leaf_depth_mean": float(occupied.mean()),
        "occupied_leaf_depth_variance": float(occupied.var()),
        "max_depth": max_depth,
        "voxels_per_leaf": {str(k): int(v) for k, v in enumerate(hist)},
        "sah_cost": float(sah),
        "empty_cuts": empty_cuts,
        "empty_cut_levels": empty_cut_levels,
        "build_seconds": float(build_seconds),
    }


def format_statistics(stats):
    """Human-readable lines for :func:`tree_statistics` output."""
    mib = 1 << 20
    hist = "  ".join(f"{k}:{v}" for k, v in stats["voxels_per_leaf"].items())
    return "\n".join([
        f"structure           {stats['structure']} ({stats.get('builder', 'builder not recorded')})",
        f"voxels              {stats['voxels']}",
        f"interior nodes      {stats['interior_nodes']}  ({stats['node_bytes']} B each, "
        f"{stats['node_payload_bytes']} B of fields)",
        f"leaves              {stats['leaves']}  ({stats['empty_leaves']} empty)",
        f"interior buffer     {stats['interior_buffer_bytes'] / mib:.2f} MiB",
        f"leaf buffer         {stats['leaf_buffer_bytes'] / mib:.2f} MiB",
        f"leaf depth          mean {stats['leaf_depth_mean']:.3f}  variance {stats['leaf_depth_variance']:.3f}",
        f"  occupied leaves   mean {stats['occupied_leaf_depth_mean']:.3f}  "
        f"variance {stats['occupied_leaf_depth_variance']:.3f}",
        f"max depth           {stats['max_depth']}",
        f"voxels per leaf     {hist}",
        f"SAH cost            {stats['sah_cost']:.3f}",
        *([f"empty cuts          {stats['empty_cuts']}  (the first {stats['empty_cut_levels']} levels)"]
          if stats.get("empty_cuts") else []),
        f"build               {stats['build_seconds']:.3f} s",
    ])
