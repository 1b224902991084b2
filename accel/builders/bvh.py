"""BVH builder: top-down, middle split of the longest axis (the reference study's choice).

A node holding more than :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels is
split at the middle of the longest axis of its voxels' bounds: voxels whose
coordinate is below ``(lo + hi + 1) // 2`` go to child 0.  Both sides are
non-empty because the bounds are tight.  The reference study found this
balanced split as fast to trace as SAH for voxels.
"""

import numpy as np

from accel.builders.binary import build_binary
from accel.builders.split_rules import MIDDLE


def build_bvh(positions, dims):
    """Build a middle-split BVH over voxels.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1.
    dims : (3,) int
        Grid size.

    Returns
    -------
    nodes : (I,) array of :data:`~accel.builders.layouts.BVH_NODE` dtype
    leaves : (W,) uint16 leaf buffer
    root : int
        Child reference of the root.
    records : NodeRecords
        Depths, and sums of the nodes' box areas.
    root_cell : (6,) int64
        The voxels' bounds, ``lo x, y, z`` and ``hi x, y, z`` exclusive (the
        root's box, stored in no node).
    """
    b = build_binary(positions, np.r_[0, 0, 0, dims], MIDDLE)
    root_cell = np.r_[b.tight[:3], b.tight[3:] + 1].astype(np.int64)
    return b.nodes, b.words, b.root, b.records, root_cell
