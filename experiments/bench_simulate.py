"""``voxtrace bench simulate``: the simulator's cost against the plain kernel, measured in the same run.

* traced-and-simulated wall time of a primary frame at W = 64 with the cache
  model on, over the plain kernel's device time for the same frame (median
  of ``repeats`` after a warm-up);
* lane-steps (events) simulated per second;
* an AO frame at W = 16, 32 and 64 together, the cache model on: the
  trace's and the replay's seconds apart (the replay includes the cache
  model), and events per second of each, against a target of a replay no
  slower than the trace (issue 18);
* peak resident memory of a 36-sample AO frame, in a fresh process (the
  growth over the process's size once the scene and tree are built).
"""

import multiprocessing as mp
import resource

import psutil

from accel.builders.trees import build_tree
from experiments.scene_input import resolve_scene
from simt.options import SimulationOptions
from simt.run import simulate_frame
from traversal.camera import make_view
from traversal.frame import FrameOptions
from traversal.tracer import Tracer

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
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_ao_peak, args=(scene, res, image, ao_spp, structure, queue))
    proc.start()
    grown, peak, ao = queue.get()
    proc.join()
    print(f"AO frame {image[0]} x {image[1]} x {ao_spp} rays at W = 64: {ao['events']:,} lane-steps in "
          f"{ao['seconds']:.1f} s; peak resident {peak / 2**30:.2f} GiB ({grown / 2**30:.2f} GiB above the "
          f"process before the frame)")
