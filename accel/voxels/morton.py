"""Morton (Z-order) codes of 16-bit voxel positions.

A code interleaves the bits of ``x``, ``y`` and ``z`` with ``x`` in the lowest
bit: bit ``3*i`` is bit ``i`` of ``x``, bit ``3*i+1`` of ``y``, bit ``3*i+2`` of
``z``.  Codes of 16-bit positions fit in 48 bits.  The low 3 bits of a code
select the child of a 2x2x2 cell, so a Morton-sorted voxel list keeps every
octree cell (and every aligned 4x4x4 brick) contiguous.
"""

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _spread16(v):
    v = np.uint64(v) & np.uint64(0xFFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x0C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x249249249249)
    return v


@nb.njit(cache=True, inline="always")
def _compact16(v):
    v = v & np.uint64(0x249249249249)
    v = (v | (v >> np.uint64(2))) & np.uint64(0x0C30C30C30C3)
    v = (v | (v >> np.uint64(4))) & np.uint64(0x00F00F00F00F)
    v = (v | (v >> np.uint64(8))) & np.uint64(0x0000FF0000FF)
    v = (v | (v >> np.uint64(16))) & np.uint64(0xFFFF)
    return v


@nb.njit(cache=True, inline="always")
def morton_code(x, y, z):
    """Morton code of one position (usable from other numba functions)."""
    return _spread16(x) | (_spread16(y) << np.uint64(1)) | (_spread16(z) << np.uint64(2))


@nb.njit(cache=True, parallel=True)
def _encode(xyz, out):
    for i in nb.prange(xyz.shape[0]):
        out[i] = morton_code(xyz[i, 0], xyz[i, 1], xyz[i, 2])


@nb.njit(cache=True, parallel=True)
def _decode(codes, out):
    for i in nb.prange(codes.shape[0]):
        c = codes[i]
        out[i, 0] = _compact16(c)
        out[i, 1] = _compact16(c >> np.uint64(1))
        out[i, 2] = _compact16(c >> np.uint64(2))


def morton_encode(xyz):
    """Morton codes of voxel positions.

    Parameters
    ----------
    xyz : (N, 3) array of uint16
        Voxel positions (x, y, z).

    Returns
    -------
    (N,) array of uint64
    """
    xyz = np.ascontiguousarray(xyz, dtype=np.uint16)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {xyz.shape}")
    out = np.empty(xyz.shape[0], dtype=np.uint64)
    _encode(xyz, out)
    return out


def morton_decode(codes):
    """Voxel positions of Morton codes; the inverse of :func:`morton_encode`.

    Parameters
    ----------
    codes : (N,) array of uint64

    Returns
    -------
    (N, 3) array of uint16
    """
    codes = np.ascontiguousarray(codes, dtype=np.uint64)
    out = np.empty((codes.shape[0], 3), dtype=np.uint16)
    _decode(codes, out)
    return out


@nb.njit(cache=True)
def _increasing(flat):
    # No early exit, so that the loop vectorises.
    bad = 0
    for i in range(1, flat.shape[0] // 3):
        a = morton_code(flat[3 * i - 3], flat[3 * i - 2], flat[3 * i - 1])
        c = morton_code(flat[3 * i], flat[3 * i + 1], flat[3 * i + 2])
        bad += c <= a
    return bad == 0


def morton_increasing(xyz):
    """Whether voxel positions are in strictly increasing Morton order (so sorted, and each once).

    Parameters
    ----------
    xyz : (N, 3) array of uint16

    Returns
    -------
    bool
    """
    xyz = np.ascontiguousarray(xyz, dtype=np.uint16)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {xyz.shape}")
    return bool(_increasing(xyz.reshape(-1)))
