"""Parquet files with voxtrace's key-value metadata.

Every voxtrace Parquet file carries ``voxtrace.format`` (what it holds) and
``voxtrace.format_version`` in its schema metadata, plus format-specific keys;
values are JSON text so any Parquet reader can decode them.
"""

import contextlib
import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from accel.util.atomic import atomic_path, display
from accel.util.errors import InputError


def write_table(table, path, fmt, version, meta, **options):
    """Write ``table`` atomically with voxtrace metadata.

    Parameters
    ----------
    table : pyarrow.Table
    path : path-like
    fmt : str
        Value of ``voxtrace.format``.
    version : int
        Value of ``voxtrace.format_version``.
    meta : dict of str to JSON-serialisable
        Stored under ``voxtrace.<key>``.
    **options
        Passed to :func:`pyarrow.parquet.write_table` (row groups, dictionaries).
    """
    kv = {"voxtrace.format": fmt, "voxtrace.format_version": version}
    kv.update({f"voxtrace.{k}": v for k, v in meta.items()})
    table = table.replace_schema_metadata({k: json.dumps(v) for k, v in kv.items()})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", **options)


def peek_format(path):
    """The ``voxtrace.format`` of a Parquet file, read from its footer alone; None if it has none or can not be read.

    For choosing a reader: the reader then reports what is wrong with the file.
    """
    try:
        with open(path, "rb") as f:
            raw = (pq.read_schema(f).metadata or {}).get(b"voxtrace.format")
        return json.loads(raw) if raw is not None else None
    except (pa.ArrowException, OSError, ValueError):
        return None


def read_table(path, fmt, version, columns=None):
    """Read a voxtrace Parquet file, checking its format and version.

    Returns
    -------
    table : pyarrow.Table
    meta : dict
        The ``voxtrace.*`` metadata with the prefix removed, JSON-decoded.

    Raises
    ------
    InputError
        If the file is missing, not Parquet, or not a ``fmt`` file of
        ``version``.
    """
    shown = _shown(path, fmt)
    with _readable(shown):
        # A Python file object: pyarrow can not open names that are not UTF-8.
        with open(path, "rb") as f:
            table = pq.read_table(f, columns=columns)
        _validate(table)
    return table, _voxtrace_meta(shown, table.schema.metadata, fmt, version)


class RowGroups:
    """A voxtrace Parquet file read one row group at a time (a context manager), for a reader that copies
    each group into arrays of its own and so holds one group beside them, not the whole table.

    Attributes
    ----------
    meta : dict
        As :func:`read_table`'s.
    schema : pyarrow.Schema
    num_row_groups : int
    """

    def __init__(self, path, fmt, version):
        self.shown = _shown(path, fmt)
        with _readable(self.shown):
            self._file = open(path, "rb")
        try:
            with _readable(self.shown):
                self._parquet = pq.ParquetFile(self._file)
                self.schema = self._parquet.schema_arrow
                self.schema.names
            self.meta = _voxtrace_meta(self.shown, self.schema.metadata, fmt, version)
        except BaseException:
            self._file.close()
            raise
        self.num_row_groups = self._parquet.metadata.num_row_groups

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()

    def read(self, group, columns=None):
        """Row group ``group`` as a table (of ``columns``, default all), checked whole."""
        with _readable(self.shown):
            table = self._parquet.read_row_group(group, columns=columns)
            _validate(table)
        return table


def _shown(path, fmt):
    shown = display(path)
    if Path(path).is_dir():
        raise InputError(f"{shown}: is a folder, not a {fmt} file")
    return shown


@contextlib.contextmanager
def _readable(shown):
    """Turn pyarrow's and the file system's errors into one :class:`InputError` line naming the file."""
    try:
        yield
    except FileNotFoundError:
        raise InputError(f"{shown}: no such file") from None
    except (pa.ArrowException, OSError, UnicodeDecodeError) as err:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(f"{shown}: not a readable Parquet file ({reason})") from None


def _validate(table):
    # A damaged file can hold names and strings that are not UTF-8, which pyarrow decodes only when asked.
    table.column_names
    table.validate(full=True)


def _voxtrace_meta(shown, raw, fmt, version):
    """The ``voxtrace.*`` keys of schema metadata ``raw``, checked to name ``fmt`` at ``version``."""
    raw = raw or {}
    meta = {}
    for k, v in raw.items():
        key = k.decode("utf-8", "replace")
        if key.startswith("voxtrace."):
            try:
                meta[key[len("voxtrace."):]] = json.loads(v)
            except ValueError:
                raise InputError(f"{shown}: metadata {key} is not JSON; not a voxtrace {fmt} file") from None
    if meta.get("format") != fmt:
        raise InputError(
            f"{shown}: not a voxtrace {fmt} file (its voxtrace.format is {meta.get('format')!r})"
        )
    if type(meta.get("format_version")) is not int or meta.get("format_version") != version:
        raise InputError(
            f"{shown}: {fmt} format version {meta.get('format_version')!r}; "
            f"this voxtrace reads version {version}"
        )
    return meta
