"""Profiler counters beside the simulator: Nsight Compute, rocprof / rocprofv3 / Omniperf and GPUPerfAPI CSV.

Each importer returns one :class:`ProfilerCounters` per profiled kernel
launch, with an efficiency as a fraction of the native width and cache hit
rates as fractions (None where the file has no such counter).  The
efficiency is *not* the simulator's quantity, and each says which it is
(:attr:`ProfilerCounters.quantity`): the simulator weighs every block by its
instructions, the profilers count only the instructions they count.

Nsight Compute (``ncu --csv``, the ``details`` page in long form or the
``raw`` page with a units row)
    ``smsp__thread_inst_executed_per_inst_executed.ratio`` / 32: active
    threads per executed warp instruction, over all instructions;
    ``l1tex__t_sector_hit_rate.pct``, ``lts__t_sector_hit_rate.pct``.
rocprof (``--pmc``, one row per dispatch), rocprofv3 (``counter_collection.csv``,
one row per counter per dispatch: ``Counter_Name``, ``Counter_Value``) and
Omniperf / rocprof-compute (``Kernel_Name`` columns, or ``Metric``, ``Avg``,
``Unit`` rows of an analysis table)
    VALU utilisation, VALU instructions only: ``SQ_THREAD_CYCLES_VALU`` ÷
    (``SQ_ACTIVE_INST_VALU`` × wave size) where both raw counters are there,
    else ``VALUUtilization`` or ``VALU_Util`` (%), else ``VALU Active
    Threads`` / ``VALU_Active_Threads`` ÷ wave size; the wave size from a
    ``wave_size`` column, else the caller's (the device's native width),
    else 64.  ``Vector_L1D_Cache_Hit_Rate`` / ``vL1D Cache Hit Rate`` (%);
    ``L2CacheHit``, ``L2_Cache_Hit_Rate`` or ``L2 Cache Hit Rate`` (%).
GPUPerfAPI counter CSV
    ``VALUUtilization`` (%), ``L0CacheHit`` or ``L1CacheHit`` (%),
    ``L2CacheHit`` (%).

An Omniperf analysis table has no kernel column (``omniperf analyze -k``
picks the kernel); its counters get the kernel name :data:`ANY_KERNEL`.
"""

import csv
from dataclasses import dataclass
from pathlib import Path

from accel.util.errors import InputError, OptionError

FORMATS = ("ncu", "rocprof", "gpa")

ANY_KERNEL = "*"
"""Kernel name of counters from a file that does not say which kernel they belong to."""

NCU_QUANTITY = "threads per warp instruction / 32, all instructions"
VALU_QUANTITY = "VALU utilisation, VALU instructions only"


@dataclass(frozen=True)
class ProfilerCounters:
    """Counters of one kernel launch."""

    tool: str
    kernel: str
    efficiency: float
    l1_hit_rate: float
    l2_hit_rate: float
    quantity: str = ""
    """What ``efficiency`` measures (it is never the simulator's block-weighted figure)."""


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
    raise OptionError("{path}: no header row with a {needed!r} column; is this the right {profile_format}?",
                      path=path, needed=needed)


def _pct(value):
    return None if value is None else value / 100.0


def _whole_rows(path, rows, head):
    """``rows`` (those after the header ``head``), refused where one is shorter: a file cut short."""
    for k, row in enumerate(rows):
        if len(row) < len(head):
            raise InputError(f"{path}: row {k + 1} after the header has {len(row)} of its {len(head)} columns: "
                             "the file is cut short or damaged")
    return rows


def import_nsight_compute(path):
    rows = _rows(path)
    i, head = _header(path, rows, "Kernel Name")
    out = []
    if "Metric Name" in head:
        col = {name: head.index(name) for name in ("ID", "Kernel Name", "Metric Name", "Metric Value")}
        launches = {}
        for row in _whole_rows(path, rows[i + 1:], head):
            key = (row[col["ID"]], row[col["Kernel Name"]])
            launches.setdefault(key, {})[row[col["Metric Name"]]] = _number(row[col["Metric Value"]])
    else:
        # The raw page: one row of units after the header, then one row per launch.
        launches = {}
        for row in _whole_rows(path, rows[i + 2:], head):
            values = dict(zip(head, row))
            launches[(values.get("ID", ""), values["Kernel Name"])] = {k: _number(v) for k, v in values.items()}
    for (_, kernel), m in launches.items():
        ratio = m.get("smsp__thread_inst_executed_per_inst_executed.ratio")
        out.append(ProfilerCounters("Nsight Compute", kernel, None if ratio is None else ratio / 32.0,
                                    _pct(m.get("l1tex__t_sector_hit_rate.pct")),
                                    _pct(m.get("lts__t_sector_hit_rate.pct")), NCU_QUANTITY))
    return out


def _first(values, *names):
    for n in names:
        if values.get(n) is not None:
            return values[n]
    return None


def _amd_counters(tool, kernel, num, wave_size):
    """One launch's counters from AMD counter and metric names (see the module docstring)."""
    wave = num.get("wave_size") or wave_size or 64.0
    cycles, insts = num.get("SQ_THREAD_CYCLES_VALU"), num.get("SQ_ACTIVE_INST_VALU")
    if cycles is not None and insts:
        eff = cycles / (insts * wave)
    else:
        eff = _pct(_first(num, "VALUUtilization", "VALU_Util", "VALU Utilization"))
        threads = _first(num, "VALU_Active_Threads", "VALU Active Threads")
        if eff is None and threads is not None:
            eff = threads / wave
    return ProfilerCounters(tool, kernel, eff, _pct(_first(num, "Vector_L1D_Cache_Hit_Rate", "vL1D Cache Hit Rate")),
                            _pct(_first(num, "L2CacheHit", "L2_Cache_Hit_Rate", "L2 Cache Hit Rate")), VALU_QUANTITY)


def import_rocprof(path, wave_size=None):
    rows = _rows(path)
    if any("Counter_Name" in r for r in rows):
        return _import_rocprofv3(path, rows, wave_size)
    if any("Metric" in r and "Avg" in r for r in rows):
        return _import_omniperf_table(path, rows, wave_size)
    key = "KernelName" if any("KernelName" in r for r in rows) else "Kernel_Name"
    i, head = _header(path, rows, key)
    out = []
    for row in rows[i + 1:]:
        values = dict(zip(head, row))
        num = {k: _number(v) for k, v in values.items()}
        tool = "Omniperf" if key == "Kernel_Name" else "rocprof"
        out.append(_amd_counters(tool, values[key], num, wave_size))
    return out


def _import_rocprofv3(path, rows, wave_size):
    # rocprofv3 --pmc ... --output-format csv: <pid>_counter_collection.csv, one row per counter
    # per dispatch; a counter with several dimensions comes in several rows, summed here.
    i, head = _header(path, rows, "Counter_Name")
    for needed in ("Dispatch_Id", "Kernel_Name", "Counter_Value"):
        if needed not in head:
            raise InputError(f"{path}: rocprofv3 counter file without a {needed!r} column")
    col = {n: head.index(n) for n in ("Dispatch_Id", "Kernel_Name", "Counter_Name", "Counter_Value")}
    launches = {}
    for row in rows[i + 1:]:
        if len(row) < len(head):
            continue
        key = (row[col["Dispatch_Id"]], row[col["Kernel_Name"]])
        counters = launches.setdefault(key, {})
        value = _number(row[col["Counter_Value"]])
        name = row[col["Counter_Name"]]
        if value is not None:
            counters[name] = counters.get(name, 0.0) + value
    return [_amd_counters("rocprofv3", kernel, num, wave_size) for (_, kernel), num in launches.items()]


def _import_omniperf_table(path, rows, wave_size):
    # An Omniperf / rocprof-compute analysis table (e.g. the speed-of-light table saved as CSV):
    # one metric per row, its value in Avg, a Unit column; the kernel was chosen at analysis time.
    i, head = _header(path, rows, "Metric")
    col = {n: head.index(n) for n in ("Metric", "Avg")}
    num = {}
    for row in rows[i + 1:]:
        if len(row) > max(col.values()):
            num[row[col["Metric"]].strip()] = _number(row[col["Avg"]])
    if not any(v is not None for v in num.values()):
        raise InputError(f"{path}: an Omniperf metric table with no values in its Avg column")
    return [_amd_counters("Omniperf", ANY_KERNEL, num, wave_size)]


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
                                    _pct(num.get("L2CacheHit")), VALU_QUANTITY))
    return out


def import_profile(path, fmt, wave_size=None):
    """Counters of a profiler file of format ``fmt`` (one of :data:`FORMATS`).

    ``wave_size``: lanes of the device's wavefront, for AMD counters of files without a
    ``wave_size`` column (default 64).
    """
    if fmt not in FORMATS:
        raise InputError(f"unknown profile format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if not Path(path).is_file():
        raise InputError(f"{path}: no such profiler file")
    if fmt == "rocprof":
        return import_rocprof(path, wave_size)
    return {"ncu": import_nsight_compute, "gpa": import_gpa}[fmt](path)
