"""The DDA against a brute-force slab test over every voxel's closed box."""

import numpy as np
import pytest

from accel.oracle.dda import DDAHits, build_occupancy, dda_first_hit
from accel.oracle.dda import _run as run_dda
from accel.util.errors import InputError


def reference(voxels, origins, directions, t_max=np.inf, t_min=0.0):
    """Per ray: smallest ``max(t_entry, t_min)`` over all voxel boxes and the indices reaching it.

    Returns ``t`` (inf for a miss), the list of index arrays of the voxels at
    exactly that ``t``, and the list of index arrays within 1e-9 of it.
    """
    lo = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
    hi = lo + 1.0
    origins = np.asarray(origins, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    t_max = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (origins.shape[0],))
    ts, exact, near = [], [], []
    for o, d, tmax in zip(origins, directions, t_max):
        enter = np.empty_like(lo)
        leave = np.empty_like(lo)
        for a in range(3):
            if d[a] == 0.0:
                inside = (lo[:, a] <= o[a]) & (o[a] <= hi[:, a])
                enter[:, a] = np.where(inside, -np.inf, np.inf)
                leave[:, a] = np.where(inside, np.inf, -np.inf)
            else:
                ta = (lo[:, a] - o[a]) / d[a]
                tb = (hi[:, a] - o[a]) / d[a]
                enter[:, a] = np.minimum(ta, tb)
                leave[:, a] = np.maximum(ta, tb)
        t_hit = np.maximum(enter.max(axis=1), t_min)
        ok = (t_hit <= np.minimum(leave.min(axis=1), tmax)) & (t_hit < np.inf)
        if not ok.any():
            ts.append(np.inf)
            exact.append(np.zeros(0, np.int64))
            near.append(np.zeros(0, np.int64))
            continue
        best = t_hit[ok].min()
        ts.append(best)
        exact.append(np.flatnonzero(ok & (t_hit == best)))
        near.append(np.flatnonzero(ok & (np.abs(t_hit - best) <= 1e-9 * max(1.0, abs(best)))))
    return np.array(ts), exact, near


def check_against_reference(voxels, dims, origins, directions, t_max=np.inf, t_min=0.0):
    """Assert the DDA equals the reference on every ray; return the hits and the reference's near-tie mask."""
    voxels = np.asarray(voxels)
    occ = build_occupancy(voxels, dims)
    hits = dda_first_hit(occ, origins, directions, t_max, t_min)
    t_ref, exact, near = reference(voxels, origins, directions, t_max, t_min)
    np.testing.assert_allclose(hits.t, t_ref, rtol=1e-9, atol=0)
    # Distances are computed by the same float64 formula as the reference, so
    # they agree exactly, not just within the tolerance.
    assert np.array_equal(hits.t, t_ref)
    missed = np.isinf(t_ref)
    assert np.all(hits.index[missed] == -1)
    assert np.all(hits.voxel[missed] == -1)
    assert not hits.tie[missed].any()
    several = np.array([len(e) > 1 for e in exact], dtype=bool)
    for r in np.flatnonzero(~missed):
        # The documented choice among voxels at the same t: the smallest index.
        assert hits.index[r] == exact[r].min(), r
        assert np.array_equal(hits.voxel[r], voxels[hits.index[r]]), r
        if len(near[r]) == 1:
            assert hits.index[r] == near[r][0], r
    # Two voxels at exactly the same t can only meet on a boundary of the grid
    # of cells, which the DDA flags.
    assert np.all(hits.tie[several])
    # Skipping empty bricks and regions must not change a single result.
    o = np.asarray(origins, np.float64)
    t_max = np.broadcast_to(np.asarray(t_max, np.float64), (len(o),)).copy()
    for top in (0, 1):
        fewer_levels = run_dda(occ, o, np.asarray(directions, np.float64), t_max, float(t_min), top)
        for a, b in zip(hits, fewer_levels):
            assert np.array_equal(a, b)
    return hits, np.array([len(n) > 1 for n in near], dtype=bool)


def random_voxels(rng, dims, n):
    cells = rng.choice(int(np.prod(dims)), size=n, replace=False)
    return np.stack(np.unravel_index(cells, dims), axis=1)


def random_rays(rng, dims, n):
    """Rays aimed at random points of the grid from inside and around it.

    A quarter are generic, a quarter have one zero direction component, a
    quarter are axis-parallel (with lengths other than 1), a quarter point
    anywhere.
    """
    dims = np.asarray(dims, dtype=np.float64)
    origins = rng.uniform(-0.5 * dims, 1.5 * dims, size=(n, 3))
    targets = rng.uniform(0.0, dims, size=(n, 3))
    directions = targets - origins
    kind = rng.integers(0, 4, size=n)
    for r in np.flatnonzero(kind == 1):
        a = rng.integers(0, 3)
        directions[r, a] = 0.0
        origins[r, a] = targets[r, a]
    for r in np.flatnonzero(kind == 2):
        a = rng.integers(0, 3)
        origins[r] = np.where(np.arange(3) == a, origins[r], targets[r])
        directions[r] = 0.0
        directions[r, a] = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 3.0)
    directions[kind == 3] = rng.normal(size=((kind == 3).sum(), 3))
    return origins, directions


@pytest.mark.parametrize("dims", [(16, 16, 16), (20, 13, 9)])
@pytest.mark.parametrize("seed", range(3))
def test_random_rays_match_reference(dims, seed):
    rng = np.random.default_rng(seed)
    voxels = random_voxels(rng, dims, 200)
    origins, directions = random_rays(rng, dims, 800)
    hits, near_tie = check_against_reference(voxels, dims, origins, directions)
    assert hits.index.min() == -1 and (hits.index >= 0).mean() > 0.3
    # Generic rays almost never cross an edge or corner exactly.
    assert hits.tie.mean() < 0.01
    assert near_tie.mean() < 0.01


@pytest.mark.parametrize("seed", range(3))
def test_bounds_match_reference(seed):
    rng = np.random.default_rng(10 + seed)
    dims = (20, 13, 9)
    voxels = random_voxels(rng, dims, 200)
    origins, directions = random_rays(rng, dims, 600)
    t_max = rng.uniform(0.0, 20.0, size=600)
    t_max[::7] = np.inf
    check_against_reference(voxels, dims, origins, directions, t_max=t_max, t_min=rng.uniform(0.0, 3.0))
    check_against_reference(voxels, dims, origins, directions, t_max=t_max, t_min=-rng.uniform(0.0, 3.0))


@pytest.mark.parametrize("seed", range(3))
def test_lattice_rays_with_exact_edge_and_corner_crossings(seed):
    """Integer and half-integer origins with small integer directions hit edges, corners and faces exactly."""
    rng = np.random.default_rng(20 + seed)
    dims = (16, 16, 16)
    voxels = random_voxels(rng, dims, 300)
    n = 1500
    origins = rng.integers(-4, 21, size=(n, 3)) * rng.choice([0.5, 1.0], size=(n, 1))
    directions = rng.integers(-2, 3, size=(n, 3)).astype(np.float64)
    directions[~directions.any(axis=1), 0] = 1.0
    hits, _ = check_against_reference(voxels, dims, origins, directions)
    assert hits.tie.sum() > 100


def test_brick_corners_with_dense_and_sparse_bricks():
    """Voxels clustered at brick corners and in a few random bricks, rays through brick-aligned lattice points."""
    rng = np.random.default_rng(30)
    dims = (24, 24, 24)
    near_corner = rng.integers(0, 7, size=(300, 3)) * 4 + rng.integers(-1, 1, size=(300, 3))
    in_bricks = rng.integers(0, 6, size=(40, 1, 3)) * 4 + rng.integers(0, 4, size=(40, 8, 3))
    voxels = np.unique(np.clip(np.concatenate([near_corner, in_bricks.reshape(-1, 3)]), 0, 23), axis=0)
    n = 3000
    step = rng.choice([0.5, 1.0], size=(n, 1))
    origins = rng.integers(-1, 8, size=(n, 3)) * 4.0 + rng.integers(-1, 2, size=(n, 3)) * step
    origins[n // 2:] += rng.uniform(-0.01, 0.01, size=(n - n // 2, 3))
    directions = rng.integers(-3, 4, size=(n, 3)).astype(np.float64)
    directions[~directions.any(axis=1), 2] = -1.0
    check_against_reference(voxels, dims, origins, directions)


@pytest.mark.parametrize("seed", range(2))
def test_sparse_bricks_with_grazing_lattice_rays(seed):
    """Few non-empty bricks, so the brick level runs; rays in grid planes straddling brick planes."""
    rng = np.random.default_rng(35 + seed)
    dims = (32, 32, 30)
    bricks = rng.integers(0, 8, size=(40, 1, 3)) * 4
    cells = np.minimum(bricks + rng.integers(0, 4, size=(40, 6, 3)), np.array(dims) - 1)
    voxels = np.unique(cells.reshape(-1, 3), axis=0)
    n = 3000
    origins = rng.integers(-2, 35, size=(n, 3)).astype(np.float64)
    origins[: n // 3] = np.round(origins[: n // 3] / 4) * 4
    directions = rng.integers(-2, 3, size=(n, 3)) * rng.choice([0.0, 1.0], size=(n, 3), p=[0.4, 0.6])
    directions[~directions.any(axis=1), 1] = 1.0
    hits, _ = check_against_reference(voxels, dims, origins, directions)
    assert (hits.index >= 0).mean() > 0.1


def test_far_origins():
    """Origins a million voxels away: the start cell is settled by plane distances, not by rounding positions."""
    rng = np.random.default_rng(37)
    dims = (20, 13, 9)
    voxels = random_voxels(rng, dims, 200)
    n = 500
    u = rng.normal(size=(n, 3))
    origins = 1e6 * u / np.linalg.norm(u, axis=1, keepdims=True)
    targets = voxels[rng.integers(0, len(voxels), size=n)] + rng.uniform(0.0, 1.0, size=(n, 3))
    targets[::5] = np.round(targets[::5])
    hits, _ = check_against_reference(voxels, dims, origins, targets - origins)
    assert (hits.index >= 0).all()


def test_corner_hit_where_the_ray_enters_a_brick():
    """The ray crosses x = 4 (a brick plane) and y = 1 (a cell plane) at once; (4, 0, 0) touches it there."""
    occ = build_occupancy([[4, 0, 0]], (8, 8, 4))
    hits = dda_first_hit(occ, [[0.0, -1.0, 0.5]], [[2.0, 1.0, 0.0]])
    assert hits.index[0] == 0 and hits.t[0] == 2.0 and hits.tie[0]


def test_origin_inside_voxel_hits_it_at_t_min():
    voxels = np.array([[3, 4, 5], [9, 9, 9]])
    occ = build_occupancy(voxels, (10, 10, 10))
    origins = np.array([[3.2, 4.7, 5.5], [3.2, 4.7, 5.5], [9.5, 9.5, 9.5]])
    directions = np.array([[1.0, 0.3, -0.2], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    hits = dda_first_hit(occ, origins, directions)
    assert hits.index.tolist() == [0, 0, 1]
    assert hits.t.tolist() == [0.0, 0.0, 0.0]
    # The point at t_min lies inside the voxel, not the origin.
    hits = dda_first_hit(occ, [[0.5, 4.5, 5.5]], [[1.0, 0.0, 0.0]], t_min=3.0)
    assert hits.index[0] == 0 and hits.t[0] == 3.0 and not hits.tie[0]


def test_ray_starting_on_a_face_touches_the_voxel_behind_it():
    """Closed boxes: a ray starting on a voxel's face hits it at t_min even when pointing away."""
    occ = build_occupancy([[1, 0, 0], [4, 0, 0]], (8, 1, 1))
    hits = dda_first_hit(occ, [[2.0, 0.5, 0.5]], [[1.0, 0.0, 0.0]])
    assert hits.index[0] == 0 and hits.t[0] == 0.0 and hits.tie[0]


def test_misses():
    voxels = np.array([[1, 1, 1], [6, 6, 6]])
    occ = build_occupancy(voxels, (8, 8, 8))
    origins = np.array([
        [0.5, 0.5, 3.5],   # inside the grid, runs along an empty row
        [-3.0, 4.5, 4.5],  # crosses the grid between the voxels
        [-1.0, -1.0, -1.0],  # points away from the grid
        [-1.0, 20.0, 4.0],  # passes beside the grid
        [4.0, 4.0, 100.0],  # outside, parallel to the grid's z extent
    ])
    directions = np.array([
        [0.0, 1.0, 0.0],
        [1.0, 0.0, 0.01],
        [-1.0, -1.0, -1.0],
        [1.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
    ])
    hits = dda_first_hit(occ, origins, directions)
    assert np.all(hits.index == -1)
    assert np.all(hits.voxel == -1)
    assert np.all(np.isinf(hits.t))
    assert not hits.tie.any()
    check_against_reference(voxels, (8, 8, 8), origins, directions)


def test_t_max_is_inclusive_and_cuts_off():
    occ = build_occupancy([[5, 2, 3]], (8, 8, 8))
    o, d = [[-5.0, 2.5, 3.5]], [[1.0, 0.0, 0.0]]
    assert dda_first_hit(occ, o, d).t[0] == 10.0
    assert dda_first_hit(occ, o, d, t_max=10.0).index[0] == 0
    assert dda_first_hit(occ, o, d, t_max=np.nextafter(10.0, 0.0)).index[0] == -1
    assert dda_first_hit(occ, o, d, t_max=np.array([3.0])).index[0] == -1
    assert dda_first_hit(occ, o, d, t_max=2.0, t_min=5.0).index[0] == -1


def test_axis_parallel_rays_along_rows():
    voxels = np.array([[7, 2, 3], [4, 2, 3], [5, 2, 4], [2, 3, 3], [1, 6, 1]])
    dims = (10, 8, 6)
    occ = build_occupancy(voxels, dims)
    origins = np.array([[-5.0, 2.5, 3.5], [15.0, 2.5, 3.5], [4.5, -2.0, 3.5], [4.5, 10.0, 3.5], [1.5, 6.5, 9.0]])
    directions = np.array([[1.0, 0.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, -1.0]])
    hits = dda_first_hit(occ, origins, directions)
    assert hits.index.tolist() == [1, 0, 1, 1, 4]
    assert hits.t.tolist() == [9.0, 3.5, 4.0, 14.0, 7.0]
    assert not hits.tie.any()
    check_against_reference(voxels, dims, origins, directions)


def test_grazing_rays_touch_both_layers():
    """A ray in a grid plane touches the voxels on both sides; the smallest index wins a tie."""
    voxels = np.array([[6, 2, 3], [4, 1, 3], [4, 2, 3], [9, 1, 2]])
    dims = (10, 8, 6)
    occ = build_occupancy(voxels, dims)
    origins = np.array([
        [-5.0, 2.0, 3.5],  # plane y = 2: rows y = 1 and y = 2
        [-5.0, 2.0, 3.0],  # edge y = 2, z = 3: four rows
        [-5.0, 3.0, 3.5],  # plane y = 3: rows y = 2 and y = 3
        [12.0, 1.0, 3.0],  # edge y = 1, z = 3, leftwards: rows y = 0..1, z = 2..3
        [5.0, 1.5, 3.5],   # starts on the plane x = 5 between two empty cells
    ])
    directions = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    hits = dda_first_hit(occ, origins, directions)
    assert hits.index.tolist() == [1, 1, 2, 3, 1]
    assert hits.t.tolist() == [9.0, 9.0, 9.0, 2.0, 0.0]
    assert hits.tie.all()
    check_against_reference(voxels, dims, origins, directions)
    # On the grid's boundary plane only the layer inside the grid exists.
    occ = build_occupancy([[3, 0, 0], [3, 7, 5]], dims)
    hits = dda_first_hit(occ, [[-1.0, 0.0, 0.5], [-1.0, 8.0, 6.0]], [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert hits.index.tolist() == [0, 1]
    assert hits.t.tolist() == [4.0, 4.0]
    assert hits.tie.tolist() == [False, False]


def test_one_voxel_scene():
    rng = np.random.default_rng(40)
    dims = (1, 1, 1)
    origins = rng.uniform(-2.0, 3.0, size=(300, 3))
    directions = rng.normal(size=(300, 3))
    directions[:50, 1:] = 0.0
    hits, _ = check_against_reference(np.array([[0, 0, 0]]), dims, origins, directions)
    assert (hits.index == 0).any()


def test_empty_voxel_set_misses_everything():
    rng = np.random.default_rng(41)
    occ = build_occupancy(np.zeros((0, 3), dtype=np.uint16), (16, 16, 16))
    assert occ.n_voxels == 0 and occ.n_bricks == 0
    hits = dda_first_hit(occ, rng.uniform(-5, 20, size=(100, 3)), rng.normal(size=(100, 3)))
    assert np.all(hits.index == -1) and np.all(np.isinf(hits.t))
    assert build_occupancy([], (4, 4, 4)).n_voxels == 0
    assert dda_first_hit(occ, np.zeros((0, 3)), np.zeros((0, 3))).index.shape == (0,)


def test_large_sparse_grid():
    """8192^3 cells: a dense grid would not fit in memory; the occupancy is O(N)."""
    rng = np.random.default_rng(42)
    dims = (8192, 8192, 8192)
    voxels = np.unique(rng.integers(0, 8192, size=(300, 3)), axis=0)
    occ = build_occupancy(voxels, dims)
    assert occ.nbytes < 64 * 1024
    n = 400
    # Rays from outside the grid aimed at occupied voxels, and random crossings.
    origins = rng.uniform(-1000.0, 9192.0, size=(n, 3))
    origins[:, rng.integers(0, 3)] = -500.0
    targets = voxels[rng.integers(0, len(voxels), size=n)] + rng.uniform(0.0, 1.0, size=(n, 3))
    targets[n // 2:] = rng.uniform(0.0, 8192.0, size=(n - n // 2, 3))
    hits, _ = check_against_reference(voxels, dims, origins, targets - origins)
    assert (hits.index[: n // 2] >= 0).all()


def test_index_refers_to_the_callers_order():
    rng = np.random.default_rng(43)
    dims = (32, 32, 32)
    voxels = random_voxels(rng, dims, 500)
    origins, directions = random_rays(rng, dims, 500)
    shuffled = rng.permutation(len(voxels))
    a = dda_first_hit(build_occupancy(voxels, dims), origins, directions)
    b = dda_first_hit(build_occupancy(voxels[shuffled], dims), origins, directions)
    hit = a.index >= 0
    assert hit.sum() > 100
    assert np.array_equal(a.voxel, b.voxel) and np.array_equal(a.t, b.t)
    assert np.array_equal(shuffled[b.index[hit]], a.index[hit])
    assert np.array_equal(voxels[a.index[hit]], a.voxel[hit])


def test_float32_and_integer_rays():
    occ = build_occupancy([[2, 2, 2]], (4, 4, 4))
    hits = dda_first_hit(occ, np.array([[-1, 2, 2]], dtype=np.int32), np.array([[1, 0, 0]], dtype=np.float32))
    assert isinstance(hits, DDAHits)
    assert hits.index[0] == 0 and hits.t[0] == 3.0 and hits.tie[0]
    assert hits.voxel.dtype == np.int32 and hits.index.dtype == np.int64


@pytest.mark.parametrize(
    "voxels, dims, message",
    [
        ([[0, 0, 4]], (4, 4, 4), "outside the grid"),
        ([[0, -1, 0]], (4, 4, 4), "outside the grid"),
        ([[0, 0]], (4, 4, 4), "shape"),
        ([[0.0, 0.0, 0.0]], (4, 4, 4), "integer"),
        ([[1, 2, 3], [0, 0, 0], [1, 2, 3]], (4, 4, 4), "rows 0 and 2"),
        ([[0, 0, 0]], (4, 4), "three integers"),
        ([[0, 0, 0]], (4, 0, 4), "1..65535"),
        ([[0, 0, 0]], (4, 65536, 4), "1..65535"),
    ],
)
def test_bad_voxels_and_dims(voxels, dims, message):
    with pytest.raises(InputError, match=message):
        build_occupancy(np.array(voxels), dims)


@pytest.mark.parametrize(
    "origins, directions, kwargs, message",
    [
        ([[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], {}, "non-zero"),
        ([[0.0, 0.0]], [[1.0, 0.0]], {}, "shape"),
        ([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], {}, "same shape"),
        ([[np.nan, 0.0, 0.0]], [[1.0, 0.0, 0.0]], {}, "finite"),
        ([[0.0, 0.0, 0.0]], [[np.inf, 0.0, 0.0]], {}, "finite"),
        ([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], {"t_max": np.nan}, "NaN"),
        ([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], {"t_max": [1.0, 2.0]}, "t_max"),
        ([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], {"t_min": np.nan}, "t_min"),
        ([["a", "b", "c"]], [[1.0, 0.0, 0.0]], {}, "real numbers"),
    ],
)
def test_bad_rays(origins, directions, kwargs, message):
    occ = build_occupancy([[0, 0, 0]], (4, 4, 4))
    with pytest.raises(InputError, match=message):
        dda_first_hit(occ, origins, directions, **kwargs)
    with pytest.raises(InputError, match="build_occupancy"):
        dda_first_hit(np.zeros((4, 4, 4)), [[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]])
