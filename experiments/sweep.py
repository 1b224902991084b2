"""``voxtrace run``: a study, cell by cell, resumable, then its report.

A job (:mod:`experiments.cells`) times the plain kernel on the device, then
traces the frame once per cache preset and simulates it at every SIMD width
of the study.  Its cells are written atomically after the job's datasets are
in place, each with the code digest and commit that made it; a re-run skips
jobs whose cells all exist and were made with the same settings and code, so
a killed run loses only the job in progress.  Datasets are written to a scratch folder and
moved into ``data/`` when the job is done (replacing that job's old partitions).
A run holds an exclusive lock on its output folder (``OUT/.lock``, naming its
pid): a second ``voxtrace run`` on the same folder stops at once with status 2.
Voxel grids and trees are kept in ``OUT/cache/`` (:mod:`experiments.study_files`),
so a resumed or repeated run loads them instead of voxelising and building again.
"""

import contextlib
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

from tqdm import tqdm

from accel.util.atomic import atomic_path, folder_lock, replace_partitions
from experiments.cells import (CELL_VERSION, cell_path, code_digest, git_commit, job_done, partition,
                               scene_name, study_jobs, study_keys)
from experiments.study_files import StudyFiles
from simt.run import simulate_frame
from traversal.camera import make_view
from traversal.outputs import save_image
from traversal.ray_types import samples_for
from traversal.tracer import Tracer

DATASETS = ("warp_steps", "warps", "lanes", "blocks", "summary", "cfg")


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
            self.grids = {k: v for k, v in self.grids.items() if k[1] == resolution}
            self.grids[key] = self.files.scene_input(scene, resolution, self.scenes, self.study.seed)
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
    view = make_view(src.scene, src.grid.grid_to_world, src.grid.dims, *study.image)
    spp = samples_for(job.rays, study.samples)
    timed = tracer.trace(view, job.rays, spp=spp, stack_size=study.stack, seed=study.seed, repeats=study.repeats)
    if job.structure == study.structures[0]:
        save_image(timed, Path(out, "renders", f"{src.name}-{job.resolution}-{job.rays}.png"))
    scratch = Path(out, ".scratch")
    shutil.rmtree(scratch, ignore_errors=True)
    summaries = {}
    for i, preset in enumerate(study.presets):
        label = f"{src.name} {job.resolution} {job.structure} {job.rays}"
        rows = simulate_frame(src, job.structure, job.rays, study.simd, preset=preset,
                              out=scratch if i == 0 else None, spp=spp, stack_size=study.stack, seed=study.seed,
                              image=study.image, tracer=tracer, sample=study.sample,
                              progress=lambda done, total: cache.status(f"{label}: simulated {done / total:.0%}"))
        for row in rows:
            summaries.setdefault(row["width"], []).append(row)
    Path(out, "data").mkdir(parents=True, exist_ok=True)
    replace_partitions(scratch, Path(out, "data"), Path(*partition(job, src.name)))
    shutil.rmtree(scratch, ignore_errors=True)
    timing = {"seconds": timed.seconds, "median_seconds": timed.median_seconds, "rays": timed.n_rays,
              "device": tracer.device_info.label}
    code = {"digest": code_digest(), "commit": git_commit()}
    for width, rows in summaries.items():
        cell = {"version": CELL_VERSION, "settings": key, "code": code, "job": job.__dict__,
                "scene_name": src.name, "width": width, "summary": rows, "timing": timing, "tree": tracer.tree.stats}
        with atomic_path(cell_path(out, job, width)) as tmp:
            tmp.write_text(json.dumps(cell, indent=1))


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM back until the block is done, then act on the first one that came.

    Python runs signal handlers on the main thread whichever thread the signal
    was delivered to (numba's and PoCL's threads included), so a blocking mask
    on the main thread alone would not hold it: handlers that only take note
    do.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came = []
    old = {sig: signal.signal(sig, lambda signum, frame: came.append(signum)) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if came:
            handler = old[came[0]]
            if callable(handler):
                handler(came[0], None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), came[0])


def run_study(study, out, scenes=None, quiet=False):
    """Run every job not yet done, then write the report.

    Returns
    -------
    (int, int)
        Jobs run now, jobs skipped as already done.
    """
    from experiments.report import write_manifest, write_report

    out = Path(out)
    # Two runs on one folder would overwrite each other's scratch, cells and report: one at a time.
    with folder_lock(out, "study output folder"):
        return _run_study(study, out, scenes, quiet, write_manifest, write_report)


def _run_study(study, out, scenes, quiet, write_manifest, write_report):
    keys = study_keys(study, scenes)
    jobs = study_jobs(study)
    todo = [j for j in jobs if not job_done(out, j, study, keys)]
    write_manifest(study, out)
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="cell", disable=quiet,
               desc=f"study {study.name}")
    cache = _Cache(study, scenes, bar.set_postfix_str, out)
    t0 = time.perf_counter()
    try:
        for job in todo:
            bar.set_postfix_str(f"{scene_name(job.scene)} {job.resolution} {job.structure} {job.rays}")
            run_job(job, study, out, cache, keys[job.scene])
            bar.update(1)
    finally:
        # Also when interrupted: the report of the cells done so far.  A signal that comes while it is
        # written waits until it is whole (and then ends the run as it would have).
        bar.close()
        with _signals_held():
            write_report(study, out, keys)
    if not quiet:
        print(f"{len(todo)} cells run in {time.perf_counter() - t0:.0f} s, {len(jobs) - len(todo)} already done "
              f"-> {out / 'REPORT.md'}")
    return len(todo), len(jobs) - len(todo)
