"""Suite-wide set-up."""

import signal

# A shell starts a background job with SIGINT ignored, and Python then keeps it ignored: the tests that
# interrupt a run with SIGINT need Python's own handler, however the suite was started.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
