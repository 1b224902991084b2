"""Helpers every layer of voxtrace may import: the user-error type, atomic file output, growable arrays.

Nothing here imports any other part of voxtrace."""
