"""``voxtrace run --cluster``: jobs as Dask tasks on worker processes give the cells of the in-process loop."""

import json
import os
import socket

import pytest

from accel.util.faults import FAULT_VARIABLE, ONCE_VARIABLE
from experiments.cells import cell_path, study_jobs
from experiments.cli import main
from experiments.cluster import (check_workers, close_cluster, local_cores, open_cluster, parse_cluster,
                                 thread_share)
from experiments.study import load_study
from outputs import hidden, outputs
from test_study import TINY, write


def _outputs(out):
    """Every cell and dataset table (without timing) and render of a study folder."""
    return outputs(out, only=("cells/", "data/", "renders/"))


def test_a_local_cluster_gives_the_cells_and_datasets_of_a_serial_run(tmp_path, monkeypatch):
    import experiments.study_runner as study_runner

    study = load_study(str(write(tmp_path, TINY)))
    serial, spread = tmp_path / "serial", tmp_path / "spread"
    jobs = len(study_jobs(study))
    assert study_runner.run_study(study, serial, quiet=True) == (jobs, 0)

    def refuse(*args):
        raise AssertionError("a job ran in the client process")

    # Workers are processes of their own (spawned), so this reaches the client only.
    monkeypatch.setattr(study_runner, "run_job", refuse)
    # A worker is killed in its first job (at its second traced frame or batch), once: the scheduler gives the
    # job to the other worker or to the one that replaces it, and the study ends with the serial run's cells.
    killed = tmp_path / "killed"
    monkeypatch.setenv(FAULT_VARIABLE, "traced:2:KILL")
    monkeypatch.setenv(ONCE_VARIABLE, str(killed))
    assert study_runner.run_study(study, spread, quiet=True, cluster="local:2") == (jobs, 0)
    assert killed.exists(), "a worker was killed"
    monkeypatch.delenv(FAULT_VARIABLE)
    expected = _outputs(serial)
    assert sum(k.startswith("cells/") for k in expected) == jobs * len(study.simd)
    assert {k.split("/")[1] for k in expected if k.startswith("data/")} >= {"summary", "warps", "lanes", "blocks"}
    assert _outputs(spread) == expected
    # Nothing of the killed worker's job is left: only the folder's lock.
    assert [h for h in hidden(spread) if h != ".lock"] == []
    assert json.loads((spread / "manifest.json").read_text())["workers"].startswith("on local:2 (2 workers")

    # A resumed cluster run makes only the missing job again, and the same.
    cell_path(spread, study_jobs(study)[-1], study.simd[0]).unlink()
    assert study_runner.run_study(study, spread, quiet=True, cluster="local:2") == (1, jobs - 1)
    assert _outputs(spread) == expected


@pytest.mark.parametrize("how", ["local", "address"])
def test_workers_split_the_cores(tmp_path, how):
    # Two workers on this machine take half its cores each: PoCL's device and numba see that many threads.
    from distributed import LocalCluster

    def worker_threads():
        # Nested, so that it goes to the workers by value (they can not import this test module).
        import numba

        from traversal.devices import choose_device

        return os.getpid(), choose_device()[1].compute_units, numba.config.NUMBA_NUM_THREADS

    share = thread_share(local_cores(), 2)
    if how == "local":
        spec, running = parse_cluster("local:2"), None
    else:
        # A running scheduler whose workers were started without a thread count: the run gives them theirs.
        running = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, memory_limit=0)
        spec = parse_cluster(running.scheduler_address)
    try:
        with open_cluster(spec) as client:
            assert check_workers(client, spec, tmp_path) == {"workers": 2, "threads": [share, share]}
            facts = client.run(worker_threads)
            close_cluster(client)
    finally:
        if running is not None:
            running.close()
    pids = {pid for pid, _, _ in facts.values()}
    assert len(pids) == 2 and os.getpid() not in pids
    assert [(units, numba) for _, units, numba in facts.values()] == [(share, share)] * 2


@pytest.mark.parametrize("value", ["locl", "local:0", "local:two", f"local:{local_cores() + 1}", "tcp://host",
                                   "tcp://host:99999", "http://host:8786", ""])
def test_a_bad_cluster_value_is_one_line(tmp_path, capsys, value):
    out = tmp_path / "out"
    assert main(["run", str(write(tmp_path, TINY)), "-o", str(out), "--quiet", "--cluster", value]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--cluster {value}:" in err and "local:N" in err
    assert not out.exists()


@pytest.mark.parametrize("scheduler", ["none", "without workers"])
def test_a_scheduler_that_does_not_answer_or_has_no_workers_is_one_line(tmp_path, capsys, monkeypatch, scheduler):
    import experiments.cluster as cluster
    from distributed import LocalCluster

    running = None
    if scheduler == "none":
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            # Nothing listens on the port once it is closed (bound, never listened on).
            address, message = f"tcp://127.0.0.1:{s.getsockname()[1]}", "no dask scheduler answers there"
    else:
        running = LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None)
        address, message = running.scheduler_address, "the scheduler has no workers"
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", 1)
    out = tmp_path / "out"
    try:
        assert main(["run", str(write(tmp_path, TINY)), "-o", str(out), "--quiet", "--cluster", address]) == 2
    finally:
        if running is not None:
            running.close()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_every_job_of_a_study_with_lane_maps_and_loop_variants_is_a_task_of_its_own(tmp_path):
    import experiments.study_runner as study_runner

    # Tasks of one key are one task to the scheduler: a job whose key another has would never run.
    study = load_study(str(write(tmp_path, TINY + 'lane_maps = ["rows8", "wg16"]\nloops = ["if-if", "while-while"]\n')))
    jobs = study_jobs(study)
    assert len(jobs) == 2 * 2 * 2 * 2 and len({study_runner._label(j) for j in jobs}) == len(jobs)


def test_the_progress_weighs_jobs_by_their_samples_before_any_is_done(tmp_path):
    from experiments.cells import Job, study_keys
    from experiments.estimate import job_costs

    study = load_study(str(write(tmp_path, TINY)))  # AO at 2 samples a pixel, primary at one
    jobs = study_jobs(study)
    costs = dict(zip(jobs, job_costs(study, tmp_path / "none", study_keys(study), jobs)))
    for job, cost in costs.items():
        primary = costs[Job(job.scene, job.resolution, job.structure, "primary")]
        assert cost == pytest.approx(primary * (2 if job.rays == "ao" else 1))


def test_jobs_go_to_the_scheduler_in_their_order_two_a_worker_at_a_time(tmp_path):
    import experiments.study_runner as study_runner
    from experiments.cells import study_keys

    # Handed over all at once, idle workers took later grids' and trees' builds beside the jobs (workers were
    # killed for memory in the paper grid) and ran jobs out of order.
    study = load_study(str(write(tmp_path, TINY.replace('["bvh", "octree"]', '["bvh", "kd", "octree"]'))))
    todo = study_jobs(study)
    submitted, finished = [], []
    with open_cluster(parse_cluster("local:2")) as client:
        real = client.submit

        def submit(fn, *args, key, **kwargs):
            submitted.append(key)
            return real(fn, *args, key=key, **kwargs)

        client.submit = submit
        study_runner._run_on_cluster(client, study, tmp_path / "out", None, study_keys(study), todo,
                                     lambda job: finished.append(sum(k.startswith("job ") for k in submitted)))
    jobs = [k.rsplit("-", 1)[0] for k in submitted if k.startswith("job ")]
    assert jobs == [f"job {study_runner._label(j)}" for j in todo]
    assert len(todo) == 6 and finished[0] <= 4, "at most two jobs a worker before the first is done"
    assert len(finished) == len(todo)
