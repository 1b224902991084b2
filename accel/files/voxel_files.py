"""Voxel files: Parquet with uint16 columns ``x``, ``y``, ``z``.

Rows are unique voxels sorted by Morton code.  Schema metadata (JSON values):

``voxtrace.format``          ``"voxels"``
``voxtrace.format_version``  ``2`` (1 had no digest)
``voxtrace.resolution``      voxels on the longest axis
``voxtrace.dims``            ``[nx, ny, nz]``
``voxtrace.grid_to_world``   4x4 row-major affine matrix (grid corner ``(0,0,0)`` at integers)
``voxtrace.source``          mesh path or ``builtin:NAME``
``voxtrace.source_sha256``   sha256 of the source mesh
``voxtrace.triangles``       triangles voxelised
``voxtrace.degenerate_dropped``  degenerate triangles dropped
``voxtrace.digest``          BLAKE2b digest of the positions, resolution, dims and grid_to_world
                             (:func:`_digest`): a changed byte that leaves a valid voxel set is found on load
"""


import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from accel.files import checks
from accel.scenes.base import MAX_RESOLUTION
from accel.util.atomic import display
from accel.util.errors import InputError
from accel.voxels.morton import morton_encode, morton_increasing
from accel.files.parquet import read_table, write_table
from accel.voxels.voxelize import VoxelGrid

FORMAT = "voxels"
VERSION = 2


def _digest(resolution, dims, grid_to_world, positions):
    """Digest (:func:`accel.files.checks.digest`) of a grid's resolution, dims, transform and positions (in file
    order)."""
    fields = [int(resolution), [int(v) for v in dims], np.asarray(grid_to_world, dtype=np.float64).tolist()]
    return checks.digest(fields, np.asarray(positions, dtype=np.uint16))


def save_voxels(grid, path):
    """Write a :class:`VoxelGrid` to ``path`` atomically."""
    table = pa.table({axis: grid.positions[:, k] for k, axis in enumerate("xyz")})
    meta = {
        "resolution": int(grid.resolution),
        "dims": [int(d) for d in grid.dims],
        "grid_to_world": np.asarray(grid.grid_to_world).tolist(),
    }
    meta.update(grid.metadata)
    meta["digest"] = _digest(grid.resolution, grid.dims, grid.grid_to_world, grid.positions)
    write_table(table, path, FORMAT, VERSION, meta)


def load_voxels(path):
    """Read a voxel file written by :func:`save_voxels`.

    Returns
    -------
    VoxelGrid

    Raises
    ------
    InputError
        If the file is not a version-2 voxel file, its columns are not uint16, or its positions or
        fields differ from those its digest was made of.
    """
    table, meta = read_table(path, FORMAT, VERSION)
    for axis in "xyz":
        if axis not in table.column_names or table.schema.field(axis).type != pa.uint16():
            raise InputError(f"{display(path)}: column {axis!r} must exist and be uint16")
    resolution = checks.integer(path, meta, "resolution", 1, MAX_RESOLUTION)
    dims = checks.int_vector(path, meta, "dims", 1, checks.MAX_DIM)
    grid_to_world = checks.transform(path, meta)
    if int(dims.max()) > resolution:
        raise InputError(f"{display(path)}: metadata voxtrace.dims {dims.tolist()} exceeds "
                         f"voxtrace.resolution {resolution}")
    checks.optional(path, meta, "source", str, "text")
    checks.optional(path, meta, "source_sha256", str, "text")
    for key in ("triangles", "degenerate_dropped"):
        if key in meta:
            checks.integer(path, meta, key, 0, 2**63 - 1)
    if any(table.column(a).null_count for a in "xyz"):
        raise InputError(f"{display(path)}: voxel positions hold nulls")
    if table.num_rows:
        reach = [pc.max(table.column(a)).as_py() for a in "xyz"]
        if np.any(np.array(reach) >= dims):
            raise InputError(f"{display(path)}: voxel positions reach {reach}, outside the "
                             f"grid {dims.tolist()} of its metadata")
    # Column by column into one array, so that the file's voxels are held about twice at most.
    positions = np.empty((table.num_rows, 3), dtype=np.uint16)
    for k, axis in enumerate("xyz"):
        positions[:, k] = table.column(axis).to_numpy()
    del table
    # Arrow's allocator (mimalloc) keeps the freed columns for its own next use, out of numpy's reach: as much
    # again as the voxels until the process ends (1.2 GiB beside Sponza's 0.9 GiB of voxels at 4096).
    pa.default_memory_pool().release_unused()
    # Files keep the voxels in Morton order: then they are unique without a sort.
    if len(positions) > 1 and not morton_increasing(positions):
        codes = np.sort(morton_encode(positions))
        if not np.all(codes[1:] > codes[:-1]):
            raise InputError(f"{display(path)}: voxel positions repeat; each voxel must appear once")
    # Last: the checks above name what is wrong where they find it.
    if checks.require(path, meta, "digest") != _digest(resolution, dims, grid_to_world, positions):
        raise InputError(f"{display(path)}: its voxels or fields differ from those it was written with (metadata "
                         "voxtrace.digest): the file is damaged; voxelise the scene again")
    extra = {k: v for k, v in meta.items()
             if k not in ("format", "format_version", "resolution", "dims", "grid_to_world", "digest")}
    return VoxelGrid(
        positions=positions,
        dims=dims,
        grid_to_world=grid_to_world,
        resolution=resolution,
        metadata=extra,
    )
