"""Acceleration structures over a voxel grid: the :class:`Tree` and :func:`build_tree`."""

import time
from dataclasses import dataclass

import numpy as np

from accel.builders.bvh import build_bvh
from accel.util.errors import InputError
from accel.builders.kd import DEFAULT_KD_BUILDER, KD_BUILDERS, build_kd
from accel.builders.layouts import LAYOUTS, MAX_LEAF_VOXELS, check_references
from accel.builders.octree import build_octree
from accel.builders.statistics import tree_statistics
from accel.builders.svdag import build_svdag
from accel.builders.wide_bvh import WIDE_STRUCTURES, build_wide_bvh

STRUCTURES = ("bvh", "kd", "octree", "svdag", "bvh4", "bvh8")

TRAVERSALS = {"bvh": "bvh", "kd": "kd", "octree": "octree", "svdag": "octree", "bvh4": "bvh4", "bvh8": "bvh8"}
"""The traversal kernel that traces each structure: the sparse voxel DAG keeps the octree's nodes and leaves,
and a ray walks the same cells through it, so the octree's kernel traces it (its weights are the octree's)."""

TRAVERSAL_KERNELS = tuple(dict.fromkeys(TRAVERSALS.values()))
"""The structures whose traversal has a kernel of its own (a ``*_traverse.h`` header; BVH4 and BVH8 share
``wide_bvh_traverse.h``, built for each width): those weight tables weigh."""


@dataclass(frozen=True)
class Tree:
    """A linearised acceleration structure.

    Attributes
    ----------
    structure : {"bvh", "kd", "octree", "svdag", "bvh4", "bvh8"}
    nodes : (I,) structured array
        Interior buffer, of dtype ``LAYOUTS[structure].dtype``.
    leaves : (W,) uint16
        Leaf buffer (see :mod:`accel.builders.layouts`).
    root : int
        Child reference of the root (a leaf when the grid holds at most 8 voxels).
    root_cell : (6,) int64
        Corners ``lo x, y, z, hi x, y, z`` of the root's region in grid units:
        the voxels' bounds (the BVHs; the root's box is stored in no node), the
        grid (KD tree), or the power-of-two cube (octree, DAG).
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


@dataclass(frozen=True)
class BuildOptions:
    """How the trees are built: the settings a study, a command line or a caller gives :func:`build_tree`.

    Attributes
    ----------
    kd : str
        The KD builder, a name of :data:`accel.builders.kd.KD_BUILDERS`: ``sah`` (default; surface area x voxels
        with an empty-space bonus over the grid's cube, the trees the reference study reports), ``volume`` (the
        study's words for its cost, sub-volume x voxels, over the cube), ``volume-box`` (that cost over the grid's
        box: voxtrace's builder before ``sah``).
    """

    kd: str = DEFAULT_KD_BUILDER

    def __post_init__(self):
        if self.kd not in KD_BUILDERS:
            raise InputError(f"unknown KD builder {self.kd!r}; choose one of {', '.join(KD_BUILDERS)}")

    def builder(self, structure):
        """The name of the builder of ``structure`` (what a tree's statistics call it)."""
        return {"bvh": "middle", "kd": self.kd, "octree": "morton", "svdag": "morton-merged",
                "bvh4": "middle-collapsed", "bvh8": "middle-collapsed"}[structure]


def check_structure(structure):
    """Validate a structure name, raising :class:`InputError` if unknown."""
    if structure not in STRUCTURES:
        raise InputError(f"unknown structure {structure!r}; choose one of {', '.join(STRUCTURES)}")
    return structure


def build_tree(grid, structure, options=None):
    """Build an acceleration structure over a voxel grid.

    Parameters
    ----------
    grid : accel.voxels.voxelize.VoxelGrid
        At least one voxel.
    structure : {"bvh", "kd", "octree", "svdag", "bvh4", "bvh8"}
        ``svdag``: the octree's, with its identical subtrees merged (:func:`~accel.builders.svdag.build_svdag`).
        Its statistics are the octree's as a ray meets it (leaf depths, leaves, SAH cost) with the DAG's
        nodes and bytes, and ``octree_interior_nodes`` and ``octree_bytes`` beside them.  ``bvh4``, ``bvh8``:
        the BVH's, collapsed (:func:`~accel.builders.wide_bvh.build_wide_bvh`), with ``bvh_interior_nodes``
        and ``bvh_bytes`` of the binary BVH beside its own.
    options : BuildOptions, optional
        Default ``BuildOptions()``.

    Returns
    -------
    Tree
    """
    check_structure(structure)
    positions = grid.positions
    if positions.shape[0] == 0:
        raise InputError("the voxel grid is empty: there is nothing to build a tree over")
    dims = np.asarray(grid.dims, dtype=np.int64)
    options = options or BuildOptions()
    builder = {"bvh": build_bvh, "kd": lambda p, d: build_kd(p, d, options.kd), "octree": build_octree,
               "svdag": build_octree, "bvh4": build_bvh, "bvh8": build_bvh}[structure]
    # Three words per voxel and a header per leaf of at most MAX_LEAF_VOXELS: refused before
    # the build where even that overflows a reference, and checked exactly after it.
    n = positions.shape[0]
    check_references(structure, 0, 3 * n + -(-n // MAX_LEAF_VOXELS))
    t0 = time.perf_counter()
    nodes, leaves, root, records, root_cell = builder(positions, dims)
    made_from = {}
    if structure == "svdag":
        made_from = {"octree_interior_nodes": int(len(nodes)), "octree_bytes": int(nodes.nbytes + leaves.nbytes)}
        dag = build_svdag(nodes, leaves, root)
        nodes, leaves, root = dag.nodes, dag.leaves, dag.root
    elif structure in WIDE_STRUCTURES:
        made_from = {"bvh_interior_nodes": int(len(nodes)), "bvh_bytes": int(nodes.nbytes + leaves.nbytes)}
        wide = build_wide_bvh(nodes, leaves, root, root_cell, WIDE_STRUCTURES[structure])
        nodes, leaves, root, records = wide.nodes, wide.leaves, wide.root, wide.records
    seconds = time.perf_counter() - t0
    check_references(structure, nodes.shape[0], leaves.shape[0])
    stats = tree_statistics(structure, LAYOUTS[structure], nodes, leaves, records, seconds,
                            options.builder(structure))
    stats.update(made_from)
    return Tree(structure, nodes, leaves, root, root_cell, dims,
                np.asarray(grid.grid_to_world, dtype=np.float64), stats)
