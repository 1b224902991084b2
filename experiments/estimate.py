"""``voxtrace run STUDY --dry-run``: the jobs still to run and their expected time, from the cells done so far.

A done job's cost is what its cells recorded: the plain kernel's timed runs
(``timing.seconds``) plus the traced and simulated frame of every preset
(``seconds`` of each summary row).  A job still to run is estimated from
the done jobs most like it, in this order: of the same scene, the same
structure, ray type, lane map and loop variant, then the same structure and
ray type; then of any scene, the same structure, ray type, lane map and
loop variant, the same structure and ray type, the same structure, any.
Their cost per sample (pixels x samples per pixel) is averaged and scaled
by the job's samples (the fraction a sampled frame traces), whatever the
resolution.  The scene comes first because it decides more than the
resolution does: in the paper grid (``reports/paper``) a job of the
Conference room cost four times one of a bunny, while the cells of each
resolution from 1024 to 8192 cost the same within 8 % in all (a factor of
``log2`` of the resolution, which this model had, put them 30 % apart).
Voxelising and building are not counted (a study keeps their files,
:mod:`experiments.study_files`).

With no job done, ``--calibrate`` measures instead (:func:`calibrate`): each
of the study's scenes at its smallest resolution is voxelised and each
structure built, and every (structure, ray type, loop variant) job is timed as the study
would run it on the image shrunk 8x and 4x along each side (8 pixels at least), after an untimed
warm-up frame.  The two sizes are fitted as a fixed cost and a cost per pixel
(:func:`extrapolate`), and only the second is scaled to the whole image: a
frame's set-up (the tracer's buffers, the primary pass's launch, the
simulator's threads) costs the same in a small frame as in a large one, and
scaling it by the pixels put the paper grid's frames at ten times what they
took (``reports/paper/RUN.md``).
Voxelising and building are timed the same way at two resolutions, a
quarter of the smallest and the smallest, fitted as a fixed cost and a cost
per voxel, and extrapolated to the other resolutions by the voxel count, 4x
per doubling for a surface.  Every scene is calibrated, not the first alone:
job for job, the paper grid's bunnies cost a quarter to a half of what the
Conference room does, and Sponza has twice its voxels.
"""

import time
from dataclasses import dataclass, replace

from experiments.cells import (Job, cell_path, job_done, read_cell, read_cells, scene_name, study_jobs, study_keys,
                               study_loops)
from traversal.ray_types import samples_for


@dataclass(frozen=True)
class Planned:
    """A job still to run: the job, its widths without a current cell, its estimated seconds (None: no estimate)."""

    job: Job
    widths: tuple
    seconds: float


def _samples(study, rays):
    # The rays a job traces: a sampled frame's fraction of them (a sampled AO frame costs about what a whole
    # primary frame of as many rays does, not 36 of them).
    return study.image[0] * study.image[1] * samples_for(rays, study.samples) * study.sampling(rays).fraction


def _cost(cell):
    """Seconds a done job took, as its cell recorded them (the same in every width's cell of the job)."""
    return sum(cell["timing"]["seconds"]) + sum(row["seconds"] for row in cell["summary"])


def estimate(study, job, done):
    """Estimated seconds of ``job`` from ``done``, a list of (job, seconds); None if ``done`` is empty."""
    kind = (job.structure, job.rays, job.lane_map, job.loop)
    for alike in (lambda j: (j.scene, j.structure, j.rays, j.lane_map, j.loop) == (job.scene, *kind),
                  lambda j: (j.scene, j.structure, j.rays) == (job.scene, job.structure, job.rays),
                  lambda j: (j.structure, j.rays, j.lane_map, j.loop) == kind,
                  lambda j: (j.structure, j.rays) == (job.structure, job.rays),
                  lambda j: j.structure == job.structure, lambda j: True):
        rates = [seconds / _samples(study, j.rays) for j, seconds in done if alike(j)]
        if rates:
            return sum(rates) / len(rates) * _samples(study, job.rays)
    return None


def _finished(study, out, keys):
    """The jobs of ``study`` done in ``out``, each with the seconds its cells recorded: a list of (job, seconds)."""
    done = {}
    for cell in read_cells(study, out, keys):
        done.setdefault(Job(**cell["job"]), _cost(cell))
    return [(j, s) for j, s in done.items() if job_done(out, j, study, keys)]


def plan(study, out, scenes=None, keys=None):
    """The jobs of ``study`` still to run in ``out``, each with an estimate (see the module docstring).

    Reads ``out`` only; a missing folder has no job done.  ``scenes`` is the folder of scene meshes, as for
    :func:`experiments.study_runner.run_study`; ``keys`` the scenes' cell keys where known
    (:func:`experiments.cells.study_keys`).
    """
    keys = study_keys(study, scenes) if keys is None else keys
    todo = [j for j in study_jobs(study) if not job_done(out, j, study, keys)]
    finished = _finished(study, out, keys)
    return [Planned(j, tuple(w for w in study.simd if read_cell(cell_path(out, j, w), keys[j.scene]) is None),
                    estimate(study, j, finished)) for j in todo]


def job_costs(study, out, keys, jobs):
    """The expected cost of each of ``jobs``, to weigh them against each other (the progress bar of a run).

    Estimated seconds (:func:`estimate`) where some job of the study is done
    in ``out``; else the same model with one rate for every job (its
    samples), which tells a cheap primary frame from a many-sample AO frame
    but not one structure from another.

    Returns
    -------
    list of float
        In the order of ``jobs``; in one unit for all of them.
    """
    finished = _finished(study, out, keys)
    if finished:
        return [estimate(study, j, finished) for j in jobs]
    return [_samples(study, j.rays) for j in jobs]


CALIBRATION_SHRINK = (8, 4)
"""A calibration frame is the study's image shrunk this many times along each side: two sizes, for
:func:`extrapolate`."""


def extrapolate(sizes, seconds, size):
    """Seconds at ``size`` from two timed runs, as a fixed cost plus a cost per unit of size.

    Parameters
    ----------
    sizes : (float, float)
        The sizes timed (pixels, or voxels), smaller first.
    seconds : (float, float)
        Their seconds.
    size : float
        The size to estimate.

    Returns
    -------
    float
        ``a + b * size``, the line through the two points.  Where timing noise
        makes the smaller run the dearer (``b <= 0``), the larger run's seconds
        stand for every size.  Where the line has no fixed cost (``a < 0``), and
        where the two sizes are one, the larger run's seconds are scaled in
        proportion to the size.
    """
    (x0, x1), (t0, t1) = sizes, seconds
    if x1 <= x0:
        return t1 * size / x1
    per_unit = (t1 - t0) / (x1 - x0)
    if per_unit <= 0:
        return t1
    fixed = t1 - per_unit * x1
    return t1 * size / x1 if fixed < 0 else fixed + per_unit * size


@dataclass(frozen=True)
class SceneCalibration:
    """What :func:`calibrate` measured of one scene's voxelising and building.

    Attributes
    ----------
    scene : str
        Its name.
    resolutions : (int, int)
        The two resolutions built: a quarter of the study's smallest (16 at least) and the smallest, on which
        the frames were timed.
    voxels : (int, int)
        Voxels of their grids.
    build_seconds : (float, float)
        Voxelising each of them and building every structure.
    """

    scene: str
    resolutions: tuple
    voxels: tuple
    build_seconds: tuple

    def build_estimate(self, study):
        """Seconds of voxelising and building this scene at every resolution of ``study``."""
        return sum(extrapolate(self.voxels, self.build_seconds, self.voxels[1] * (r / self.resolutions[1]) ** 2)
                   for r in study.resolutions)


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate` measured.

    Attributes
    ----------
    jobs : list of (Job, float)
        Each (structure, ray type, loop variant) job of every scene at the smallest resolution, with its
        seconds extrapolated to the study's whole image.
    scenes : list of SceneCalibration
        Each scene's builds, in the study's order.
    """

    jobs: list
    scenes: list

    def build_estimate(self, study):
        """Seconds of voxelising and building every scene at every resolution of ``study``."""
        return sum(c.build_estimate(study) for c in self.scenes)


def _timed_build(scene, res, study, scenes):
    from experiments.scene_input import resolve_scene

    t0 = time.perf_counter()
    src = resolve_scene(scene, res, scenes, study.seed, build=study.build)
    trees = {x: src.tree_for(x) for x in study.structures}
    return src, trees, time.perf_counter() - t0


def calibrate(study, scenes=None):
    """Time the study's jobs on each of its scenes at its smallest resolution and two shrunk images (module
    docstring).

    Returns
    -------
    Calibration
    """
    res = study.resolutions[0]
    small_res = max(16, res // 4)
    # The first build loads the builders' compiled code, which a study loads once, not once a resolution.
    _timed_build(study.scenes[0], max(16, res // 16), study, scenes)
    jobs, builds = [], []
    for scene in study.scenes:
        small, _, small_seconds = _timed_build(scene, small_res, study, scenes)
        src, trees, build = _timed_build(scene, res, study, scenes)
        builds.append(SceneCalibration(scene_name(scene), (small_res, res), (len(small.grid), len(src.grid)),
                                       (small_seconds, build)))
        jobs += _timed_jobs(study, scene, res, src, trees)
    return Calibration(jobs, builds)


def _timed_jobs(study, scene, res, src, trees):
    """Each (structure, ray type, loop variant) job of ``scene`` at ``res`` (``src``, with ``trees``), timed on
    the shrunk images and extrapolated to the study's image: a list of (Job, seconds)."""
    from simt.run import simulate_frame
    from traversal.camera import make_view
    from traversal.tracer import Tracer

    images = [tuple(max(8, n // k) for n in study.image) for k in CALIBRATION_SHRINK]
    pixels = [w * h for w, h in images]
    jobs = []
    for structure in study.structures:
        tracer = Tracer(trees[structure], study.device or None)
        for job in (Job(scene, res, structure, rays, loop=v) for rays in study.rays
                    for v in study_loops(study)):
            seconds = []
            # The warm-up frame takes the first use of a kernel or a compiled function, which a study pays once,
            # not once a frame.
            for image in [images[0], *images]:
                frame = replace(study.frame(job), image=image)
                view = make_view(src.scene, src.grid_to_world, src.dims, *image, frame.light)
                t = time.perf_counter()
                tracer.trace(view, frame, repeats=study.repeats)
                for preset in study.presets:
                    simulate_frame(src, structure, frame, study.simulation(job, preset), tracer=tracer)
                seconds.append(time.perf_counter() - t)
            jobs.append((job, extrapolate(pixels, seconds[1:], study.image[0] * study.image[1])))
    return jobs


def format_plan(study, out, planned, calibration=None):
    """The ``--dry-run`` text: one line per job still to run, then the total.

    ``calibration`` (a :class:`Calibration`) stands in for the jobs done where none is.
    """
    n_jobs = len(study_jobs(study))
    if calibration is not None and any(p.seconds is None for p in planned):
        planned = [Planned(p.job, p.widths, estimate(study, p.job, calibration.jobs)) for p in planned]
    else:
        calibration = None
    lines = [f"study {study.name}: {len(planned)} of {n_jobs} jobs to run in {out}"]
    for p in planned:
        j = p.job
        when = "no estimate yet" if p.seconds is None else duration(p.seconds)
        axes = "".join(f" {v}" for v in (j.lane_map, j.loop) if v)
        lines.append(f"  {scene_name(j.scene)} {j.resolution} {j.structure} {j.rays}{axes}  "
                     f"W = {', '.join(map(str, p.widths))}  {when}")
    if not planned:
        lines.append("nothing to run: every cell is done")
    elif any(p.seconds is None for p in planned):
        lines.append("no estimate yet: no job of this study is done in this folder (--calibrate measures one)")
    elif calibration is not None:
        scenes = calibration.scenes
        frames, builds = sum(p.seconds for p in planned), calibration.build_estimate(study)
        small_res, res = scenes[0].resolutions
        lines.append(f"estimated {duration(frames + builds)} in all: {duration(frames)} of frames, from a "
                     f"calibration on {', '.join(c.scene for c in scenes)} at {res} "
                     f"({sum(c.voxels[1] for c in scenes):,} voxels) with 1/{CALIBRATION_SHRINK[0] ** 2} and "
                     f"1/{CALIBRATION_SHRINK[1] ** 2} of the image's pixels, and {duration(builds)} of voxelising and "
                     f"building every scene and resolution, from "
                     f"{duration(sum(c.build_seconds[0] for c in scenes))} at {small_res} and "
                     f"{duration(sum(c.build_seconds[1] for c in scenes))} at {res} (4x the voxels per doubling)")
    else:
        done = n_jobs - len(planned)
        lines.append(f"estimated {duration(sum(p.seconds for p in planned))} in all, from {done} jobs done "
                     "(voxelising and building not counted)")
    return "\n".join(lines)


def duration(seconds):
    """``seconds`` in the unit a reader takes in at a glance: s, min, h or days."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
