"""KD-tree builders: binned SAH with 32 bins (the reference study's choice, after Wald & Havran 2006).

A node is an axis-aligned cell.  A node with more than
:data:`~accel.builders.layouts.MAX_LEAF_VOXELS` voxels is split by the plane
of least cost among the boundaries of 32 equal bins over the node's cell on
each axis (fewer bins where the cell is shorter than 32, so every integer
plane is a candidate) and the voxels' bounds on each axis, ``lo`` and
``hi + 1`` (:func:`~accel.builders.split_rules.sah_split`).  A bound plane cuts off the
empty space between the voxels and the cell; the side without voxels becomes
an empty leaf (see :mod:`accel.builders.layouts`).  Ties go to the lower axis, then
the lower plane.  The builders (:data:`KD_BUILDERS`) differ in the cost and
the root cell:

- ``sah`` (default): surface area x voxels with the empty-space bonus, and a
  node of up to eight voxels split too where that is cheaper than testing
  them (:mod:`accel.builders.split_rules`), over the grid's cube.  These are
  the trees the reference study reports: on the Conference room at 512 and
  1024 its mean leaf depth is 1.35 and 1.34 times the BVH's (the study: KD
  38-92 % deeper than BVH), and its first levels cut off the cube's space
  beyond the grid (``empty_cut_levels``).
- ``volume``: the study's words for its cost, sub-volume x voxel count, over
  the cube.  An empty cut wins with it only where it removes more than half
  of the cell: KD/BVH depth 1.11 at 512.
- ``volume-box``: that cost over the grid's box, the builder of voxtrace
  before ``sah`` (the same bytes): KD/BVH depth 1.04 at 512.
"""

import numpy as np

from accel.builders.binary import build_binary
from accel.builders.split_rules import SURFACE, VOLUME

KD_BUILDERS = {"sah": (SURFACE, "cube"), "volume": (VOLUME, "cube"), "volume-box": (VOLUME, "grid")}
"""KD builder name: its split rule and its root cell (the grid's cube or the grid's box)."""

DEFAULT_KD_BUILDER = "sah"


def build_kd(positions, dims, builder=DEFAULT_KD_BUILDER):
    """Build a binned-SAH KD tree over voxels.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions, N >= 1.
    dims : (3,) int
        Grid size.
    builder : str
        A name of :data:`KD_BUILDERS`.

    Returns
    -------
    nodes : (I,) array of :data:`~accel.builders.layouts.KD_NODE` dtype
    leaves : (W,) uint16 leaf buffer
    root : int
        Child reference of the root.
    records : NodeRecords
        Depths, and sums of the nodes' cell areas.
    root_cell : (6,) int64
        The grid's cube, ``0, 0, 0, s, s, s`` with ``s`` its longest side, or the grid, ``0, 0, 0, dims``.
    """
    rule, root = KD_BUILDERS[builder]
    dims = np.asarray(dims, dtype=np.int64)
    root_cell = np.r_[0, 0, 0, np.full(3, dims.max()) if root == "cube" else dims].astype(np.int64)
    b = build_binary(positions, root_cell, rule)
    return b.nodes, b.words, b.root, b.records, root_cell
