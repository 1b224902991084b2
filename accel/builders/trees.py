"""Acceleration structures over a voxel grid: the :class:`Tree` and :func:`build_tree`."""

import time
from dataclasses import dataclass

import numpy as np

from accel.builders.bvh import build_bvh
from accel.util.errors import InputError
from accel.builders.kd import build_kd
from accel.builders.layouts import LAYOUTS, MAX_LEAF_VOXELS, check_references
from accel.builders.octree import build_octree
from accel.builders.statistics import tree_statistics

STRUCTURES = ("bvh", "kd", "octree")


@dataclass(frozen=True)
class Tree:
    """A linearised acceleration structure.

    Attributes
    ----------
    structure : {"bvh", "kd", "octree"}
    nodes : (I,) structured array
        Interior buffer, of dtype ``LAYOUTS[structure].dtype``.
    leaves : (W,) uint16
        Leaf buffer (see :mod:`accel.builders.layouts`).
    root : int
        Child reference of the root (a leaf when the grid holds at most 8 voxels).
    root_cell : (6,) int64
        Corners ``lo x, y, z, hi x, y, z`` of the root's region in grid units:
        the voxels' bounds (BVH; the root's box is stored in no node), the
        grid (KD tree), or the power-of-two cube (octree).
    dims : (3,) int64
        Grid size.
    grid_to_world : (4, 4) float64
    stats : dict
        See :func:`accel.builders.statistics.tree_statistics`.
    """

    structure: str
    nodes: np.ndarray
    leaves: np.ndarray
    root: int
    root_cell: np.ndarray
    dims: np.ndarray
    grid_to_world: np.ndarray
    stats: dict

    @property
    def layout(self):
        return LAYOUTS[self.structure]


def check_structure(structure):
    """Validate a structure name, raising :class:`InputError` if unknown."""
    if structure not in STRUCTURES:
        raise InputError(f"unknown structure {structure!r}; choose one of {', '.join(STRUCTURES)}")
    return structure


def build_tree(grid, structure):
    """Build an acceleration structure over a voxel grid.

    Parameters
    ----------
    grid : accel.voxels.voxelize.VoxelGrid
        At least one voxel.
    structure : {"bvh", "kd", "octree"}

    Returns
    -------
    Tree
    """
    check_structure(structure)
    positions = grid.positions
    if positions.shape[0] == 0:
        raise InputError("the voxel grid is empty: there is nothing to build a tree over")
    dims = np.asarray(grid.dims, dtype=np.int64)
    builder = {"bvh": build_bvh, "kd": build_kd, "octree": build_octree}[structure]
    # Three words per voxel and a header per leaf of at most MAX_LEAF_VOXELS: refused before
    # the build where even that overflows a reference, and checked exactly after it.
    n = positions.shape[0]
    check_references(structure, 0, 3 * n + -(-n // MAX_LEAF_VOXELS))
    t0 = time.perf_counter()
    nodes, leaves, root, records, root_cell = builder(positions, dims)
    seconds = time.perf_counter() - t0
    check_references(structure, nodes.shape[0], leaves.shape[0])
    stats = tree_statistics(structure, LAYOUTS[structure], nodes, leaves, records, seconds)
    return Tree(structure, nodes, leaves, root, root_cell, dims,
                np.asarray(grid.grid_to_world, dtype=np.float64), stats)
