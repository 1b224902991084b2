"""``voxtrace bench sampling``: sampled frames against the whole frame, measured in the same run.

For each structure and ray type the whole frame is simulated once, then each
design (:mod:`simt.sampling`) over several sample seeds of the same frame:
``work-groups`` (units and samples), ``samples`` (every unit, a subset of each
pixel's samples: the frame's mix of resident warps, for the cache figures) and
``windows`` (dispatch windows after warm-ups).  Per design it prints the rays
traced, the largest |error| of each efficiency and of the hit rates over the
seeds (in points), how many intervals covered the whole frame's efficiency,
and the wall time against the whole frame's; MISSED where the targets of the
study's grid are missed: at most :data:`RAY_TARGET` of the rays, |error| of
the efficiencies at most :data:`ERROR_TARGET` points, coverage at least
:data:`COVERAGE_TARGET`.
"""

import time
from dataclasses import replace

import numpy as np

from accel.builders.trees import STRUCTURES
from experiments.scene_input import resolve_scene
from simt.options import SimulationOptions
from simt.run import simulate_frame
from simt.sampling import Sampling
from traversal.frame import FrameOptions
from traversal.ray_types import RAY_TYPES, samples_for
from traversal.tracer import Tracer

RAY_TARGET = 0.05
ERROR_TARGET = 0.5
COVERAGE_TARGET = 0.9
EFFICIENCIES = ("efficiency", "efficiency_unweighted")
HIT_RATES = ("l1_hit_rate", "l2_hit_rate")


DESIGNS = ("work-groups", "samples", "windows")
"""The designs compared, by default all (``samples`` only for frames of several samples a pixel)."""


def _designs(fraction, spp, names=DESIGNS):
    """The designs ``names`` compared at ``fraction``: name and :class:`simt.sampling.Sampling` without its
    seed."""
    designs = {"work-groups": dict(fraction=fraction), "windows": dict(fraction=fraction, design="windows")}
    if spp > 1:
        # Every unit, the fewest samples per pixel that keep at least the fraction of the rays.
        k = min(k for k in range(1, spp + 1) if spp % k == 0 and k / spp >= fraction)
        designs["samples"] = dict(fraction=k / spp, samples_per_pixel=k)
    return [(name, designs[name]) for name in DESIGNS if name in names and name in designs]


def compare(src, structure, frame, widths, fraction, seeds, tracer=None, designs=DESIGNS):
    """The whole frame's summary rows and, per design, the sampled rows of each seed and their seconds.

    Returns
    -------
    whole : dict of int to dict
        Summary row per width.
    sampled : dict of str to list of (dict of int to dict, float)
        Per design, per seed: the rows by width and the run's wall time.
    seconds : float
        The whole frame's wall time.
    """
    tracer = tracer or Tracer(src.tree_for(structure))
    # Timed after a small frame that builds the kernels (the whole and the sampled builds): all runs find them.
    small = replace(frame, image=(64, 64))
    simulate_frame(src, structure, small, SimulationOptions(widths), tracer=tracer)
    simulate_frame(src, structure, small, SimulationOptions(widths, sampling=Sampling(0.5)), tracer=tracer)
    t0 = time.perf_counter()
    whole = {r["width"]: r for r in simulate_frame(src, structure, frame, SimulationOptions(widths), tracer=tracer)}
    seconds = time.perf_counter() - t0
    sampled = {}
    for name, kw in _designs(fraction, frame.spp, designs):
        for seed in seeds:
            t0 = time.perf_counter()
            options = SimulationOptions(widths, sampling=Sampling(**kw, seed=seed))
            rows = simulate_frame(src, structure, frame, options, tracer=tracer)
            sampled.setdefault(name, []).append(({r["width"]: r for r in rows}, time.perf_counter() - t0))
    return whole, sampled, seconds


def _line(name, whole, runs, seconds):
    """One design's figures (see the module docstring), and whether it met the targets."""
    rays = np.mean([rows[w]["traced_rays"] / rows[w]["frame_rays"] for rows, _ in runs for w in rows])
    err = {m: max(abs(rows[w][m] - whole[w][m]) for rows, _ in runs for w in rows) * 100
           for m in EFFICIENCIES + HIT_RATES}
    inside = [rows[w]["efficiency_ci"][0] <= whole[w]["efficiency"] <= rows[w]["efficiency_ci"][1]
              for rows, _ in runs for w in rows]
    cost = np.mean([s for _, s in runs]) / seconds
    # (A design draws whole units: its share of the rays rounds up, by less than a unit's.)
    ok = (round(rays, 3) <= RAY_TARGET and max(err[m] for m in EFFICIENCIES) <= ERROR_TARGET
          and np.mean(inside) >= COVERAGE_TARGET)
    text = (f"{name:12s} {rays:6.1%} {err['efficiency']:7.2f} {err['efficiency_unweighted']:7.2f} "
            f"{err['l1_hit_rate']:7.2f} {err['l2_hit_rate']:7.2f} {sum(inside):4d}/{len(inside):<4d} {cost:6.2f}")
    return text + ("  ok" if ok else "  MISSED"), ok


def run_sampling_benchmark(scene="builtin:room", res=128, image=(320, 180), spp=16, fraction=0.05, seeds=5,
                           widths=(16, 32, 64), structures=STRUCTURES, rays=RAY_TYPES, scenes=None,
                           designs=DESIGNS):
    """Run the benchmark and print its table (see the module docstring); ``image`` is (width, height)."""
    src = resolve_scene(scene, res, scenes)
    print(f"scene {scene} at {res}, {image[0]} x {image[1]}, {spp} samples of soft and AO rays, W = "
          f"{', '.join(map(str, widths))}, F = {fraction:g}, {seeds} sample seeds of one frame")
    print(f"targets: at most {RAY_TARGET:.0%} of the rays, |error| of the efficiencies <= {ERROR_TARGET} points, "
          f"coverage >= {COVERAGE_TARGET:.0%}")
    print("rays: traced of the frame's; |d ...|: largest error over the seeds and widths, in points; covered: "
          "intervals holding the whole frame's efficiency; cost: wall time over the whole frame's (both warm)")
    print(f"{'cell':20s} {'design':12s} {'rays':>6s} {'|d eff|':>7s} {'|d unw|':>7s} {'|d L1|':>7s} {'|d L2|':>7s} "
          f"{'covered':>9s} {'cost':>6s}")
    for structure in structures:
        tracer = Tracer(src.tree_for(structure))
        for ray_type in rays:
            frame = FrameOptions(ray_type, samples_for(ray_type, spp), image=image)
            whole, sampled, seconds = compare(src, structure, frame, widths, fraction, range(seeds), tracer,
                                              designs)
            for name, runs in sampled.items():
                line, _ = _line(name, whole, runs, seconds)
                print(f"{structure + ' ' + ray_type:20s} {line}")
