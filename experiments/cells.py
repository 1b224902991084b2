"""A study's cells: jobs, where their files live, the key that says which code and settings made them.

A *job* is one (scene, resolution, structure, ray type), lane map where
the study has a lane-map axis (``lane_maps`` other than the default alone)
and loop variant where it has a loop axis (``loops`` other than the default
alone); it leaves one *cell* per SIMD width,
``cells/scene=S/resolution=N/structure=X/rays=R[/lane_map=L][/loop=V]/width=W.json``,
and its datasets go under the same partition.  A study of the default lane
map, or the default loop, alone keeps the paths without that component.
A cell is used again only if its settings key matches the study's, and the
key covers the code as well as the study's settings, so that a resumed study
never mixes cells made by different kernels, graphs, weights or builders.
The lane map and the loop variant are not in the key: a cell's own are in
its path.
The study runner (:mod:`experiments.study_runner`) writes cells and the report
(:mod:`experiments.report`) reads them; both import this module, not each
other.
"""

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from experiments.code_version import code_digest
from simt.datasets import run_partition
from traversal.cfg import DEFAULT_LOOP
from traversal.lane_maps import DEFAULT_LANE_MAP

CELL_VERSION = 2

@dataclass(frozen=True)
class Job:
    """One frame of a study.

    Attributes
    ----------
    scene : str
        The scene spec, as the study names it.
    resolution : int
    structure, rays : str
    lane_map, loop : str or None
        The job's value on the study's lane-map (loop-variant) axis; None
        where the study has no such axis: the default runs and paths do not
        name it.
    """

    scene: str
    resolution: int
    structure: str
    rays: str
    lane_map: str = None
    loop: str = None

    @property
    def axes(self):
        """The study axes the job has a value on, of :data:`simt.options.PARTITION_KEYS`: they partition its
        datasets and cells."""
        return tuple(k for k in ("lane_map", "loop") if getattr(self, k) is not None)


def study_lane_maps(study):
    """The ``lane_map`` values of the study's jobs: (None,) where it has the default map alone."""
    return (None,) if tuple(study.lane_maps) == (DEFAULT_LANE_MAP,) else tuple(study.lane_maps)


def cell_lane_map(cell):
    """The lane map a cell was made with (cells of studies without the axis name none: the default)."""
    return cell["job"].get("lane_map") or DEFAULT_LANE_MAP


def study_loops(study):
    """The ``loop`` values of the study's jobs: (None,) where it has the default loop variant alone."""
    return (None,) if tuple(study.loops) == (DEFAULT_LOOP,) else tuple(study.loops)


def cell_loop(cell):
    """The loop variant a cell was made with (cells of studies without the axis name none: the default)."""
    return cell["job"].get("loop") or DEFAULT_LOOP


def study_jobs(study):
    """All jobs, smallest resolution first (so a long study shows results early); a job's lane maps and loop
    variants one after the other (they share its tracer)."""
    return [Job(s, r, x, k, m, v) for r in study.resolutions for s in study.scenes for x in study.structures
            for k in study.rays for m in study_lane_maps(study) for v in study_loops(study)]


def settings_key(study):
    """Digest of what a cell depends on: the study's settings and :func:`code_digest`.

    Not the lane maps and loop variants: a cell's own are in its path (:func:`job_partition`).
    """
    keys = {"image": study.image, "samples": study.samples, "simd": study.simd, "presets": study.presets,
            "device": study.device, "stack": study.stack, "seed": study.seed, "repeats": study.repeats,
            "step_datasets": study.step_datasets, "sample": study.sample,
            "sample_design": study.sample_design, "samples_per_pixel": study.samples_per_pixel,
            "kd_builder": study.build.kd, "code": code_digest()}
    if study.light != "scene" or study.soft_light != "area":
        # Only where they are not the defaults: the keys of studies from before them stand.
        keys.update(light=study.light, soft_light=study.soft_light)
    if (study.sample < 1 or study.samples_per_pixel is not None) and not set(study.rays) <= set(study.sample_rays):
        # Only where it leaves some of the study's frames whole: the keys of studies from before it stand.
        keys["sample_rays"] = sorted(set(study.sample_rays) & set(study.rays))
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]


def scene_name(spec):
    """The name a scene's cells are filed under: a built-in's name, or a file's stem."""
    return spec.split(":", 1)[1] if spec.startswith("builtin:") else Path(spec).stem


def job_partition(job, src_name=None):
    """The Hive partition folders of a job's datasets and cells (:func:`simt.datasets.run_partition`)."""
    return run_partition(src_name or scene_name(job.scene), job.resolution, job.structure, job.rays,
                         job.lane_map, job.loop).parts


def cell_path(out, job, width):
    return Path(out, "cells", *job_partition(job), f"width={width}.json")


def read_cell(path, key):
    """A cell's content, or None if it is missing, unreadable or made with other settings or code."""
    try:
        cell = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if cell.get("version") != CELL_VERSION or cell.get("settings") != key:
        return None
    return cell


def scene_digest(scene):
    """Digest of what a scene gives its cells: the mesh's geometry, the camera and the lights.

    Parameters
    ----------
    scene : accel.scenes.base.Scene
    """
    view = {"mesh": scene.mesh().sha256, "camera": asdict(scene.camera), "point_light": asdict(scene.point_light),
            "area_light": asdict(scene.area_light)}
    return hashlib.sha256(json.dumps(view, sort_keys=True).encode()).hexdigest()[:16]


def study_keys(study, scenes=None):
    """The key of each scene's cells: the study's settings and code (:func:`settings_key`) and the scene's content.

    So a mesh edited, a scene description's camera moved, or ``--scenes`` pointing at another file of the same
    name makes that scene's cells again.

    Returns
    -------
    dict of str to str
        By scene spec, as the study lists it.
    """
    from accel.scenes.description import load_scene

    base = settings_key(study)
    keys = {}
    for spec in study.scenes:
        scene = scene_digest(load_scene(spec, scene_dir=scenes, seed=study.seed))
        keys[spec] = hashlib.sha256(json.dumps([base, scene]).encode()).hexdigest()[:16]
    return keys


def data_digests(data, partition):
    """``{path under data: [bytes, BLAKE2b, modification time in ns]}`` of every file of ``partition`` (a job's, :func:`job_partition`)
    in every dataset under ``data``: what a job's cells record of the datasets it wrote."""
    data = Path(data)
    # The datasets replace_partitions moves: not the hidden folders beside them.
    files = sorted(p for name in data.iterdir() if name.is_dir() and not name.name.startswith(".")
                   for p in (name / partition).rglob("*") if p.is_file()) if data.is_dir() else []
    return {str(p.relative_to(data)): [p.stat().st_size, _file_digest(p), p.stat().st_mtime_ns] for p in files}


def _file_digest(path):
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def data_present(out, cell):
    """Whether any of the files a cell's job wrote is in ``out/data``.

    None is where the cells were kept without their datasets: committed or copied without ``data/`` (which git
    ignores), so that a later run resumes from them.
    """
    return any(Path(out, "data", rel).exists() for rel in cell.get("data", {}))


def data_intact(out, cell):
    """Whether the datasets a cell's job wrote are in ``out/data`` as it recorded them, or are wholly absent
    (:func:`data_present`; cells from before the record: yes).

    Some of a job's files there and one of them missing or changed is damage: the job is made again.
    """
    if not data_present(out, cell):
        return True
    for rel, (size, digest, *mtime) in cell.get("data", {}).items():
        path = Path(out, "data", rel)
        try:
            stat = path.stat()
            # Read again only where the file was written since (or copied): a resume reads no unchanged file.
            if stat.st_size != size or [stat.st_mtime_ns] != mtime and _file_digest(path) != digest:
                return False
        except OSError:
            return False
    return True


def job_done(out, job, study, keys):
    """Whether every width's cell of ``job`` is in ``out``, made with its scene's key (:func:`study_keys`), and
    the datasets it wrote are as it left them or wholly absent (:func:`data_intact`: a damaged partition, or one
    file of it deleted, makes the job again; its cells deleted make it again too)."""
    cells = [read_cell(cell_path(out, job, w), keys[job.scene]) for w in study.simd]
    return all(c is not None for c in cells) and data_intact(out, cells[0])


def read_cells(study, out, keys):
    """The study's current cells in ``out``: of its jobs and widths, made with its settings, code and scenes."""
    cells = [read_cell(cell_path(out, job, w), keys[job.scene]) for job in study_jobs(study) for w in study.simd]
    return [c for c in cells if c is not None]
