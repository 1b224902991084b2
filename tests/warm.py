"""Numba's first compiles of the functions most tests reach, made in a process beside the suite's.

CI runs the suite from an empty numba cache on two cores, and the first compiles cost minutes (the
simulator alone over a minute). Most of the suite keeps one core busy: a PoCL build, a numba compile,
Python. :mod:`tests.conftest` starts this module when the session starts. It compiles into the shared
cache (``NUMBA_CACHE_DIR``) on the other core, and the suite's process then loads what it finds there.
Where the suite gets to a function first, both compile it, and numba's cache keeps one. A failure here
costs only time, so this process prints nothing.

The voxeliser is left out: the suite needs it in its first seconds. The rest goes in the order the
suite first needs it: the builders and the simulator, then the DDA and the re-packer.
"""

import sys
import tempfile
from pathlib import Path

import numpy as np


def _grid():
    """A voxelised sphere shell (16 voxels across) built with numpy: no numba, unlike the voxeliser."""
    from accel.voxels.morton import morton_encode
    from accel.voxels.voxelize import VoxelGrid

    n = 16
    xyz = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(xyz + 0.5 - n / 2, axis=1)
    positions = xyz[(r > n / 2 - 2) & (r < n / 2)].astype(np.uint16)
    positions = positions[np.argsort(morton_encode(positions), kind="stable")]
    return VoxelGrid(positions, np.array([n, n, n], dtype=np.int64), np.eye(4), n, {"source": "warm"})


def main():
    from accel.builders.trees import STRUCTURES, build_tree
    from accel.files.tree_files import load_tree, save_tree
    from accel.files.voxel_files import save_voxels
    from accel.oracle.dda import build_occupancy, dda_first_hit
    from experiments.cli import main as cli

    grid = _grid()
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        voxels = folder / "warm.parquet"
        save_voxels(grid, voxels)
        frame = ["--width", "16", "--height", "16", "--quiet"]
        cli(["simulate", str(voxels), "--structure", "bvh", "--rays", "ao", "--spp", "4", *frame,
             "-o", str(folder / "s")])
        for structure in STRUCTURES:
            save_tree(build_tree(grid, structure), folder / f"{structure}.parquet")
            load_tree(folder / f"{structure}.parquet")
        rng = np.random.default_rng(0)
        dda_first_hit(build_occupancy(grid.positions, grid.dims), rng.uniform(-4, 20, (64, 3)),
                      rng.normal(size=(64, 3)))
        cli(["simulate", str(voxels), "--structure", "bvh", "--rays", "ao", "--spp", "4", "--repack", "4",
             *frame, "-o", str(folder / "r")])


if __name__ == "__main__":
    sys.exit(main())
