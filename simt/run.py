"""One simulated frame: trace the kernel in batches, replay its warps at every width, write the datasets.

One traced run feeds every requested SIMD width.  :func:`simulate_frame`
runs in four stages: the set-up (:class:`_FrameRun`: the graph and its
weights, what of the frame to trace (:class:`simt.sampling.SamplePlan`), the
traced pass, one :class:`_WidthState` per width), the batch loop (:func:`_run_batches`), a summary row per width
(:func:`_summary_row`; its columns: :data:`simt.datasets.SUMMARY_COLUMNS`)
and the datasets (:func:`_write_datasets`).

Work-items are traced in batches (in a sampled run, only those of the units
drawn, and of their pixels only the samples drawn: :mod:`simt.sampling`);
a batch is decoded once for every width
(:class:`simt.reconvergence.TraceArrays`: a word per event), its complete
warps are simulated at once and the lanes of an incomplete last warp wait
for the next batch; the cache model keeps its unfinished warps for the next batch too
(see :mod:`simt.cache`), so memory stays bounded by two batches, their steps
at each width and the resident warps.  The widths replay on numba's threads
together (:func:`_replay_widths`), and each width's cache model takes its
batches in order on a thread of its own, beside the replays of the widths
after it and the tracing of the next batch.  What does not depend on the caches
(steps, lanes, weights, sectors, the ``warps`` dataset) is counted as the
warps are replayed; the cache model returns only hits per warp, and holds
only the sectors of the steps its resident warps have still to issue, unless
a per-step dataset (:attr:`simt.options.SimulationOptions.per_step`) needs
each step's results.
"""

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np
import pyarrow as pa

from accel.util.arrays import ArrayPool
from traversal.camera import make_view
from traversal.frame import light_label
from traversal.cfg import BUFFERS
from traversal.tracer import Tracer
from traversal.traces import CHUNK, LaneTraces

from .addresses import memory_layout
from .cache import CacheModel
from .datasets import DatasetWriter, mask_columns, summary_table
from .repack import simulate_repacked
from .options import persistent
from .reconvergence import GraphArrays, TraceArrays
from .sampling import RATIOS, STEP_COUNTS, UnitCounts, step_sums
from .warps import WarpReplay, WarpSteps

LANE_COUNTS = {"samples": "sample", "interior": "interior", "leaves": "leaf", "voxels": "voxel", "pushes": "push",
               "pops": "pop", "drops": "drop", "restarts": "restart", "hits": "hit"}
"""Per-lane counters of the ``lanes`` dataset and the block each one counts."""

EVENT_BUDGET = 1 << 24
"""Trace events per batch (8 bytes each, in chunks of :data:`traversal.traces.CHUNK`): bounds a frame's memory."""

LANE_ROWS = 1 << 20
"""``lanes`` rows gathered before they are written as one part file (about 50 bytes each): a sampled frame's
units are traced a work-group at a time, and a part file per work-group cost a quarter of its simulation."""


@dataclass
class _WidthState:
    """Per-width accumulators and the lanes waiting for a complete warp (the cache model holds unfinished warps)."""

    width: int
    cache: CacheModel
    block_steps: np.ndarray
    block_active: np.ndarray
    units: UnitCounts = None
    pending: tuple = None
    pending_first: int = 0
    steps: int = 0
    weighted_active: float = 0.0
    weighted_issued: float = 0.0
    loop_active: float = 0.0
    loop_issued: float = 0.0
    active: int = 0
    lane_slots: int = 0
    requests: int = 0
    lines: int = 0
    l1_hits: int = 0
    l2_hits: int = 0
    next_warp: int = 0
    regroups: int = 0
    lanes_moved: int = 0


class _FrameRun:
    """The set-up of one simulated frame: what every stage after it reads.

    Attributes
    ----------
    cfg : traversal.cfg.ControlFlowGraph
        The loop variant's graph with the run's weights; ``weights`` those
        of the frame's structure and ray type (:class:`traversal.cfg.StepWeights`), ``in_loop`` its traversal-loop
        blocks.
    traced : traversal.tracer.TracedPass
    plan : simt.sampling.SamplePlan
        What of the frame is traced, and what counts.
    states : list of _WidthState
    writer : simt.datasets.DatasetWriter or None
    """

    def __init__(self, src, structure, frame, options, out, tracer, device):
        self.src, self.structure, self.frame, self.options = src, structure, frame, options
        preset, group = options.preset, frame.lanes.group_items
        self.cfg = cfg = options.graph(frame)
        self.weights = cfg.step_weights(structure, frame.rays)
        self.in_loop = np.zeros(len(cfg.names), dtype=bool)
        self.in_loop[list(cfg.loop_blocks())] = True
        self.tracer = tracer or Tracer(src.tree_for(structure), device)
        self.view = make_view(src.scene, src.grid_to_world, src.dims, *(frame.image or (None, None)), frame.light)
        n_items = frame.lanes.work_items(self.view.width, self.view.height)
        self.sample_seed = frame.seed if options.sampling.seed is None else options.sampling.seed
        self.plan = plan = options.sampling.plan(n_items, frame.spp, options.widths, preset, group, self.sample_seed,
                                                 not persistent(frame.loop))
        self.traced = self.tracer.traced_pass(self.view, frame, sample_subset=plan.stride > 1)
        self.n_items = self.traced.n_items
        if options.lane_events is not None:
            options.lane_events.check_frame(self.n_items, group)
        self.n_lanes = sum(end - first for first, end, counted, _ in plan.ranges if counted)
        self.n_traced = sum(end - first for first, end, _, _ in plan.ranges)
        self.expand = plan.expansion(cfg)
        w, h = self.view.width, self.view.height
        pixels = w * h if not plan.sampled else sum(int((frame.lanes.pixels(a, b - a, w, h)[:, 0] >= 0).sum())
                                                     for a, b, counted, _ in plan.ranges if counted)
        self.traced_rays, self.frame_rays = pixels * (frame.spp // plan.stride), w * h * frame.spp
        self.memory = memory_layout(self.tracer.tree, cfg, preset.l1.sector_bytes).checked()
        self.graph = GraphArrays.of(cfg)
        named = {"lane_map": frame.lane_map, "loop": frame.loop}
        self.writer = None if out is None else DatasetWriter(
            out, src.name, src.resolution, structure, frame.rays,
            *(named[k] if k in options.partition_by else None for k in ("lane_map", "loop")))
        n_blocks = len(cfg.names)
        # Per-step results only where a dataset needs them: without, the cache models hold a few bytes per step.
        per_step = self.writer is not None and options.per_step
        self.states = [_WidthState(w, CacheModel(preset, w, group, per_step), np.zeros(n_blocks, np.int64),
                                   np.zeros(n_blocks, np.int64),
                                   UnitCounts(plan.chosen, plan.unit_items, w, self.weights, self.in_loop,
                                              self.expand) if plan.sampled else None)
                       for w in options.widths]
        self.events = 0
        # The widths' step buffers, reused batch after batch: fresh pages cost the kernel's zeroing.  A batch's
        # decoded words are not lent from it: written whole, they took buffers that step arrays had written a
        # row per step of, and the frame's peak grew a fifth.
        self.step_pool = ArrayPool()
        # The lanes rows not yet written (tables), and their count.
        self.lane_rows, self.n_lane_rows = [], 0
        self.seconds = self.trace_seconds = self.simulate_seconds = 0.0


def simulate_frame(src, structure, frame, options, out=None, tracer=None, device=None, progress=None):
    """Trace one frame and simulate it at every SIMD width.

    Parameters
    ----------
    src : experiments.scene_input.SceneInput
        The scene: its name, resolution, camera and trees.
    structure : str
    frame : traversal.frame.FrameOptions
        The ray type and kernel settings; with persistent threads the rays
        are dealt to lanes by the replay (:func:`simt.warps.simulate_warps`),
        and the ``lanes`` and ``lane_events`` datasets hold each work-item's
        events as the tracing device ran them.
    options : simt.options.SimulationOptions
        Widths, preset, sampling, re-packing, weights and the datasets to write.
    out : path-like, optional
        Root of the datasets (:mod:`simt.datasets`); nothing is written without it.
    tracer : traversal.tracer.Tracer, optional
        A tracer of ``structure`` over ``src``'s grid to reuse (then ``device`` is ignored).
    device : str, optional
        OpenCL device name (:func:`traversal.devices.choose_device`).
    progress : callable, optional
        Called with (work-items done, work-items to trace) after each batch.

    Returns
    -------
    list of dict
        The ``summary`` rows, one per width: the columns of
        :data:`simt.datasets.SUMMARY_COLUMNS` (and, re-packed, of
        :data:`simt.datasets.REPACK_COLUMNS`).

    Raises
    ------
    accel.util.errors.OptionError
        Where ``options`` do not fit ``frame``
        (:meth:`simt.options.SimulationOptions.check_frame`), or
        ``lane_events`` names a work-group past the frame.
    """
    options.check_frame(frame)
    run = _FrameRun(src, structure, frame, options, out, tracer, device)
    t0 = time.perf_counter()
    _run_batches(run, progress)
    run.seconds = time.perf_counter() - t0
    rows = [_summary_row(run, st) for st in run.states]
    if run.writer is not None:
        _write_datasets(run, rows)
    return rows


def _run_batches(run, progress):
    """Trace the frame's ranges batch by batch and advance every width's replay over each batch."""
    # The widths' replays and cache models are independent, and their cores release the GIL: numba's threads
    # (NUMBA_NUM_THREADS, which a cluster's workers set to their share of the cores) replay the warps, and each
    # width's cache model takes its batches in order on a thread of its own.
    workers = nb.get_num_threads()
    pool = ThreadPoolExecutor(workers)
    models = [ThreadPoolExecutor(1) for _ in run.states]
    accounting = [None] * len(run.states)
    try:
        _trace_and_replay(run, progress, lambda segments: _replay_widths(run, pool, workers, models, accounting,
                                                                         segments),
                          lambda traces, lane0: TraceArrays.of(traces, run.graph, run.memory, pool, 2 * workers,
                                                               lane0=lane0))
        tb = time.perf_counter()
        for done in accounting:
            if done is not None:
                done.result()
        run.simulate_seconds += time.perf_counter() - tb
    finally:
        # After an error or a signal, the batch's queued replays are dropped, not run to their end.
        pool.shutdown(cancel_futures=True)
        for model in models:
            model.shutdown(cancel_futures=True)


def _replay_widths(run, pool, workers, models, accounting, segments):
    """Replay every width's ``segments`` (a list per width of :class:`_Segment`) on ``pool``'s ``workers``
    threads: each width's warps in runs, twice as many over the widths as the threads so that an uneven run
    holds none of them idle (but at least one a width), and every width's runs queued at once; then a width's
    steps go through its counts and cache model on its own thread of ``models``, beside the replays still
    running and the tracing of the next batch.  ``accounting`` holds each width's last such task: a width's
    steps wait for the previous batch's to be taken, so at most one batch of steps per width waits beside the
    one being replayed (re-packed warps, which replay in the cache model's task, are taken before the batch
    ends)."""
    # A width of one run needs no join: with three widths on two threads the join's copy cost more than the idle
    # time its four runs saved (the AO bench's frame, 7 % of the replay).
    n_runs = max(1, 2 * workers // len(run.states))
    queued = []
    for st, segs in zip(run.states, segments):
        replays = [None if run.options.repack or not len(seg.words.lengths) else WarpReplay(
            seg.words, st.width, run.cfg, run.memory, warp0=seg.lane0 // st.width,
            work_group=st.cache.group_items, chunks=n_runs, pool=run.step_pool) for seg in segs]
        queued.append([(rep, [pool.submit(rep.chunk, k) for k in range(rep.n_chunks)]) if rep else (None, None)
                       for rep in replays])
    for w, (st, segs, runs) in enumerate(zip(run.states, segments, queued)):
        steps = [rep.steps([f.result() for f in futures]) if rep else None for rep, futures in runs]
        if accounting[w] is not None:
            accounting[w].result()
        # Only re-packing, which replays there, reads the words: the others' go once the replays are done.
        kept = segs if run.options.repack else [seg._replace(words=seg.words._replace(code=None)) for seg in segs]
        accounting[w] = models[w].submit(_account, run, st, kept, steps, [rep for rep, _ in runs])
        if run.options.repack:
            # Re-packing runs its pools on numba's threads: one width at a time, within the run's share of cores.
            accounting[w].result()


def _trace_and_replay(run, progress, replay, decode):
    """:func:`_run_batches`, with ``replay(segments)`` replaying a list per width of :class:`_Segment`, and
    ``decode(traces, lane0)`` the :class:`~simt.reconvergence.TraceArrays` of a batch's traces (the frame's
    lanes from ``lane0``, or the lanes ``lane0``): once for every width."""
    options, group = run.options, run.frame.lanes.group_items
    count_cols = {k: run.cfg.block(b) for k, b in LANE_COUNTS.items()}
    # A first batch small for the rays a work-item traces (a few thousand events each at most); then batches
    # sized by the mean length so far.
    first_batch = min(options.batch_items, EVENT_BUDGET // (4096 * run.frame.spp))
    batch, lanes_done, traced_events = max(group, first_batch // group * group), 0, 0
    ranges = run.plan.ranges
    # Units drawn apart are gathered: traced in one launch and replayed in one batch, not one of each per unit.
    gather, gathered, gathered_lanes = run.plan.sampled and run.plan.design == "work-groups", [], 0
    r, first = 0, ranges[0][0] if ranges else 0
    while r < len(ranges):
        # The launch: from (range r, lane first) on, up to a batch of lanes; gathered, from as many ranges as fit.
        pieces, wanted = [], 0
        while r + len(pieces) < len(ranges) and wanted < batch and (gather or not pieces):
            a, end, _, _ = ranges[r + len(pieces)]
            a = first if not pieces else a
            pieces.append((a, min(batch - wanted, end - a), r + len(pieces)))
            wanted += pieces[-1][1]
        groups = np.concatenate([np.arange(a // group, (a + n) // group) for a, n, _ in pieces])
        firsts = np.concatenate([np.full(n // group, ranges[k][3][0]) for _, n, k in pieces])
        tb = time.perf_counter()
        # At most the budget's events in the pool: a launch whose traces are longer comes back shorter.
        traces = run.traced.run_groups(groups, max_chunks=EVENT_BUDGET // (CHUNK - 1) + wanted,
                                       samples=(firsts, ranges[r][3][1]))
        count = len(traces)
        run.trace_seconds += time.perf_counter() - tb
        done, lanes = 0, []
        for a, n, k in pieces:
            n = min(n, count - done)
            if n <= 0:
                break
            piece = traces.lanes(done, done + n) if len(pieces) > 1 else traces
            _, end, counted, _ = ranges[k]
            final = k == len(ranges) - 1 and a + n >= end
            traced_events += _count_lanes(run, piece, a, counted, count_cols)
            if not gather:
                tb = time.perf_counter()
                replay(_segments(run, piece, decode(piece, a), a, final))
                run.simulate_seconds += time.perf_counter() - tb
            lanes.append(np.arange(a, a + n))
            done, stop = done + n, a + n
            r, first = (k + 1, ranges[k + 1][0] if k + 1 < len(ranges) else 0) if stop >= end else (k, stop)
        lanes_done += done
        if gather:
            tb = time.perf_counter()
            gathered.append((np.concatenate(lanes), traces.compact()[0]))
            gathered_lanes += done
            # A batch ends with a unit: every width divides one, so no warp is cut.
            whole = stop % run.plan.unit_items == 0 or stop == run.n_items
            if final or whole and gathered_lanes >= batch:
                batch_traces = LaneTraces.concatenate([t for _, t in gathered])
                batch_lanes = np.concatenate([f for f, _ in gathered])
                # Every width's one segment (no name holds the words past the replay: see _replay_widths).
                replay([[_Segment(decode(batch_traces, batch_lanes), 0, final, batch_lanes)]] * len(run.states))
                gathered.clear()
                gathered_lanes = 0
            run.simulate_seconds += time.perf_counter() - tb
        if progress is not None:
            progress(lanes_done, run.n_traced)
        # Keep a batch's events near the budget: the pool holds a lane's events and a chunk's links.
        mean = traced_events / lanes_done
        # (and at most twice the last: the first lanes, the top of the image, may be sky).  Twice the last
        # limit where the ranges' ends cut the launch (a sampled run's ranges are single units), else twice what
        # came back (a launch the pool cut short is traced twice).
        base = batch if count == wanted else count
        batch = min(2 * base, options.batch_items, int(EVENT_BUDGET / (mean * (1 + 1 / CHUNK) + CHUNK)))
        batch = max(group, batch // group * group)
    if run.writer is not None:
        _flush_lanes(run)


def _count_lanes(run, traces, first, counted, count_cols):
    """Count the traced lanes ``traces`` (from lane ``first``) where they are ``counted``, and write their
    ``lanes`` rows; their events."""
    events = int(traces.lengths.sum())
    if counted:
        run.events += events
        if run.writer is not None:
            _write_lanes(run, traces, count_cols, first)
    return events

def _ratio(num, den):
    return num / den if den else float("nan")


def _summary_row(run, st):
    """The ``summary`` row of one width (:data:`simt.datasets.SUMMARY_COLUMNS`)."""
    frame, options, p, plan = run.frame, run.options, run.options.preset, run.plan
    sector = p.l1.sector_bytes
    misses = st.lines - st.l1_hits
    row = {
        "scene": run.src.name, "resolution": run.src.resolution, "structure": run.structure, "rays": frame.rays,
        "width": st.width, "preset": p.name, "spp": frame.spp, "stack_size": frame.stack_size, "loop": frame.loop,
        "lane_map": frame.lane_map, "builder": run.tracer.tree.stats.get("builder", ""),
        "light": light_label(frame.light),
        "soft_light": frame.soft_light,
        "lanes": run.n_lanes, "frame_lanes": run.n_items, "events": run.events, "steps": st.steps,
        "weights": run.cfg.weight_source(run.structure, frame.rays),
        "efficiency": _ratio(st.weighted_active, st.weighted_issued),
        "efficiency_unweighted": _ratio(st.active, st.lane_slots),
        "efficiency_loop": _ratio(st.loop_active, st.loop_issued),
        "memory_requests": st.requests, "lines": st.lines, "lines_per_request": _ratio(st.lines, st.requests),
        "l1_hit_rate": _ratio(st.l1_hits, st.lines),
        "l2_hit_rate": st.l2_hits / misses if misses > 0 else float("nan"),
        "l1_bytes": st.lines * sector, "l2_bytes": misses * sector, "dram_bytes": (misses - st.l2_hits) * sector,
        "resident_warps_mean": st.cache.resident_warps_mean, "occupancy": st.cache.occupancy,
        "block_efficiency": [float(a / (n * st.width)) if n else float("nan")
                             for a, n in zip(st.block_active, st.block_steps)],
        "block_steps": [int(n) for n in st.block_steps], "block_lanes": [int(a) for a in st.block_active],
        "seconds": run.seconds, "trace_seconds": run.trace_seconds, "simulate_seconds": run.simulate_seconds,
        "device": run.tracer.device_info.label,
        "sample": options.sampling.fraction, "sample_design": plan.design, "unit_items": plan.unit_items,
        "units": plan.total_units, "units_sampled": len(plan.chosen),
        "sampled_units": [int(k) for k in plan.chosen] if plan.sampled else [],
        "samples_traced": frame.spp // plan.stride, "traced_lanes": run.n_traced,
        "traced_rays": run.traced_rays, "frame_rays": run.frame_rays,
    }
    if options.repack is not None:
        nan = float("nan")
        row.update({"l1_hit_rate": nan, "l2_hit_rate": nan, "l2_bytes": nan, "dram_bytes": nan,
                    "resident_warps_mean": nan, "occupancy": nan, "repack_policy": options.repack.policy,
                    "repack_pool": options.repack.pool_warps, "regroups": st.regroups,
                    "lanes_moved": st.lanes_moved})
    row.update(st.units.intervals(row, plan.interval_units, run.sample_seed) if plan.sampled else
               {f"{m}_ci": [row[m], row[m]] for m in RATIOS})
    return row


def _write_datasets(run, rows):
    """The per-width ``blocks`` (and a sampled run's ``units``), the ``cfg`` and the ``summary`` rows."""
    cfg, writer, n_blocks = run.cfg, run.writer, len(run.cfg.names)
    for st in run.states:
        eff = np.where(st.block_steps > 0, st.block_active / np.maximum(st.block_steps * st.width, 1), np.nan)
        writer.write("blocks", pa.table({
            "block": np.arange(n_blocks, dtype=np.int16), "name": list(cfg.names), "steps": st.block_steps,
            "active_lanes": st.block_active, "weight": run.weights.block, "efficiency": eff}), width=st.width)
        if run.plan.sampled:
            writer.write("units", pa.table(st.units.columns()), width=st.width)
    ipdom = cfg.ipdom()
    names = cfg.names + ("(exit)",)
    writer.write("cfg", pa.table({
        "block": np.arange(n_blocks, dtype=np.int16), "name": list(cfg.names), "doc": list(cfg.docs),
        "weight": run.weights.block, "ipdom": ipdom[:n_blocks].astype(np.int16),
        "ipdom_name": [names[i] for i in ipdom[:n_blocks]],
        "buffer": [BUFFERS[m] if m >= 0 else None for m in cfg.memory],
        "successors": [[names[j] for j in np.nonzero(cfg.edges[i])[0]] for i in range(n_blocks)],
        "successor_weights": [run.weights.edge[i, :int(cfg.edges[i].sum())].tolist() for i in range(n_blocks)]}))
    for row in rows:
        writer.write("summary", summary_table(row), width=row["width"])


def _write_lanes(run, traces, count_cols, first):
    """The ``lanes`` rows of a traced batch, and its ``lane_events`` rows of the lanes the options select."""
    count, writer, selection = len(traces), run.writer, run.options.lane_events
    counts = traces.block_counts(len(run.cfg.names))
    xy = run.frame.lanes.pixels(first, count, run.view.width, run.view.height)
    cols = {"lane": pa.array(np.arange(first, first + count)), "x": xy[:, 0], "y": xy[:, 1],
            "events": traces.lengths.astype(np.int32)}
    cols.update({k: counts[:, b] for k, b in count_cols.items()})
    run.lane_rows.append(pa.table(cols))
    run.n_lane_rows += count
    if run.n_lane_rows >= LANE_ROWS:
        _flush_lanes(run)
    if selection is None:
        return
    chosen = selection.selects(np.arange(first, first + count), run.frame.lanes.group_items)
    if chosen.any():
        lanes_sel = np.nonzero(chosen)[0]
        picked, _ = traces.compact(lanes_sel)
        seq = np.concatenate([np.arange(n) for n in picked.lengths])
        rows = np.repeat(lanes_sel, picked.lengths)
        word = picked.pool[:, 0]
        buf = ((word >> 8) & 0xFF).astype(np.int16)
        buf[buf == 255] = -1
        index = picked.pool[:, 1].astype(np.int64)
        writer.write("lane_events", pa.table({
            "lane": rows + first, "seq": seq.astype(np.int32), "block": (word & 0xFF).astype(np.int16),
            "buffer": buf, "index": index,
            "offset": np.where(buf >= 0, index * run.memory.addr_unit[np.maximum(buf, 0)], 0)}))


def _flush_lanes(run):
    """Write the ``lanes`` rows gathered so far as one part."""
    if run.lane_rows:
        run.writer.write("lanes", pa.concat_tables(run.lane_rows))
    run.lane_rows, run.n_lane_rows = [], 0


class _Segment(NamedTuple):
    """Lanes of a batch to replay at one width: whole warps (all of them where ``last``), from lane ``lane0``
    of the frame on, or, gathered from units drawn apart, the frame's lanes ``lanes``; their traces decoded
    (``words``: the batch's, shared by the widths, but for a first segment of lanes a batch before left)."""

    words: TraceArrays
    lane0: int
    last: bool
    lanes: np.ndarray = None


def _segments(run, traces, words, first, final):
    """The segments of a batch (``traces``, from lane ``first``, decoded in ``words``) that complete warps at
    each width (or re-packing pools): a list per width.

    The lanes of a warp cut by the batch's end wait in ``st.pending`` (a copy: the pool is reused) and are
    replayed with the head of the next batch.
    """
    repack = run.options.repack
    out = []
    for st in run.states:
        unit = st.width * (repack.pool_warps if repack else 1)
        pieces, take, segments = [], 0, []
        if st.pending is not None:
            take = min(unit - len(st.pending), len(traces))
            joined = LaneTraces.concatenate([st.pending, traces.lanes(0, take)])
            pieces.append((joined, TraceArrays.of(joined, run.graph, run.memory, lane0=st.pending_first),
                           st.pending_first))
            st.pending = None
        pieces.append((traces.lanes(take, len(traces)), words.lanes(take, len(traces)), first + take))
        for k, (seg, seg_words, lane0) in enumerate(pieces):
            last = final and k == len(pieces) - 1
            n = len(seg)
            whole = n if final else n // unit * unit
            if whole < n:
                st.pending, st.pending_first = seg.lanes(whole, n).compact()[0], lane0 + whole
            if whole or last:
                segments.append(_Segment(seg_words.lanes(0, whole), lane0, last))
        out.append(segments)
    return out


def _account(run, st, segments, steps, replays):
    """Count the replayed ``steps`` of each of a width's ``segments`` (None: re-packed, replayed here) and send
    them through its cache model; then give the step buffers of their ``replays`` (:class:`WarpReplay` or
    None) back."""
    repack = run.options.repack
    for seg, seg_steps in zip(segments, steps):
        if repack:
            seg_steps, stats = simulate_repacked(seg.words, st.width, run.cfg, run.memory, repack.pool_warps,
                                                 repack.policy, st.next_warp, seg.lane0)
            st.next_warp += stats.warps
            st.regroups += stats.regroups
            st.lanes_moved += stats.lanes_moved
            _count_steps(run, st, seg_steps)
            continue
        if seg_steps is None:
            seg_steps = WarpSteps.empty(st.width)
        elif seg.lanes is not None:
            # Every width divides a unit, so each warp is one of the frame's, and is numbered so.
            seg_steps.warp = seg.lanes[::st.width][seg_steps.warp] // st.width
        _count_steps(run, st, seg_steps)
        _count_hits(run, st, st.cache.replay(seg_steps, seg.last))
    # Neither the counts nor the cache model keep a step array (the per-step results are copies).
    for rep in replays:
        if rep is not None:
            rep.give_back()


def _count_steps(run, st, steps):
    """Add replayed warps' steps to the width's totals and write their ``warps`` rows: all that does not depend
    on the caches, so that the cache model need not keep it.  A sampled run's warm-up windows count for nothing."""
    counts = (st.block_steps, st.block_active)
    if st.units is not None:
        steps, total = st.units.count_steps(steps, counts)
    else:
        total = step_sums(steps, st.width, run.weights, run.in_loop, run.expand, block_counts=counts)[0]
    if len(steps) == 0:
        return
    total = dict(zip(STEP_COUNTS, total))
    st.steps += len(steps)
    st.active += int(total["active"])
    st.lane_slots += int(total["lane_slots"])
    st.weighted_active += float(total["weighted_active"])
    st.weighted_issued += float(total["weighted_issued"])
    st.loop_active += float(total["loop_active"])
    st.loop_issued += float(total["loop_issued"])
    st.requests += int(total["requests"])
    st.lines += int(total["lines"])
    if run.writer is None:
        return
    weighted_active, weighted_issued = run.weights.per_step(steps.block, steps.active, steps.successors, st.width)
    warp_ids, warp_index = _warp_index(steps.warp)
    hist = _active_histogram(warp_index, steps.active, len(warp_ids), st.width)
    restart_block = run.cfg.block("restart")
    run.writer.write("warps", pa.table({
        "warp": warp_ids, "steps": np.bincount(warp_index).astype(np.int32),
        "efficiency": np.bincount(warp_index, weights=weighted_active) / np.bincount(warp_index,
                                                                                   weights=weighted_issued),
        "restarts": np.bincount(warp_index, weights=steps.block == restart_block).astype(np.int32),
        "active_histogram": pa.array(list(hist), pa.list_(pa.int32())),
    }), width=st.width)


def _warp_index(warp):
    """``np.unique(warp, return_inverse=True)``, in one pass where the steps come warp by warp in ascending
    order, as a replay's do (the sort took a tenth of a batch's warp replay)."""
    if len(warp) and np.all(warp[1:] >= warp[:-1]):
        return _runs(warp)
    return np.unique(warp, return_inverse=True)


@nb.njit(cache=True, nogil=True)
def _runs(warp):
    index = np.empty(warp.shape[0], dtype=np.int64)
    n = 0
    for s in range(warp.shape[0]):
        if s and warp[s] != warp[s - 1]:
            n += 1
        index[s] = n
    ids = np.empty(n + 1, dtype=warp.dtype)
    for s in range(warp.shape[0]):
        ids[index[s]] = warp[s]
    return ids, index


@nb.njit(cache=True, nogil=True)
def _active_histogram(warp_index, active, n_warps, width):
    """Steps per (warp, active lanes): ``warp_index`` (S,) in ``0 .. n_warps-1``, ``active`` (S,) in
    ``0 .. width`` (``np.add.at`` took about as long as a batch's warp replay)."""
    hist = np.zeros((n_warps, width + 1), dtype=np.int32)
    for s in range(warp_index.shape[0]):
        hist[warp_index[s], active[s]] += 1
    return hist


def _count_hits(run, st, done):
    """Add the hits of the warps the cache model finished to the width's totals; with per-step results (a
    :class:`~simt.cache.Replayed`), also write their ``warp_steps`` and ``cache_trace`` rows.  A sampled run's
    warm-up windows count for nothing."""
    hits = done.warp_hits() if st.cache.per_step else done
    if st.units is not None:
        hits = st.units.count_hits(hits)
    st.l1_hits += int(hits.l1.sum())
    st.l2_hits += int(hits.l2.sum())
    if not st.cache.per_step:
        return
    if st.units is not None:
        keep = st.units.sampled(done.steps.warp)[0]
        if not keep.all():
            done = done.take(keep)
    steps = done.steps
    if len(steps) == 0:
        return
    n_lines = np.diff(steps.line_start)
    warp_first = np.r_[0, np.nonzero(np.diff(steps.warp))[0] + 1]
    step_in_warp = np.arange(len(steps)) - np.repeat(warp_first, np.diff(np.r_[warp_first, len(steps)]))
    writer, selection = run.writer, run.options.lane_events
    if run.options.step_datasets:
        mask, mask_wide = mask_columns(steps.mask, st.width)
        writer.write("warp_steps", pa.table({
            "warp": steps.warp, "step": step_in_warp.astype(np.int32), "block": steps.block,
            "active": steps.active.astype(np.int16), "mask": mask, "mask_wide": mask_wide,
            "lines": n_lines.astype(np.int16), "l1_hits": done.step_l1.astype(np.int16),
            "l2_hits": done.step_l2.astype(np.int16),
            "successors": pa.FixedSizeListArray.from_arrays(pa.array(steps.successors.ravel()),
                                                            steps.successors.shape[1])}), width=st.width)
    if selection is None:
        return
    warp_ids = np.unique(steps.warp)
    lanes = warp_ids[:, None] * st.width + np.arange(st.width)
    warps_sel = warp_ids[(selection.selects(lanes, st.cache.group_items) & (lanes < run.n_items)).any(axis=1)]
    if len(warps_sel):
        step_of_line = np.repeat(np.arange(len(steps)), n_lines)
        keep = np.isin(steps.warp[step_of_line], warps_sel)
        s = step_of_line[keep]
        writer.write("cache_trace", pa.table({
            "cu": done.cu[s], "warp": steps.warp[s], "step": step_in_warp[s].astype(np.int32),
            "order": done.rank[s], "line": steps.lines[keep], "l1_hit": done.line_l1[keep],
            "l2_hit": done.line_l2[keep]}), width=st.width)
