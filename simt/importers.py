"""Profiler counters beside the simulator: Nsight Compute, rocprof / Omniperf and GPUPerfAPI CSV.

Each importer returns one :class:`ProfilerCounters` per profiled kernel
launch, with SIMD efficiency as a fraction of the native width and cache hit
rates as fractions (None where the file has no such counter):

Nsight Compute (``ncu --csv``, the ``details`` page in long form or the
``raw`` page with a units row)
    ``smsp__thread_inst_executed_per_inst_executed.ratio`` / 32,
    ``l1tex__t_sector_hit_rate.pct``, ``lts__t_sector_hit_rate.pct``.
rocprof (``--pmc``) and Omniperf / rocprof-compute CSV
    ``VALUUtilization`` or ``VALU_Util`` (%), else ``VALU_Active_Threads`` /
    ``wave_size``; ``Vector_L1D_Cache_Hit_Rate`` (%); ``L2CacheHit`` or
    ``L2_Cache_Hit_Rate`` (%).
GPUPerfAPI counter CSV
    ``VALUUtilization`` (%), ``L0CacheHit`` or ``L1CacheHit`` (%),
    ``L2CacheHit`` (%).
"""

import csv
from dataclasses import dataclass
from pathlib import Path

from accel.util.errors import InputError

FORMATS = ("ncu", "rocprof", "gpa")


@dataclass(frozen=True)
class ProfilerCounters:
    """Counters of one kernel launch."""

    tool: str
    kernel: str
    efficiency: float
    l1_hit_rate: float
    l2_hit_rate: float


def _number(text):
    text = str(text).strip().replace(",", "").rstrip("%")
    try:
        return float(text)
    except ValueError:
        return None


def _rows(path):
    try:
        with open(path, newline="") as f:
            return [row for row in csv.reader(f) if row and not row[0].startswith("==")]
    except FileNotFoundError:
        raise InputError(f"{path}: no such profiler file") from None
    except (UnicodeDecodeError, csv.Error) as err:
        raise InputError(f"{path}: not a CSV file ({err})") from None


def _header(path, rows, needed):
    for i, row in enumerate(rows):
        if needed in row:
            return i, row
    raise InputError(f"{path}: no header row with a {needed!r} column; is this the right --profile-format?")


def _pct(value):
    return None if value is None else value / 100.0


def import_nsight_compute(path):
    rows = _rows(path)
    i, head = _header(path, rows, "Kernel Name")
    out = []
    if "Metric Name" in head:
        col = {name: head.index(name) for name in ("ID", "Kernel Name", "Metric Name", "Metric Value")}
        launches = {}
        for row in rows[i + 1:]:
            key = (row[col["ID"]], row[col["Kernel Name"]])
            launches.setdefault(key, {})[row[col["Metric Name"]]] = _number(row[col["Metric Value"]])
    else:
        # The raw page: one row of units after the header, then one row per launch.
        launches = {}
        for row in rows[i + 2:]:
            values = dict(zip(head, row))
            launches[(values.get("ID", ""), values["Kernel Name"])] = {k: _number(v) for k, v in values.items()}
    for (_, kernel), m in launches.items():
        ratio = m.get("smsp__thread_inst_executed_per_inst_executed.ratio")
        out.append(ProfilerCounters("Nsight Compute", kernel, None if ratio is None else ratio / 32.0,
                                    _pct(m.get("l1tex__t_sector_hit_rate.pct")),
                                    _pct(m.get("lts__t_sector_hit_rate.pct"))))
    return out


def _first(values, *names):
    for n in names:
        if values.get(n) is not None:
            return values[n]
    return None


def import_rocprof(path):
    rows = _rows(path)
    key = "KernelName" if any("KernelName" in r for r in rows) else "Kernel_Name"
    i, head = _header(path, rows, key)
    out = []
    for row in rows[i + 1:]:
        values = dict(zip(head, row))
        num = {k: _number(v) for k, v in values.items()}
        eff = _pct(_first(num, "VALUUtilization", "VALU_Util"))
        if eff is None and num.get("VALU_Active_Threads") is not None:
            eff = num["VALU_Active_Threads"] / (num.get("wave_size") or 64.0)
        out.append(ProfilerCounters("rocprof", values[key], eff, _pct(num.get("Vector_L1D_Cache_Hit_Rate")),
                                    _pct(_first(num, "L2CacheHit", "L2_Cache_Hit_Rate"))))
    return out


def import_gpa(path):
    rows = _rows(path)
    i, head = _header(path, rows, "VALUUtilization")
    name = next((c for c in ("KernelName", "Kernel Name", "Identifier") if c in head), None)
    out = []
    for k, row in enumerate(rows[i + 1:]):
        values = dict(zip(head, row))
        num = {c: _number(v) for c, v in values.items()}
        out.append(ProfilerCounters("GPUPerfAPI", values[name] if name else f"sample {k}",
                                    _pct(num.get("VALUUtilization")), _pct(_first(num, "L0CacheHit", "L1CacheHit")),
                                    _pct(num.get("L2CacheHit"))))
    return out


def import_profile(path, fmt):
    """Counters of a profiler file of format ``fmt`` (one of :data:`FORMATS`)."""
    if fmt not in FORMATS:
        raise InputError(f"unknown profile format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if not Path(path).is_file():
        raise InputError(f"{path}: no such profiler file")
    return {"ncu": import_nsight_compute, "rocprof": import_rocprof, "gpa": import_gpa}[fmt](path)
