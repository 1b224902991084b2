"""``voxtrace bench trace``: the kernels' rays/s against Embree and the DDA, same scene, same rays.

Embree (through ``embreex``, the optional ``bench`` extra) traces the very
rays the kernels traced, regenerated on the host, against two triangles per
exposed voxel face; the DDA (:mod:`accel.oracle.dda`) traces them too.  Kernel times
are device times of the measured pass, Embree times wall-clock times of its
query (both the median of ``repeats``, after a warm-up); the DDA's is one
call's wall-clock time.
"""

import os
import time

import numba
import numpy as np

from accel.oracle.dda import build_occupancy, dda_first_hit
from accel.voxels.exposed_faces import exposed_face_triangles
from accel.builders.trees import STRUCTURES, build_tree
from experiments.scene_input import resolve_scene
from traversal.camera import make_view
from traversal.lane_maps import get_lane_map
from traversal.ray_types import RAY_TYPES, samples_for
from traversal.rays import camera_rays, secondary_rays
from traversal.frame import FrameOptions
from traversal.tracer import Tracer

TARGET = 1.0
"""BVH primary rays/s over Embree's: the target of issue 3."""


def _embree(triangles):
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        return None
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, triangles)
    # embreex commits (builds its BVH) on the first query: do that outside the timings.
    scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
    return scene


def _rays_of(result, view):
    if result.voxel is None:
        dirs = camera_rays(view)
        return np.broadcast_to(view.eye, dirs.shape).copy(), dirs, np.full(len(dirs), np.inf, np.float32)
    o, d, tmax = secondary_rays(view, result.rays, result.options.spp, result.primary_voxel, result.primary_t)
    traced = result.voxel[:, 3] == 1
    return o[traced], d[traced], tmax[traced]


def run_trace_benchmark(scene, res=512, width=640, height=360, spp=8, repeats=3, device=None, scenes=None,
                        rays=RAY_TYPES, lane_map=None):
    """Run the benchmark and print its table (see the module docstring); the kernels launch with
    ``lane_map`` (:mod:`traversal.lane_maps`, default the default map)."""
    lanes = get_lane_map(lane_map)
    src = resolve_scene(scene, res, scenes)
    grid = src.grid
    triangles = exposed_face_triangles(grid.positions)
    t0 = time.perf_counter()
    embree = _embree(triangles)
    embree_build = time.perf_counter() - t0
    occupancy = build_occupancy(grid.positions, grid.dims)
    print(f"scene {scene} at {res}: {len(grid)} voxels, {len(triangles)} exposed-face triangles; "
          f"image {width} x {height}, {spp} rays per pixel for soft and ao, lane map {lanes.name}")
    if embree is None:
        print("embreex is not installed (pip install -e '.[bench]'): no Embree column")
    else:
        print(f"Embree scene built in {embree_build:.2f} s")
    tracers = {s: Tracer(build_tree(grid, s), device) for s in STRUCTURES}
    info = next(iter(tracers.values())).device_info
    view = make_view(src.scene, grid.grid_to_world, grid.dims, width, height)
    print(f"cores: kernels {info.compute_units} ({info.label}), Embree 1 (embreex calls rtcIntersect1 "
          f"serially), DDA {numba.get_num_threads()} (numba), of {os.cpu_count()}")
    header = f"{'rays':8s} {'count':>9s} " + " ".join(f"{s + ' Mr/s':>12s}" for s in STRUCTURES)
    print("\n" + header + f" {'Embree Mr/s':>12s} {'bvh/Embree':>11s} {'DDA Mr/s':>9s}")
    bvh_primary_ratio = None
    for ray_type in rays:
        per = {}
        result = None
        for s, tracer in tracers.items():
            result = tracer.trace(view, FrameOptions(ray_type, samples_for(ray_type, spp), lane_map=lanes.name),
                                  repeats=repeats)
            per[s] = result.n_rays / result.median_seconds
        o, d, tmax = _rays_of(result, view)
        line = f"{ray_type:8s} {len(o):9d} " + " ".join(f"{per[s] / 1e6:12.2f}" for s in STRUCTURES)
        if embree is not None:
            dists = np.where(np.isfinite(tmax), tmax, np.float32(1e30)).astype(np.float32)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                embree.run(o, d, dists=dists)
                times.append(time.perf_counter() - t0)
            embree_rate = len(o) / float(np.median(times))
            ratio = per["bvh"] / embree_rate
            if ray_type == "primary":
                bvh_primary_ratio = ratio
            line += f" {embree_rate / 1e6:12.2f} {ratio:11.2f}"
        else:
            line += f" {'-':>12s} {'-':>11s}"
        t0 = time.perf_counter()
        dda_first_hit(occupancy, o, d, tmax)
        line += f" {len(o) / (time.perf_counter() - t0) / 1e6:9.2f}"
        print(line)
    if bvh_primary_ratio is not None:
        verdict = "ok" if bvh_primary_ratio >= TARGET else "MISSED"
        print(f"\nBVH primary rays/s / Embree's: {bvh_primary_ratio:.2f} (target >= {TARGET})  {verdict}")
