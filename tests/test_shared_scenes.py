"""The real scenes of ../shared/scenes (slow: run with ``pytest -m slow``)."""

from pathlib import Path

import pytest

from accel.scenes.mesh import load_mesh
from accel.builders.trees import STRUCTURES, build_tree
from accel.voxels.voxelize import voxelize

SHARED = Path(__file__).resolve().parents[2] / "shared" / "scenes"
CONFERENCE = SHARED / "conference" / "conference.obj"


@pytest.mark.slow
@pytest.mark.skipif(not CONFERENCE.exists(), reason=f"{CONFERENCE} is absent (the shared scenes are not beside the project)")
def test_conference_voxelises_at_2048_and_all_structures_build():
    grid = voxelize(load_mesh(CONFERENCE), 2048)
    assert max(grid.dims) == 2048 and len(grid) > 1_000_000
    for structure in STRUCTURES:
        stats = build_tree(grid, structure).stats
        assert stats["voxels"] == len(grid)
        assert sum(stats["voxels_per_leaf"].values()) == stats["leaves"]
