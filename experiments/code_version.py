"""Which code made a result: digests of the sources that decide a cell's numbers or a cached file's bytes.

Standard library only, so that a Dask worker can say which code it runs
before it loads numba or OpenCL (:mod:`experiments.cluster` sets their
thread counts first).
"""

import hashlib
import subprocess
from functools import lru_cache
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent

CODE_PACKAGES = ("accel", "traversal", "simt", "experiments/study_runner.py", "experiments/scene_input.py",
                 "experiments/study_files.py")
"""Packages and files whose code decides a cell's numbers: builders and layouts, kernels, ``cfg.toml`` and the
weight tables, the simulator and its presets, and how a study's jobs call them."""

_CODE_SUFFIXES = {".py", ".h", ".cl", ".toml"}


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
