"""``voxtrace run --cluster``: where a study's jobs run when they are Dask distributed tasks.

``local`` starts a :class:`distributed.LocalCluster` of worker *processes* on
this machine, one per core (``local:N``: N of them), each running one job at
a time; ``tcp://HOST:PORT`` joins a running ``dask scheduler`` whose ``dask
worker`` processes may be on other machines.  Processes, not threads: numba's
and PoCL's code holds the GIL poorly, and PoCL's state is per process.  The
study runner (:mod:`experiments.study_runner`) hands the jobs out; this module opens the
cluster, splits the cores and checks the workers.

The cores are split so that the workers do not oversubscribe a machine: a
worker takes ``cores // slots`` threads (its host's cores over the task slots
of the workers on that host, at least one), through the environment variables
:data:`THREAD_VARIABLES`, which must be set before the process loads OpenCL or
numba: ``POCL_CPU_MAX_CU_COUNT`` for PoCL's ``cpu`` device (PoCL 4 and later),
``POCL_MAX_PTHREAD_COUNT`` for its older ``pthread`` device (PoCL 3, which
ignores the first; its device then reports that many compute units), and
``NUMBA_NUM_THREADS``.  A local worker is started with them.  A worker of a
running scheduler gets them when the run joins, unless its own environment
sets them (``POCL_MAX_PTHREAD_COUNT=4 dask worker ...`` wins) or it loaded
OpenCL or numba for an earlier run, when it keeps the count it had.

Workers read the scenes and read and write the study's output folder under the
client's paths, so with an address that folder (and a scene folder given with
``--scenes``) must be on a file system that every worker mounts at the same
place, and every worker must run the same voxtrace code.  Both are checked
when the run joins (a one-line :class:`~accel.util.errors.InputError` says
which worker fails), as is a scheduler that does not answer or has no workers.
"""

import contextlib
import logging
import os
import re
import signal
import socket
import sys
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path

from accel.util.atomic import display
from accel.util.errors import OptionError

THREAD_VARIABLES = ("POCL_CPU_MAX_CU_COUNT", "POCL_MAX_PTHREAD_COUNT", "NUMBA_NUM_THREADS")
"""What sets a worker's threads: PoCL's ``cpu`` device (4.x and later), its ``pthread`` device (3.x), numba."""

CONNECT_TIMEOUT = 10
"""Seconds to wait for a scheduler to answer, and for it to have a worker."""

_ADDRESS = re.compile(r"tcp://(?:[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\]):(\d{1,5})")


@dataclass(frozen=True)
class ClusterSpec:
    """Where jobs run: ``workers`` local processes, or the scheduler at ``address`` (the other is None)."""

    workers: int | None = None
    address: str | None = None

    def __str__(self):
        return self.address or f"local:{self.workers}"


def local_cores():
    """The cores this process may run on (its CPU affinity, which a container or ``taskset`` may narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def thread_share(cores, slots):
    """Threads for each of ``slots`` jobs running at once on ``cores`` cores: an even split, at least one."""
    return max(1, cores // max(1, slots))


def parse_cluster(text):
    """``--cluster``'s value as a :class:`ClusterSpec`.

    Raises
    ------
    InputError
        Anything but ``local``, ``local:N`` with N in 1..cores, or ``tcp://HOST:PORT``.
    """
    cores = local_cores()
    valid = f"expected local, local:N (N workers, 1..{cores}: the cores of this machine) or tcp://HOST:PORT " \
            "(a running dask scheduler)"
    if text == "local":
        return ClusterSpec(workers=cores)
    if text.startswith("local:"):
        n = text.split(":", 1)[1]
        if not n.isdecimal() or not 1 <= int(n) <= cores:
            raise OptionError("{cluster} {text}: {valid}", text=text, valid=valid)
        return ClusterSpec(workers=int(n))
    match = _ADDRESS.fullmatch(text)
    if match is None or not 1 <= int(match[1]) <= 65535:
        raise OptionError("{cluster} {text}: {valid}", text=text, valid=valid)
    return ClusterSpec(address=text)


def thread_env(threads):
    """The environment that gives a worker process ``threads`` threads (:data:`THREAD_VARIABLES`)."""
    return {name: str(threads) for name in THREAD_VARIABLES}


@contextlib.contextmanager
def open_cluster(spec):
    """A :class:`distributed.Client` on the cluster of ``spec``, closed (a local cluster shut down) after.

    A local cluster listens on the loopback address only and has no dashboard
    and no memory limit: a worker holds what its job needs, as the in-process
    loop would (N workers hold N jobs at once).
    """
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if spec.address is None:
            with _sigint_ignored_by_children():
                cluster = stack.enter_context(LocalCluster(
                    n_workers=spec.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=None, memory_limit=0, silence_logs=logging.CRITICAL,
                    env=thread_env(thread_share(local_cores(), spec.workers))))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(spec.address, timeout=CONNECT_TIMEOUT))
            except (OSError, TimeoutError) as err:
                raise OptionError("{cluster} {spec}: no dask scheduler answers there within {timeout} s "
                                  "({reason}); start one with 'dask scheduler'",
                                  spec=spec, timeout=CONNECT_TIMEOUT, reason=_first_line(err)) from None
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
            except TimeoutError:
                raise OptionError("{cluster} {spec}: the scheduler has no workers; start them with "
                                  "'dask worker {spec} --nthreads 1'", spec=spec) from None
        yield client


@contextlib.contextmanager
def _sigint_ignored_by_children():
    """Processes started inside ignore SIGINT (an ignored signal stays ignored across ``exec``, and Python keeps it so).

    A Ctrl-C at the terminal goes to the whole process group: the client
    alone should act on it (and shut the workers down), not every worker with
    a traceback of its own.  This process ignores SIGINT meanwhile, for the
    seconds the workers take to start (a Ctrl-C then is lost; SIGTERM is not).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def close_cluster(client):
    """Close ``client`` and shut down the local cluster it runs (its workers stop, jobs in flight with them).

    The workers of a running scheduler stay; a job one of them has begun ends there and writes its cells.
    """
    cluster = client.cluster
    client.close()
    if cluster is not None:
        cluster.close()


def check_workers(client, spec, out):
    """Check that every worker runs this code and sees ``out``; give each its share of its host's cores.

    Returns
    -------
    dict
        ``workers`` (how many), ``threads`` (the threads of each worker, sorted; None where its environment
        does not say).
    """
    from experiments.code_version import code_digest

    probe = Path(out, ".scratch", f"probe-{uuid.uuid4().hex}")
    token = uuid.uuid4().hex
    probe.parent.mkdir(parents=True, exist_ok=True)
    probe.write_text(token)
    try:
        facts = client.run(_worker_facts, str(probe.resolve()))
    except Exception as err:  # noqa: BLE001 - whatever a worker fails with, it can not run the study's jobs
        raise OptionError("{cluster} {spec}: a worker can not run voxtrace's code ({kind}: {reason}); "
                          "install the same voxtrace on every worker",
                          spec=spec, kind=type(err).__name__, reason=_first_line(err)) from None
    finally:
        probe.unlink()
    mine = code_digest()
    for worker, fact in sorted(facts.items()):
        if fact["digest"] != mine:
            raise OptionError("{cluster} {spec}: worker {worker} runs other voxtrace code (digest {digest}, "
                              "this client {mine}); install the same version on every worker",
                              spec=spec, worker=worker, digest=fact["digest"], mine=mine)
        if fact["probe"] != token:
            raise OptionError("{cluster} {spec}: worker {worker} does not see the output folder {out}; "
                              "put it on a file system that every worker mounts at the same path",
                              spec=spec, worker=worker, out=display(Path(out).resolve()))
    if spec.address is not None:
        hosts = {}
        for worker, fact in facts.items():
            hosts.setdefault(fact["host"], []).append(worker)
        for workers in hosts.values():
            slots = sum(facts[w]["slots"] for w in workers)
            client.run(_take_threads, thread_share(facts[workers[0]]["cores"], slots), workers=workers)
        facts = client.run(_worker_facts, None)
    threads = sorted((f["threads"] for f in facts.values()), key=lambda t: (t is None, t))
    return {"workers": len(facts), "threads": threads}


def _worker_facts(probe, dask_worker):
    """On a worker: its host, cores, task slots, threads, code digest and the content of the file ``probe``."""
    from experiments.code_version import code_digest

    try:
        token = Path(probe).read_text() if probe else None
    except OSError:
        token = None
    threads = os.environ.get("POCL_CPU_MAX_CU_COUNT") or os.environ.get("POCL_MAX_PTHREAD_COUNT")
    return {"host": socket.gethostname(), "cores": local_cores(), "slots": dask_worker.state.nthreads,
            "threads": int(threads) if threads and threads.isdecimal() else None, "digest": code_digest(),
            "probe": token}


def _take_threads(threads):
    """On a worker of a running scheduler: take ``threads`` threads where its environment and state still allow."""
    if "pyopencl" in sys.modules or "numba" in sys.modules:
        return
    # A PoCL count the worker's own environment sets holds for either PoCL device.
    pocl = os.environ.get("POCL_CPU_MAX_CU_COUNT") or os.environ.get("POCL_MAX_PTHREAD_COUNT") or str(threads)
    for name, value in thread_env(threads).items():
        os.environ.setdefault(name, pocl if name.startswith("POCL") else value)


def _first_line(err):
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__
