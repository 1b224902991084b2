"""``voxtrace validate``: measured counters beside the simulator, on one device.

For each structure and ray type: the plain kernel (its device time), the
probed kernel (hardware active masks per block, where the device has a probe;
:mod:`traversal.probes`) and the traced kernel replayed by the simulator at
the device's native width with the matching cache preset.  Counters imported
from a profiler file (:mod:`simt.importers`) add measured efficiency and
cache hit rates per kernel.  The side-by-side table goes to ``validate.md``
and ``validate.json``; every measured column that is not available says why.
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from accel.util.atomic import atomic_path
from accel.util.errors import OptionError
from simt.importers import ANY_KERNEL, FORMATS, import_profile
from simt.options import SimulationOptions
from simt.presets import get_preset
from simt.run import simulate_frame
from traversal.camera import make_view
from traversal.frame import FrameOptions
from traversal.cfg import kernel_cfg, target_cfg
from traversal.lane_maps import get_lane_map
from traversal.probes import histogram_width, measured_efficiency
from traversal.ray_types import KERNELS, RAY_TYPES, samples_for
from traversal.tracer import Tracer


def _fmt(v):
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def _diff(a, b):
    if a is None or b is None or math.isnan(a) or math.isnan(b):
        return None
    return a - b


@dataclass(frozen=True)
class ValidationOptions:
    """What ``voxtrace validate`` runs, checked when made.

    Attributes
    ----------
    structures, rays : tuple of str
        Every structure is run with every ray type.
    spp : int or None
        Rays per pixel of soft shadows and AO (None: the default).
    stack_size, seed, lane_map, image
        As :class:`traversal.frame.FrameOptions`; all three kernels launch with the lane map.
    simd : int or None
        The simulated width (None: the device's native width, else 64).
    preset : str or None
        The cache preset (None: by the probe's vendor).
    profile : path-like or None
        A profiler CSV to import, in ``profile_format`` (:data:`simt.importers.FORMATS`).
    repeats : int
        Timed runs of the plain kernel after a warm-up.
    backend : {"opencl", "cuda"}
        ``"cuda"`` runs the plain and probed kernels through the CUDA driver
        (:class:`traversal.cuda.CudaTracer`, ``device`` a CUDA ordinal); the
        traced kernel for the simulator then runs on OpenCL's default device
        (PoCL's CPU where PoCL is installed, else the first device: on the GPU
        machine, NVIDIA's OpenCL), which records the same events.
    device : str or None
    """

    structures: tuple
    rays: tuple = ("primary", "ao")
    spp: int = None
    stack_size: int = 8
    seed: int = 0
    lane_map: str = None
    image: tuple = None
    simd: int = None
    preset: str = None
    profile: Path = None
    profile_format: str = None
    repeats: int = 3
    backend: str = "opencl"
    device: str = None

    def __post_init__(self):
        unknown = [r for r in self.rays if r not in RAY_TYPES]
        if unknown:
            raise OptionError("{rays} {value!r}: unknown ray type; choose one of {valid}", value=unknown[0],
                              valid=", ".join(RAY_TYPES))
        for rays in self.rays:
            self.frame(rays)
        if self.simd is not None:
            SimulationOptions((self.simd,))
        if self.preset is not None:
            get_preset(self.preset)
        if self.profile is not None and self.profile_format not in FORMATS:
            raise OptionError("{profile} needs {profile_format} ({valid})", valid=", ".join(FORMATS))
        if self.backend not in ("opencl", "cuda"):
            raise OptionError("{backend} {value!r}: use opencl or cuda", value=self.backend)
        if self.backend == "cuda":
            from traversal.cuda import bindings_missing

            # A machine without the optional package: told before any scene is built.
            missing = bindings_missing()
            if missing:
                raise OptionError("{backend} cuda: {why}", why=missing)

    def frame(self, rays):
        """The :class:`traversal.frame.FrameOptions` of the runs of ``rays``."""
        return FrameOptions(rays, samples_for(rays, self.spp), self.stack_size, lane_map=self.lane_map,
                            seed=self.seed, image=self.image)


def run_validate(src, options, out):
    """Run the three kernels per (structure, rays) of ``options`` (a :class:`ValidationOptions`) and write the
    comparison (see the module docstring) into folder ``out``.

    Returns
    -------
    dict
        What ``validate.json`` holds.
    """
    cfg = kernel_cfg()
    out = Path(out)
    counters = None
    lanes = get_lane_map(options.lane_map).name
    report = {"scene": src.name, "resolution": src.resolution, "lane_map": lanes, "runs": []}
    for structure in options.structures:
        tree = src.tree_for(structure)
        if options.backend == "cuda":
            from traversal.cuda import CudaTracer

            tracer, traces = CudaTracer(tree, int(options.device or 0)), Tracer(tree)
        else:
            tracer = traces = Tracer(tree, options.device)
        support = tracer.probe_support(lanes)
        width = options.simd or support.width or 64
        chosen = options.preset or ("h100-sxm" if support.kind == "nv" else "gcn-w9100")
        report.update(device=tracer.device_info.label, probe=support.kind, probe_note=support.reason,
                      width=width, preset=chosen)
        if counters is None:
            # AMD counter files without a wave size are read at the device's width.
            counters = import_profile(options.profile, options.profile_format, wave_size=width) \
                if options.profile else []
        view = make_view(src.scene, src.grid_to_world, src.dims, *(options.image or (None, None)))
        for rays in options.rays:
            frame = options.frame(rays)
            timed = tracer.trace(view, frame, repeats=options.repeats)
            named = ("lane_map",) if options.lane_map is not None else ()
            sim = simulate_frame(src, structure, frame, SimulationOptions((width,), chosen, partition_by=named),
                                 out=out / "data", tracer=traces)[0]
            run = {"structure": structure, "rays": rays, "milliseconds": timed.median_seconds * 1e3,
                   "simulated": {"weights": sim["weights"], "efficiency": sim["efficiency"],
                                 "unweighted": sim["efficiency_unweighted"],
                                 "blocks": dict(zip(cfg.names, sim["block_efficiency"])),
                                 "l1_hit_rate": sim["l1_hit_rate"], "l2_hit_rate": sim["l2_hit_rate"]}}
            if support.kind:
                hist = tracer.probe(view, frame, support.kind)
                # The simulator's weights, so that the weighted figures compare like with like; a probe counts
                # lanes per block, not per edge, so an edge's code counts with the block it leaves.
                weights = target_cfg(get_preset(chosen).target).charged_per_block().weights_for(structure, rays)
                per_block, overall = measured_efficiency(hist, width, weights)
                _, unweighted = measured_efficiency(hist, width)
                run["probe"] = {"efficiency": overall, "unweighted": unweighted,
                                "blocks": dict(zip(cfg.names, per_block.tolist()))}
                run["probe"].update(_checks(hist, support.width, sim, cfg))
            else:
                run["probe"] = {"unavailable": support.reason}
            kernel = KERNELS[rays]
            mine = [c for c in counters if kernel in c.kernel] or [c for c in counters if c.kernel == ANY_KERNEL]
            if mine:
                c = mine[-1]
                run["profiler"] = {"tool": c.tool, "kernel": c.kernel, "efficiency": c.efficiency,
                                   "quantity": c.quantity, "l1_hit_rate": c.l1_hit_rate, "l2_hit_rate": c.l2_hit_rate}
            else:
                run["profiler"] = {"unavailable": f"no {kernel} launch in the profile" if options.profile else
                                   "no --profile file given (Nsight Compute, rocprof or GPUPerfAPI CSV)"}
            report["runs"].append(run)
    _write(report, out, cfg)
    return report


def _checks(hist, width, sim, cfg):
    """What the probe's histograms say beyond efficiency: the native width, and per-block execution counts.

    * ``entry_width``: the fullest warp of the entry block, which every lane
      of a full warp runs; it must be the width the probe was read at
      (``width_ok``), else the device ran narrower or wider than assumed and
      every measured efficiency is off by that ratio.
    * per block, lane executions (sum of k over the histogram) against the
      simulator's: the kernel is deterministic, so they are equal on any
      device (``lanes_ok``) unless rays traced differently there.
    * per block, warp executions against the simulator's: these differ by
      how the hardware reconverges, which is what is being compared.
    """
    k = np.arange(hist.shape[1])
    lanes = (np.asarray(hist, dtype=np.int64) @ k).tolist()
    warps = np.asarray(hist, dtype=np.int64).sum(axis=1).tolist()
    entry = histogram_width(hist, cfg.block("entry"))
    sim_lanes, sim_warps = sim.get("block_lanes"), sim.get("block_steps")
    return {"entry_width": entry, "width_ok": entry == width,
            "lanes": dict(zip(cfg.names, lanes)), "warps": dict(zip(cfg.names, warps)),
            "lanes_ok": None if sim_lanes is None else list(sim_lanes) == lanes,
            "simulated_lanes": None if sim_lanes is None else dict(zip(cfg.names, sim_lanes)),
            "simulated_warps": None if sim_warps is None else dict(zip(cfg.names, sim_warps))}


def summary_table(report):
    """Measured against simulated efficiency per block, every run of a ``validate.json`` report, as Markdown.

    One row per (structure, rays, block) the simulator or the probe saw run,
    then the two overall figures; ``n/a`` where the probe was not available.

    Parameters
    ----------
    report : dict
        What :func:`run_validate` returns (``validate.json``).

    Returns
    -------
    str
    """
    rows = [["structure", "rays", "block", "simulated", "measured", "difference", "warps sim/meas"]]
    for run in report["runs"]:
        sim, probe = run["simulated"], run["probe"]
        for name, s in sim["blocks"].items():
            m = probe.get("blocks", {}).get(name)
            if (s is None or math.isnan(s)) and (m is None or math.isnan(m)):
                continue
            warps = (f"{(probe.get('simulated_warps') or {}).get(name, 'n/a')}/{probe['warps'][name]}"
                     if "warps" in probe else "n/a")
            rows.append([run["structure"], run["rays"], name, _fmt(s), _fmt(m), _fmt(_diff(s, m)), warps])
        for label, key in (("overall (ISA-weighted)", "efficiency"), ("overall (unweighted)", "unweighted")):
            rows.append([run["structure"], run["rays"], label, _fmt(sim[key]), _fmt(probe.get(key)),
                         _fmt(_diff(sim[key], probe.get(key))), ""])
    head = (f"Measured ({report['probe'] or 'no probe'}) against simulated efficiency per block; "
            f"{report['device']}, W = {report['width']}, preset {report['preset']}.\n\n")
    return head + "\n".join("| " + " | ".join(r) + " |" + ("\n|---|---|---|---|---|---|---|" if i == 0 else "")
                             for i, r in enumerate(rows)) + "\n"


def _write(report, out, cfg):
    lines = [f"# Validation: {report['scene']} at {report['resolution']}",
             f"Device {report['device']}; simulated at W = {report['width']} with preset `{report['preset']}`; "
             f"lane map `{report['lane_map']}`.",
             f"Probe: {report['probe'] or 'not available'} — {report['probe_note']}."]
    for run in report["runs"]:
        probe, prof, sim = run["probe"], run["profiler"], run["simulated"]
        lines.append(f"## {run['structure']} {run['rays']} ({run['milliseconds']:.2f} ms on the device)")
        if "unavailable" in probe:
            lines.append(f"Measured active masks not available: {probe['unavailable']}.")
        if "unavailable" in prof:
            lines.append(f"Profiler counters not available: {prof['unavailable']}.")
        rows = [["block", "simulated", "measured", "difference"]]
        for name in cfg.names:
            s = sim["blocks"].get(name)
            m = probe.get("blocks", {}).get(name)
            rows.append([name, _fmt(s), _fmt(m), _fmt(_diff(s, m))])
        for label, key in (("overall (weighted)", "efficiency"), ("overall (unweighted)", "unweighted")):
            s, m = sim[key], probe.get(key)
            rows.append([label, _fmt(s), _fmt(m), _fmt(_diff(s, m))])
        for label, key in (("L1 hit rate", "l1_hit_rate"), ("L2 hit rate", "l2_hit_rate")):
            m = prof.get(key)
            rows.append([label, _fmt(sim[key]), _fmt(m), _fmt(_diff(sim[key], m))])
        lines.append("\n".join("| " + " | ".join(r) + " |" + ("\n|---|---|---|---|" if i == 0 else "")
                               for i, r in enumerate(rows)))
        if "efficiency" in prof:
            # Not the simulator's quantity (it weighs by the instructions the GPU ran): a table of its
            # own, beside the simulator's two figures, and no difference taken.
            figures = [["figure", "quantity", "value"],
                       ["simulator", "ISA-weighted efficiency (block instructions of the target)",
                        _fmt(sim["efficiency"])],
                       ["simulator", "unweighted efficiency (every block alike)", _fmt(sim["unweighted"])],
                       [f"{prof['tool']} ({prof['kernel']})", prof.get("quantity") or "efficiency",
                        _fmt(prof["efficiency"])]]
            lines.append("Profiler figure: a different quantity from the simulator's, weighed by the real "
                         "instruction stream; shown beside, not subtracted.\n\n"
                         + "\n".join("| " + " | ".join(r) + " |" + ("\n|---|---|---|" if i == 0 else "")
                                      for i, r in enumerate(figures)))
        if "entry_width" in probe:
            verdict = "matches" if probe["width_ok"] else "does NOT match"
            lines.append(f"Native width: the entry block's fullest warp had {probe['entry_width']} active lanes, "
                         f"which {verdict} the probe's width {report['width']}.")
            counts = [["block", "lanes (simulated)", "lanes (measured)", "warps (simulated)", "warps (measured)"]]
            for name in cfg.names:
                counts.append([name, str((probe["simulated_lanes"] or {}).get(name, "n/a")), str(probe["lanes"][name]),
                               str((probe["simulated_warps"] or {}).get(name, "n/a")), str(probe["warps"][name])])
            lane_verdict = {True: "equal in every block", False: "DIFFERENT (rays traced differently?)",
                            None: "not compared"}[probe["lanes_ok"]]
            lines.append(f"Block executions: lane counts {lane_verdict}; warp counts differ by reconvergence.\n\n"
                         + "\n".join("| " + " | ".join(r) + " |" + ("\n|---|---|---|---|---|" if i == 0 else "")
                                      for i, r in enumerate(counts)))
    with atomic_path(out / "validate.md") as tmp:
        tmp.write_text("\n\n".join(lines) + "\n")
    with atomic_path(out / "validate.json") as tmp:
        tmp.write_text(json.dumps(report, indent=2, default=lambda v: None) + "\n")
