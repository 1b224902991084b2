"""``voxtrace run STUDY --dry-run``: the jobs still to run and their expected time, from the cells done so far.

A done job's cost is what its cells recorded: the plain kernel's timed runs
(``timing.seconds``) plus the traced and simulated frame of every preset
(``seconds`` of each summary row).  A job still to run is estimated from
the done jobs most like it, in this order: same structure and ray type,
same structure, any; their cost per sample (pixels x samples per pixel) is
averaged, scaled by the job's samples and by ``log2`` of the resolution
over theirs, since a ray visits about one more tree level per doubling of
the resolution.  That is a rough model: the cost of a frame also follows
how much of it the scene covers.  Voxelising and building are not counted
(a study keeps their files, :mod:`experiments.study_files`).  With no job
done there is no estimate.
"""

import math
from dataclasses import dataclass

from experiments.cells import Job, cell_path, job_done, read_cell, read_cells, scene_name, study_jobs, study_keys
from traversal.ray_types import samples_for


@dataclass(frozen=True)
class Planned:
    """A job still to run: the job, its widths without a current cell, its estimated seconds (None: no estimate)."""

    job: Job
    widths: tuple
    seconds: float


def _samples(study, rays):
    return study.image[0] * study.image[1] * samples_for(rays, study.samples)


def _cost(cell):
    """Seconds a done job took, as its cell recorded them (the same in every width's cell of the job)."""
    return sum(cell["timing"]["seconds"]) + sum(row["seconds"] for row in cell["summary"])


def estimate(study, job, done):
    """Estimated seconds of ``job`` from ``done``, a list of (job, seconds); None if ``done`` is empty."""
    for alike in (lambda j: (j.structure, j.rays) == (job.structure, job.rays),
                  lambda j: j.structure == job.structure, lambda j: True):
        rates = [seconds / (_samples(study, j.rays) * _depth(j.resolution)) for j, seconds in done if alike(j)]
        if rates:
            return sum(rates) / len(rates) * _samples(study, job.rays) * _depth(job.resolution)
    return None


def _depth(resolution):
    return max(1.0, math.log2(resolution))


def plan(study, out, scenes=None):
    """The jobs of ``study`` still to run in ``out``, each with an estimate (see the module docstring).

    Reads ``out`` only; a missing folder has no job done.  ``scenes`` is the folder of scene meshes, as for
    :func:`experiments.sweep.run_study`.
    """
    keys = study_keys(study, scenes)
    done = {}
    for cell in read_cells(study, out, keys):
        job = Job(**cell["job"])
        done.setdefault(job, _cost(cell))
    todo = [j for j in study_jobs(study) if not job_done(out, j, study, keys)]
    finished = [(j, s) for j, s in done.items() if job_done(out, j, study, keys)]
    return [Planned(j, tuple(w for w in study.simd if read_cell(cell_path(out, j, w), keys[j.scene]) is None),
                    estimate(study, j, finished)) for j in todo]


def format_plan(study, out, planned):
    """The ``--dry-run`` text: one line per job still to run, then the total."""
    n_jobs = len(study_jobs(study))
    lines = [f"study {study.name}: {len(planned)} of {n_jobs} jobs to run in {out}"]
    for p in planned:
        j = p.job
        when = "no estimate yet" if p.seconds is None else _duration(p.seconds)
        lane = f" {j.lane_map}" if j.lane_map else ""
        lines.append(f"  {scene_name(j.scene)} {j.resolution} {j.structure} {j.rays}{lane}  "
                     f"W = {', '.join(map(str, p.widths))}  {when}")
    if not planned:
        lines.append("nothing to run: every cell is done")
    elif any(p.seconds is None for p in planned):
        lines.append("no estimate yet: no job of this study is done in this folder")
    else:
        done = n_jobs - len(planned)
        lines.append(f"estimated {_duration(sum(p.seconds for p in planned))} in all, from {done} jobs done "
                     "(voxelising and building not counted)")
    return "\n".join(lines)


def _duration(seconds):
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
