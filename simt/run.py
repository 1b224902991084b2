"""One simulated frame: trace the kernel in batches, replay its warps at every width, write the datasets.

One traced run feeds every requested SIMD width.  Work-items are traced in
batches of ``batch_items`` (with ``sample`` below 1, only those of the
sampled dispatch windows: :mod:`simt.sampling`); a batch's complete warps
are simulated at once and the lanes of an incomplete last warp wait for the
next batch; the cache model keeps its unfinished warps for the next batch too
(see :mod:`simt.cache`), so memory stays bounded by the batch and the
resident warps, whatever the widths.  What does not depend on the caches
(steps, lanes, weights, sectors, the ``warps`` dataset) is counted as the
warps are replayed; the cache model returns only hits per warp, and holds
only the sectors of the steps its resident warps have still to issue, unless
a per-step dataset (``step_datasets``, ``lane_events``) needs each step's
results.
"""

import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from accel.util.errors import InputError
from traversal.camera import make_view
from traversal.cfg import BUFFERS, DEFAULT_LOOP, check_loop, kernel_cfg, target_cfg
from traversal.lane_maps import get_lane_map
from traversal.tracer import Tracer
from traversal.traces import CHUNK, LaneTraces

from .addresses import MemoryLayout, memory_layout
from .cache import CacheModel
from .datasets import DatasetWriter, mask_columns
from .presets import get_preset
from .repack import check_pool, simulate_repacked
from .sampling import (RATIOS, WindowCounts, check_sample, check_sample_widths, choose_windows, n_windows,
                       step_counts, window_items, window_ranges)
from .warps import WarpSteps, check_persistent_width, check_width, simulate_warps

LANE_COUNTS = {"samples": "sample", "interior": "interior", "leaves": "leaf", "voxels": "voxel", "pushes": "push",
               "pops": "pop", "drops": "drop", "restarts": "restart", "hits": "hit"}
"""Per-lane counters of the ``lanes`` dataset and the block each one counts."""

EVENT_BUDGET = 1 << 24
"""Trace events per batch (8 bytes each, in chunks of :data:`traversal.traces.CHUNK`): bounds a frame's memory."""


@dataclass
class _WidthState:
    """Per-width accumulators and the lanes waiting for a complete warp (the cache model holds unfinished warps)."""

    width: int
    cache: CacheModel
    pending: tuple = None
    pending_first: int = 0
    steps: int = 0
    weighted_active: float = 0.0
    weighted_issued: float = 0.0
    loop_active: float = 0.0
    loop_issued: float = 0.0
    active: int = 0
    requests: int = 0
    lines: int = 0
    l1_hits: int = 0
    l2_hits: int = 0
    block_steps: np.ndarray = None
    block_active: np.ndarray = None
    windows: WindowCounts = None
    repack: tuple = None
    next_warp: int = 0
    regroups: int = 0
    lanes_moved: int = 0


def _groups(spec):
    """The work-group numbers of a ``--lane-events`` value, or None if it is "all" or a rate."""
    if spec == "all" or "." in spec:
        return None
    return [int(t) for t in spec.split(",")]


def _lane_selection(spec, lanes, group_items):
    """Which of ``lanes`` (int array, any shape) ``lane_events`` keeps (see :func:`check_lane_events`), in
    work-groups of ``group_items``."""
    lanes = np.asarray(lanes, dtype=np.int64)
    if spec is None:
        return np.zeros(lanes.shape, dtype=bool)
    if spec == "all":
        return np.ones(lanes.shape, dtype=bool)
    groups = _groups(spec)
    if groups is not None:
        return np.isin(lanes // group_items, groups)
    rate = float(spec)
    h = (lanes.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(40)
    return h.astype(np.float64) / float(1 << 24) < rate


def check_lane_events(spec, n_items=None, group_items=None):
    """Validate a ``--lane-events`` value: "all", work-group numbers ("0,5,9"; of the lane map's
    work-groups, so 8x8 tiles by default), or a rate with a decimal point ("0.1").

    Raises :class:`InputError` if it is none of these, or names a work-group
    outside a frame of ``n_items`` work-items in groups of ``group_items``.
    """
    if spec is None or spec == "all":
        return spec
    bad = InputError(f"--lane-events {spec!r}: expected 'all', work-group numbers like '0,5,9', "
                     "or a sampling rate with a decimal point in (0, 1] like '0.1'")
    try:
        groups = _groups(spec)
        rate = None if groups is not None else float(spec)
    except ValueError:
        raise bad from None
    if groups is not None:
        last = None if n_items is None else n_items // group_items - 1
        out = [g for g in groups if g < 0 or (last is not None and g > last)]
        if out:
            raise InputError(f"--lane-events: work-group {out[0]} is outside the frame's work-groups 0..{last}")
    elif not 0.0 < rate <= 1.0:
        raise bad
    return spec


def persistent(loop):
    """Whether loop variant ``loop`` (validated) runs persistent threads: its graph has a ``fetch`` block."""
    return "fetch" in kernel_cfg(check_loop(loop)).names


def check_loop_widths(loop, widths, group_items):
    """Validate a loop variant and the SIMD widths to simulate it at (:class:`InputError` naming the bad one):
    persistent threads need widths that divide the work-group (``group_items`` work-items) or are multiples
    of it."""
    if persistent(loop):
        for w in widths:
            check_persistent_width(check_width(w), group_items)
    return loop


def _write_lanes(writer, traces, count_cols, first, count, view, lane_events, addr_unit, lanes_map, group, n_blocks):
    """The ``lanes`` rows of a traced batch, and its ``lane_events`` rows of the lanes ``lane_events`` selects."""
    counts = traces.block_counts(n_blocks)
    xy = lanes_map.pixels(first, count, view.width, view.height)
    cols = {"lane": pa.array(np.arange(first, first + count)), "x": xy[:, 0], "y": xy[:, 1],
            "events": traces.lengths.astype(np.int32)}
    cols.update({k: counts[:, b] for k, b in count_cols.items()})
    writer.write("lanes", pa.table(cols))
    chosen = _lane_selection(lane_events, np.arange(first, first + count), group)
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
            "offset": np.where(buf >= 0, index * addr_unit[np.maximum(buf, 0)], 0)}))


def check_repack(repack, policy="dwf", lane_events=None, step_datasets=False, sample=1.0, loop=DEFAULT_LOOP):
    """Validate the re-packing options of :func:`simulate_frame`: (pool warps, policy), or None without ``repack``.

    Raises :class:`InputError` for a bad pool or policy, or with
    ``lane_events``, ``step_datasets`` or a ``sample`` below 1: re-packing
    runs no cache model, its warps mix lanes, and they are numbered as they
    form, not by the dispatch window their lanes came from.  Also with a
    persistent-threads ``loop``: its rays are dealt to lanes by the replay's
    work-group queues (:func:`simt.warps.simulate_warps`), which re-packing
    does not model.
    """
    if repack is None:
        return None
    repack = check_pool(repack, policy)
    if persistent(loop):
        raise InputError(f"--repack re-packs static warps; --loop {loop} deals rays from work-group queues: "
                         "use --loop if-if or while-while with it")
    clash = [name for name, on in (("--lane-events", lane_events is not None), ("--steps", step_datasets),
                                   ("--sample", sample < 1)) if on]
    if clash:
        raise InputError(f"--repack runs no cache model and mixes lanes across warps: {clash[0]} can not go with it")
    return repack


def simulate_frame(src, structure, rays, widths, preset="gcn-w9100", out=None, spp=None, stack_size=8, seed=0,
                   image=None, device=None, lane_events=None, batch_items=1 << 20, weights=None, progress=None,
                   tracer=None, step_datasets=False, loop=None, lane_map=None, sample=1.0, repack=None,
                   repack_policy="dwf"):
    """Trace one frame and simulate it at every SIMD width.

    Parameters
    ----------
    src : experiments.scene_input.SceneInput
    structure, rays : str
    widths : sequence of int
        SIMD widths, 1..1024.
    preset : str or simt.presets.GpuPreset
        Cache preset (by name, :data:`simt.presets.PRESETS`); its caches,
        compute units and resident warps are used at every width.
    out : path-like, optional
        Root of the datasets; nothing is written without it.
    spp, stack_size, seed : kernel options (see :meth:`traversal.tracer.Tracer.trace`).
    image : (int, int), optional
        Image size; default the scene camera's.
    lane_events : str, optional
        "all", a sampling rate, or work-group numbers: which lanes get
        ``lane_events`` and ``cache_trace`` rows.
    batch_items : int
        Work-items traced per batch (rounded down to whole work-groups).
    weights : path-like, optional
        TOML overriding the block weights (of the structures and ray types
        it has tables for, :meth:`traversal.cfg.ControlFlowGraph.with_weights`);
        by default the weights are the committed table of the preset's
        target (:func:`traversal.cfg.target_cfg`).  Either way the frame is
        weighed by the weights of ``rays``: those of the kernel build that
        ray type runs.
    progress : callable, optional
        Called with (work-items done, work-items in all) after each batch.
    tracer : traversal.tracer.Tracer, optional
        A tracer of ``structure`` over ``src``'s grid to reuse (then ``device``
        is ignored).
    step_datasets : bool
        Also write ``warp_steps``, a row per warp step (as large as the
        simulation: gigabytes for a many-sample frame); ``lane_events`` and
        ``cache_trace`` are written for the lanes ``lane_events`` names.
        Either makes the cache models keep every step of their unfinished
        warps, with its results, until the warp finishes: several times the
        memory of a run without them (a window's resident warps, whole).
    loop : str, optional
        The kernels' loop variant (:data:`traversal.cfg.LOOPS`); its graph and
        weight table weigh the frame.  Default if-if; when named, the datasets
        are partitioned by it too (``loop=NAME`` below ``lane_map=``).  With
        persistent threads the rays are dealt to lanes by the replay
        (:func:`simt.warps.simulate_warps`), so the widths must divide the
        work-group or be multiples of it; the
        ``lanes`` and ``lane_events`` datasets then hold each work-item's
        events as the tracing device ran them (on a CPU the first work-item
        of a group traces all of its rays), not as the replay dealt them.
    lane_map : str, optional
        Which pixel each work-item traces, hence which pixels share a warp
        (:data:`traversal.lane_maps.LANE_MAPS`; its work-groups are the cache
        model's dispatch groups).  Default the default map; when named, the
        datasets are partitioned by it too (``lane_map=NAME`` below ``rays=``).
    sample : float
        Fraction in (0, 1] of the frame's dispatch windows to trace and
        simulate, drawn with ``seed`` (:mod:`simt.sampling`); below 1 every
        width must divide the window.  With 1, or a fraction that takes
        every window, the whole frame is simulated and every interval has
        zero width.
    repack : int, optional
        Re-pack rays in pools of this many warps at the traversal-loop head
        (:mod:`simt.repack`); then the cache model is not run (its dispatch
        of fixed warps to compute units does not fit warps that exchange
        lanes), so the hit rates, the L2 and DRAM bytes and the occupancy
        are nan, and ``lane_events`` and ``step_datasets`` are refused.
    repack_policy : str
        One of :data:`simt.repack.POLICIES`.

    Returns
    -------
    list of dict
        The ``summary`` rows, one per width: the run's options (the lane
        map's name in ``lane_map``), ``lanes``
        (work-items simulated: the sampled windows'), ``frame_lanes`` (the
        frame's), ``events`` and ``steps`` (of the work-items simulated);
        ``sample`` (the fraction asked for), ``window_items`` (work-items per
        dispatch window, :func:`simt.sampling.window_items`), ``windows``
        (the frame's), ``windows_sampled`` and ``sampled_windows`` (their
        indices), ``traced_lanes`` (work-items traced: with the warm-up
        windows'); ``weights`` (the weight table: the preset's
        target, or the name of the ``weights`` file); ``efficiency`` (sum of
        weight x active lanes over sum of weight x W, over all issued steps),
        ``efficiency_unweighted`` (the same with every weight 1) and
        ``efficiency_loop`` (weighted, over the steps of the traversal loop's
        blocks only, :meth:`traversal.cfg.ControlFlowGraph.loop_blocks`);
        ``memory_requests`` (memory steps), ``lines`` (sectors requested,
        which are lines where the preset's caches have no sectors:
        :attr:`simt.presets.CacheLevel.sector_bytes`), ``lines_per_request``,
        ``l1_hit_rate``, ``l2_hit_rate`` (of L1 misses; both of sectors),
        ``l1_bytes``, ``l2_bytes`` and ``dram_bytes`` (sectors reaching each
        level times the sector size); ``resident_warps_mean`` (a unit's
        resident warps, averaged over the steps it issued) and ``occupancy``
        (that over the preset's resident warps; see
        :attr:`simt.cache.CacheModel.occupancy`); ``block_steps`` (warp steps
        issued per block of the graph) and ``block_lanes`` (active lanes over
        them); ``block_efficiency`` (per
        block of the graph, unweighted, nan where never issued); ``loop``; wall-clock ``seconds`` in
        all, of which ``trace_seconds`` tracing and ``simulate_seconds``
        simulating (every width); and the device.  Every ratio ``M`` of
        :data:`simt.sampling.RATIOS` (the three efficiencies,
        ``lines_per_request`` and the hit rates) has ``M_ci``, its 95 %
        interval [low, high] over the sampled windows; the counts (``steps``,
        ``lines``, the bytes, ``block_steps`` ...) are those of the sampled
        windows, and ``occupancy`` that of the stream of traced windows, with
        no interval.  A sampled run with ``out`` also writes the ``windows``
        dataset (:mod:`simt.datasets`).
        With ``repack``, also
        ``repack_policy``, ``repack_pool`` (warps per pool), ``regroups`` and
        ``lanes_moved`` (:class:`simt.repack.RepackStats`).
    """
    sample = check_sample(sample)
    lane_events = check_lane_events(lane_events)
    lanes_map = get_lane_map(lane_map)
    group = lanes_map.group_items
    variant = check_loop(loop or DEFAULT_LOOP)
    repack = check_repack(repack, repack_policy, lane_events, step_datasets, sample, variant)
    widths = [check_width(w) for w in widths]
    p = get_preset(preset)
    check_loop_widths(variant, widths, group)
    if sample < 1:
        check_sample_widths(widths, p, group)
    cfg = target_cfg(p.target, variant)
    if weights is not None:
        cfg = cfg.with_weights(weights)
    weight = cfg.weights_for(structure, rays)
    in_loop = np.zeros(len(cfg.names), dtype=bool)
    in_loop[list(cfg.loop_blocks())] = True
    if tracer is None:
        tracer = Tracer(src.tree_for(structure), device)
    tree = tracer.tree
    w_px, h_px = image or (None, None)
    view = make_view(src.scene, src.grid_to_world, src.dims, w_px, h_px)
    traced = tracer.traced_pass(view, rays, spp=spp, stack_size=stack_size, seed=seed, loop=variant,
                                lane_map=lanes_map.name)
    n_items = traced.n_items
    check_lane_events(lane_events, n_items, group)
    items = window_items(p, group)
    total_windows = n_windows(n_items, items)
    chosen = choose_windows(total_windows, sample, seed)
    ranges = window_ranges(chosen, items, n_items)
    sampled = len(chosen) < total_windows
    n_lanes = sum(end - first for first, end, counted in ranges if counted)
    n_traced = sum(end - first for first, end, _ in ranges)
    addr_base, addr_unit, block_bytes = memory_layout(tree, cfg, p.l1.sector_bytes)[:3]
    n_blocks = len(cfg.names)
    writer = DatasetWriter(out, src.name, src.resolution, structure, rays, lane_map, loop) if out is not None else None
    # Per-step results only where a dataset needs them: without, the cache models hold a few bytes per step.
    per_step = writer is not None and (step_datasets or lane_events is not None)
    states = [_WidthState(w, CacheModel(p, w, group, per_step), block_steps=np.zeros(n_blocks, np.int64),
                          block_active=np.zeros(n_blocks, np.int64),
                          windows=WindowCounts(chosen, items, w, weight, in_loop) if sampled else None,
                          repack=repack)
              for w in widths]
    count_cols = {k: cfg.block(b) for k, b in LANE_COUNTS.items()}
    t0, total_events = time.perf_counter(), 0
    trace_seconds = simulate_seconds = 0.0
    # A first batch small for the rays a work-item traces (a few thousand events each at most); then batches
    # sized by the mean length so far.
    first_batch = min(batch_items, EVENT_BUDGET // (4096 * traced.options.spp))
    batch, lanes_done, traced_events = max(group, first_batch // group * group), 0, 0
    for r, (first, end, counted) in enumerate(ranges):
        last_range = r == len(ranges) - 1
        while first < end:
            count = min(batch, end - first)
            tb = time.perf_counter()
            # At most the budget's events in the pool: a batch whose traces are longer comes back shorter.
            traces = traced.run(first, count, max_chunks=EVENT_BUDGET // (CHUNK - 1) + count)
            count = len(traces)
            trace_seconds += time.perf_counter() - tb
            events = int(traces.lengths.sum())
            traced_events += events
            if counted:
                total_events += events
            if writer is not None and counted:
                _write_lanes(writer, traces, count_cols, first, count, view, lane_events, addr_unit, lanes_map,
                             group, n_blocks)
            tb = time.perf_counter()
            for st in states:
                _advance(st, traces, first, cfg, weight, in_loop, addr_base, addr_unit, block_bytes, p, writer,
                         lane_events, n_items, step_datasets, final=last_range and first + count >= end)
            simulate_seconds += time.perf_counter() - tb
            lanes_done += count
            if progress is not None:
                progress(lanes_done, n_traced)
            first += count
            # Keep a batch's events near the budget: the pool holds a lane's events and a chunk's links.
            mean = traced_events / lanes_done
            # (and at most twice the last: the first lanes, the top of the image, may be sky).
            batch = min(2 * count, batch_items, int(EVENT_BUDGET / (mean * (1 + 1 / CHUNK) + CHUNK)))
            batch = max(group, batch // group * group)
    seconds = time.perf_counter() - t0
    rows = []
    for st in states:
        rows.append({
            "scene": src.name, "resolution": src.resolution, "structure": structure, "rays": rays,
            "width": st.width, "preset": p.name, "spp": traced.options.spp, "stack_size": stack_size, "loop": variant,
            "lane_map": lanes_map.name,
            "lanes": n_lanes, "frame_lanes": n_items, "events": total_events, "steps": st.steps,
            "weights": cfg.weight_sources[(structure, rays)],
            "efficiency": st.weighted_active / st.weighted_issued if st.weighted_issued else float("nan"),
            "efficiency_unweighted": st.active / (st.steps * st.width) if st.steps else float("nan"),
            "efficiency_loop": st.loop_active / st.loop_issued if st.loop_issued else float("nan"),
            "memory_requests": st.requests, "lines": st.lines,
            "lines_per_request": st.lines / st.requests if st.requests else float("nan"),
            "l1_hit_rate": st.l1_hits / st.lines if st.lines else float("nan"),
            "l2_hit_rate": st.l2_hits / (st.lines - st.l1_hits) if st.lines > st.l1_hits else float("nan"),
            "l1_bytes": st.lines * p.l1.sector_bytes, "l2_bytes": (st.lines - st.l1_hits) * p.l1.sector_bytes,
            "dram_bytes": (st.lines - st.l1_hits - st.l2_hits) * p.l1.sector_bytes,
            "resident_warps_mean": st.cache.resident_warps_mean, "occupancy": st.cache.occupancy,
            "block_efficiency": [float(a / (n * st.width)) if n else float("nan")
                                 for a, n in zip(st.block_active, st.block_steps)],
            "block_steps": [int(n) for n in st.block_steps], "block_lanes": [int(a) for a in st.block_active],
            "seconds": seconds, "trace_seconds": trace_seconds, "simulate_seconds": simulate_seconds,
            "device": tracer.device_info.label,
            "sample": sample, "window_items": items, "windows": total_windows, "windows_sampled": len(chosen),
            "sampled_windows": [int(k) for k in chosen], "traced_lanes": n_traced,
        })
        row = rows[-1]
        if st.repack:
            nan = float("nan")
            row.update({"l1_hit_rate": nan, "l2_hit_rate": nan, "l2_bytes": nan, "dram_bytes": nan,
                        "resident_warps_mean": nan, "occupancy": nan, "repack_policy": st.repack[1],
                        "repack_pool": st.repack[0], "regroups": st.regroups, "lanes_moved": st.lanes_moved})
        row.update(st.windows.intervals(row, total_windows, seed) if sampled else
                   {f"{m}_ci": [row[m], row[m]] for m in RATIOS})
        if writer is not None:
            eff = np.where(st.block_steps > 0, st.block_active / np.maximum(st.block_steps * st.width, 1), np.nan)
            writer.write("blocks", pa.table({
                "block": np.arange(n_blocks, dtype=np.int16), "name": list(cfg.names), "steps": st.block_steps,
                "active_lanes": st.block_active, "weight": weight, "efficiency": eff}), width=st.width)
            if sampled:
                writer.write("windows", pa.table(st.windows.columns()), width=st.width)
    if writer is not None:
        ipdom = cfg.ipdom()
        names = cfg.names + ("(exit)",)
        writer.write("cfg", pa.table({
            "block": np.arange(n_blocks, dtype=np.int16), "name": list(cfg.names), "doc": list(cfg.docs),
            "weight": weight, "ipdom": ipdom[:n_blocks].astype(np.int16),
            "ipdom_name": [names[i] for i in ipdom[:n_blocks]],
            "buffer": [BUFFERS[m] if m >= 0 else None for m in cfg.memory],
            "successors": [[names[j] for j in np.nonzero(cfg.edges[i])[0]] for i in range(n_blocks)]}))
        for row in rows:
            writer.write("summary", pa.table({k: [v] for k, v in row.items()}), width=row["width"])
    return rows


def _advance(st, traces, first, cfg, weight, in_loop, addr_base, addr_unit, block_bytes, preset, writer,
             lane_events, n_items, step_datasets, final):
    """Simulate the complete warps now available at this width: count their steps at once, and the hits of the
    warps the cache model finished.

    The lanes of a warp (a re-packing pool) cut by the batch's end wait in ``st.pending`` (a copy: the pool is
    reused) and are replayed with the head of the next batch.
    """
    unit = st.width * (st.repack[0] if st.repack else 1)
    segments, take = [], 0
    if st.pending is not None:
        take = min(unit - len(st.pending), len(traces))
        segments.append((LaneTraces.concatenate([st.pending, traces.lanes(0, take)]), st.pending_first))
        st.pending = None
    segments.append((traces.lanes(take, len(traces)), first + take))
    for k, (seg, lane0) in enumerate(segments):
        last = final and k == len(segments) - 1
        n = len(seg)
        whole = n if final else n // unit * unit
        if whole < n:
            st.pending, st.pending_first = seg.lanes(whole, n).compact()[0], lane0 + whole
        if whole == 0 and not last:
            continue
        if st.repack:
            steps, stats = simulate_repacked(seg.lanes(0, whole), st.width, cfg,
                                             MemoryLayout(addr_base, addr_unit, block_bytes, preset.l1.sector_bytes),
                                             st.repack[0], st.repack[1], st.next_warp, lane0)
            st.next_warp += stats.warps
            st.regroups += stats.regroups
            st.lanes_moved += stats.lanes_moved
            _count_steps(st, steps, cfg, weight, in_loop, writer)
            continue
        steps = simulate_warps(seg.lanes(0, whole), st.width, cfg,
                               MemoryLayout(addr_base, addr_unit, block_bytes, preset.l1.sector_bytes),
                               warp0=lane0 // st.width,
                               work_group=st.cache.group_items) if whole else WarpSteps.empty(st.width)
        _count_steps(st, steps, cfg, weight, in_loop, writer)
        _count_hits(st, st.cache.replay(steps, last), writer, lane_events, n_items, step_datasets)


def _count_steps(st, steps, cfg, weight, in_loop, writer):
    """Add replayed warps' steps to the width's totals and write their ``warps`` rows: all that does not depend
    on the caches, so that the cache model need not keep it.  A sampled run's warm-up windows count for nothing."""
    if st.windows is not None:
        steps = st.windows.count_steps(steps)
    if len(steps) == 0:
        return
    total = {k: v.sum() * f for k, (v, f) in step_counts(steps, st.width, weight, in_loop).items()}
    st.steps += len(steps)
    st.active += int(total["active"])
    st.weighted_active += float(total["weighted_active"])
    st.weighted_issued += float(total["weighted_issued"])
    st.loop_active += float(total["loop_active"])
    st.loop_issued += float(total["loop_issued"])
    st.requests += int(total["requests"])
    st.lines += int(total["lines"])
    st.block_steps += np.bincount(steps.block, minlength=len(st.block_steps))
    st.block_active += np.bincount(steps.block, weights=steps.active, minlength=len(st.block_active)).astype(np.int64)
    if writer is None:
        return
    w = weight[steps.block]
    warp_ids, warp_index = np.unique(steps.warp, return_inverse=True)
    hist = np.zeros((len(warp_ids), st.width + 1), dtype=np.int32)
    np.add.at(hist, (warp_index, steps.active), 1)
    restart_block = cfg.block("restart")
    writer.write("warps", pa.table({
        "warp": warp_ids, "steps": np.bincount(warp_index).astype(np.int32),
        "efficiency": np.bincount(warp_index, weights=w * steps.active) / (
            np.bincount(warp_index, weights=w) * st.width),
        "restarts": np.bincount(warp_index, weights=steps.block == restart_block).astype(np.int32),
        "active_histogram": pa.array(list(hist), pa.list_(pa.int32())),
    }), width=st.width)


def _count_hits(st, done, writer, lane_events, n_items, step_datasets):
    """Add the hits of the warps the cache model finished to the width's totals; with per-step results (a
    :class:`~simt.cache.Replayed`), also write their ``warp_steps`` and ``cache_trace`` rows.  A sampled run's
    warm-up windows count for nothing."""
    hits = done.warp_hits() if st.cache.per_step else done
    if st.windows is not None:
        hits = st.windows.count_hits(hits)
    st.l1_hits += int(hits.l1.sum())
    st.l2_hits += int(hits.l2.sum())
    if not st.cache.per_step:
        return
    if st.windows is not None:
        keep = st.windows.sampled(done.steps.warp)[0]
        if not keep.all():
            done = done.take(keep)
    steps = done.steps
    if len(steps) == 0:
        return
    n_lines = np.diff(steps.line_start)
    warp_first = np.r_[0, np.nonzero(np.diff(steps.warp))[0] + 1]
    step_in_warp = np.arange(len(steps)) - np.repeat(warp_first, np.diff(np.r_[warp_first, len(steps)]))
    if step_datasets:
        mask, mask_wide = mask_columns(steps.mask, st.width)
        writer.write("warp_steps", pa.table({
            "warp": steps.warp, "step": step_in_warp.astype(np.int32), "block": steps.block,
            "active": steps.active.astype(np.int16), "mask": mask, "mask_wide": mask_wide,
            "lines": n_lines.astype(np.int16), "l1_hits": done.step_l1.astype(np.int16),
            "l2_hits": done.step_l2.astype(np.int16)}), width=st.width)
    if lane_events is None:
        return
    warp_ids = np.unique(steps.warp)
    lanes = warp_ids[:, None] * st.width + np.arange(st.width)
    warps_sel = warp_ids[(_lane_selection(lane_events, lanes, st.cache.group_items) & (lanes < n_items)).any(axis=1)]
    if len(warps_sel):
        step_of_line = np.repeat(np.arange(len(steps)), n_lines)
        keep = np.isin(steps.warp[step_of_line], warps_sel)
        s = step_of_line[keep]
        writer.write("cache_trace", pa.table({
            "cu": done.cu[s], "warp": steps.warp[s], "step": step_in_warp[s].astype(np.int32),
            "order": done.rank[s], "line": steps.lines[keep], "l1_hit": done.line_l1[keep],
            "l2_hit": done.line_l2[keep]}), width=st.width)
