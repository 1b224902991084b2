"""Faults injected where they bite (``accel/util/faults.py``): a command killed at a chosen point, then run again,
gives a clean run's outputs and leaves nothing of the killed run behind.

Each case runs the command in a fresh process with ``VOXTRACE_FAULT=STAGE:STEP:SIGNAL``: mid-compile (the signal
pending while the native kernel build runs), mid-cell (a frame or a batch just traced) and mid-write (an output
whole under its temporary name, not yet renamed), with SIGKILL, SIGTERM and SIGINT.
"""

import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from accel.util.faults import FAULT_VARIABLE, ONCE_VARIABLE, fault_point
from accel.util.signals import signals_held
from experiments.cli import main
from outputs import hidden, outputs
from test_study import TINY
from traversal.devices import choose_device

STATUS = {"KILL": -signal.SIGKILL, "TERM": 143, "INT": 130}
"""The exit status of a process stopped by each signal (the CLI's own for SIGTERM and SIGINT)."""
MESSAGE = {"TERM": "voxtrace: terminated", "INT": "voxtrace: interrupted"}

FRAME = ["--structure", "bvh", "--rays", "ao", "--spp", "2", "--width", "16", "--height", "12"]

# test_study's TINY on a smaller grid and image, at one width: its 4 jobs (2 structures x 2 ray types).
STUDY = (TINY.replace('"tiny"', '"faults"').replace("resolutions = [32]", "resolutions = [16]")
         .replace("image = [32, 16]", "image = [16, 12]").replace("simd = [8, 64]", "simd = [8]")
         .replace("hardware_width = 64", "hardware_width = 8"))

COMMANDS = {
    "render": lambda vox, study, out: ["render", vox, *FRAME, "--repeats", "1", "-o", out],
    "simulate": lambda vox, study, out: ["simulate", vox, *FRAME, "--simd", "8", "--quiet", "-o", out],
    "run": lambda vox, study, out: ["run", study, "--quiet", "-o", out],
}

# The study's whole matrix, every stage with every signal, from an empty folder: the default run takes one signal
# at each stage and each signal at one stage (SIGINT and SIGTERM end a command by one path, the CLI's Terminated;
# SIGINT in a kernel build waits for the build), -m slow the other six.  The single frames over an earlier
# output, every stage and every signal: the writes that replace it (render's folder, simulate's partitions moved
# aside) with SIGKILL, which no handler sees.
_SIGNAL_IN_DEFAULT_RUN = {"compile": "INT", "traced": "TERM", "write": "KILL"}
CASES = [pytest.param("run", stage, step, sig, id=f"run-{stage}-{step}-{sig}",
                      marks=() if sig == _SIGNAL_IN_DEFAULT_RUN[stage] else pytest.mark.slow)
         for stage, step in (("compile", 3), ("traced", 3), ("write", 20)) for sig in STATUS] + [
    pytest.param(*case, id="-".join(map(str, case))) for case in (
        ("render", "compile", 1, "INT"), ("render", "traced", 1, "TERM"), ("render", "write", 4, "KILL"),
        # Between its two renames: the earlier output aside, the new one not yet in place.
        ("render", "write", 5, "KILL"),
        ("simulate", "compile", 1, "KILL"), ("simulate", "traced", 1, "TERM"), ("simulate", "write", 6, "KILL"),
        ("simulate", "write", 6, "INT"))]


def _report(folder):
    """A study's REPORT.md without what timing decides: the cost and execution-time sections and their totals."""
    kept, timed = [], False
    for line in (folder / "REPORT.md").read_text().splitlines():
        if line.startswith("## "):
            timed = line.startswith(("## Cost", "## Execution time"))
        if not timed:
            kept.append(line)
    return kept


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A voxel file, a study file and each command's clean outputs."""
    folder = tmp_path_factory.mktemp("faults")
    vox, study = folder / "blob.parquet", folder / "faults.toml"
    assert main(["voxelize", "builtin:blob", "--res", "16", "-o", str(vox)]) == 0
    study.write_text(STUDY)
    clean = {}
    for command, argv in COMMANDS.items():
        out = folder / f"clean-{command}"
        assert main([str(a) for a in argv(vox, study, out)]) == 0
        clean[command] = out
    return vox, study, clean


def _voxtrace(argv, env=None):
    return subprocess.run([sys.executable, "-m", "experiments.cli", *map(str, argv)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=300)


@pytest.mark.parametrize("command, stage, step, sig", CASES)
def test_a_command_stopped_at_a_fault_gives_a_clean_runs_outputs_when_run_again(inputs, tmp_path, command, stage,
                                                                                  step, sig):
    vox, study, clean = inputs
    out = tmp_path / command
    if command != "run":
        shutil.copytree(clean[command], out)
    argv = [str(a) for a in COMMANDS[command](vox, study, out)]
    stopped = _voxtrace(argv, {FAULT_VARIABLE: f"{stage}:{step}:{sig}"})
    assert stopped.returncode == STATUS[sig], stopped.stderr
    assert "Traceback" not in stopped.stderr
    if sig in MESSAGE:
        # A study still writes the report of the cells done; the signal ends it as it came.
        assert stopped.stderr.strip().splitlines()[-1] == MESSAGE[sig], stopped.stderr

    assert main(argv) == 0
    only = ("cells/", "data/", "renders/") if command == "run" else ("",)
    assert outputs(out, only) == outputs(clean[command], only)
    if command == "run":
        assert _report(out) == _report(clean[command])
    # Nothing of the stopped run is left, in the folder or beside it: only the lock of a folder that takes one.
    assert [h for h in hidden(out) if h != ".lock"] == []


def test_a_fault_fires_once_at_its_step_and_with_a_once_file_in_one_process_only(tmp_path, monkeypatch):
    sent = []
    monkeypatch.setattr("accel.util.faults.signal.pthread_kill", lambda thread, sig: sent.append(sig))
    monkeypatch.setattr("accel.util.faults._reached", {})
    monkeypatch.setenv(FAULT_VARIABLE, "write:3:TERM")
    for stage in ("write", "traced", "write", "compile", "write", "write"):
        fault_point(stage)
    assert sent == [signal.SIGTERM], "the third write only"

    monkeypatch.setattr("accel.util.faults._reached", {})
    monkeypatch.setenv(FAULT_VARIABLE, "traced:1:INT")
    monkeypatch.setenv(ONCE_VARIABLE, str(tmp_path / "fired"))
    fault_point("traced")
    monkeypatch.setattr("accel.util.faults._reached", {})
    fault_point("traced")
    assert sent == [signal.SIGTERM, signal.SIGINT], "a second process (its count afresh) finds the once file"


@pytest.mark.parametrize("value", ["write", "write:0:INT", "write:1:HUP", "disk:1:INT", "write:x:KILL"])
def test_a_malformed_fault_is_refused_naming_what_is_valid(monkeypatch, value):
    monkeypatch.setenv(FAULT_VARIABLE, value)
    with pytest.raises(ValueError, match="STAGE:STEP:SIGNAL"):
        fault_point("write")


@pytest.mark.parametrize("to", ["the main thread", "the process"])
def test_a_signal_while_signals_are_held_is_acted_on_when_the_block_ends(to):
    # A Ctrl-C goes to the process: with the main thread's mask blocking it, another thread (here one that waits)
    # takes it, and Python would act on it at the main thread's next bytecode but for the noting handlers.
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    done = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with signals_held():
                if to == "the process":
                    os.kill(os.getpid(), signal.SIGINT)
                else:
                    signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
                time.sleep(0.05)
                done.append("the block ran to its end")
    finally:
        stop.set()
        other.join()
    assert done == ["the block ran to its end"]


def test_a_ctrl_c_during_a_kernel_build_ends_the_run_after_the_build_not_with_a_failed_build(monkeypatch):
    import pyopencl as cl

    from traversal import program

    # The fault's SIGINT is pending from just before the native build: as a Ctrl-C that lands during it.
    monkeypatch.setenv(FAULT_VARIABLE, "compile:1:INT")
    monkeypatch.setattr("accel.util.faults._reached", {})
    monkeypatch.setattr(program, "_BUILT", {})
    context = cl.Context([choose_device()[0]])
    with pytest.raises(KeyboardInterrupt):
        program.build_program(context, program.KernelOptions("bvh"))
    assert len(program._BUILT) == 1, "the build finished before the interrupt"


def test_the_next_write_sweeps_a_dead_writers_temporaries_and_leaves_a_live_ones(tmp_path):
    from accel.util.atomic import atomic_dir, atomic_path

    target = tmp_path / "out.parquet"
    # What a SIGKILL leaves: a temporary of atomic_path's pattern that no process holds; another file's stays.
    dead = tmp_path / ".out.parquet.abcd1234.tmp.parquet"
    other = tmp_path / ".other.parquet.abcd1234.tmp.parquet"
    for path in (dead, other):
        path.write_bytes(b"partial")
    with atomic_path(target) as live:
        live.write_bytes(b"one")
        # A second writer of the same output meanwhile (held by this one: its sweep must not take it).
        with atomic_path(target) as second:
            second.write_bytes(b"two")
        assert live.exists()
    assert target.read_bytes() == b"one"
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, target.name]

    folder = tmp_path / "render"
    stale = [tmp_path / ".render.abcd1234.tmp", tmp_path / ".render.efgh5678.old"]
    for path in stale:
        (path / "x").mkdir(parents=True)
    with atomic_dir(folder) as tmp:
        (tmp / "image.png").write_bytes(b"png")
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, target.name, "render"]
