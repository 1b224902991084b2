"""Faults injected where they bite: a signal sent to this process at a named point of its work.

The tests stop a run deterministically with the environment variable
``VOXTRACE_FAULT=STAGE:STEP:SIGNAL``: the ``STEP``-th time (from 1) this
process reaches a point of ``STAGE``, it sends itself ``SIGNAL`` (``KILL``,
``TERM`` or ``INT``).  With ``VOXTRACE_FAULT_ONCE=PATH`` as well, the fault
fires only in the process that first creates ``PATH`` (so a rerun, or the
Dask worker that replaces a killed one, runs clean).

The stages (:data:`STAGES`):

``compile``
    inside a kernel build, with the signal pending while the native build
    runs (:func:`accel.util.signals.signals_held`), as a Ctrl-C that lands
    during it would be;
``traced``
    a frame, or a batch of a frame's work-items, has just been traced;
``write``
    an output has been written under its temporary name (or a run's old
    partitions moved aside) and is about to be renamed into place.

Unset, a fault point costs one dictionary lookup.
"""

import os
import signal
import threading

FAULT_VARIABLE = "VOXTRACE_FAULT"
ONCE_VARIABLE = "VOXTRACE_FAULT_ONCE"
STAGES = ("compile", "traced", "write")
SIGNALS = {"KILL": signal.SIGKILL, "TERM": signal.SIGTERM, "INT": signal.SIGINT}

_reached = {}
_lock = threading.Lock()


def _fault():
    """The ``(stage, step, signal)`` the environment asks for, or None; a malformed value is an error."""
    text = os.environ.get(FAULT_VARIABLE)
    if not text:
        return None
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in STAGES or not parts[1].isdigit() or int(parts[1]) < 1 \
            or parts[2] not in SIGNALS:
        raise ValueError(f"{FAULT_VARIABLE}={text!r}: give STAGE:STEP:SIGNAL, STAGE one of {', '.join(STAGES)}, "
                         f"STEP from 1, SIGNAL one of {', '.join(SIGNALS)}")
    return parts[0], int(parts[1]), SIGNALS[parts[2]]


def fault_point(stage):
    """Count one arrival at a point of ``stage``; send the asked-for signal where this is the asked-for step.

    The signal goes to the main thread (where Python handles SIGINT and
    SIGTERM), so a point on a worker thread stops the run as a Ctrl-C would.
    """
    fault = _fault()
    if fault is None or fault[0] != stage:
        return
    with _lock:
        _reached[stage] = step = _reached.get(stage, 0) + 1
    if step != fault[1]:
        return
    once = os.environ.get(ONCE_VARIABLE)
    if once:
        try:
            os.close(os.open(once, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return
    if fault[2] == signal.SIGKILL:
        os.kill(os.getpid(), signal.SIGKILL)
    signal.pthread_kill(threading.main_thread().ident, fault[2])
