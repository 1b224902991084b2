"""``voxtrace run``: a study, cell by cell, resumable, then its report.

A job (:mod:`experiments.cells`) times the plain kernel on the device, then
traces the frame once per cache preset and simulates it at every SIMD width
of the study.  Its cells are written atomically after the job's datasets are
in place, each with the code digest and commit that made it; a re-run skips
jobs whose cells all exist and were made with the same settings and code, so
a killed run loses only the jobs in progress.  Each job writes its datasets
into a scratch folder of its own (``OUT/.scratch/JOB.XXXX``) and moves them
into ``data/`` when it is done (replacing that job's old partitions).
A run holds an exclusive lock on its output folder (``OUT/.lock``, naming its
pid): a second ``voxtrace run`` on the same folder stops at once with status 2.
Voxel grids and trees are kept in ``OUT/cache/`` (:mod:`experiments.study_files`),
so a resumed or repeated run loads them instead of voxelising and building again.

By default the jobs run one after another in this process.  With a cluster
(:mod:`experiments.cluster`) every job is a Dask task on a worker process;
the voxel grid of each (scene, resolution) and then its trees are tasks of
their own that the jobs wait for, so each file of the cache is made once,
by one worker, before any job reads it.  Workers write cells, datasets and
renders as the in-process loop does; the client holds the lock, shows the
progress and writes the report.  The cells are the same either way, but for
the times they record.
"""

import contextlib
import json
import shutil
import tempfile
import threading
import time
import uuid
from pathlib import Path

from tqdm import tqdm

from accel.util.atomic import atomic_path, folder_lock, replace_partitions
from accel.util.signals import signals_held
from experiments.code_version import code_digest, git_commit
from experiments.cells import (CELL_VERSION, cell_path, data_digests, job_done, job_partition,
                               scene_name, study_jobs, study_keys)
from experiments.cluster import check_workers, close_cluster, open_cluster, parse_cluster
from experiments.estimate import job_costs
from experiments.study_files import StudyFiles
from simt.options import persistent
from simt.run import simulate_frame
from traversal.camera import make_view
from traversal.outputs import save_image
from traversal.tracer import Tracer

SCRATCH = ".scratch"
"""The folder under a study's output folder that holds the jobs' scratch folders (emptied when a run starts)."""


class _Cache:
    """Voxel grids and tracers shared by the jobs of one run; their files are kept in the output folder's
    cache (:mod:`experiments.study_files`) for the next run."""

    def __init__(self, study, scenes, status, out):
        self.study, self.scenes, self.status = study, scenes, status
        self.files = StudyFiles(out, status)
        self.grids, self.tracers = {}, {}

    def grid(self, scene, resolution):
        key = (scene, resolution)
        if key not in self.grids:
            # One grid at a time, the last dropped before the next is read: the jobs come scene by scene, and
            # keeping a resolution's other scenes had the paper grid at 14.8 GiB resident in its fourth scene at
            # 4096.  The tracers go too: a tracer's tree beside the next grid is the peak when the scene changes.
            self.grids, self.tracers = {}, {}
            self.grids[key] = self.files.scene_input(scene, resolution, self.scenes, self.study.seed,
                                                     self.study.build)
        return self.grids[key]

    def tracer(self, job):
        key = (job.scene, job.resolution, job.structure)
        if key not in self.tracers:
            self.tracers = {}
            tree = self.files.tree(self.grid(job.scene, job.resolution), job.structure)
            self.tracers[key] = Tracer(tree, self.study.device or None)
        return self.tracers[key]


def run_job(job, study, out, cache, key):
    """Time, trace and simulate one job; write its datasets, its render and its cells.

    ``cache.status`` is told what the job is doing, down to the simulated share of the frame.
    """
    src = cache.grid(job.scene, job.resolution)
    tracer = cache.tracer(job)
    frame = study.frame(job)
    view = make_view(src.scene, src.grid.grid_to_world, src.grid.dims, *frame.image, frame.light)
    # A sampled frame of several samples a pixel is timed on as many samples as its sampled run traces (1 in m of
    # each pixel's, from the first): a whole frame of them cost as much as its sampled simulation.
    stride = study.sampling(job.rays).stride(frame.spp, not persistent(frame.loop))
    timed = tracer.trace(view, frame, repeats=study.repeats, samples=(0, stride))
    # Renders do not depend on the lane map or the loop variant: one per (scene, resolution, rays).
    if (job.structure, frame.lane_map, frame.loop) == (study.structures[0], study.lane_maps[0], study.loops[0]):
        save_image(timed, Path(out, "renders", f"{src.name}-{job.resolution}-{job.rays}.png"))
    # A folder of its own: jobs on other workers write theirs beside it at the same time.
    Path(out, SCRATCH).mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f"{src.name}-{job.resolution}-{job.structure}-{job.rays}.",
                                    dir=Path(out, SCRATCH)))
    summaries = {}
    label = _label(job)
    for i, preset in enumerate(study.presets):
        rows = simulate_frame(src, job.structure, frame, study.simulation(job, preset),
                              out=scratch if i == 0 else None, tracer=tracer,
                              progress=lambda done, total: cache.status(f"{label}: simulated {done / total:.0%}"))
        for row in rows:
            summaries.setdefault(row["width"], []).append(row)
    Path(out, "data").mkdir(parents=True, exist_ok=True)
    partition = Path(*job_partition(job, src.name))
    data = data_digests(scratch, partition)
    replace_partitions(scratch, Path(out, "data"), partition)
    shutil.rmtree(scratch, ignore_errors=True)
    timing = {"seconds": timed.seconds, "median_seconds": timed.median_seconds, "rays": timed.n_rays,
              "device": tracer.device_info.label, "sample_stride": stride,
              "frame_seconds": timed.median_seconds * stride}
    code = {"digest": code_digest(), "commit": git_commit()}
    for width, rows in summaries.items():
        cell = {"version": CELL_VERSION, "settings": key, "code": code, "job": job.__dict__,
                "scene_name": src.name, "width": width, "summary": rows, "timing": timing, "tree": tracer.tree.stats,
                "data": data}
        with atomic_path(cell_path(out, job, width)) as tmp:
            tmp.write_text(json.dumps(cell, indent=1))


def run_study(study, out, scenes=None, quiet=False, cluster=None):
    """Run every job not yet done, then write the report.

    Parameters
    ----------
    cluster : str or experiments.cluster.ClusterSpec, optional
        Where the jobs run (``local``, ``local:N``, ``tcp://HOST:PORT``,
        :func:`experiments.cluster.parse_cluster`); default: one after
        another in this process.

    Returns
    -------
    (int, int)
        Jobs run now, jobs skipped as already done.
    """
    from experiments.report import write_manifest, write_study_report

    out = Path(out)
    if isinstance(cluster, str):
        cluster = parse_cluster(cluster)
    # The cluster first: a scheduler that does not answer leaves no folder behind.
    with open_cluster(cluster) if cluster is not None else contextlib.nullcontext() as client:
        # Two runs on one folder would overwrite each other's cells and report: one at a time.
        with folder_lock(out, "study output folder"):
            return _run_study(study, out, scenes, quiet, cluster, client, write_manifest, write_study_report)


def _run_study(study, out, scenes, quiet, cluster, client, write_manifest, write_study_report):
    keys = study_keys(study, scenes)
    jobs = study_jobs(study)
    todo = [j for j in jobs if not job_done(out, j, study, keys)]
    # Scratch folders of killed runs; no other run can be using them while this one holds the lock.
    shutil.rmtree(out / SCRATCH, ignore_errors=True)
    where = "in this process"
    if client is not None:
        workers = check_workers(client, cluster, out)
        threads = "/".join(str(t) for t in sorted(set(workers["threads"]), key=str)) or "?"
        where = f"on {cluster} ({workers['workers']} workers x {threads} threads)"
    write_manifest(study, out, where)
    progress = _Progress(study, out, keys, jobs, todo, quiet)
    t0 = time.perf_counter()
    try:
        if client is None:
            cache = _Cache(study, scenes, progress.status, out)
            for job in todo:
                progress.status(_label(job))
                run_job(job, study, out, cache, keys[job.scene])
                progress.done(job)
        else:
            progress.status(where)
            _run_on_cluster(client, study, out, scenes, keys, todo, progress.done)
    finally:
        # Also when interrupted: the report of the cells done so far.  A signal that comes while it is
        # written waits until it is whole (and then ends the run as it would have).
        progress.close()
        with signals_held():
            if client is not None:
                # Local workers stop before the report, so that no cell lands after it.
                close_cluster(client)
            shutil.rmtree(out / SCRATCH, ignore_errors=True)
            write_study_report(study, out, keys)
    if not quiet:
        print(f"{len(todo)} cells run in {time.perf_counter() - t0:.0f} s {where}, {len(jobs) - len(todo)} already "
              f"done -> {out / 'REPORT.md'}")
    return len(todo), len(jobs) - len(todo)


def _label(job):
    return " ".join(str(v) for v in (scene_name(job.scene), job.resolution, job.structure, job.rays, job.lane_map,
                                     job.loop) if v)


class _Progress:
    """A run's progress bar, jobs weighted by their expected cost (:func:`experiments.estimate.job_costs`).

    So its rate and ETA hold when cheap and dear jobs mix (a primary frame
    and a 36-sample AO frame); the text beside it counts jobs.
    """

    def __init__(self, study, out, keys, jobs, todo, quiet):
        self.cost = dict(zip(jobs, job_costs(study, out, keys, jobs)))
        self.jobs, self.finished = len(jobs), len(jobs) - len(todo)
        left = set(todo)
        done = sum(c for j, c in self.cost.items() if j not in left)
        self.bar = tqdm(total=sum(self.cost.values()), initial=done, disable=quiet, desc=f"study {study.name}",
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]")
        self.text = ""
        self.status("")

    def status(self, text):
        self.text = text
        self.bar.set_postfix_str(f"{self.finished}/{self.jobs} jobs" + (f", {text}" if text else ""))

    def done(self, job):
        self.finished += 1
        self.bar.update(self.cost[job])
        self.status(self.text)

    def close(self):
        self.bar.close()


def _run_on_cluster(client, study, out, scenes, keys, todo, done):
    """Run ``todo`` as tasks on ``client``'s workers, calling ``done(job)`` as each job ends.

    Each (scene, resolution)'s voxel grid is a task, each of its trees a task
    waiting for it, each job a task waiting for its tree.  Jobs are handed to
    the scheduler in their order, two a worker at a time, each with the grid
    and tree tasks it is the first to need: given them all at once, the
    scheduler filled idle workers with later grids' and trees' builds (up to
    8192) beside the jobs, which ran out of order, and workers were killed
    for memory.
    Paths go to the workers absolute (their working folder may be another).
    An error in a job ends the run, as in the in-process loop; so does an
    interrupt, and the tasks not yet done are cancelled.
    """
    from distributed import as_completed

    out = out.resolve()
    scenes = None if scenes is None else str(Path(scenes).resolve())
    # Keys are the scheduler's for all its clients: this run's own, whatever an earlier run left running.
    run = uuid.uuid4().hex[:8]
    grids, trees, jobs = {}, {}, {}
    queue = iter(enumerate(todo))

    def submit_next():
        rank, job = next(queue)
        grid = (job.scene, job.resolution)
        if grid not in grids:
            grids[grid] = client.submit(_grid_task, study, out, scenes, *grid, pure=False, priority=-rank,
                                        key=f"voxels {scene_name(job.scene)} {job.resolution}-{run}")
        tree = grid + (job.structure,)
        if tree not in trees:
            trees[tree] = client.submit(_tree_task, study, out, scenes, *tree, grids[grid], pure=False,
                                        priority=-rank, key=f"{job.structure} {scene_name(job.scene)} "
                                                            f"{job.resolution}-{run}")
        future = client.submit(_job_task, job, study, out, scenes, keys[job.scene], trees[tree], pure=False,
                               priority=-rank, key=f"job {_label(job)}-{run}")
        jobs[future] = job
        return future

    window = 2 * max(len(client.scheduler_info()["workers"]), 1)
    running = as_completed([submit_next() for _ in range(min(window, len(todo)))])
    try:
        for future in running:
            future.result()
            done(jobs[future])
            with contextlib.suppress(StopIteration):
                running.add(submit_next())
    finally:
        client.cancel([*grids.values(), *trees.values(), *jobs], force=True)


_worker = threading.local()


def _worker_cache(study, out, scenes):
    """This worker thread's :class:`_Cache` for ``study`` in ``out``: kept between tasks, so that the jobs of one
    tree that come to the same worker load it once."""
    key = (study, out, scenes)
    if getattr(_worker, "key", None) != key:
        _worker.key, _worker.cache = key, _Cache(study, scenes, lambda text: None, out)
    return _worker.cache


def _grid_task(study, out, scenes, scene, resolution):
    """On a worker: make sure the voxel grid of ``scene`` at ``resolution`` is in the study's cache."""
    _worker_cache(study, out, scenes).grid(scene, resolution)


def _tree_task(study, out, scenes, scene, resolution, structure, _grid):
    """On a worker, after the grid's task: make sure the ``structure`` tree is in the study's cache."""
    cache = _worker_cache(study, out, scenes)
    cache.files.tree(cache.grid(scene, resolution), structure)


def _job_task(job, study, out, scenes, key, _tree):
    """On a worker, after the tree's task: :func:`run_job`."""
    run_job(job, study, out, _worker_cache(study, out, scenes), key)
