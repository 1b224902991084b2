"""The error type for user mistakes.

Anything a user can get wrong (a path, a resolution, a field of a scene
description) raises :class:`InputError`.  The CLI prints its message and exits
non-zero without a traceback; any other exception is a bug in voxtrace.
"""


class InputError(ValueError):
    """A user-supplied file, option or value is invalid.

    The message names the offending file, field or value and says what would
    be valid.
    """
