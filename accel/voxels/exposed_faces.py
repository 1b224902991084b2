"""The exposed faces of a voxel set as triangles: the same surface for a triangle ray tracer."""

import numpy as np

from accel.voxels.morton import morton_encode

_FACES = np.array([
    # For each of +x, -x, +y, -y, +z, -z: the neighbour offset and the face's four corners.
    [[1, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 0, 1]],
    [[-1, 0, 0], [0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 1, 0]],
    [[0, 1, 0], [0, 1, 0], [0, 1, 1], [1, 1, 1], [1, 1, 0]],
    [[0, -1, 0], [0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]],
    [[0, 0, 1], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    [[0, 0, -1], [0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]],
])


def exposed_face_triangles(positions):
    """Two triangles per voxel face whose neighbour is empty, in grid units.

    Parameters
    ----------
    positions : (N, 3) uint16
        Unique voxel positions.

    Returns
    -------
    (F, 3, 3) float32
        Triangles, outward facing.
    """
    p = positions.astype(np.int64)
    codes = np.sort(morton_encode(positions))
    tris = []
    for offset, *corners in _FACES:
        q = p + offset
        inside = np.all((q >= 0) & (q <= 65535), axis=1)
        occupied = np.zeros(len(p), dtype=bool)
        qc = morton_encode(q[inside].astype(np.uint16))
        idx = np.searchsorted(codes, qc)
        occupied[inside] = (idx < len(codes)) & (codes[np.minimum(idx, len(codes) - 1)] == qc)
        base = p[~occupied][:, None, :]
        c = np.asarray(corners)[None]
        quad = (base + c).astype(np.float32)
        tris.append(quad[:, [0, 1, 2]])
        tris.append(quad[:, [0, 2, 3]])
    return np.concatenate(tris)
