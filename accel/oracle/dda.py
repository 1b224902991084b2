"""The DDA ground truth: the first voxel each ray hits, by a 3D-DDA over sparse occupancy.

Every traversal kernel of the project is checked against :func:`dda_first_hit`
ray for ray, so its semantics are exact and stated here in full.

Geometry
--------
Voxel ``(i, j, k)`` is the *closed* box ``[i, i+1] x [j, j+1] x [k, k+1]`` in
grid coordinates.  A ray is ``p(t) = o + t * d`` for ``t`` in the closed
interval ``[t_min, t_max]``; ``t`` is in units of ``d``, which need not be
normalised.  All arithmetic is float64 and every distance to a grid plane is
computed by the one formula ``T_a(b) = (b - o[a]) / d[a]`` (``b`` the integer
plane coordinate), exactly as a slab test over a voxel's box computes it.  For
``d[a] == 0`` the slab of a voxel is all of ``t`` when ``i <= o[a] <= i+1`` and
empty otherwise.  A voxel's entry and exit distances are the max of its slab
entries and the min of its slab exits; it is hit when
``max(t_entry, t_min) <= min(t_exit, t_max)``, at ``t = max(t_entry, t_min)``.
The result is the hit with the smallest such ``t``.  Consequences:

* A ray starting inside an occupied voxel hits it at ``t = t_min``.  So does a
  ray starting *on the face, edge or corner* of an occupied voxel, even if it
  points away from it: the boxes are closed.
* ``t_max`` is inclusive: a voxel entered exactly at ``t_max`` is hit.
* A grazing ray (``d[a] == 0`` and ``o[a]`` an integer) runs in the grid plane
  between two voxel layers and touches the boxes on both sides; both layers are
  searched.  On the grid's own boundary plane only the layer inside the grid
  exists.

Ties and axis order
-------------------
The DDA visits *events*: the distances at which the ray crosses a grid plane.
At an event it advances, in one step, every axis whose next-plane distance
equals the event's distance exactly (float64 equality, no tolerance), and
examines every cell that the ray first touches at that distance: one cell for
a face crossing, three across an edge, seven across a corner, each doubled
per grazed plane; at the start distance ``max(t_min, grid entry)`` it examines
every cell that contains the start point.  There is therefore no axis order:
the result does not depend on one.  Among the occupied cells examined at the
hit event, the one with the smallest index into the caller's voxel array is
reported, and ``tie`` is True when that event examined two or more cells of
the grid, i.e. the hit voxel was entered through an edge or corner, the ray
started on a cell boundary, or it is grazing.  Other occupied voxels with the
same ``t`` can exist only where ``tie`` is True, and a traversal may
legitimately report any of them.

Exactness assumes that consecutive grid planes along an axis have distinct
distances, which holds unless ``|o|`` approaches ``2**52`` or a direction
component is so small that distances overflow (a hit at infinite distance is a
miss).  The traversal always terminates.

Data structure
--------------
Occupancy is sparse, memory O(N), never a dense grid.  Voxels are grouped into
aligned 4x4x4 *bricks* with a 64-bit mask each (bit = Morton code of the cell
inside the brick), kept in an open-addressing hash table (linear probing,
power-of-two size, load factor <= 0.5) keyed by brick coordinate; the bricks
are grouped the same way into 16x16x16 *regions* whose masks say which of
their bricks are non-empty.  The DDA runs over regions while they are empty,
over bricks inside non-empty regions while the bricks are empty, and over
cells inside non-empty bricks.  Each coarse level only skips cells that the
cell level would have found empty and uses the same plane distances, so the
answer is the one of a plain per-voxel DDA.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np

from accel.util.errors import InputError
from accel.voxels.morton import morton_decode, morton_encode

_EMPTY = np.uint64(0xFFFFFFFFFFFFFFFF)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
# Marks an axis that did not move at an event: no unit coordinate equals it.
_STILL = -(1 << 40)
# Levels of the traversal: cells, bricks (4^3 cells), regions (4^3 bricks).
_TOP = 2


class DDAHits(NamedTuple):
    """First hits of a batch of ``R`` rays.

    Attributes
    ----------
    voxel : (R, 3) int32
        Grid position of the hit voxel; -1 for misses.
    index : (R,) int64
        Row of the hit voxel in the array given to :func:`build_occupancy`;
        -1 for misses.
    t : (R,) float64
        Hit distance ``max(t_entry, t_min)`` in units of the direction vector;
        inf for misses.
    tie : (R,) bool
        True where the hit event examined two or more cells (edge or corner
        entry, start on a cell boundary, grazing ray), so that another voxel
        with the same ``t`` may legitimately be reported.  False for misses.
    """

    voxel: np.ndarray
    index: np.ndarray
    t: np.ndarray
    tie: np.ndarray


@dataclass(frozen=True, eq=False)
class Occupancy:
    """Sparse occupancy of a voxel set, built once by :func:`build_occupancy`.

    Both tables are open-addressing hash tables of ``S`` slots (a power of two,
    at least twice the number of keys); column 0 holds the key
    ``x | y << 16 | z << 32`` of a brick or region (all ones for a free slot),
    column 1 its 64-bit mask, bit ``(x & 3, y & 3, z & 3)`` in Morton order of
    the cell (brick) inside the brick (region).

    Attributes
    ----------
    dims : tuple of 3 int
        Grid size ``(nx, ny, nz)`` in voxels.
    n_voxels : int
        Number of voxels.
    bricks : (S, 2) uint64
        Non-empty 4x4x4 bricks and their occupied cells.
    first : (S,) int64
        Per slot of ``bricks``, the position of the brick's first voxel in
        Morton order.
    regions : (S', 2) uint64
        Non-empty 16x16x16 regions and their non-empty bricks.
    perm : (N,) int64
        Caller's row of each voxel in Morton order.
    """

    dims: tuple
    n_voxels: int
    bricks: np.ndarray
    first: np.ndarray
    regions: np.ndarray
    perm: np.ndarray

    @property
    def n_bricks(self):
        """Number of non-empty bricks."""
        return int(np.count_nonzero(self.bricks[:, 0] != _EMPTY))

    @property
    def nbytes(self):
        """Bytes held by the arrays."""
        return self.bricks.nbytes + self.first.nbytes + self.regions.nbytes + self.perm.nbytes


def _check_dims(dims):
    try:
        d = np.asarray(dims)
    except Exception as e:
        raise InputError(f"dims must be three integers (nx, ny, nz), got {dims!r}") from e
    if d.shape != (3,) or not np.issubdtype(d.dtype, np.integer):
        raise InputError(f"dims must be three integers (nx, ny, nz), got {dims!r}")
    if np.any(d < 1) or np.any(d > 65535):
        raise InputError(f"each of dims must be in 1..65535, got {tuple(int(v) for v in d)}")
    return tuple(int(v) for v in d)


def _check_voxels(voxels, dims):
    v = np.asarray(voxels)
    if v.size == 0 and v.ndim <= 2 and (v.ndim < 2 or v.shape[1] in (0, 3)):
        return np.zeros((0, 3), dtype=np.uint16)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"voxels must have shape (N, 3), got {v.shape}")
    if not np.issubdtype(v.dtype, np.integer):
        raise InputError(f"voxels must be integer positions, got dtype {v.dtype}")
    bad = np.flatnonzero(np.any((v < 0) | (v >= np.asarray(dims)), axis=1))
    if bad.size:
        r = int(bad[0])
        raise InputError(
            f"{bad.size} voxels lie outside the grid of dims {dims}; "
            f"the first is row {r}: {tuple(int(c) for c in v[r])}"
        )
    return np.ascontiguousarray(v, dtype=np.uint16)


@nb.njit(cache=True)
def _shift(table):
    """Right shift that turns a 64-bit product into a slot of ``table``."""
    bits = 0
    while (1 << bits) < table.shape[0]:
        bits += 1
    return np.uint64(64 - bits)


@nb.njit(cache=True)
def _insert(keys, masks, starts, table, first):
    shift = _shift(table)
    wrap = np.uint64(table.shape[0] - 1)
    for b in range(keys.shape[0]):
        h = (keys[b] * _GOLDEN) >> shift
        while table[h, 0] != _EMPTY:
            h = (h + np.uint64(1)) & wrap
        table[h, 0] = keys[b]
        table[h, 1] = masks[b]
        first[h] = starts[b]


def _group(codes):
    """Group sorted Morton codes by ``code >> 6``.

    Returns the parents' codes, the position of each parent's first child and
    each parent's 64-bit mask of children.
    """
    if codes.size == 0:
        return np.zeros(0, np.uint64), np.zeros(0, np.int64), np.zeros(0, np.uint64)
    parents = codes >> np.uint64(6)
    starts = np.flatnonzero(np.concatenate(([True], parents[1:] != parents[:-1])))
    masks = np.bitwise_or.reduceat(np.uint64(1) << (codes & np.uint64(63)), starts)
    return parents[starts], starts.astype(np.int64), masks


def _table(codes, starts, masks):
    """Hash table of the units with these Morton codes, and the per-slot ``starts``."""
    xyz = morton_decode(codes).astype(np.uint64)
    keys = xyz[:, 0] | (xyz[:, 1] << np.uint64(16)) | (xyz[:, 2] << np.uint64(32))
    size = 1 << max(4, (2 * keys.size - 1).bit_length())
    table = np.full((size, 2), _EMPTY, dtype=np.uint64)
    first = np.full(size, -1, dtype=np.int64)
    _insert(keys, masks, starts, table, first)
    return table, first


def build_occupancy(voxels, dims):
    """Build the sparse occupancy of a voxel set.

    Parameters
    ----------
    voxels : (N, 3) array of int
        Unique voxel positions ``(x, y, z)`` in any order, each ``0 <= x < nx``
        etc.  ``N`` may be 0.
    dims : sequence of 3 int
        Grid size ``(nx, ny, nz)``, each in 1..65535.

    Returns
    -------
    Occupancy

    Raises
    ------
    InputError
        On a wrong shape or dtype, dims out of range, voxels outside the grid
        or repeated voxels.
    """
    dims = _check_dims(dims)
    vox = _check_voxels(voxels, dims)
    codes = morton_encode(vox)
    order = np.argsort(codes, kind="stable")
    codes = codes[order]
    same = np.flatnonzero(codes[1:] == codes[:-1])
    if same.size:
        a, b = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise InputError(f"voxels must be unique: rows {a} and {b} are both {tuple(int(c) for c in vox[a])}")
    brick_codes, brick_starts, brick_masks = _group(codes)
    bricks, first = _table(brick_codes, brick_starts, brick_masks)
    region_codes, region_starts, region_masks = _group(brick_codes)
    regions, _ = _table(region_codes, region_starts, region_masks)
    return Occupancy(
        dims=dims, n_voxels=int(vox.shape[0]), bricks=bricks, first=first, regions=regions, perm=order.astype(np.int64)
    )


@nb.njit(cache=True, inline="always")
def _slot(table, shift, x, y, z):
    """Slot of unit ``(x, y, z)`` in ``table``, -1 if absent (empty)."""
    key = np.uint64(x) | (np.uint64(y) << np.uint64(16)) | (np.uint64(z) << np.uint64(32))
    wrap = np.uint64(table.shape[0] - 1)
    h = (key * _GOLDEN) >> shift
    while True:
        k = table[h, 0]
        if k == key:
            return np.int64(h)
        if k == _EMPTY:
            return np.int64(-1)
        h = (h + np.uint64(1)) & wrap


@nb.njit(cache=True, inline="always")
def _child_bit(x, y, z):
    """Mask bit of a child unit in its parent: the Morton code of its low two bits."""
    return np.uint64((x & 1) | ((y & 1) << 1) | ((z & 1) << 2) | ((x & 2) << 2) | ((y & 2) << 3) | ((z & 2) << 4))


@nb.njit(cache=True, inline="always")
def _popcount(v):
    v = v - ((v >> np.uint64(1)) & np.uint64(0x5555555555555555))
    v = (v & np.uint64(0x3333333333333333)) + ((v >> np.uint64(2)) & np.uint64(0x3333333333333333))
    v = (v + (v >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return np.int64((v * np.uint64(0x0101010101010101)) >> np.uint64(56))


@nb.njit(cache=True, inline="always")
def _voxel_index(bricks, first, perm, shift, x, y, z):
    """Caller's index of the in-grid cell ``(x, y, z)``, -1 if it is empty."""
    slot = _slot(bricks, shift, x >> 2, y >> 2, z >> 2)
    if slot < 0:
        return np.int64(-1)
    bit = _child_bit(x, y, z)
    mask = bricks[slot, 1]
    if (mask >> bit) & np.uint64(1) == np.uint64(0):
        return np.int64(-1)
    below = mask & ((np.uint64(1) << bit) - np.uint64(1))
    return perm[first[slot] + _popcount(below)]


@nb.njit(cache=True, inline="always")
def _unit_occupied(level, regions, shift, x, y, z):
    """Whether brick (level 1) or region (level 2) ``(x, y, z)`` holds a voxel."""
    if level == 2:
        return _slot(regions, shift, x, y, z) >= 0
    slot = _slot(regions, shift, x >> 2, y >> 2, z >> 2)
    return slot >= 0 and (regions[slot, 1] >> _child_bit(x, y, z)) & np.uint64(1) != np.uint64(0)


@nb.njit(cache=True)
def _scan_cells(x0, x1, nvx, y0, y1, nvy, z0, z1, nvz, all_new, nx, ny, nz, bricks, first, perm, shift):
    """Examine the new in-grid cells of a box of cells.

    A cell is new when ``all_new`` or one of its coordinates equals the axis's
    ``nv*`` (the cell the axis just stepped into).  Returns the smallest caller
    index among the occupied ones (-1 if none), that cell, and the number of
    new cells.
    """
    best = np.int64(-1)
    hx = hy = hz = np.int64(-1)
    count = 0
    for x in range(max(x0, 0), min(x1, nx - 1) + 1):
        for y in range(max(y0, 0), min(y1, ny - 1) + 1):
            for z in range(max(z0, 0), min(z1, nz - 1) + 1):
                if not all_new and x != nvx and y != nvy and z != nvz:
                    continue
                count += 1
                idx = _voxel_index(bricks, first, perm, shift, x, y, z)
                if idx >= 0 and (best < 0 or idx < best):
                    best = idx
                    hx, hy, hz = x, y, z
    return best, hx, hy, hz, count


@nb.njit(cache=True)
def _any_unit(level, x0, x1, nvx, y0, y1, nvy, z0, z1, nvz, all_new, nx, ny, nz, regions, shift):
    """Whether a new unit of a box of bricks or regions holds a voxel (``new`` as in :func:`_scan_cells`)."""
    e = 2 * level
    for x in range(max(x0, 0), min(x1, (nx - 1) >> e) + 1):
        for y in range(max(y0, 0), min(y1, (ny - 1) >> e) + 1):
            for z in range(max(z0, 0), min(z1, (nz - 1) >> e) + 1):
                if not all_new and x != nvx and y != nvy and z != nvz:
                    continue
                if _unit_occupied(level, regions, shift, x, y, z):
                    return True
    return False


@nb.njit(cache=True, inline="always")
def _plane_t(b, o, d):
    """Distance to the grid plane at integer coordinate ``b`` of one axis: the only formula used."""
    return (np.float64(b) - o) / d


@nb.njit(cache=True, inline="always")
def _grid_slab(o, d, n, lo, hi):
    """Narrow ``[lo, hi]`` by the ray's slab of the grid along one axis."""
    if d == 0.0:
        if not (0.0 <= o <= n):
            return np.inf, -np.inf
        return lo, hi
    a = _plane_t(0, o, d)
    b = _plane_t(n, o, d)
    if a > b:
        a, b = b, a
    return max(lo, a), min(hi, b)


@nb.njit(cache=True, inline="always")
def _axis_start(o, d, n, t0):
    """DDA state of one axis at the start distance ``t0``.

    Returns the step (-1, 0, 1), the cell ``c`` the ray is in just after
    ``t0``, the width ``w`` of the layer pair of a grazing axis (cells
    ``c..c+w``), the range ``r0..r1`` of cells containing the start point, and
    the distance to the next plane.
    """
    if d == 0.0:
        f = np.floor(o)
        c = np.int64(f)
        if f == o:
            lo = max(c - 1, 0)
            hi = min(c, n - 1)
        else:
            lo = hi = c
        return 0, lo, hi - lo, lo, hi, np.inf
    # The position only seeds the search; the cell is settled by plane distances
    # so that it agrees with every later comparison of distances.
    p = o + t0 * d
    if not p >= 0.0:
        p = 0.0
    elif p > n - 1:
        p = np.float64(n - 1)
    c = np.int64(np.floor(p))
    if d > 0.0:
        while c < n - 1 and _plane_t(c + 1, o, d) <= t0:
            c += 1
        while c > 0 and _plane_t(c, o, d) > t0:
            c -= 1
        r0 = c - 1 if c > 0 and _plane_t(c, o, d) == t0 else c
        return 1, c, 0, r0, c, _plane_t(c + 1, o, d)
    while c > 0 and _plane_t(c, o, d) <= t0:
        c -= 1
    while c < n - 1 and _plane_t(c + 1, o, d) > t0:
        c += 1
    r1 = c + 1 if c < n - 1 and _plane_t(c + 1, o, d) == t0 else c
    return -1, c, 0, c, r1, _plane_t(c, o, d)


@nb.njit(cache=True, inline="always")
def _next_plane(o, d, s, u, level):
    """Distance to the exit plane of unit ``u`` of a level along one axis (inf if the axis does not move)."""
    if s > 0:
        return _plane_t((u + 1) << (2 * level), o, d)
    if s < 0:
        return _plane_t(u << (2 * level), o, d)
    return np.inf


@nb.njit(cache=True, inline="always")
def _child_before(o, d, s, u, level, t):
    """Child (at ``level``) of unit ``u`` that the ray is in just before the event at ``t``, and its exit distance."""
    e = 2 * level
    if s > 0:
        c = 4 * u
        while c < 4 * u + 3 and _plane_t((c + 1) << e, o, d) < t:
            c += 1
    else:
        c = 4 * u + 3
        while c > 4 * u and _plane_t(c << e, o, d) < t:
            c -= 1
    return c, _next_plane(o, d, s, c, level)


@nb.njit(cache=True, inline="always")
def _event_range(u, s, w, moved):
    """Units of one axis at an event: range and the coordinate stepped into (or _STILL)."""
    if moved:
        return min(u, u + s), max(u, u + s), u + s
    return u, u + w, _STILL


@nb.njit(cache=True, inline="always")
def _entered_parent(u, s):
    """Whether a step of ``s`` into unit ``u`` crossed into another parent unit."""
    return (u & 3) == (0 if s > 0 else 3)


@nb.njit(cache=True)
def _trace(ox, oy, oz, dx, dy, dz, t_min, t_max, nx, ny, nz, bricks, first, perm, regions, shift_b, shift_r, top):
    """First hit of one ray: (index, x, y, z, t, tie); index -1 for a miss.

    The state of an axis at the current level is its unit ``u``, the width
    ``w`` of its layer pair when grazing (units ``u..u+w``, else 0) and the
    distance ``tn`` to its next plane.  ``top`` is the coarsest level used.
    """
    miss = (np.int64(-1), np.int64(-1), np.int64(-1), np.int64(-1), np.inf, False)
    t0, t1 = _grid_slab(ox, dx, nx, t_min, t_max)
    t0, t1 = _grid_slab(oy, dy, ny, t0, t1)
    t0, t1 = _grid_slab(oz, dz, nz, t0, t1)
    if not t0 <= t1 or t0 == np.inf:
        return miss
    sx, ux, wx, x0, x1, tnx = _axis_start(ox, dx, nx, t0)
    sy, uy, wy, y0, y1, tny = _axis_start(oy, dy, ny, t0)
    sz, uz, wz, z0, z1, tnz = _axis_start(oz, dz, nz, t0)
    best, hx, hy, hz, count = _scan_cells(
        x0, x1, 0, y0, y1, 0, z0, z1, 0, True, nx, ny, nz, bricks, first, perm, shift_b
    )
    if best >= 0:
        return best, hx, hy, hz, t0, count > 1
    # A grazing axis keeps its layer pair of cells gx..gx+gwx at every level.
    gx, gy, gz, gwx, gwy, gwz = ux, uy, uz, wx, wy, wz
    level = 0
    climb = True
    while True:
        while climb and level < top and not _any_unit(
            level + 1, ux >> 2, (ux + wx) >> 2, 0, uy >> 2, (uy + wy) >> 2, 0, uz >> 2, (uz + wz) >> 2, 0,
            True, nx, ny, nz, regions, shift_r,
        ):
            level += 1
            wx, wy, wz = ((ux + wx) >> 2) - (ux >> 2), ((uy + wy) >> 2) - (uy >> 2), ((uz + wz) >> 2) - (uz >> 2)
            ux, uy, uz = ux >> 2, uy >> 2, uz >> 2
            tnx = _next_plane(ox, dx, sx, ux, level)
            tny = _next_plane(oy, dy, sy, uy, level)
            tnz = _next_plane(oz, dz, sz, uz, level)
        climb = False
        t = min(tnx, tny, tnz)
        if t > t1 or t == np.inf:
            return miss
        mx, my, mz = tnx == t, tny == t, tnz == t
        ax0, ax1, nvx = _event_range(ux, sx, wx, mx)
        ay0, ay1, nvy = _event_range(uy, sy, wy, my)
        az0, az1, nvz = _event_range(uz, sz, wz, mz)
        # Most events cross a single face of a non-grazing ray: one new unit.
        single = np.int64(mx) + np.int64(my) + np.int64(mz) == 1 and wx == 0 and wy == 0 and wz == 0
        e = 2 * level
        if single:
            vx, vy, vz = (nvx if mx else ux), (nvy if my else uy), (nvz if mz else uz)
            inside = 0 <= vx <= (nx - 1) >> e and 0 <= vy <= (ny - 1) >> e and 0 <= vz <= (nz - 1) >> e
        if level == 0:
            if single:
                if inside:
                    best = _voxel_index(bricks, first, perm, shift_b, vx, vy, vz)
                    if best >= 0:
                        return best, vx, vy, vz, t, False
            else:
                best, hx, hy, hz, count = _scan_cells(
                    ax0, ax1, nvx, ay0, ay1, nvy, az0, az1, nvz, False, nx, ny, nz, bricks, first, perm, shift_b
                )
                if best >= 0:
                    return best, hx, hy, hz, t, count > 1
        elif (
            (inside and _unit_occupied(level, regions, shift_r, vx, vy, vz))
            if single
            else _any_unit(level, ax0, ax1, nvx, ay0, ay1, nvy, az0, az1, nvz, False, nx, ny, nz, regions, shift_r)
        ):
            # The finer level takes over before this event so that it examines
            # the event's units itself.
            level -= 1
            e = 2 * level
            if sx != 0:
                ux, tnx = _child_before(ox, dx, sx, ux, level, t)
            else:
                ux, wx = gx >> e, ((gx + gwx) >> e) - (gx >> e)
            if sy != 0:
                uy, tny = _child_before(oy, dy, sy, uy, level, t)
            else:
                uy, wy = gy >> e, ((gy + gwy) >> e) - (gy >> e)
            if sz != 0:
                uz, tnz = _child_before(oz, dz, sz, uz, level, t)
            else:
                uz, wz = gz >> e, ((gz + gwz) >> e) - (gz >> e)
            continue
        if mx:
            ux += sx
            if ux < 0 or ux > (nx - 1) >> e:
                return miss
            tnx = _next_plane(ox, dx, sx, ux, level)
            climb = climb or _entered_parent(ux, sx)
        if my:
            uy += sy
            if uy < 0 or uy > (ny - 1) >> e:
                return miss
            tny = _next_plane(oy, dy, sy, uy, level)
            climb = climb or _entered_parent(uy, sy)
        if mz:
            uz += sz
            if uz < 0 or uz > (nz - 1) >> e:
                return miss
            tnz = _next_plane(oz, dz, sz, uz, level)
            climb = climb or _entered_parent(uz, sz)


@nb.njit(cache=True, parallel=True)
def _first_hits(origins, directions, t_max, t_min, nx, ny, nz, bricks, first, perm, regions, top, voxel, index, t, tie):
    shift_b = _shift(bricks)
    shift_r = _shift(regions)
    for r in nb.prange(origins.shape[0]):
        i, x, y, z, tr, ti = _trace(
            origins[r, 0], origins[r, 1], origins[r, 2],
            directions[r, 0], directions[r, 1], directions[r, 2],
            t_min, t_max[r], nx, ny, nz, bricks, first, perm, regions, shift_b, shift_r, top,
        )
        index[r] = i
        voxel[r, 0] = x
        voxel[r, 1] = y
        voxel[r, 2] = z
        t[r] = tr
        tie[r] = ti


def _check_rays(a, name):
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name} must have shape (R, 3), got {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise InputError(f"{name} must be real numbers, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        raise InputError(f"{name} must be finite; row {int(bad[0])} is {tuple(a[bad[0]])}")
    return a


def dda_first_hit(occupancy, origins, directions, t_max=np.inf, t_min=0.0):
    """First voxel hit by each ray, by a 3D-DDA; the ground truth of the project.

    The exact semantics (closed voxel boxes, inclusive ``[t_min, t_max]``,
    ties, grazing rays) are those of the module docstring.

    Parameters
    ----------
    occupancy : Occupancy
        From :func:`build_occupancy`.
    origins : (R, 3) array of float
        Ray origins in grid coordinates (one voxel = 1); anywhere, inside or
        outside the grid.
    directions : (R, 3) array of float
        Ray directions in grid coordinates, not necessarily normalised, no row
        all zeros.  Distances are in units of these vectors.
    t_max : float or (R,) array of float, optional
        Inclusive upper bound of the distance per ray (may be inf).
    t_min : float, optional
        Inclusive lower bound of the distance, for all rays.  A ray with
        ``t_max < t_min`` misses.

    Returns
    -------
    DDAHits

    Raises
    ------
    InputError
        On wrong shapes or dtypes, non-finite origins or directions, a zero
        direction vector, or a NaN bound.
    """
    if not isinstance(occupancy, Occupancy):
        raise InputError(f"occupancy must come from build_occupancy, got {type(occupancy).__name__}")
    o = _check_rays(origins, "origins")
    d = _check_rays(directions, "directions")
    if o.shape != d.shape:
        raise InputError(f"origins and directions must have the same shape, got {o.shape} and {d.shape}")
    zero = np.flatnonzero(~np.any(d != 0.0, axis=1))
    if zero.size:
        raise InputError(f"direction vectors must be non-zero; {zero.size} are zero, the first is row {int(zero[0])}")
    n = o.shape[0]
    tmax = np.asarray(t_max, dtype=np.float64)
    if tmax.ndim == 0:
        tmax = np.full(n, float(tmax))
    elif tmax.shape != (n,):
        raise InputError(f"t_max must be a scalar or have shape ({n},), got {tmax.shape}")
    if np.isnan(tmax).any():
        raise InputError(f"t_max must not be NaN; row {int(np.flatnonzero(np.isnan(tmax))[0])} is")
    tmin = np.asarray(t_min, dtype=np.float64)
    if tmin.ndim != 0 or np.isnan(tmin):
        raise InputError(f"t_min must be a scalar that is not NaN, got {t_min!r}")
    return _run(occupancy, o, d, np.ascontiguousarray(tmax), float(tmin))


def _run(occupancy, o, d, tmax, tmin, top=_TOP):
    """Trace validated float64 rays, skipping empty space on levels up to ``top`` (0: a plain per-voxel DDA)."""
    n = o.shape[0]
    voxel = np.empty((n, 3), dtype=np.int32)
    index = np.empty(n, dtype=np.int64)
    t = np.empty(n, dtype=np.float64)
    tie = np.empty(n, dtype=np.bool_)
    nx, ny, nz = occupancy.dims
    _first_hits(
        o, d, tmax, tmin, nx, ny, nz, occupancy.bricks, occupancy.first, occupancy.perm, occupancy.regions, top,
        voxel, index, t, tie,
    )
    return DDAHits(voxel=voxel, index=index, t=t, tie=tie)
