"""The OpenCL traversal kernels on PoCL: every ray against the DDA oracle, stack sizes, edge cases.

Disagreements with the float64 oracle are classified by
:func:`traversal.dda_agreement.compare_hits`; a test fails on any ``mismatch``
and when ties and slivers (the documented float32 limits) exceed 1 in 1000.
"""

import numpy as np
import pytest

from accel.oracle.dda import build_occupancy, dda_first_hit
from accel.util.errors import InputError
from accel.builders.kd import KD_BUILDERS
from accel.builders.trees import STRUCTURES, BuildOptions, build_tree
from accel.voxels.voxelize import VoxelGrid
from experiments.scene_input import resolve_scene
from traversal.camera import make_view
from traversal.cfg import LOOPS
from traversal.rays import camera_rays, secondary_rays
from traversal.tracer import Tracer
from traversal.dda_agreement import compare_hits
from traversal.frame import FrameOptions

pytest.importorskip("pyopencl")

SPP = 4


def assert_agrees(grid, origins, dirs, tmin, tmax, voxel, t, rare=True):
    """No mismatch; and, unless the rays were made to hit edges and corners, ties and slivers are rare."""
    oracle = dda_first_hit(build_occupancy(grid.positions, grid.dims), origins, dirs, tmax, tmin)
    agreement = compare_hits(origins, dirs, tmin, tmax, voxel, t, oracle)
    assert agreement.mismatch == 0, agreement.as_dict()
    if rare:
        assert agreement.tie + agreement.sliver <= max(1, agreement.total // 1000), agreement.as_dict()
    return agreement


@pytest.fixture(scope="module", params=[("builtin:blob", 64), ("builtin:room", 96), ("builtin:scan", 80),
                                        ("builtin:courtyard", 128)],
                ids=lambda p: p[0].split(":")[1])
def scene(request):
    return resolve_scene(request.param[0], request.param[1])


@pytest.fixture(scope="module")
def tracers(scene):
    return {s: Tracer(build_tree(scene.grid, s)) for s in STRUCTURES}


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("rays", ["primary", "shadow", "soft", "ao"])
def test_every_ray_of_a_frame_agrees_with_the_dda(scene, tracers, structure, rays):
    view = make_view(scene.scene, scene.grid.grid_to_world, scene.grid.dims, 64, 40)
    frame = FrameOptions(rays, spp=SPP if rays in ("soft", "ao") else None, seed=3)
    result = tracers[structure].trace(view, frame, repeats=0)
    if rays == "primary":
        dirs = camera_rays(view)
        origins = np.broadcast_to(view.eye, dirs.shape)
        tmax, voxel, t = np.inf, result.primary_voxel[:, :3], result.primary_t
        assert (voxel[:, 0] >= 0).any() and (voxel[:, 0] < 0).any()
    else:
        origins, dirs, tmax = secondary_rays(view, rays, result.options.spp, result.primary_voxel,
                                             result.primary_t, seed=3)
        traced = result.voxel[:, 3] == 1
        assert traced.any()
        origins, dirs, tmax, voxel, t = origins[traced], dirs[traced], tmax[traced], result.voxel[traced, :3], \
            result.t[traced]
    assert_agrees(scene.grid, origins, dirs, 0.0, tmax, voxel, t)


# The DAG runs the octree's kernel (its hits are the octree's, ray for ray: tests/test_svdag.py).  Shadow and
# soft-shadow builds differ from AO's in their sample block only, and every loop variant shares it: they are
# checked under -m slow (the default loop's hits of every ray type agree with the DDA above).
@pytest.mark.parametrize("structure", [s for s in STRUCTURES if s != "svdag"])
@pytest.mark.parametrize("rays", ["primary", pytest.param("shadow", marks=pytest.mark.slow),
                                  pytest.param("soft", marks=pytest.mark.slow), "ao"])
def test_every_loop_variant_gives_the_default_loops_hits_and_agrees_with_the_dda(scene, tracers, structure, rays):
    view = make_view(scene.scene, scene.grid.grid_to_world, scene.grid.dims, 40, 24)
    spp = SPP if rays in ("soft", "ao") else None
    results = {loop: tracers[structure].trace(view, FrameOptions(rays, spp=spp, seed=5, loop=loop), repeats=0,
                                              counters=True)
               for loop in LOOPS}
    base = results[LOOPS[0]]
    if rays == "primary":
        dirs = camera_rays(view)
        origins, tmax = np.broadcast_to(view.eye, dirs.shape), np.inf
    else:
        origins, dirs, tmax = secondary_rays(view, rays, base.options.spp, base.primary_voxel, base.primary_t, seed=5)
    for loop, result in results.items():
        voxel, t = (result.primary_voxel, result.primary_t) if rays == "primary" else (result.voxel, result.t)
        # The same hits, distances and traversal counts, ray for ray (and the same traced flags) ...
        np.testing.assert_array_equal(voxel, base.primary_voxel if rays == "primary" else base.voxel, err_msg=loop)
        np.testing.assert_array_equal(t, base.primary_t if rays == "primary" else base.t, err_msg=loop)
        np.testing.assert_array_equal(result.counters, base.counters, err_msg=loop)
        # ... which agree with the DDA.
        traced = slice(None) if rays == "primary" else voxel[:, 3] == 1
        tm = tmax if np.isscalar(tmax) else tmax[traced]
        assert_agrees(scene.grid, origins[traced], dirs[traced], 0.0, tm, voxel[traced, :3], t[traced])


def random_grid(seed, n=1500, dims=(32, 24, 28)):
    rng = np.random.default_rng(seed)
    flat = rng.choice(int(np.prod(dims)), size=n, replace=False)
    positions = np.stack(np.unravel_index(flat, dims), -1).astype(np.uint16)
    return VoxelGrid(positions, np.asarray(dims), np.eye(4), max(dims))


def random_rays(seed, dims, n=4000):
    rng = np.random.default_rng(seed)
    dims = np.asarray(dims, dtype=np.float32)
    origins = rng.uniform(-0.3, 1.3, (n, 3)).astype(np.float32) * dims
    dirs = rng.normal(size=(n, 3)).astype(np.float32)
    # A quarter with a zero component, some exactly axis-parallel, some from integer lattice points.
    dirs[: n // 4, rng.integers(0, 3)] = 0.0
    dirs[n // 4: n // 4 + n // 10] = np.eye(3, dtype=np.float32)[rng.integers(0, 3, n // 10)] * \
        rng.choice([-1.0, 1.0], (n // 10, 1)).astype(np.float32)
    origins[-n // 10:] = np.floor(origins[-n // 10:])
    return origins, dirs


@pytest.mark.parametrize("structure", STRUCTURES)
def test_random_voxels_and_random_rays_agree_for_every_stack_size(structure):
    for seed in range(3):
        grid = random_grid(seed)
        tracer = Tracer(build_tree(grid, structure))
        origins, dirs = random_rays(seed, grid.dims)
        tmax = np.where(np.arange(len(dirs)) % 3 == 0, np.float32(12.0), np.float32(np.inf))
        results = [tracer.trace_rays(origins, dirs, 0.0, tmax, stack_size=s) for s in (1, 4, 8)]
        for voxel, t, _ in results[1:]:
            np.testing.assert_array_equal(voxel, results[0][0])
            np.testing.assert_array_equal(t, results[0][1])
        voxel, t = results[0][:2]
        lattice = np.all(origins == np.floor(origins), axis=1)
        assert_agrees(grid, origins[~lattice], dirs[~lattice], 0.0, tmax[~lattice], voxel[~lattice], t[~lattice])
        # Rays from voxel corners touch up to eight voxels at t = 0: ties and slivers by construction.
        lattice_agreement = assert_agrees(grid, origins[lattice], dirs[lattice], 0.0, tmax[lattice],
                                          voxel[lattice], t[lattice], rare=False)
        assert lattice_agreement.sliver > 0


@pytest.mark.parametrize("structure", STRUCTURES)
def test_loop_variants_trace_given_rays_like_the_default_for_every_stack_size(structure):
    # A one-entry stack restarts often: while-while's descent and persistent threads' loop go through restarts.
    grid = random_grid(7, n=3000)
    tracer = Tracer(build_tree(grid, structure))
    origins, dirs = random_rays(7, grid.dims, n=3000)
    tmax = np.where(np.arange(len(dirs)) % 3 == 0, np.float32(12.0), np.float32(np.inf))
    for stack_size in (1, 8):
        base = tracer.trace_rays(origins, dirs, 0.0, tmax, stack_size=stack_size, counters=True)
        assert stack_size > 1 or base[2][:, 6].sum() > 0, "a one-entry stack should have to restart"
        for loop in LOOPS[1:]:
            got = tracer.trace_rays(origins, dirs, 0.0, tmax, stack_size=stack_size, counters=True, loop=loop)
            for a, b in zip(got, base):
                np.testing.assert_array_equal(a, b, err_msg=f"{loop}, stack of {stack_size}")


@pytest.mark.parametrize("builder", KD_BUILDERS)
def test_kd_empty_leaves_trace_like_the_dda_for_every_stack_size(builder):
    # Two clusters in a mostly empty grid: the KD tree cuts off the space around them with empty leaves (and,
    # built over the grid's cube, the cube's space beyond the grid).
    rng = np.random.default_rng(4)
    dims = (48, 40, 44)
    positions = np.unique(np.concatenate([rng.integers(0, 9, (300, 3)) + [4, 20, 6],
                                          rng.integers(0, 7, (200, 3)) + [33, 3, 30]]), axis=0)
    grid = VoxelGrid(positions.astype(np.uint16), np.asarray(dims), np.eye(4), max(dims))
    tree = build_tree(grid, "kd", BuildOptions(kd=builder))
    assert tree.stats["empty_leaves"] > 0 and tree.stats["builder"] == builder
    tracer = Tracer(tree)
    origins, dirs = random_rays(4, dims)
    results = [tracer.trace_rays(origins, dirs, stack_size=s, counters=True) for s in (1, 4, 8)]
    for voxel, t, _ in results[1:]:
        np.testing.assert_array_equal(voxel, results[0][0])
        np.testing.assert_array_equal(t, results[0][1])
    voxel, t, counts = results[0]
    assert counts[:, 6].sum() > 0, "a one-entry stack should have to restart"
    lattice = np.all(origins == np.floor(origins), axis=1)
    assert_agrees(grid, origins[~lattice], dirs[~lattice], 0.0, np.inf, voxel[~lattice], t[~lattice])
    assert_agrees(grid, origins[lattice], dirs[lattice], 0.0, np.inf, voxel[lattice], t[lattice], rare=False)


def test_kd_trees_of_the_frame_scenes_have_empty_leaves(tracers):
    # So that the frame tests above trace through empty leaves too.
    assert tracers["kd"].tree.stats["empty_leaves"] > 0


@pytest.mark.parametrize("structure", STRUCTURES)
def test_short_stacks_restart_and_still_find_the_first_voxel(structure):
    grid = random_grid(9, n=6000, dims=(48, 48, 48))
    tracer = Tracer(build_tree(grid, structure))
    origins, dirs = random_rays(9, grid.dims, n=2000)
    voxel, t, counts = tracer.trace_rays(origins, dirs, stack_size=1, counters=True)
    assert counts[:, 6].sum() > 0, "a one-entry stack should have to restart"
    assert_agrees(grid, origins, dirs, 0.0, np.inf, voxel, t, rare=False)


def single_voxel_tracer(structure, position=(3, 4, 5), dims=(8, 8, 8)):
    grid = VoxelGrid(np.array([position], dtype=np.uint16), np.asarray(dims), np.eye(4), max(dims))
    return grid, Tracer(build_tree(grid, structure))


@pytest.mark.parametrize("structure", STRUCTURES)
def test_edge_cases_of_a_one_voxel_scene(structure):
    grid, tracer = single_voxel_tracer(structure)
    origins = np.array([
        [3.5, 4.5, 5.5],    # inside the voxel: hit at t = 0
        [-2.0, 4.5, 5.5],   # axis-parallel, straight at it
        [-2.0, 4.5, 5.5],   # axis-parallel, away from it: a miss
        [3.5, -1.0, 5.0],   # grazing: runs along the voxel's z = 5 face
        [0.0, 0.0, 0.0],    # misses everything
        [3.5, 4.5, 9.0],    # starts outside the grid, comes back in
    ], dtype=np.float32)
    dirs = np.array([[0.3, -0.2, 0.1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float32)
    voxel, t, _ = tracer.trace_rays(origins, dirs)
    assert voxel[0].tolist() == [3, 4, 5] and t[0] == 0.0
    assert voxel[1].tolist() == [3, 4, 5] and t[1] == pytest.approx(5.0)
    assert voxel[2, 0] == -1 and np.isinf(t[2])
    assert voxel[3].tolist() == [3, 4, 5] and t[3] == pytest.approx(5.0)
    assert voxel[4, 0] == -1
    assert voxel[5].tolist() == [3, 4, 5] and t[5] == pytest.approx(3.0)
    assert_agrees(grid, origins, dirs, 0.0, np.inf, voxel, t)


def test_pixels_with_no_primary_hit_trace_no_secondary_rays(scene, tracers):
    view = make_view(scene.scene, scene.grid.grid_to_world, scene.grid.dims, 24, 16)
    result = tracers["bvh"].trace(view, FrameOptions("ao", spp=2), repeats=0)
    missed = np.repeat(result.primary_voxel[:, 0] < 0, 2)
    assert np.all(result.voxel[missed, 3] == 0) and np.all(result.voxel[~missed, 3] == 1)


@pytest.mark.parametrize("loop", [LOOPS[0], "persistent"])
@pytest.mark.parametrize("rays", ["primary", "shadow", "soft", "ao"])
def test_host_regenerates_the_kernels_rays_bit_for_bit(rays, loop):
    # Persistent threads make each ray from their work-group's queue, not from their own pixel.
    src = resolve_scene("builtin:room", 64)
    tracer = Tracer(build_tree(src.grid, "octree"))
    view = make_view(src.scene, src.grid.grid_to_world, src.grid.dims, 40, 24)
    frame = FrameOptions(rays, spp=SPP if rays in ("soft", "ao") else None, seed=11, loop=loop)
    result = tracer.trace(view, frame, repeats=0, store_rays=True)
    if rays == "primary":
        dirs, tmax = camera_rays(view), np.inf
        origins = np.broadcast_to(view.eye, dirs.shape)
        kept = slice(None)
    else:
        origins, dirs, tmax = secondary_rays(view, rays, result.options.spp, result.primary_voxel, result.primary_t,
                                             seed=11)
        kept = result.voxel[:, 3] == 1
        tmax = tmax[kept]
    np.testing.assert_array_equal(result.ray_origin[kept, :3].view(np.uint32),
                                  np.ascontiguousarray(origins[kept]).view(np.uint32))
    np.testing.assert_array_equal(result.ray_direction[kept, :3].view(np.uint32),
                                  np.ascontiguousarray(dirs[kept]).view(np.uint32))
    np.testing.assert_array_equal(result.ray_direction[kept, 3], np.broadcast_to(tmax, result.ray_direction[kept, 3].shape))


def test_counters_do_not_change_the_hits(scene, tracers):
    view = make_view(scene.scene, scene.grid.grid_to_world, scene.grid.dims, 32, 20)
    for structure, tracer in tracers.items():
        plain = tracer.trace(view, FrameOptions("soft", spp=2), repeats=0)
        counted = tracer.trace(view, FrameOptions("soft", spp=2), repeats=0, counters=True)
        np.testing.assert_array_equal(plain.voxel, counted.voxel)
        np.testing.assert_array_equal(plain.t, counted.t)
        assert counted.counters[counted.voxel[:, 3] == 1, 0].mean() > 0


def test_unknown_device_and_missing_platform_are_clear_errors(monkeypatch):
    import pyopencl as cl

    from traversal.devices import choose_device

    with pytest.raises(InputError, match="no OpenCL device matches 'no-such-gpu'; available: "):
        choose_device("no-such-gpu")
    monkeypatch.setattr(cl, "get_platforms", lambda: [])
    with pytest.raises(InputError, match="pip install"):
        choose_device()


@pytest.mark.parametrize("structure", STRUCTURES)
def test_soft_shadows_in_the_hemisphere_about_the_light_agree_with_the_dda(scene, tracers, structure):
    # The study's soft shadows, with the light moved: rays as the Python mirror makes them, hits as the DDA's.
    view = make_view(scene.scene, scene.grid.grid_to_world, scene.grid.dims, 48, 32, light="eye")
    frame = FrameOptions("soft", spp=SPP, seed=4, light="eye", soft_light="hemisphere")
    result = tracers[structure].trace(view, frame, repeats=0)
    origins, dirs, tmax = secondary_rays(view, "soft", SPP, result.primary_voxel, result.primary_t, seed=4,
                                         soft_light="hemisphere")
    traced = result.voxel[:, 3] == 1
    assert traced.any()
    # Each ray is as long as the way to the light, and leaves the hit's side of the plane facing it.
    to_light = view.light - origins[traced]
    np.testing.assert_allclose(np.linalg.norm(dirs[traced], axis=1), np.linalg.norm(to_light, axis=1), rtol=1e-5)
    assert np.all((dirs[traced] * to_light).sum(axis=1) >= -1e-3 * (to_light ** 2).sum(axis=1))
    assert_agrees(scene.grid, origins[traced], dirs[traced], 0.0, tmax[traced], result.voxel[traced, :3],
                  result.t[traced])


def test_a_point_light_at_the_eye_lights_every_primary_hit(scene, tracers):
    # The camera sees each primary hit, so the way from the hit back to the eye is free.
    view = make_view(scene.scene, scene.grid.grid_to_world, scene.grid.dims, 48, 32, light="eye")
    np.testing.assert_array_equal(view.light, view.eye)
    for structure in STRUCTURES:
        result = tracers[structure].trace(view, FrameOptions("shadow", light="eye"), repeats=0)
        traced = result.voxel[:, 3] == 1
        assert traced.sum() > 100
        blocked = (result.voxel[traced, 0] >= 0).mean()
        assert blocked <= 0.002, (structure, blocked)
