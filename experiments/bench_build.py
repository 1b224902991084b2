"""``voxtrace bench build``: the voxeliser and the builders against floors measured in the same run,
and the peak resident memory of every stage.

Absolute times on shared machines mean little, so every time is a ratio
against a peer measured in the same run: each builder against ``np.sort`` of
the grid's own Morton keys, the voxeliser against trimesh's own voxeliser on
the same mesh at the same resolution.  The builders and the sort run on one
thread, and their ratio is of CPU seconds (the process's, the kernel's work
for it included), which other processes on a shared machine do not inflate
as they do wall seconds; both are printed.

The floor's keys are stated as they are.  Voxel files and grids store the
voxels in Morton order, so the stored keys are already sorted (strictly
increasing), and ``np.sort`` of sorted keys measures how adaptive the
library's sort is rather than a unit of work: numpy's vectorised quicksort is
not adaptive, a radix or merge sort would be close to a copy.  So both times
are printed, and the ratios use the sort of the same keys in a seeded random
order: the cost of ordering N keys from scratch on this CPU, what the
targets (k sorts per build) mean.

Every stage runs in a fresh process (``spawn``): voxelising the mesh (and
writing the voxel file), the floor, and each structure's build (and writing
its tree file).  The process holds the stage's inputs, compiles its code on
a small input, has its peak resident set reset (Linux ``clear_refs``; where
that is not allowed, the peak is the process's whole-life peak) and runs the
stage; the report gives the peak resident set during the stage and its
growth over the resident set just before it (the stage's own working
memory), both in MiB and in bytes per voxel.
"""

import multiprocessing as mp
import os
import queue as queues
import re
import resource
import statistics
import tempfile
import time
import traceback

import numba
import numpy as np
import psutil

from accel.util.errors import InputError, OptionError

BUILDER_TARGETS = {"octree": 2.0, "bvh": 4.0, "kd": 10.0}
"""Builder time / sort time targets of issue 2."""

VOXELISER_TARGET = 0.1
"""Voxeliser time / trimesh voxeliser time target."""

_MIB = 1 << 20


def _reset_peak():
    """Reset this process's peak resident set; whether the kernel allowed it."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _peak_bytes():
    """Peak resident set of this process (since the last reset), in bytes."""
    try:
        with open("/proc/self/status") as f:
            return int(re.search(r"VmHWM:\s+(\d+) kB", f.read()).group(1)) * 1024
    except (OSError, AttributeError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _measure(fn, repeat):
    """Run ``fn`` ``repeat`` times; (result of the last run, median (wall, CPU) seconds, peak bytes, bytes before).

    CPU seconds are this process's (all its threads, the kernel's work for
    it included): on a shared machine they do not count the time other
    processes hold the cores.  The peak is that of the first run, whose
    result is dropped before the next run starts, so that no run holds two
    results.
    """
    wall, cpu = [], []
    peak = before = 0
    result = None
    for k in range(repeat):
        result = None
        if k == 0:
            _reset_peak()
            before = psutil.Process().memory_info().rss
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if k == 0:
            peak = _peak_bytes()
    return result, (statistics.median(wall), statistics.median(cpu)), peak, before


def _stage_voxelise(scene, scenes, res, repeat, path):
    from accel.files.voxel_files import save_voxels
    from accel.scenes.description import load_scene
    from accel.voxels.voxelize import voxelize

    mesh = load_scene(scene, scene_dir=scenes).mesh()
    voxelize(mesh, min(res, 64))
    grid, secs, peak, before = _measure(lambda: voxelize(mesh, res), repeat)
    out = {"voxelise": (secs, peak, before), "voxels": len(grid), "triangles": int(mesh.triangles.shape[0]),
           "dims": [int(d) for d in grid.dims]}
    _, secs, peak, before = _measure(lambda: save_voxels(grid, path), 1)
    out["write voxels"] = (secs, peak, before)
    return out


def _shuffled_sort_seconds(positions, repeat):
    """Median CPU seconds of ``np.sort`` of the positions' Morton keys in a seeded random order."""
    from accel.voxels.morton import morton_encode

    keys = morton_encode(positions)
    np.random.default_rng(0).shuffle(keys)
    return _measure(lambda: np.sort(keys), repeat)[1][1]


def _stage_floor(path, repeat):
    from accel.files.voxel_files import load_voxels
    from accel.voxels.morton import morton_encode

    positions = load_voxels(path).positions
    keys = morton_encode(positions)
    strictly = bool(np.all(keys[1:] > keys[:-1]))
    stored = _measure(lambda: np.sort(keys), repeat)[1][1]
    keys = None  # not held beside the shuffled copy
    return {"stored": stored, "shuffled": _shuffled_sort_seconds(positions, repeat), "strictly_increasing": strictly}


def _stage_build(path, structure, repeat, tree_path):
    from accel.builders.trees import build_tree
    from accel.files.tree_files import save_tree
    from accel.files.voxel_files import load_voxels
    from accel.voxels.voxelize import VoxelGrid

    grid = load_voxels(path)
    build_tree(VoxelGrid(grid.positions[:1024].copy(), grid.dims, grid.grid_to_world, grid.resolution), structure)
    # The floor again, in this process just before the build: a shared machine's memory bandwidth
    # and caches change from minute to minute, and the sort feels that as the builders do.
    sort_s = _shuffled_sort_seconds(grid.positions, repeat)
    tree, secs, peak, before = _measure(lambda: build_tree(grid, structure), repeat)
    out = {"build": (secs, peak, before), "sort": sort_s, "nodes": len(tree.nodes),
           "leaf_words": int(tree.leaves.size)}
    _, secs, peak, before = _measure(lambda: save_tree(tree, tree_path), 1)
    out["write"] = (secs, peak, before)
    return out


def _stage_merge(path, repeat):
    """The octree of the voxels, then its identical subtrees merged (:func:`accel.builders.svdag.build_svdag`)."""
    from accel.builders.octree import build_octree
    from accel.builders.svdag import build_svdag
    from accel.files.voxel_files import load_voxels

    grid = load_voxels(path)
    nodes, leaves, root, _, _ = build_octree(grid.positions, grid.dims)
    small = build_octree(grid.positions[:1024].copy(), grid.dims)
    build_svdag(*small[:3])
    sort_s = _shuffled_sort_seconds(grid.positions, repeat)
    dag, secs, peak, before = _measure(lambda: build_svdag(nodes, leaves, root), repeat)
    return {"merge": (secs, peak, before), "sort": sort_s, "stats": dag.statistics(nodes, leaves)}


def _child(fn, args, results):
    try:
        results.put(("ok", fn(*args)))
    except InputError as err:
        results.put(("input", str(err)))
    except BaseException:  # a bug: the parent raises it with this traceback
        results.put(("error", traceback.format_exc()))


def in_fresh_process(stage, fn, *args):
    """``fn(*args)`` in a fresh spawned process; its result.

    Raises
    ------
    InputError
        If ``fn`` raised one, or the process was killed (as for memory) or
        died: naming ``stage``.
    RuntimeError
        With the process's traceback, if ``fn`` raised anything else.
    """
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    proc = ctx.Process(target=_child, args=(fn, args, results))
    proc.start()
    while True:
        try:
            status, value = results.get(timeout=1.0)
            break
        except queues.Empty:
            if not proc.is_alive():
                proc.join()
                cause = (f"killed by signal {-proc.exitcode}" if proc.exitcode < 0
                         else f"exit status {proc.exitcode}")
                hint = ": out of memory? try a lower {resolution}" if proc.exitcode == -9 else ""
                raise OptionError("bench build: the {stage} stage's process died ({cause})" + hint,
                                  stage=stage, cause=cause) from None
    proc.join()
    if status == "input":
        raise InputError(value)
    if status != "ok":
        raise RuntimeError(f"bench build: the {stage} stage failed:\n{value}")
    return value


def _row(name, times, peak, before, n, ratio=""):
    grown = max(peak - before, 0)
    return (f"{name:14s} {times[0]:7.3f} {times[1]:7.3f} {ratio:21s} "
            f"{peak / _MIB:9.1f} {peak / n:7.1f} {grown / _MIB:9.1f} {grown / n:7.1f}")


def run_build_benchmark(scene, res, scenes=None, repeat=3, min_voxels=5_000_000, peer_res=256):
    """Run the benchmark and print its table.

    Parameters
    ----------
    scene : str
        Scene spec or mesh path (see :func:`accel.scenes.description.load_scene`).
    res : int
        Resolution of the voxeliser and builder measurements.
    scenes : str, optional
        Scene folder for relative mesh paths.
    repeat : int
        Runs per measurement; medians are reported (the peak memory is the first run's).
    min_voxels : int
        Smallest voxel count accepted for the builder measurements.
    peer_res : int
        Resolution of the comparison with trimesh's voxeliser; 0 leaves it out.
    """
    from accel.builders.trees import TRAVERSAL_KERNELS
    from accel.scenes.description import load_scene
    from accel.voxels.voxelize import check_resolution

    if repeat < 1:
        raise OptionError("{repeat} must be at least 1, got {value}", value=repeat)
    if peer_res < 0:
        raise OptionError("{peer_res} must be 0 (no trimesh comparison) or a resolution, got {value}", value=peer_res)
    check_resolution(res)
    mesh = load_scene(scene, scene_dir=scenes).mesh()  # a bad scene fails here, before any process starts
    resets = _reset_peak()
    with tempfile.TemporaryDirectory(prefix="voxtrace-bench-") as tmp:
        vox_path = os.path.join(tmp, "voxels.parquet")
        vox = in_fresh_process("voxelise", _stage_voxelise, scene, scenes, res, repeat, vox_path)
        n = vox["voxels"]
        if n < min_voxels:
            raise OptionError("{spec} at resolution {res} gives {n} voxels, fewer than {min_voxels} {least}; "
                              "raise {resolution}", spec=scene, res=res, n=n, least=min_voxels)
        print(f"scene {scene}: {vox['triangles']} triangles, resolution {res}, {n} voxels, "
              f"grid {' x '.join(str(d) for d in vox['dims'])}")
        print(f"threads: voxeliser {numba.get_num_threads()} (numba), builders 1, np.sort 1; "
              f"{os.cpu_count()} cores; medians of {repeat} runs")
        floor = in_fresh_process("floor", _stage_floor, vox_path, repeat)
        order = "strictly increasing" if floor["strictly_increasing"] else "NOT sorted"
        print(f"\nfloor: np.sort of the grid's {n} uint64 Morton keys, CPU seconds: as stored ({order}, as voxel "
              f"files keep them) {floor['stored']:.3f} s; shuffled (seeded) {floor['shuffled']:.3f} s.")
        print("Ratios use the shuffled keys: ordering N keys from scratch is the unit of work the targets "
              "count in;\nthe sort of already sorted keys measures how adaptive np.sort is, not the CPU. "
              "Each build's ratio is to the\nshuffled sort timed again in its own process just before it "
              "(sort s).")
        print(f"\n{'stage':14s} {'wall s':>7s} {'CPU s':>7s} {'sort s':>6s} {'CPU / sort':14s} "
              f"{'peak MiB':>9s} {'B/voxel':>7s} {'+MiB':>9s} {'B/voxel':>7s}")
        for name in ("voxelise", "write voxels"):
            print(_row(name, *vox[name], n))
        # The DAG's build is the octree's and the merge, measured on its own below; the wide BVHs' the BVH's and
        # a collapse.
        for structure in (s for s in TRAVERSAL_KERNELS if s in BUILDER_TARGETS):
            tree_path = os.path.join(tmp, f"{structure}.parquet")
            out = in_fresh_process(f"{structure} build", _stage_build, vox_path, structure, repeat, tree_path)
            os.remove(tree_path)
            times, peak, before = out["build"]
            ratio = times[1] / out["sort"]
            verdict = "ok" if ratio <= BUILDER_TARGETS[structure] else "MISSED"
            print(_row(f"{structure} build", times, peak, before, n,
                       f"{out['sort']:6.3f} {ratio:5.2f} <= {BUILDER_TARGETS[structure]:<4}") + f"  {verdict}")
            print(_row(f"{structure} write", *out["write"], n))
        out = in_fresh_process("svdag merge", _stage_merge, vox_path, repeat)
        times, peak, before = out["merge"]
        print(_row("svdag merge", times, peak, before, n, f"{out['sort']:6.3f} {times[1] / out['sort']:5.2f}")
              + "  (no target)")
        dag = out["stats"]
        print(f"sparse voxel DAG of the octree: {dag['nodes']:,} of its {dag['octree_nodes']:,} nodes "
              f"({dag['nodes'] / dag['octree_nodes']:.1%}), {dag['leaf_words']:,} of its {dag['octree_leaf_words']:,} "
              f"leaf words ({dag['leaf_words'] / dag['octree_leaf_words']:.1%}), {dag['bytes'] / _MIB:.1f} of "
              f"{dag['octree_bytes'] / _MIB:.1f} MiB ({dag['bytes'] / dag['octree_bytes']:.1%})")
    print("CPU s: the stage process's CPU time (the voxeliser's over its threads); peak: the stage's peak "
          "resident set;\n+: its growth over what the process held before the stage (its inputs)"
          + ("" if resets else " (peaks are whole-process: this kernel refused clear_refs)"))

    if peer_res == 0:
        return
    import trimesh

    from accel.voxels.voxelize import fit_grid, voxelize_triangles

    tris = mesh.triangles
    wall = vox["voxelise"][0][0]
    print(f"\nvoxeliser at {res}: {wall:.3f} s, {tris.shape[0] / wall:,.0f} triangles/s")
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    fit = fit_grid(tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0), peer_res)
    voxelize_triangles(tris, fit_grid(tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0), 16))
    ours = _measure(lambda: voxelize_triangles(tris, fit), repeat)[1][0]
    t0 = time.perf_counter()
    tm.voxelized(pitch=fit.voxel_size)
    theirs = time.perf_counter() - t0
    ratio = ours / theirs
    verdict = "ok" if ratio <= VOXELISER_TARGET else "MISSED"
    print(f"voxeliser vs trimesh.voxelized (subdivide) at {peer_res}: {ours:.3f} s vs {theirs:.3f} s, "
          f"ratio {ratio:.4f} (target <= {VOXELISER_TARGET})  {verdict}")
