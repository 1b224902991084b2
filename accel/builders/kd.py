"""KD-tree builder: binned SAH with 32 bins (the reference study's choice, after Wald & Havran 2006).

A node is an axis-aligned cell (the root cell is the whole grid).  A node with
more than :data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels is split by the plane
that minimises ``V_below * N_below + V_above * N_above`` (cell volume times
voxel count) among the boundaries of 32 equal bins over the node's cell on
each axis (fewer bins where the cell is shorter than 32, so every integer
plane is a candidate) and the voxels' bounds on each axis, ``lo`` and
``hi + 1`` (:func:`~accel.builders.split_rules.sah_split`).  A bound plane cuts off the
empty space between the voxels and the cell; the side without voxels becomes
an empty leaf (see :mod:`accel.builders.layouts`).  Ties go to the lower axis, then
the lower plane.

The builder before this one binned over the voxels' extent only, so it never
cut off empty space and had no empty leaves: on builtin:room at 128 a primary
ray tested 110 voxels in 20 leaves with it, and 12 voxels in 8 leaves (empty
ones included) with this one.
"""

import numpy as np

from accel.builders.binary import build_binary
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
    root_cell : (6,) int64
        The grid, ``0, 0, 0, dims``.
    """
    root_cell = np.r_[0, 0, 0, dims].astype(np.int64)
    b = build_binary(positions, root_cell, SAH)
    return b.nodes, b.words, b.root, b.records, root_cell
