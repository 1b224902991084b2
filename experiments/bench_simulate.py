"""``voxtrace bench simulate``: the simulator's cost against the plain kernel, measured in the same run.

* traced-and-simulated wall time of a primary frame at W = 64 with the cache
  model on, over the plain kernel's device time for the same frame (median
  of ``repeats`` after a warm-up);
* lane-steps (events) simulated per second;
* an AO frame at W = 16, 32 and 64 together, the cache model on: the
  trace's and the replay's seconds apart (the replay includes the cache
  model), and events per second of each, against a target of a replay no
  slower than the trace (issue 18);
* the stages apart, on one batch of that frame's traces: the CPU seconds of
  the trace (every thread of the device), of decoding its events (once for
  every width) and, at each width, of the warp replay and of the cache
  model, each on one thread, and their rates;
* peak resident memory of a 36-sample AO frame, in a fresh process (the
  growth over the process's size once the scene and tree are built).
"""

import multiprocessing as mp
import resource
import time

import numba as nb
import psutil

from accel.builders.trees import build_tree
from experiments.scene_input import resolve_scene
from simt.addresses import memory_layout
from simt.cache import CacheModel
from simt.options import SimulationOptions
from simt.reconvergence import GraphArrays, TraceArrays
from simt.run import EVENT_BUDGET, simulate_frame
from simt.warps import WarpReplay
from traversal.camera import make_view
from traversal.frame import FrameOptions
from traversal.tracer import Tracer
from traversal.traces import CHUNK

TARGET = 4.0
"""Traced-and-simulated time / plain kernel time, primary rays at W = 64 (issue 4)."""

W64 = SimulationOptions((64,))
"""One width, the default preset, the cache model on."""

THREE_WIDTHS = SimulationOptions((16, 32, 64))
"""The reference study's widths, the default preset, the cache model on."""

REPLAY_TARGET = 1.0
"""Replay (warps and cache model) seconds / trace seconds, AO rays at three widths (issue 18)."""


def _ao_peak(scene, res, image, spp, structure, queue):
    src = resolve_scene(scene, res)
    simulate_frame(src, structure, FrameOptions("ao", 4, image=(64, 64)), W64)
    before = psutil.Process().memory_info().rss
    rows = simulate_frame(src, structure, FrameOptions("ao", spp, image=image), W64)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    queue.put((peak - before, peak, rows[0]))


def _stage_seconds(src, tracer, frame, options):
    """Trace one batch of ``frame`` (about :data:`simt.run.EVENT_BUDGET` events at most, from its first
    work-item), decode it and replay it at each of ``options``' widths; the CPU seconds of each stage: (events,
    trace seconds, decode seconds, [(width, warp replay seconds, cache model seconds, sectors)]).  The trace's
    are those of every thread of the process (the OpenCL device's), the others' those of the one thread that
    runs them."""
    view = make_view(src.scene, src.grid_to_world, src.dims, *frame.image, frame.light)
    traced = tracer.traced_pass(view, frame)
    group, count = frame.lanes.group_items, traced.n_items
    # Twice, timing the second: the first pays for building the traced kernel and its buffers, and finds how
    # many work-groups' events fit the pool, so that the second traces those alone.
    for _ in range(2):
        t0 = time.process_time()
        traces = traced.run(0, count, max_chunks=EVENT_BUDGET // (CHUNK - 1) + count)
        trace_s = time.process_time() - t0
        count = max(group, len(traces) // group * group)
    cfg = options.graph(frame)
    memory = memory_layout(tracer.tree, cfg, options.preset.l1.sector_bytes).checked()
    t0 = time.thread_time()
    words = TraceArrays.of(traces, GraphArrays.of(cfg), memory)
    decode_s = time.thread_time() - t0
    widths = []
    for width in options.widths:
        replay = WarpReplay(words, width, cfg, memory, work_group=group, chunks=1)
        t0 = time.thread_time()
        part = replay.chunk(0)
        warps_s = time.thread_time() - t0
        steps = replay.steps([part])
        model = CacheModel(options.preset, width, group, per_step=False)
        t0 = time.thread_time()
        model.replay(steps, final=True)
        widths.append((width, warps_s, time.thread_time() - t0, len(steps.lines)))
    return int(traces.lengths.sum()), trace_s, decode_s, widths


def _rate(n, seconds):
    """Millions of ``n`` a second (a small frame's stage may take less than the clock's step)."""
    return n / max(seconds, 1e-9) / 1e6


def _print_stages(src, tracer, frame, options, frame_row):
    """The stages' seconds and rates on one batch, and what they put the frame's replay at (``frame_row``: its
    summary row) on numba's threads, against what it took."""
    events, trace_s, decode_s, widths = _stage_seconds(src, tracer, frame, options)
    print(f"stages apart, on one batch of {events:,} events (CPU seconds; the trace's over the device's threads, "
          "the others' on one thread each):")
    print(f"  trace: {trace_s:.3f} s ({_rate(events, trace_s):.1f} M events/s)")
    print(f"  decoding the events, once for the widths: {decode_s:.3f} s ({_rate(events, decode_s):.1f} M events/s)")
    for width, warps_s, cache_s, sectors in widths:
        print(f"  W = {width}: warp replay {warps_s:.3f} s ({_rate(events, warps_s):.1f} M lane-steps/s), "
              f"cache model {cache_s:.3f} s ({_rate(sectors, cache_s):.1f} M sectors/s, {sectors:,} sectors)")
    warps_s, cache_s = sum(w[1] for w in widths), sum(w[2] for w in widths)
    print(f"  the widths together: decoding {decode_s:.3f} s + warp replay {warps_s:.3f} s + cache model "
          f"{cache_s:.3f} s = {(decode_s + warps_s + cache_s) / max(trace_s, 1e-9):.2f}x the trace's CPU time")
    # What the frame's replay would take at these rates with its threads always busy: the rest of its wall time
    # is the batches' set-up, the counting, and threads waiting on each other.
    need, threads = (decode_s + warps_s + cache_s) * frame_row["events"] / max(events, 1), nb.get_num_threads()
    print(f"  at these rates the frame's {frame_row['events']:,} events need {need:.1f} CPU seconds of replay: "
          f"{need / threads:.1f} s on {threads} threads, against its replay's {frame_row['simulate_seconds']:.1f} s")


def run_simulate_benchmark(scene="builtin:courtyard", res=512, width=1280, height=720, structure="bvh",
                           repeats=3, ao_spp=36, ao_image=None):
    """Run the benchmark and print its figures (see the module docstring)."""
    src = resolve_scene(scene, res)
    tracer = Tracer(build_tree(src.grid, structure))
    view = make_view(src.scene, src.grid.grid_to_world, src.grid.dims, width, height)
    plain = tracer.trace(view, FrameOptions("primary"), repeats=repeats).median_seconds
    simulate_frame(src, structure, FrameOptions("primary", image=(64, 64)), W64)
    row = simulate_frame(src, structure, FrameOptions("primary", image=(width, height)), W64)[0]
    print(f"scene {scene} at {res}, {structure}, {width} x {height} primary rays, W = 64, preset {row['preset']}, "
          f"on {row['device']}")
    print(f"plain kernel (device time, median of {repeats}): {plain:.3f} s")
    print(f"traced and simulated (wall): {row['seconds']:.3f} s = trace {row['trace_seconds']:.3f} s + "
          f"simulation and cache {row['simulate_seconds']:.3f} s")
    ratio = row["seconds"] / plain
    print(f"ratio {ratio:.2f} (target <= {TARGET})  {'ok' if ratio <= TARGET else 'MISSED'}")
    print(f"lane-steps simulated: {row['events']:,} in {row['simulate_seconds']:.3f} s = "
          f"{row['events'] / row['simulate_seconds'] / 1e6:.1f} M/s ({row['steps']:,} warp steps, "
          f"efficiency {row['efficiency']:.3f})")
    image = ao_image or (width, height)
    simulate_frame(src, structure, FrameOptions("ao", 4, image=(64, 64)), THREE_WIDTHS, tracer=tracer)
    ao = simulate_frame(src, structure, FrameOptions("ao", ao_spp, image=image), THREE_WIDTHS, tracer=tracer)[0]
    trace_s, replay_s = ao["trace_seconds"], ao["simulate_seconds"]
    print(f"AO frame {image[0]} x {image[1]} x {ao_spp} rays at W = 16, 32, 64: trace {trace_s:.3f} s "
          f"({ao['events'] / trace_s / 1e6:.1f} M events/s), replay and cache {replay_s:.3f} s "
          f"({3 * ao['events'] / replay_s / 1e6:.1f} M lane-steps/s over the three widths)")
    ratio = replay_s / trace_s
    print(f"replay / trace {ratio:.2f} (target <= {REPLAY_TARGET})  {'ok' if ratio <= REPLAY_TARGET else 'MISSED'}")
    _print_stages(src, tracer, FrameOptions("ao", ao_spp, image=image), THREE_WIDTHS, ao)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_ao_peak, args=(scene, res, image, ao_spp, structure, queue))
    proc.start()
    grown, peak, ao = queue.get()
    proc.join()
    print(f"AO frame {image[0]} x {image[1]} x {ao_spp} rays at W = 64: {ao['events']:,} lane-steps in "
          f"{ao['seconds']:.1f} s; peak resident {peak / 2**30:.2f} GiB ({grown / 2**30:.2f} GiB above the "
          f"process before the frame)")
