"""KD-tree builder: binned SAH with 32 bins (the reference study's choice).

A node is an axis-aligned cell (the root cell is the whole grid).  A node with
more than :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels is split by the plane
that minimises ``V_below * N_below + V_above * N_above`` (cell volume times
voxel count) among the boundaries of 32 equal bins over the voxels' extent on
each axis (fewer bins where the extent is shorter than 32 voxels, so every
integer plane is a candidate).  Planes lie strictly inside the voxels' bounds,
so neither side is empty.  Ties go to the lower axis, then the lower plane.
"""

import numpy as np

from accel.builders.binary import build_binary
from accel.builders.layouts import KD_NODE
from accel.builders.split_rules import SAH


def build_kd(positions, dims):
    """Build a binned-SAH KD tree over voxels.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1.
    dims : (3,) int
        Grid size; the root cell is ``[0, dims]``.

    Returns
    -------
    nodes : (I,) array of :data:`~accel.builders.layouts.KD_NODE` dtype
    leaves : (W,) uint16 leaf buffer
    root : int
        Child reference of the root.
    records : NodeRecords
        Depths, and areas of the nodes' cells.
    """
    b = build_binary(positions, np.r_[0, 0, 0, dims], SAH)
    return KD_NODE.pack(child=b.child, split=b.split, axis=b.axis), b.words, b.root, b.records
