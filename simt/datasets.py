"""The simulator's Parquet datasets, Hive-partitioned
``NAME/scene=S/resolution=N/structure=X/rays=R[/lane_map=L][/loop=V][/width=W]/part-K.parquet``.

``lane_map=L`` is there where the run named its lane map
(:mod:`traversal.lane_maps`; a study with a lane-map axis, ``simulate
--lane-map``), ``loop=V`` where it named its loop variant
(:data:`traversal.cfg.LOOPS`; a study with a loop axis, ``simulate
--loop``): runs of the default that named none keep the shorter path, so
the runs that named one sit inside their partition, and a run that names
none is refused where its partition holds such runs, which replacing it
would delete (:func:`run_scratch`).

Every file carries ``voxtrace.format`` (the dataset name) and
``voxtrace.format_version`` (:data:`VERSION`) in its schema metadata and is
written atomically, so DuckDB (``read_parquet('DIR/warp_steps/**/*.parquet',
hive_partitioning = true)``), Polars and pandas read a run directly, even one
still in progress.

``warp_steps`` (per width)
    ``warp`` int64, ``step`` int32 (index within the warp), ``block`` int16,
    ``active`` int16 (active lanes), ``mask`` uint64 (W <= 64: lane j at bit
    j; null beyond), ``mask_wide`` binary (W > 64: ceil(W/8) bytes, lane j at
    bit j % 8 of byte j // 8; null up to 64; variable-length rather than
    fixed-size so that all widths share one schema), ``lines`` int16 (distinct sectors requested: cache lines
    where the preset's lines have no sectors), ``l1_hits``, ``l2_hits`` int16
    (sectors that hit in L1; that missed L1 and hit L2), ``successors``
    fixed-size list<int16> (the active lanes that go on to each successor of
    the block, in the order of the ``cfg`` dataset's ``successors``, zeros
    after them: with ``successor_weights`` they give the step's weighted
    lanes, :class:`traversal.cfg.StepWeights`).
``warps`` (per width)
    ``warp`` int64, ``steps`` int32 (issued), ``efficiency`` float64
    (weighted), ``restarts`` int32 (restart steps issued), and
    ``active_histogram`` list<int32> of W+1 counts: steps with k active lanes.
``lanes``
    ``lane`` int64 (work-item), ``x``, ``y`` int32 (its pixel, -1 outside the
    image), ``events`` int32, and per-lane counts ``samples``, ``interior``,
    ``leaves``, ``voxels``, ``pushes``, ``pops``, ``drops``, ``restarts``,
    ``hits`` int32 (a wide BVH's ``pushes`` and ``drops`` count steps: one pushes all
    the children a node leaves, and may lose several).
``lane_events`` (optional)
    ``lane`` int64, ``seq`` int32, ``block`` int16, ``buffer`` int16 (-1 for
    none), ``index`` int64 (what the kernel recorded: the node index in
    ``nodes``, the ushort word index in ``leaves``; 0 for none), ``offset``
    int64 (bytes from the buffer's start: ``index`` times the buffer's
    element size, :func:`simt.addresses.buffer_units`, scaled on the host in 64
    bits; 0 for none).
``cache_trace`` (per width, optional)
    ``cu`` int32 (the compute unit that issued it), ``warp`` int64, ``step``
    int32, ``order`` int64 (issue position in the frame), ``line`` int64
    (64-bit byte address / sector size), ``l1_hit``, ``l2_hit`` bool: the
    request stream the cache model saw.
``blocks`` (per width)
    ``block`` int16, ``name``, ``steps`` int64, ``active_lanes`` int64,
    ``weight`` float64 (as in ``cfg``), ``efficiency`` float64 (active
    lanes / (steps * W)).
``cfg``
    ``block`` int16, ``name``, ``doc``, ``weight`` float64 (the weights of
    the run's structure and ray type), ``ipdom`` int16, ``ipdom_name``, ``buffer`` (or null),
    ``successors`` (list of block names), ``successor_weights`` (list of
    float64: the weight of the code on the edge to each successor, charged
    to the lanes that take it; :class:`traversal.cfg.StepWeights`).
``units`` (per width, sampled runs only)
    one row per sampled unit, a run of work-groups or a dispatch window
    (:mod:`simt.sampling`): ``unit`` int64, ``first_lane`` int64, and the
    sums of :data:`simt.sampling.COUNTS` over its warps' steps (``weighted_active``, ``weighted_issued``,
    ``loop_active``, ``loop_issued`` float64; ``active``, ``lane_slots``,
    ``requests``, ``lines``, ``l1_hits``, ``l1_misses``, ``l2_hits``
    int64): the numerators and denominators the summary's intervals come
    from.
``summary``
    one row per (scene, resolution, structure, rays, width, preset): the
    columns of :data:`SUMMARY_COLUMNS`, and with re-packing those of
    :data:`REPACK_COLUMNS`.

Columns named like a partition key (``scene``, ``resolution``,
``structure``, ``rays``, ``lane_map`` and ``loop`` where they are ones, ``width``) live in the
path only.
"""

import contextlib
import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from accel.util.atomic import atomic_path, display, replace_partitions, scratch_dir, shown_as
from accel.util.errors import OptionError
from traversal.cfg import DEFAULT_LOOP
from traversal.lane_maps import DEFAULT_LANE_MAP

from .sampling import RATIOS

VERSION = 2
"""Format version of every dataset.  Version 1 had kernels record 32-bit byte
offsets (``lane_events.offset`` and hence ``cache_trace.line`` wrapped past 4
GiB) and no ``lane_events.index``; from version 2 kernels record element
indices that the host scales to bytes in 64 bits."""


_TEXT, _INT, _REAL = pa.string(), pa.int64(), pa.float64()
_INTS, _REALS = pa.list_(pa.int64()), pa.list_(pa.float64())

SUMMARY_COLUMNS = {
    "scene": (_TEXT, "scene name"), "resolution": (_INT, "voxels along the longest axis"),
    "structure": (_TEXT, "bvh, kd, octree, svdag, bvh4 or bvh8"), "rays": (_TEXT, "ray type"),
    "width": (_INT, "SIMD width W"), "preset": (_TEXT, "cache preset (simt.presets)"),
    "spp": (_INT, "rays per pixel of the secondary pass"), "stack_size": (_INT, "short-stack entries"),
    "loop": (_TEXT, "loop variant"), "lane_map": (_TEXT, "work-item to pixel map"),
    "builder": (_TEXT, "the tree's builder (accel.builders.trees.BuildOptions.builder; none recorded: empty)"),
    "light": (_TEXT, "the point light: scene, eye, or x,y,z in world units (traversal.frame.FrameOptions)"),
    "soft_light": (_TEXT, "how soft shadows sample the light: area or hemisphere"),
    "lanes": (_INT, "work-items simulated (a sampled run's: its sampled windows')"),
    "frame_lanes": (_INT, "work-items of the frame"),
    "events": (_INT, "trace events of the work-items simulated"), "steps": (_INT, "warp steps issued"),
    "weights": (_TEXT, "the weight table: the preset's target, or the weights file's name"),
    "efficiency": (_REAL, "sum of weight x active lanes over sum of weight x W, over the issued steps (a step's "
                          "weight: its block's, and each edge's its lanes take, with those lanes)"),
    "efficiency_unweighted": (_REAL, "the same with every weight 1"),
    "efficiency_loop": (_REAL, "weighted, over the steps of the traversal loop's blocks "
                               "(ControlFlowGraph.loop_blocks)"),
    "memory_requests": (_INT, "memory steps"),
    "lines": (_INT, "sectors requested (lines where the preset's caches have no sectors)"),
    "lines_per_request": (_REAL, "lines / memory_requests"), "l1_hit_rate": (_REAL, "of the sectors"),
    "l2_hit_rate": (_REAL, "of the sectors that missed L1"),
    "l1_bytes": (_INT, "sectors reaching L1 x sector bytes"),
    # Real, not integer: nan where no cache model ran (REPACK_COLUMNS).
    "l2_bytes": (_REAL, "sectors reaching L2 x sector bytes"),
    "dram_bytes": (_REAL, "sectors reaching DRAM x sector bytes"),
    "resident_warps_mean": (_REAL, "a unit's resident warps, averaged over the steps it issued"),
    "occupancy": (_REAL, "resident_warps_mean over the preset's resident warps (simt.cache.CacheModel.occupancy)"),
    "block_efficiency": (_REALS, "per block of the graph: active lanes / (steps x W), nan where never issued"),
    "block_steps": (_INTS, "warp steps issued per block of the graph"),
    "block_lanes": (_INTS, "active lanes over them"),
    "seconds": (_REAL, "wall-clock seconds in all"), "trace_seconds": (_REAL, "of them, tracing"),
    "simulate_seconds": (_REAL, "of them, simulating (every width)"), "device": (_TEXT, "the tracing device"),
    "sample": (_REAL, "the fraction of the frame's rays asked for (simt.sampling)"),
    "sample_design": (_TEXT, "work-groups or windows (simt.sampling.DESIGNS)"),
    "unit_items": (_INT, "work-items per sampling unit: a run of work-groups, or a dispatch window"),
    "units": (_INT, "units of the frame"), "units_sampled": (_INT, "units drawn"),
    "sampled_units": (_INTS, "their indices (none listed for a whole frame)"),
    "samples_traced": (_INT, "samples each drawn pixel traced, of spp"),
    "traced_lanes": (_INT, "work-items traced: with warm-up windows'"),
    "traced_rays": (_INT, "pixels of the counted units x samples_traced (a pixel without a primary hit traces "
                          "none)"),
    "frame_rays": (_INT, "the frame's pixels x spp"),
    **{f"{m}_ci": (_REALS, f"95 % interval [low, high] of {m} over the sampled units (zero width for a whole "
                           "frame)") for m in RATIOS},
}
"""The ``summary`` row of one width (:func:`simt.run.simulate_frame`), column by column: its Arrow type and what
it holds.  A sampled run's counts (``steps``, ``lines``, the bytes, ``block_steps`` ...) are those of what it
traced and counted, and ``occupancy`` that of the stream of traced units, with no interval."""

REPACK_COLUMNS = {
    "repack_policy": (_TEXT, "re-packing policy (simt.repack.POLICIES)"), "repack_pool": (_INT, "warps per pool"),
    "regroups": (_INT, "pool re-packings (simt.repack.RepackStats)"),
    "lanes_moved": (_INT, "lanes that changed warp"),
}
"""The ``summary`` columns a re-packed run adds, as :data:`SUMMARY_COLUMNS`; its cache columns (hit rates, L2
and DRAM bytes, ``resident_warps_mean``, ``occupancy``) are nan: re-packing runs no cache model."""


def summary_table(row):
    """One ``summary`` row (a dict of :data:`SUMMARY_COLUMNS` and maybe :data:`REPACK_COLUMNS`) as a table of
    their types, whatever its values: inferred, a whole frame's empty ``sampled_units`` was a list of nulls,
    which a reader of a folder that also holds a sampled run's cannot merge with its list of integers."""
    types = {**SUMMARY_COLUMNS, **REPACK_COLUMNS}
    return pa.table({k: pa.array([v], types[k][0]) for k, v in row.items()})


NAMED_KEYS = ("lane_map", "loop")
"""The partition keys a run has only where it names them, in their order in the path: a run that names fewer
has the others' partitions inside its own."""


def run_partition(scene, resolution, structure, rays, lane_map=None, loop=None):
    """The partition path of one run, relative to a dataset's folder; ``lane_map=NAME`` and ``loop=NAME``
    last where the run names its lane map and its loop variant (:data:`NAMED_KEYS`)."""
    keys = [f"scene={scene}", f"resolution={int(resolution)}", f"structure={structure}", f"rays={rays}"]
    named = [f"{key}={value}" for key, value in zip(NAMED_KEYS, (lane_map, loop)) if value is not None]
    return Path(*keys, *named)


@contextlib.contextmanager
def run_scratch(root, scene, resolution, structure, rays, lane_map=None, loop=None):
    """A scratch folder for one run's datasets; on success they replace the run's partitions under ``root``.

    The run's old partitions of every dataset (other widths, a ``lane_events``
    this run does not write) go, so no dataset mixes rows of two runs; other
    runs' partitions stay, and an :class:`~accel.util.errors.OptionError`
    refuses the run, before anything is made, where they lie inside its own
    (runs that named a lane map or loop this run leaves to the default).
    On an error or an interrupt the scratch folder is removed and ``root``
    is as it was.
    """
    root = Path(root)
    _refuse_nested(root, run_partition(scene, resolution, structure, rays, lane_map, loop), (lane_map, loop))
    with scratch_dir(root, ".run.", ".tmp") as scratch:
        with shown_as(scratch, root):
            yield scratch
        replace_partitions(scratch, root, run_partition(scene, resolution, structure, rays, lane_map, loop))


def _refuse_nested(root, partition, named):
    """Refuse a run whose partition under ``root`` holds runs that named a key of :data:`NAMED_KEYS` it does not
    (``named``: its values, None where unnamed): replacing its partition would delete them unsaid."""
    unnamed = tuple(f"{key}=" for key, value in zip(NAMED_KEYS, named) if value is None)
    if not unnamed or not root.is_dir():
        return
    for dataset in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        folder = dataset / partition
        found = sorted(e.name for e in folder.iterdir() if e.name.startswith(unnamed)) if folder.is_dir() else []
        if found:
            defaults = {"lane_map": DEFAULT_LANE_MAP, "loop": DEFAULT_LOOP}
            keys = list(dict.fromkeys(name.split("=")[0] for name in found))
            flags = " and ".join(f"{{{k}}}" for k in keys)
            give = " ".join(f"{{{k}}} {defaults[k]}" for k in keys)
            plural = "s" if len(keys) > 1 else ""
            raise OptionError(f"{{where}} holds runs that named {flags} ({{found}}), which this run would replace: "
                              f"give it {give} (the default{plural}) to keep them, or write to another folder",
                              where=display(folder), found=", ".join(found))


class DatasetWriter:
    """Appends part files to the datasets of one (scene, resolution, structure, rays[, lane map][, loop]) run."""

    def __init__(self, root, scene, resolution, structure, rays, lane_map=None, loop=None):
        self.root = Path(root)
        self.keys = {"scene": scene, "resolution": int(resolution), "structure": structure, "rays": rays}
        for key, value in (("lane_map", lane_map), ("loop", loop)):
            if value is not None:
                self.keys[key] = value
        self._parts = {}

    def path(self, name, width=None):
        folder = self.root / name / run_partition(**self.keys)
        if width is not None:
            folder = folder / f"width={width}"
        return folder

    def write(self, name, table, width=None):
        """Write ``table`` as the next part of dataset ``name`` (atomically).

        Columns named like a partition key are left to the path, where Hive
        readers find them.
        """
        folder = self.path(name, width)
        keys = list(self.keys) + (["width"] if width is not None else [])
        table = table.drop_columns([k for k in keys if k in table.column_names])
        k = self._parts.get((name, width), 0)
        self._parts[(name, width)] = k + 1
        meta = {"voxtrace.format": json.dumps(name), "voxtrace.format_version": json.dumps(VERSION)}
        table = table.replace_schema_metadata(meta)
        with atomic_path(folder / f"part-{k:05d}.parquet") as tmp:
            pq.write_table(table, tmp, compression="zstd")


def mask_columns(mask_words, width):
    """The ``mask`` and ``mask_wide`` columns of a batch of steps."""
    n = len(mask_words)
    if width <= 64:
        return pa.array(mask_words[:, 0], pa.uint64()), pa.nulls(n, pa.binary())
    nbytes = (width + 7) // 8
    raw = mask_words.astype("<u8").view("u1").reshape(n, -1)[:, :nbytes]
    return pa.nulls(n, pa.uint64()), pa.array([row.tobytes() for row in raw], pa.binary())
