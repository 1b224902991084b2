"""The tests' view of an output folder with the run's timings left out: what two runs of the same inputs share.

``outputs(folder)`` maps each file under it to its content: JSON without the
fields named in :data:`TIMING`, Parquet tables without such columns, other
files as bytes.  Hidden files (a folder's ``.lock``) are left out;
:func:`hidden` lists them.
"""

import json
from pathlib import Path

import pyarrow.parquet as pq

TIMING = {"seconds", "trace_seconds", "simulate_seconds", "median_seconds", "timing", "build_seconds", "data",
          "rays_per_second", "written"}
"""What a run's timing decides: the fields of a cell, a render's or manifest's JSON, and the columns of a dataset
(``data``, the digests of a study job's files, covers the summary's timing columns; the tables are compared
instead; ``written``, the manifest's date)."""


def untimed(value):
    """``value`` without the fields named in :data:`TIMING`, NaN as a string (so that it equals itself)."""
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if k not in TIMING}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    if isinstance(value, float) and value != value:
        return "NaN"
    return value


def outputs(folder, only=("",)):
    """Every file under ``folder`` but hidden ones (of those whose relative path starts with one of ``only``)."""
    found = {}
    for path in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        rel = path.relative_to(folder).as_posix()
        if any(part.startswith(".") for part in rel.split("/")) or not rel.startswith(tuple(only)):
            continue
        if path.suffix == ".json":
            found[rel] = untimed(json.loads(path.read_text()))
        elif path.suffix == ".parquet":
            found[rel] = untimed(pq.read_table(path).to_pydict())
        else:
            found[rel] = path.read_bytes()
    return found


def hidden(folder):
    """The hidden files and folders anywhere under ``folder`` (and beside it, named after it), as relative paths."""
    folder = Path(folder)
    inside = [p.relative_to(folder).as_posix() for p in folder.rglob(".*")]
    beside = [p.name for p in folder.parent.glob(f".{folder.name}.*")]
    return sorted(inside + beside)
