"""``voxtrace bench build``'s stage processes: their peak memory is the stage's own, and their failures are named."""

import os

import numpy as np
import pytest

from accel.util.errors import InputError
from experiments.bench_build import _measure, in_fresh_process
from experiments.cli import main

MIB = 1 << 20


def touched(mib):
    a = np.ones(mib * MIB, dtype=np.uint8)
    return int(a[::4096].sum())


def stage_after_a_larger_freed_one(before_mib, stage_mib):
    # A larger array held and freed before the stage: the stage's peak must not count it.
    touched(before_mib)
    _, _, peak, before = _measure(lambda: touched(stage_mib), 1)
    return peak - before


def refuse():
    raise InputError("voxels.parquet: a user mistake")


def die():
    os._exit(3)


def test_a_stage_peak_is_its_own_working_memory():
    grown = in_fresh_process("test", stage_after_a_larger_freed_one, 400, 100)
    assert 95 * MIB <= grown < 140 * MIB


def test_a_stage_that_fails_is_named():
    with pytest.raises(InputError, match="a user mistake"):
        in_fresh_process("test", refuse)
    with pytest.raises(InputError, match=r"the voxelise stage's process died \(exit status 3\)$"):
        in_fresh_process("voxelise", die)


def test_a_bad_setting_is_named_by_its_flag(capsys):
    assert main(["bench", "build", "--peer-res", "-1"]) == 2
    assert capsys.readouterr().err == ("voxtrace: error: --peer-res must be 0 (no trimesh comparison) or a "
                                       "resolution, got -1\n")
