"""A study's cells: jobs, where their files live, the key that says which code and settings made them.

A *job* is one (scene, resolution, structure, ray type); it leaves one *cell*
per SIMD width, ``cells/scene=S/resolution=N/structure=X/rays=R/width=W.json``.
A cell is used again only if its settings key matches the study's, and the
key covers the code as well as the study's settings, so that a resumed study
never mixes cells made by different kernels, graphs, weights or builders.
The sweep (:mod:`experiments.sweep`) writes cells and the report
(:mod:`experiments.report`) reads them; both import this module, not each
other.
"""

import hashlib
import json
import subprocess
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

CELL_VERSION = 2

_ROOT = Path(__file__).resolve().parent.parent

CODE_PACKAGES = ("accel", "traversal", "simt", "experiments/sweep.py", "experiments/scene_input.py",
                 "experiments/study_files.py")
"""Packages and files whose code decides a cell's numbers: builders and layouts, kernels, ``cfg.toml`` and the
weight tables, the simulator and its presets, and how a study's jobs call them."""

_CODE_SUFFIXES = {".py", ".h", ".cl", ".toml"}


@dataclass(frozen=True)
class Job:
    scene: str
    resolution: int
    structure: str
    rays: str


def study_jobs(study):
    """All jobs, smallest resolution first (so a long study shows results early)."""
    return [Job(s, r, x, k) for r in study.resolutions for s in study.scenes for x in study.structures
            for k in study.rays]


BUILDER_PACKAGES = ("accel/builders", "accel/voxels")
"""Folders whose files decide the bytes of a voxel or tree file made from a mesh: the builder version of a
study's cached files (:mod:`experiments.study_files`)."""


def _source_digest(root, packages):
    h = hashlib.sha256()
    for package in packages:
        top = Path(root, package)
        for path in [top] if top.is_file() else sorted(top.rglob("*")):
            if path.suffix in _CODE_SUFFIXES and "__pycache__" not in path.parts:
                h.update(path.relative_to(root).as_posix().encode() + b"\0")
                h.update(path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


@lru_cache(maxsize=4)
def code_digest(root=_ROOT):
    """Digest of every source file of :data:`CODE_PACKAGES` under ``root``, by path and content.

    Deliberately wide: any change to a kernel, the control-flow graph, a
    weight table, a builder or the simulator makes the cells again, where a
    hand-kept version number would be forgotten sooner or later.  The report
    and the command line are left out: they do not change a cell's numbers.
    """
    return _source_digest(root, CODE_PACKAGES)


@lru_cache(maxsize=4)
def builder_version(root=_ROOT):
    """Digest of the source files of :data:`BUILDER_PACKAGES` under ``root``, as :func:`code_digest` makes it.

    Narrower than :func:`code_digest`: a change to a kernel or the simulator
    makes the cells again but keeps the voxel and tree files.
    """
    return _source_digest(root, BUILDER_PACKAGES)


def settings_key(study):
    """Digest of what a cell depends on: the study's settings and :func:`code_digest`."""
    keys = {"image": study.image, "samples": study.samples, "simd": study.simd, "presets": study.presets,
            "device": study.device, "stack": study.stack, "seed": study.seed, "repeats": study.repeats,
            "step_datasets": study.step_datasets, "loop": study.loop, "code": code_digest()}
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]


def git_commit():
    """The commit of the checkout the code runs from, with ``+dirty`` where the code packages differ from it;
    None outside a git checkout."""
    def git(*args):
        return subprocess.run(["git", *args], capture_output=True, text=True, check=True, cwd=_ROOT).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        return commit + "+dirty" if git("status", "--porcelain", "--", *CODE_PACKAGES) else commit
    except (OSError, subprocess.CalledProcessError):
        return None


def scene_name(spec):
    """The name a scene's cells are filed under: a built-in's name, or a file's stem."""
    return spec.split(":", 1)[1] if spec.startswith("builtin:") else Path(spec).stem


def partition(job, src_name=None):
    """The Hive partition folders of a job's datasets and cells."""
    return (f"scene={src_name or scene_name(job.scene)}", f"resolution={job.resolution}",
            f"structure={job.structure}", f"rays={job.rays}")


def cell_path(out, job, width):
    return Path(out, "cells", *partition(job), f"width={width}.json")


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


def job_done(out, job, study, keys):
    """Whether every width's cell of ``job`` is in ``out``, made with its scene's key (:func:`study_keys`)."""
    return all(read_cell(cell_path(out, job, w), keys[job.scene]) is not None for w in study.simd)


def read_cells(study, out, keys):
    """The study's current cells in ``out``: of its jobs and widths, made with its settings, code and scenes."""
    cells = [read_cell(cell_path(out, job, w), keys[job.scene]) for job in study_jobs(study) for w in study.simd]
    return [c for c in cells if c is not None]
