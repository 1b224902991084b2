"""What ``voxtrace render`` writes: an image, the rays as Parquet, and a JSON of timings and options.

Rays file (``voxtrace.format = "rays"``, version 1), one row per traced ray:
``pixel`` uint32 (``y * width + x``), ``sample`` uint16, ``origin_x/y/z`` and
``direction_x/y/z`` float32 (grid units, exactly as traced), ``t_max``
float32, ``hit_x/y/z`` int32 (-1 on a miss) and ``t`` float32 (inf on a miss).
Rays are regenerated on the host (:mod:`traversal.rays`, the whole frame at
once: 24 bytes a ray) and written in row groups of a million.
"""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from accel.util.atomic import atomic_path

from .rays import camera_rays, secondary_rays

RAYS_FORMAT = "rays"
RAYS_VERSION = 1
_BATCH = 1 << 20

_FACE_SHADE = np.array([0.75, 0.55, 1.0, 0.35, 0.85, 0.65], dtype=np.float32)
"""Grey level of each entered face (+x, -x, +y, -y, +z, -z): a fixed, direction-free shading."""


def image(result):
    """The picture of a pass: (H, W) uint8.

    Primary rays shade each hit by the face it entered; shadow, soft-shadow
    and ambient-occlusion images multiply that by the fraction of the pixel's
    secondary rays that reached the light or escaped (of those it traced, where a pass traced a subset of the
    samples).  Misses are black.
    """
    face = result.primary_voxel[:, 3]
    shade = np.where(face >= 0, _FACE_SHADE[np.clip(face, 0, 5)], 0.0)
    if result.voxel is not None:
        spp = result.options.spp
        traced = (result.voxel[:, 3] != 0).reshape(-1, spp)
        free = ((result.voxel[:, 0] < 0).reshape(-1, spp) & traced).sum(axis=1) / np.maximum(traced.sum(axis=1), 1)
        shade = shade * (0.15 + 0.85 * free)
    return (255 * shade).astype(np.uint8).reshape(result.height, result.width)


def check_finite(result, where):
    """Refuse a pass whose kernel output holds NaN (never a status-0 result with non-finite values)."""
    from accel.util.errors import InputError

    for name in ("primary_t", "t"):
        values = getattr(result, name, None)
        if values is not None and np.isnan(values).any():
            raise InputError(f"{where}: the trace gave NaN hit distances ({name}); the scene's camera, lights or "
                             "transform are not usable")


def save_image(result, path):
    """Write :func:`image` as PNG, atomically."""
    from skimage.io import imsave

    with atomic_path(path) as tmp:
        imsave(tmp, image(result), check_contrast=False)


RAY_SCHEMA = pa.schema([("pixel", pa.uint32()), ("sample", pa.uint16())]
                       + [(f"{v}_{a}", pa.float32()) for v in ("origin", "direction") for a in "xyz"]
                       + [("t_max", pa.float32())] + [(f"hit_{a}", pa.int32()) for a in "xyz"]
                       + [("t", pa.float32())])
"""The columns of ``rays.parquet`` (:func:`save_rays`)."""

RAY_ROW_BYTES = sum(f.type.bit_width // 8 for f in RAY_SCHEMA)
"""Bytes of a row of :data:`RAY_SCHEMA` before compression: a ceiling of what a ray costs on disk."""


def _ray_table(pixel, sample, origins, dirs, tmax, voxel, t):
    columns = [pixel, sample, origins[:, 0], origins[:, 1], origins[:, 2], dirs[:, 0], dirs[:, 1], dirs[:, 2], tmax,
               voxel[:, 0], voxel[:, 1], voxel[:, 2], t]
    return pa.Table.from_arrays([pa.array(c, f.type) for c, f in zip(columns, RAY_SCHEMA)], schema=RAY_SCHEMA)


def save_rays(result, view, path, seed=0):
    """Write every ray of the measured pass with its hit, atomically."""
    meta = {"voxtrace.format": RAYS_FORMAT, "voxtrace.format_version": RAYS_VERSION,
            "voxtrace.rays": result.rays, "voxtrace.width": result.width, "voxtrace.height": result.height,
            "voxtrace.spp": result.options.spp, "voxtrace.seed": seed}
    meta = {k: json.dumps(v) for k, v in meta.items()}
    if result.voxel is None:
        pixels = view.width * view.height
        dirs = camera_rays(view)
        origins = np.broadcast_to(view.eye, dirs.shape)
        tmax = np.full(pixels, np.inf, dtype=np.float32)
        voxel, t, spp = result.primary_voxel, result.primary_t, 1
        traced = np.arange(pixels)
    else:
        spp = result.options.spp
        origins, dirs, tmax = secondary_rays(view, result.rays, spp, result.primary_voxel, result.primary_t, seed,
                                             result.options.soft_light)
        voxel, t = result.voxel, result.t
        traced = np.nonzero(voxel[:, 3])[0]
    with atomic_path(path) as tmp:
        writer = None
        for start in range(0, max(len(traced), 1), _BATCH):
            idx = traced[start:start + _BATCH]
            table = _ray_table(idx // spp, idx % spp, np.ascontiguousarray(origins[idx]), dirs[idx], tmax[idx],
                               voxel[idx], t[idx])
            if writer is None:
                writer = pq.ParquetWriter(tmp, table.schema.with_metadata(meta), compression="zstd")
            writer.write_table(table.replace_schema_metadata(meta))
        writer.close()


def save_json(obj, path):
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2) + "\n")
