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
empty leaf costs nothing).
"""

import numpy as np

from accel.builders.layouts import MAX_LEAF_VOXELS


def tree_statistics(structure, layout, nodes, leaves, records, build_seconds):
    """Summarise a tree.

    Parameters
    ----------
    structure : str
    layout : accel.builders.layouts.NodeLayout
    nodes : (I,) structured array
    leaves : (W,) uint16
    records : accel.builders.common.NodeRecords
    build_seconds : float

    Returns
    -------
    dict
        JSON-serialisable statistics (see the module docstring).
    """
    depth = records.leaf_depth.astype(np.float64)
    occupied = depth[records.leaf_count > 0]
    hist = np.bincount(records.leaf_count, minlength=MAX_LEAF_VOXELS + 1)
    sah = (records.interior_area.sum() + (records.leaf_area * records.leaf_count).sum()) / records.root_area
    max_depth = int(max(depth.max(initial=0), records.interior_depth.max(initial=0)))
    return {
        "structure": structure,
        "voxels": int(records.leaf_count.sum()),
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
        "build_seconds": float(build_seconds),
    }


def format_statistics(stats):
    """Human-readable lines for :func:`tree_statistics` output."""
    mib = 1 << 20
    hist = "  ".join(f"{k}:{v}" for k, v in stats["voxels_per_leaf"].items())
    return "\n".join([
        f"structure           {stats['structure']}",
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
        f"build               {stats['build_seconds']:.3f} s",
    ])
