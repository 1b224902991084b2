"""Voxel files: Parquet with uint16 columns ``x``, ``y``, ``z``.

Rows are unique voxels sorted by Morton code.  Schema metadata (JSON values):

``voxtrace.format``          ``"voxels"``
``voxtrace.format_version``  ``1``
``voxtrace.resolution``      voxels on the longest axis
``voxtrace.dims``            ``[nx, ny, nz]``
``voxtrace.grid_to_world``   4x4 row-major affine matrix (grid corner ``(0,0,0)`` at integers)
``voxtrace.source``          mesh path or ``builtin:NAME``
``voxtrace.source_sha256``   sha256 of the source mesh
``voxtrace.triangles``       triangles voxelised
``voxtrace.degenerate_dropped``  degenerate triangles dropped
"""

import numpy as np
import pyarrow as pa

from accel.util.errors import InputError
from accel.files.parquet import read_table, write_table
from accel.voxels.voxelize import VoxelGrid

FORMAT = "voxels"
VERSION = 1


def save_voxels(grid, path):
    """Write a :class:`VoxelGrid` to ``path`` atomically."""
    table = pa.table({axis: grid.positions[:, k] for k, axis in enumerate("xyz")})
    meta = {
        "resolution": int(grid.resolution),
        "dims": [int(d) for d in grid.dims],
        "grid_to_world": np.asarray(grid.grid_to_world).tolist(),
    }
    meta.update(grid.metadata)
    write_table(table, path, FORMAT, VERSION, meta)


def load_voxels(path):
    """Read a voxel file written by :func:`save_voxels`.

    Returns
    -------
    VoxelGrid

    Raises
    ------
    InputError
        If the file is not a version-1 voxel file or its columns are not uint16.
    """
    table, meta = read_table(path, FORMAT, VERSION)
    for axis in "xyz":
        if axis not in table.column_names or table.schema.field(axis).type != pa.uint16():
            raise InputError(f"{path}: column {axis!r} must exist and be uint16")
    for key in ("resolution", "dims", "grid_to_world"):
        if key not in meta:
            raise InputError(f"{path}: metadata key voxtrace.{key} is missing")
    positions = np.stack([table.column(a).to_numpy() for a in "xyz"], axis=1).astype(np.uint16)
    dims = np.asarray(meta["dims"], dtype=np.int64)
    if len(positions) and np.any(positions.max(axis=0) >= dims):
        raise InputError(f"{path}: voxel positions reach {positions.max(axis=0).tolist()}, outside the grid "
                         f"{dims.tolist()} of its metadata")
    extra = {k: v for k, v in meta.items()
             if k not in ("format", "format_version", "resolution", "dims", "grid_to_world")}
    return VoxelGrid(
        positions=np.ascontiguousarray(positions),
        dims=dims,
        grid_to_world=np.asarray(meta["grid_to_world"], dtype=np.float64),
        resolution=int(meta["resolution"]),
        metadata=extra,
    )
