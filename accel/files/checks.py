"""Checks of the metadata fields of voxtrace's Parquet files: each failure names the file and field."""

import hashlib
import json

import numpy as np

from accel.util.atomic import display
from accel.util.errors import InputError

MAX_DIM = 65536
"""Cells along an axis: positions are uint16."""


def _fail(path, key, expected, got):
    text = repr(got)
    if len(text) > 60:
        text = text[:57] + "..."
    raise InputError(f"{display(path)}: metadata voxtrace.{key} must be {expected}, got {text}")


def require(path, meta, key):
    if key not in meta:
        raise InputError(f"{display(path)}: metadata key voxtrace.{key} is missing")
    return meta[key]


def integer(path, meta, key, low, high):
    v = require(path, meta, key)
    if type(v) is not int or not low <= v <= high:
        _fail(path, key, f"an integer in {low}..{high}", v)
    return v


def int_vector(path, meta, key, low, high, n=3):
    v = require(path, meta, key)
    if (not isinstance(v, list) or len(v) != n
            or any(type(x) is not int or not low <= x <= high for x in v)):
        _fail(path, key, f"a list of {n} integers in {low}..{high}", v)
    return np.asarray(v, dtype=np.int64)


def transform(path, meta, key="grid_to_world"):
    """A 4x4 affine matrix of finite numbers whose 3x3 part is invertible."""
    v = require(path, meta, key)
    ok = (isinstance(v, list) and len(v) == 4
          and all(isinstance(r, list) and len(r) == 4
                  and all(type(x) in (int, float) for x in r) for r in v))
    if not ok:
        _fail(path, key, "a 4x4 matrix of numbers", v)
    m = np.asarray(v, dtype=np.float64)
    if not np.isfinite(m).all():
        _fail(path, key, "finite (it holds NaN or infinity)", v)
    if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        _fail(path, key, "affine (last row 0 0 0 1)", v)
    with np.errstate(all="ignore"):
        det = np.linalg.det(m[:3, :3])
        cond = np.linalg.cond(m[:3, :3])
    if not np.isfinite(det) or det == 0 or not np.isfinite(cond) or cond > 1e12:
        _fail(path, key, "invertible (its 3x3 part is singular)", v)
    return m


def optional(path, meta, key, kind, what):
    if key in meta and type(meta[key]) is not kind:
        _fail(path, key, what, meta[key])


def digest(fields, *buffers):
    """Hex BLAKE2b digest of JSON-able ``fields`` and the bytes of each array in ``buffers`` (with its size).

    A file stores it in its metadata, and its loader compares it with the digest of what it read: a changed
    byte that still gives valid values is found.
    """
    h = hashlib.blake2b(digest_size=16)
    h.update(json.dumps(fields).encode())
    for buf in buffers:
        raw = np.ascontiguousarray(buf).view(np.uint8).reshape(-1)
        h.update(np.int64(raw.size).tobytes())
        h.update(memoryview(raw))
    return h.hexdigest()
