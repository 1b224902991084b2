"""Which cells of the (compile target x loop variant) matrix the default run checks, and which only ``-m slow``.

The default run checks every target's build of the default loop and every loop variant's build for ``gfx701``
(the study's GPU): a kernel edit that changes any build shows in them, and the suite stays within CI's time on
two cores.  ``pytest -m slow`` checks the remaining loop variants of the other targets, alike.
"""

import pytest

from traversal.cfg import DEFAULT_LOOP

FULL_MATRIX_TARGET = "gfx701"


def in_default_run(target, loop):
    """Whether the default run checks the build of ``loop`` for ``target``."""
    return loop == DEFAULT_LOOP or target == FULL_MATRIX_TARGET


def matrix_param(*values, target, loop, id=None):
    """A :func:`pytest.param` of ``values``, marked ``slow`` where the default run does not check the cell."""
    return pytest.param(*values, id=id, marks=() if in_default_run(target, loop) else pytest.mark.slow)
