"""Suite-wide set-up."""

import os
import signal
import subprocess
import sys
from pathlib import Path

# A shell starts a background job with SIGINT ignored, and Python then keeps it ignored: the tests that
# interrupt a run with SIGINT need Python's own handler, however the suite was started.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


# Fewer tests than this (one file, say) reach few of the compiles, and would wait for none of them.
WARM_FROM_TESTS = 200


def pytest_collection_finish(session):
    # tests/warm.py: the first numba compiles on the core the suite leaves idle.
    if len(session.items) >= WARM_FROM_TESTS and not session.config.option.collectonly:
        session.config._warm = subprocess.Popen(
            [sys.executable, "-m", "tests.warm"], cwd=Path(__file__).resolve().parents[1],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def pytest_sessionfinish(session):
    warm = getattr(session.config, "_warm", None)
    if warm is not None and warm.poll() is None:
        os.killpg(warm.pid, signal.SIGKILL)
        warm.wait()
