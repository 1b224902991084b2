"""Holding SIGINT and SIGTERM back over a block that a signal must not cut short."""

import contextlib
import os
import signal
import threading

HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_held():
    """Hold SIGINT and SIGTERM back until the block is done, then act on the first one that came.

    For a report being written, and for a native kernel build, which a Ctrl-C
    would fail with an OpenCL error and a traceback.  Python runs signal
    handlers on the main thread whichever thread the signal was delivered to
    (numba's, PoCL's and Arrow's threads included), so a blocking mask alone
    would not hold it: on the main thread, handlers that only take note do,
    and the mask keeps the signal from interrupting the block's own system
    calls.  On another thread only the mask applies (the main thread acts on
    the signal as it comes).
    """
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, HELD)
    if threading.current_thread() is not threading.main_thread():
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        return
    came = []
    old = {sig: signal.signal(sig, lambda signum, frame: came.append(signum)) for sig in HELD}
    try:
        yield
    finally:
        # Unblocked while the handlers still take note: a signal pending on this thread lands in ``came``.
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if came:
            handler = old[came[0]]
            if callable(handler):
                handler(came[0], None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), came[0])
