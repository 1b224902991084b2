"""``voxtrace bench build``: the voxeliser and the builders against floors measured in the same run.

Absolute times on shared machines mean little, so every figure is a ratio
against a peer measured in the same process: each builder against ``np.sort``
of as many uint64 keys as there are voxels, the voxeliser against trimesh's
own voxeliser on the same mesh at the same resolution.  Peak memory of each
builder is measured in a fresh process, as the growth of its peak resident
set over the resident set just before the build (input positions loaded,
builder compiled).
"""

import multiprocessing as mp
import os
import resource
import statistics
import tempfile
import time

import numba
import numpy as np
import psutil

from accel.util.errors import InputError
from accel.scenes.description import load_scene
from accel.builders.trees import STRUCTURES, build_tree
from accel.voxels.voxelize import VoxelGrid, fit_grid, voxelize, voxelize_triangles

TARGETS = {"octree": 2.0, "bvh": 4.0, "kd": 10.0}
"""Builder time / sort time targets of issue 2."""

VOXELISER_TARGET = 0.1
"""Voxeliser time / trimesh voxeliser time target."""


def _median_seconds(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _peak_build_bytes(path, dims, structure, queue):
    positions = np.load(path)
    small = VoxelGrid(positions[:1024].copy(), dims, np.eye(4), int(max(dims)))
    build_tree(small, structure)
    grid = VoxelGrid(positions, dims, np.eye(4), int(max(dims)))
    before = psutil.Process().memory_info().rss
    build_tree(grid, structure)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    queue.put(max(peak - before, 0))


def peak_build_bytes(grid, structure):
    """Peak extra resident memory of building ``structure`` over ``grid``, in bytes (fresh process)."""
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "positions.npy")
        np.save(path, grid.positions)
        queue = ctx.Queue()
        proc = ctx.Process(target=_peak_build_bytes, args=(path, grid.dims, structure, queue))
        proc.start()
        result = queue.get()
        proc.join()
    return result


def run_build_benchmark(scene, res, scenes=None, repeat=3, min_voxels=5_000_000, peer_res=256):
    """Run the benchmark and print its table.

    Parameters
    ----------
    scene : str
        Scene spec (see :func:`accel.scenes.description.load_scene`).
    res : int
        Resolution of the voxeliser and builder measurements.
    scenes : str, optional
        Scene folder for relative mesh paths.
    repeat : int
        Runs per measurement; medians are reported.
    min_voxels : int
        Smallest voxel count accepted for the builder measurements.
    peer_res : int
        Resolution of the comparison with trimesh's voxeliser.
    """
    if repeat < 1:
        raise InputError(f"--repeat must be at least 1, got {repeat}")
    mesh = load_scene(scene, scene_dir=scenes).mesh()
    tris = mesh.triangles
    voxelize(mesh, min(res, 64))
    vox_s = _median_seconds(lambda: voxelize(mesh, res), repeat)
    grid = voxelize(mesh, res)
    n = len(grid)
    if n < min_voxels:
        raise InputError(f"{scene} at resolution {res} gives {n} voxels, fewer than --min-voxels "
                         f"{min_voxels}; raise --res")
    print(f"scene {scene}: {tris.shape[0]} triangles, resolution {res}, {n} voxels, "
          f"grid {' x '.join(str(int(d)) for d in grid.dims)}")
    print(f"threads: voxeliser {numba.get_num_threads()} (numba), builders 1, np.sort 1; "
          f"{os.cpu_count()} cores; medians of {repeat} runs")

    keys = np.random.default_rng(0).integers(0, 2**63, n, dtype=np.uint64)
    sort_s = _median_seconds(lambda: np.sort(keys), repeat)
    print(f"\nfloor: np.sort of {n} uint64 keys: {sort_s:.3f} s")
    print(f"{'builder':8s} {'seconds':>8s} {'/ sort':>7s} {'target':>7s} {'peak MiB':>9s} {'B/voxel':>8s}")
    for structure in STRUCTURES:
        build_tree(VoxelGrid(grid.positions[:1024].copy(), grid.dims, grid.grid_to_world, res), structure)
        secs = _median_seconds(lambda: build_tree(grid, structure), repeat)
        peak = peak_build_bytes(grid, structure)
        ratio = secs / sort_s
        verdict = "ok" if ratio <= TARGETS[structure] else "MISSED"
        print(f"{structure:8s} {secs:8.3f} {ratio:7.2f} {'<= ' + str(TARGETS[structure]):>7s} "
              f"{peak / 2**20:9.1f} {peak / n:8.1f}  {verdict}")

    print(f"\nvoxeliser at {res}: {vox_s:.3f} s, {tris.shape[0] / vox_s:,.0f} triangles/s")
    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    fit = fit_grid(tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0), peer_res)
    ours = _median_seconds(lambda: voxelize_triangles(tris, fit), repeat)
    t0 = time.perf_counter()
    tm.voxelized(pitch=fit.voxel_size)
    theirs = time.perf_counter() - t0
    ratio = ours / theirs
    verdict = "ok" if ratio <= VOXELISER_TARGET else "MISSED"
    print(f"voxeliser vs trimesh.voxelized (subdivide) at {peer_res}: {ours:.3f} s vs {theirs:.3f} s, "
          f"ratio {ratio:.4f} (target <= {VOXELISER_TARGET})  {verdict}")
