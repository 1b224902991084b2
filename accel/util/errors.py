"""The error types for user mistakes.

Anything a user can get wrong (a path, a resolution, a field of a scene
description) raises :class:`InputError`.  The CLI prints its message and exits
non-zero without a traceback; any other exception is a bug in voxtrace.

A bad setting of an option object raises :class:`OptionError`, whose text
names the object's fields; each front end (the command line, a study file)
renders it with the names its user wrote (``--stack`` for ``stack_size``).
"""

import string


class InputError(ValueError):
    """A user-supplied file, option or value is invalid.

    The message names the offending file, field or value and says what would
    be valid.
    """


class _Names(dict):
    def __missing__(self, field):
        return field


class OptionError(InputError):
    """A bad option value, its message a template that names fields as ``{field}``.

    Parameters
    ----------
    template : str
        The message, with each field it names written ``{field}`` (literal
        braces doubled).
    **values
        Values the template names as ``{name!r}`` or ``{name}`` beside the fields
        (for example the bad value itself).

    Attributes
    ----------
    fields : tuple of str
        The fields the message names, first the one at fault.
    """

    def __init__(self, template, **values):
        self.template, self.values = template, values
        self.fields = tuple(f for _, f, _, _ in string.Formatter().parse(template)
                            if f is not None and f not in values)
        super().__init__(self.render())

    def render(self, names=None):
        """The message with each field named as ``names`` maps it (a field not in ``names`` keeps its own name)."""
        mapped = _Names(names or {})
        mapped.update(self.values)
        return self.template.format_map(mapped)


def with_context(err, context):
    """``err`` with the plain text ``context`` before its message; an :class:`OptionError` keeps its fields.

    For a caller that says where an error arose (a file, a fallback it tried)
    and re-raises: a front end can still name the fields its own way.
    """
    if isinstance(err, OptionError):
        return OptionError(context.replace("{", "{{").replace("}", "}}") + err.template, **err.values)
    return InputError(context + str(err))
