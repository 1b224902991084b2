"""Six-separating surface voxelisation of triangle meshes.

The test is the 6-separating variant of Schwarz & Seidel, "Fast Parallel
Surface and Solid Voxelization on GPUs" (SIGGRAPH Asia 2010, Sec. 3.2).  In
grid units (voxel edge 1, voxel ``(i, j, k)`` = box ``[i, i+1] x [j, j+1] x
[k, k+1]`` with centre ``c``), a voxel belongs to a triangle with vertices
``v0, v1, v2``, normal ``n = (v1 - v0) x (v2 - v1)`` and edges
``e_i = v_(i+1) - v_i`` if and only if

1. its box overlaps the triangle's bounding box (closed intervals);
2. the triangle's plane crosses the voxel's inscribed octahedron ("diamond"):
   ``|n . (c - v0)| <= 1/2 * max_k |n_k|``;
3. in each of the xy, yz and zx projections, the projected diamond overlaps
   the projected triangle: for every edge, with the 2D inward edge normal
   ``m_i`` (the edge rotated by +90 degrees, flipped where the normal's
   component along the projection axis is negative),
   ``m_i . (c - v_i) + 1/2 * max(|m_i|) >= 0``.

This is thinner than a conservative voxelisation (which tests the whole box)
but leaves no 6-connected gap: a 6-connected path of empty voxels can not
cross the surface.  All arithmetic is float64 in grid coordinates, and
tests 2 and 3 are evaluated as written, on offsets from a vertex: a face on
a voxel boundary lies exactly on their bounds for the voxels beside it, and
a test folded into ``n . c + d`` had missed those bounds by a rounding,
dropping such faces (most of a box's far faces, which ``fit_grid`` puts on
the grid's far boundary).

Only test 2 and the projection along the dominant normal axis decide the
voxels of a column, and test 2 admits at most two voxels per column along that
axis, so each triangle costs O(its projected area), not O(its bounding-box
volume).
"""

from dataclasses import dataclass, field

import numba as nb
import numpy as np

from accel.util.errors import InputError
from accel.voxels.morton import morton_code, morton_decode

MAX_RESOLUTION = 65535
"""Largest grid resolution: voxel positions are 16-bit."""

_BATCH_CODES = 1 << 25
"""Voxel codes generated per batch before de-duplication (256 MiB of uint64)."""


@dataclass(frozen=True)
class GridFit:
    """How a mesh sits in the voxel grid.

    Attributes
    ----------
    origin : (3,) float64
        World position of the grid corner ``(0, 0, 0)``.
    voxel_size : float
        Edge length of a voxel, in world units.
    dims : (3,) int64
        Grid size along x, y and z, in voxels; the longest axis has the
        requested resolution.
    """

    origin: np.ndarray
    voxel_size: float
    dims: np.ndarray

    @property
    def grid_to_world(self):
        """(4, 4) float64 affine matrix from grid coordinates to world."""
        m = np.eye(4)
        m[:3, :3] *= self.voxel_size
        m[:3, 3] = self.origin
        return m


@dataclass(frozen=True)
class VoxelGrid:
    """A voxelised surface.

    Attributes
    ----------
    positions : (N, 3) uint16
        Unique voxel positions (x, y, z), sorted by Morton code.
    dims : (3,) int64
        Grid size in voxels.
    grid_to_world : (4, 4) float64
        Affine transform from grid coordinates (voxel corners at integers) to
        world coordinates.
    resolution : int
        Requested resolution (the longest axis of ``dims``).
    metadata : dict
        Provenance: source name, source sha256, triangle counts.
    """

    positions: np.ndarray
    dims: np.ndarray
    grid_to_world: np.ndarray
    resolution: int
    metadata: dict = field(default_factory=dict)

    def __len__(self):
        return self.positions.shape[0]


def check_resolution(resolution):
    """Validate a grid resolution, raising :class:`InputError` if it is invalid."""
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
        raise InputError(f"resolution must be an integer in 1..{MAX_RESOLUTION}, got {resolution!r}")
    if not 1 <= resolution <= MAX_RESOLUTION:
        raise InputError(
            f"resolution {resolution} is outside 1..{MAX_RESOLUTION} "
            "(voxel positions, BVH boxes and KD planes are 16-bit)"
        )
    return int(resolution)


def fit_grid(lo, hi, resolution):
    """Fit a bounding box into a grid of ``resolution`` voxels on its longest axis.

    Parameters
    ----------
    lo, hi : (3,) array_like of float
        Bounding box of the mesh, world units.
    resolution : int
        Voxels along the longest axis, 1..65535.

    Returns
    -------
    GridFit
    """
    resolution = check_resolution(resolution)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    extent = hi - lo
    longest = float(extent.max())
    if not longest > 0.0:
        raise InputError("the mesh has zero extent: all its vertices coincide")
    voxel_size = longest / resolution
    dims = np.clip(np.ceil(extent / voxel_size).astype(np.int64), 1, resolution)
    return GridFit(origin=lo.copy(), voxel_size=voxel_size, dims=dims)


@nb.njit(cache=True, inline="always")
def _edge_setup(p0, p1, q0, q1, sign):
    """Inward 2D normal of one projected edge, and its allowance (test 3 above)."""
    mu = -(q1 - q0) * sign
    mw = (p1 - p0) * sign
    return mu, mw, 0.5 * max(abs(mu), abs(mw))


@nb.njit(cache=True)
def _projection(tri, u, w, sign):
    """Edge functions of the triangle projected onto axes (u, w): (3, 5) rows (mu, mw, the edge's first vertex
    pu, pw, allowance r), tested as mu (cu - pu) + mw (cw - pw) + r >= 0."""
    out = np.empty((3, 5))
    for i in range(3):
        j = (i + 1) % 3
        mu, mw, r = _edge_setup(tri[i, u], tri[j, u], tri[i, w], tri[j, w], sign)
        out[i, 0] = mu
        out[i, 1] = mw
        out[i, 2] = tri[i, u]
        out[i, 3] = tri[i, w]
        out[i, 4] = r
    return out


@nb.njit(cache=True, inline="always")
def _inside(edges, cu, cw):
    # Offsets from the edge's vertex, as the plane test takes them (see _voxelize_triangle): a face on a voxel
    # boundary projects to an edge exactly half a voxel from the centres beside it.
    for i in range(3):
        if edges[i, 0] * (cu - edges[i, 2]) + edges[i, 1] * (cw - edges[i, 3]) + edges[i, 4] < 0.0:
            return False
    return True


@nb.njit(cache=True)
def _voxelize_triangle(tri, dims, out, start, write):
    """Count (``write`` False) or write the Morton codes of one triangle's voxels.

    Returns the number of voxels.
    """
    e0 = tri[1] - tri[0]
    e1 = tri[2] - tri[1]
    n = np.empty(3)
    n[0] = e0[1] * e1[2] - e0[2] * e1[1]
    n[1] = e0[2] * e1[0] - e0[0] * e1[2]
    n[2] = e0[0] * e1[1] - e0[1] * e1[0]
    an = np.abs(n)
    a = 0
    if an[1] > an[a]:
        a = 1
    if an[2] > an[a]:
        a = 2
    nmax = an[a]
    if nmax == 0.0:
        return 0
    u = (a + 1) % 3
    w = (a + 2) % 3
    # The projection onto the plane of axes (u, w) runs along axis a; its
    # orientation follows the sign of n[a].  Projections: yz (a=0), zx (a=1), xy (a=2).
    proj = np.empty((3, 3, 5))
    for axis in range(3):
        s = 1.0 if n[axis] >= 0.0 else -1.0
        proj[axis] = _projection(tri, (axis + 1) % 3, (axis + 2) % 3, s)
    plane_d = -(n[0] * tri[0, 0] + n[1] * tri[0, 1] + n[2] * tri[0, 2])
    plane_r = 0.5 * nmax
    v0 = tri[0]

    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for k in range(3):
        tmin = min(tri[0, k], tri[1, k], tri[2, k])
        tmax = max(tri[0, k], tri[1, k], tri[2, k])
        lo[k] = max(np.int64(np.ceil(tmin)) - 1, 0)
        hi[k] = min(np.int64(np.floor(tmax)), dims[k] - 1)
        if lo[k] > hi[k]:
            return 0

    count = 0
    c = np.empty(3)
    for iu in range(lo[u], hi[u] + 1):
        c[u] = iu + 0.5
        for iw in range(lo[w], hi[w] + 1):
            c[w] = iw + 0.5
            if not _inside(proj[a], c[u], c[w]):
                continue
            # The plane test allows |c[a] - z*| <= 1/2 where z* is the plane's
            # height over this column; widen by one voxel and test exactly.
            zs = -(n[u] * c[u] + n[w] * c[w] + plane_d) / n[a]
            ia0 = max(np.int64(np.floor(zs - 1.5)), lo[a])
            ia1 = min(np.int64(np.ceil(zs + 0.5)), hi[a])
            for ia in range(ia0, ia1 + 1):
                c[a] = ia + 0.5
                # Offsets from a vertex, not n.c + d: a face on a voxel boundary lies exactly half a voxel from
                # the centres beside it, which n.c + d missed by a rounding (both voxels dropped, the face gone).
                if abs(n[0] * (c[0] - v0[0]) + n[1] * (c[1] - v0[1]) + n[2] * (c[2] - v0[2])) > plane_r:
                    continue
                if not _inside(proj[u], c[(u + 1) % 3], c[(u + 2) % 3]):
                    continue
                if not _inside(proj[w], c[(w + 1) % 3], c[(w + 2) % 3]):
                    continue
                if write:
                    out[start + count] = morton_code(
                        np.int64(c[0]), np.int64(c[1]), np.int64(c[2])
                    )
                count += 1
    return count


@nb.njit(cache=True, parallel=True)
def _count_voxels(tris, dims):
    counts = np.empty(tris.shape[0], dtype=np.int64)
    dummy = np.empty(0, dtype=np.uint64)
    for t in nb.prange(tris.shape[0]):
        counts[t] = _voxelize_triangle(tris[t], dims, dummy, 0, False)
    return counts


@nb.njit(cache=True, parallel=True)
def _write_codes(tris, dims, offsets, out):
    for t in nb.prange(tris.shape[0]):
        _voxelize_triangle(tris[t], dims, out, offsets[t], True)


@nb.njit(cache=True)
def _drop_repeats(codes):
    """Length of the sorted ``codes`` with repeats moved out of the front, in place."""
    if codes.size == 0:
        return 0
    k = 1
    for i in range(1, codes.size):
        if codes[i] != codes[k - 1]:
            codes[k] = codes[i]
            k += 1
    return k


def sorted_unique(codes):
    """Sorted unique values of a uint64 array, sorted in place (``codes`` is overwritten).

    Sort-and-compact: ``np.unique`` takes over ten times as long on tens of
    millions of Morton codes (numpy 2.4), and needs two more copies.
    """
    codes.sort()
    return codes[:_drop_repeats(codes)]


def _batches(counts, budget):
    """Split triangle indices into contiguous runs of at most ``budget`` voxels each."""
    ends = np.cumsum(counts)
    cuts = [0]
    while cuts[-1] < len(counts):
        base = ends[cuts[-1] - 1] if cuts[-1] > 0 else 0
        nxt = int(np.searchsorted(ends, base + budget, side="right"))
        cuts.append(max(nxt, cuts[-1] + 1))
    return list(zip(cuts[:-1], cuts[1:]))


def voxelize_triangles(triangles, fit, batch_codes=_BATCH_CODES):
    """Voxel Morton codes of world-space triangles in a fitted grid.

    Parameters
    ----------
    triangles : (F, 3, 3) array_like of float
        Triangle vertices, world units.
    fit : GridFit
        The grid (see :func:`fit_grid`).
    batch_codes : int
        Voxel codes generated before each de-duplication; bounds the working
        memory (8 bytes each).

    Returns
    -------
    (N,) uint64
        Sorted unique Morton codes.
    """
    tris = (np.asarray(triangles, dtype=np.float64) - fit.origin) / fit.voxel_size
    tris = np.ascontiguousarray(tris)
    dims = np.asarray(fit.dims, dtype=np.int64)
    counts = _count_voxels(tris, dims)
    parts = []
    for a, b in _batches(counts, batch_codes):
        offsets = np.concatenate(([0], np.cumsum(counts[a:b])[:-1])).astype(np.int64)
        out = np.empty(int(counts[a:b].sum()), dtype=np.uint64)
        _write_codes(tris[a:b], dims, offsets, out)
        # A copy of the unique codes only, so that the batch's repeats are not kept.
        parts.append(sorted_unique(out).copy())
        del out
    if not parts:
        return np.empty(0, dtype=np.uint64)
    if len(parts) == 1:
        return parts[0]
    # Each part is moved into one array and freed; the array's pages become resident as they
    # are written, so the parts are held about once, not twice.
    codes = np.empty(sum(p.size for p in parts), dtype=np.uint64)
    at = 0
    parts.reverse()
    while parts:
        part = parts.pop()
        codes[at:at + part.size] = part
        at += part.size
        del part
    return sorted_unique(codes)


def voxelize(mesh, resolution):
    """Six-separating surface voxelisation of a mesh.

    Parameters
    ----------
    mesh : accel.scenes.mesh.Mesh
        The triangles to voxelise.
    resolution : int
        Voxels along the mesh's longest axis, 1..65535; the other axes keep
        the mesh's aspect ratio.

    Returns
    -------
    VoxelGrid
    """
    resolution = check_resolution(resolution)
    tris = mesh.triangles
    fit = fit_grid(tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0), resolution)
    codes = voxelize_triangles(tris, fit)
    return VoxelGrid(
        positions=morton_decode(codes),
        dims=fit.dims,
        grid_to_world=fit.grid_to_world,
        resolution=resolution,
        metadata={
            "source": mesh.source,
            "source_sha256": mesh.sha256,
            "triangles": int(tris.shape[0]),
            "degenerate_dropped": int(mesh.n_degenerate),
        },
    )
