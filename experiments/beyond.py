"""``voxtrace beyond``: what the reference study could not measure on its one GPU, measured in the simulator.

Each *section* compares the variants of one choice (:data:`SECTIONS`): which
pixels share a warp (lane maps), the shape of the traversal loop, re-packing
rays into full warps in the simulator, and the structures GPUs trace today
(wide BVHs, the sparse voxel DAG) on today's GPU presets.  A *cell* is one
frame of one variant, simulated at every SIMD width of :data:`WIDTHS` (the
structures section: the widths of its preset, :data:`PRESET_WIDTHS`), over a
scene, structure and ray type; it is kept as JSON in ``OUT/cells/`` with a key of its
settings and the code that made it (:func:`experiments.code_version.code_digest`),
so a run resumes where it stopped and never mixes cells of other code.  The
report, ``OUT/REPORT.md``, has a table and a figure per section; its text
says what each shows, from the figures of that run.
"""

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from accel.util.atomic import atomic_path, display, folder_lock
from accel.util.errors import OptionError
from experiments.code_version import code_digest, git_commit
from experiments.markdown import table

WIDTHS = (4, 8, 16, 32, 64)
"""The SIMD widths of every cell: the CPUs' 4 and 8 lanes of the study's closing claim, up to the GCN's 64."""

STRUCTURES = ("bvh", "kd", "octree")
RAYS = ("primary", "shadow", "soft", "ao")

PRESET_WIDTHS = {"gcn-w9100": (32, 64), "rx7900xtx": (32,), "rx7900xtx-w64": (64,)}
"""The structures section's presets and the widths each is simulated at: the reference study's GCN, and RDNA 3
in wave32 (its default) and wave64 (each wave size with its own compiled weights)."""


@dataclass(frozen=True)
class BeyondScene:
    """A scene of the report: its spec, resolution, image, samples of soft and AO rays, and sampled fraction."""

    spec: str
    resolution: int
    image: tuple
    spp: int
    sample: float = 1.0

    @property
    def name(self):
        return self.spec.split(":", 1)[1] if self.spec.startswith("builtin:") else Path(self.spec).stem


SCENES = (BeyondScene("builtin:courtyard", 256, (320, 180), 4), BeyondScene("builtin:room", 128, (320, 180), 4),
          BeyondScene("conference", 1024, (320, 180), 4))
"""The built-in scenes, and the reference study's Conference room at 1024 (a sixteenth of its pixels, 4 samples)."""

STRUCTURE_SCENES = (BeyondScene("conference", 1024, (1280, 720), 36, 0.05),
                    BeyondScene("bunny_scans", 1024, (1280, 720), 36, 0.05))
"""The structures section's scenes: the Conference room and the scanned bunny at 1024, the study's 1280 x 720 and
36 samples, 5 % of the work-groups (intervals from the sampling design)."""


def _lane_maps():
    from traversal.lane_maps import LANE_MAPS

    return [{"lane_map": name} for name in LANE_MAPS]


REPACK_POOL = 8
"""Warps per re-packing pool of the report."""


def _repacking():
    from simt.repack import POLICIES

    return [{}] + [{"repack": REPACK_POOL, "repack_policy": p} for p in POLICIES]


def _loops():
    from traversal.cfg import LOOPS

    return [{"loop": name} for name in LOOPS]


def _presets():
    return [{"preset": name} for name in PRESET_WIDTHS]


SECTIONS = {"lane_maps": _lane_maps, "loops": _loops, "repacking": _repacking, "structures": _presets}
"""Section name: a function giving its variants, each the keyword arguments of
:func:`simt.run.simulate_frame` that make it."""

TITLES = {"lane_maps": "Warp shapes (lane maps)", "loops": "Traversal-loop variants (Aila & Laine 2009)",
          "repacking": f"Ray re-packing (pools of {REPACK_POOL} warps)",
          "structures": "Structures on today's GPUs (wide BVHs, the sparse voxel DAG, RDNA 3)"}


SECTION_SCENES = {"structures": STRUCTURE_SCENES}
"""Sections with scenes of their own (the others run over :data:`SCENES`)."""


def _section_structures(section):
    """The structures a section runs by default: every one for the structures section, the study's three else."""
    from accel.builders.trees import STRUCTURES as EVERY

    return EVERY if section == "structures" else STRUCTURES


def _widths(variant):
    return PRESET_WIDTHS[variant["preset"]] if "preset" in variant else WIDTHS


def _label(variant):
    if not variant:
        return "none"
    if "repack" in variant:
        return f"{variant['repack_policy']} P={variant['repack']}"
    return ", ".join(f"{v}" for v in variant.values())


def _key(section, scene, structure, rays, variant):
    settings = {"section": section, "scene": asdict(scene), "structure": structure, "rays": rays,
                "variant": variant, "widths": _widths(variant), "code": code_digest()}
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def _cell_path(out, section, scene, structure, rays, variant):
    tag = "-".join(f"{k}={v}" for k, v in variant.items()) or "none"
    return Path(out, "cells", section, f"{scene.name}-{structure}-{rays}-{tag}.json")


def _run_cell(scene, structure, rays, variant, scenes, cache):
    from experiments.scene_input import resolve_scene
    from simt.options import Repacking, SimulationOptions
    from simt.run import simulate_frame
    from traversal.frame import FrameOptions
    from traversal.tracer import Tracer

    key = (scene.spec, scene.resolution)
    if key not in cache:
        cache.clear()
        cache[key] = resolve_scene(scene.spec, scene.resolution, scenes)
    src = cache[key]
    tracers = cache.setdefault("tracers", {})
    if structure not in tracers:
        tracers.clear()
        tracers[structure] = Tracer(src.tree_for(structure))
    frame = FrameOptions(rays, scene.spp if rays in ("soft", "ao") else None, loop=variant.get("loop"),
                         lane_map=variant.get("lane_map"), image=scene.image)
    repack = Repacking(variant["repack"], variant["repack_policy"]) if "repack" in variant else None
    options = SimulationOptions(_widths(variant), preset=variant.get("preset", "gcn-w9100"), sampling=scene.sample,
                                repack=repack)
    t0 = time.perf_counter()
    rows = simulate_frame(src, structure, frame, options, tracer=tracers[structure])
    keep = ("width", "efficiency", "efficiency_unweighted", "efficiency_loop", "l1_hit_rate", "l2_hit_rate",
            "lines_per_request", "steps", "events", "lanes", "efficiency_ci", "efficiency_unweighted_ci",
            "regroups", "lanes_moved", "l1_bytes", "traced_rays", "frame_rays", "weights")
    out = [{k: r[k] for k in keep if k in r} for r in rows]
    for row, r in zip(out, rows):
        # Per ray traced, from the lanes each block ran with: every traversal runs "root" once.
        lanes = dict(zip(_block_names(frame.loop), r["block_lanes"]))
        rays = max(lanes["root"], 1)
        row["traversals"] = lanes["root"]
        row["nodes_per_ray"] = (lanes["interior"] + lanes["leaf"]) / rays
        row["voxels_per_ray"] = lanes["voxel"] / rays
        row["bytes_per_ray"] = r["l1_bytes"] / rays
    stats = tracers[structure].tree.stats
    return {"rows": out, "seconds": time.perf_counter() - t0, "settings": asdict(scene),
            "tree_bytes": int(stats["interior_buffer_bytes"] + stats["leaf_buffer_bytes"])}


def _block_names(loop):
    from traversal.cfg import DEFAULT_LOOP, kernel_cfg

    return kernel_cfg(loop or DEFAULT_LOOP).names


def run_cells(out, todo, path_of, key_of, run_of, report, quiet=False, label=_label):
    """Make every cell of ``todo`` not yet in ``out``, then ``report()``; the runner of ``voxtrace beyond`` and
    ``voxtrace model``.

    ``todo`` yields ``(section, scene, structure, rays, variant)``; ``path_of`` and ``key_of`` map one to its
    cell's path and key, ``run_of(scene, structure, rays, variant, cache)`` makes its cell (a dict, to which the
    key, the labels and the commit are added).  A cell whose file holds its key is not made again; each is
    written atomically; ``label(variant)`` names a variant in the progress lines.  Returns (cells run now,
    cells already done).
    """
    ran = skipped = 0
    with folder_lock(out, "report folder"):
        cache = {}
        for section, scene, structure, rays, variant in todo:
            path, key = path_of(out, section, scene, structure, rays, variant), key_of(section, scene, structure,
                                                                                     rays, variant)
            if path.exists() and json.loads(path.read_text()).get("key") == key:
                skipped += 1
                continue
            if not quiet:
                print(f"{section}: {scene.name} {structure} {rays} {label(variant)}", flush=True)
            cell = run_of(scene, structure, rays, variant, cache)
            cell.update(key=key, section=section, scene=scene.name, structure=structure, rays=rays, variant=variant,
                        commit=git_commit())
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                tmp.write_text(json.dumps(cell, indent=1))
            ran += 1
        report()
    if not quiet:
        print(f"{ran} cells run, {skipped} already done -> {display(Path(out) / 'REPORT.md')}")
    return ran, skipped


def run_beyond(out, scenes=None, sections=None, scene_names=None, quiet=False, scene_list=None, structures=None,
               rays_list=RAYS):
    """Run every cell not yet done, then write the report.

    Parameters
    ----------
    out : path-like
        Output folder (cells and report).
    scenes : path-like, optional
        Folder of the real scenes (``../shared/scenes``).
    sections, scene_names : sequence of str, optional
        Only these sections / scenes (by name); default all.
    scene_list, structures : sequence, optional
        The scenes (:class:`BeyondScene`) and structures of the cells; default each section's own
        (:data:`SECTION_SCENES`, else :data:`SCENES`; every structure for the structures section, the study's
        three for the others).
    rays_list : sequence of str
        The ray types of the cells.

    Returns
    -------
    (int, int)
        Cells run now, cells already done.
    """
    out = Path(out)
    _known("section", sections, SECTIONS)
    chosen = [s for s in SECTIONS if sections is None or s in sections]
    groups = {}
    for section in chosen:
        key = (tuple(scene_list or SECTION_SCENES.get(section, SCENES)),
               tuple(structures or _section_structures(section)))
        groups.setdefault(key, []).append(section)
    _known("scene", scene_names, dict.fromkeys(scene.name for scene_group, _ in groups for scene in scene_group))
    # Scene by scene and structure by structure, so that one scene and one tree are held at a time.
    todo = ((section, scene, structure, rays, variant)
            for (scene_group, structure_group), group in groups.items()
            for scene in scene_group if scene_names is None or scene.name in scene_names
            for structure in structure_group for rays in rays_list for section in group
            for variant in SECTIONS[section]())
    # The report describes every cell in the folder, of earlier runs too.
    every_scene = tuple(dict.fromkeys([scene for scene_group, _ in groups for scene in scene_group]
                                      + list(SCENES) + list(STRUCTURE_SCENES)))
    return run_cells(out, todo, _cell_path, _key, lambda *cell: _run_cell(*cell[:4], scenes, cell[4]),
                     lambda: write_beyond_report(out, every_scene), quiet)


def _known(field, names, valid):
    """Refuse a name of ``names`` (None: all) not among ``valid``, which a run would pass over: a mistyped one
    would run nothing and say nothing."""
    bad = [name for name in names or () if name not in valid]
    if bad:
        raise OptionError(f"{{{field}}} {{name!r}}: choose from {', '.join(valid)}", name=bad[0])


def _cells(out):
    cells = [json.loads(p.read_text()) for p in sorted(Path(out, "cells").rglob("*.json"))]
    return [c for c in cells if c["section"] in SECTIONS]


def _efficiency(cell, width):
    return next((r["efficiency"] for r in cell["rows"] if r["width"] == width), None)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(cells, section, path):
    """Mean efficiency against width per variant: a panel per ray type, means over scenes and structures."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(RAYS), figsize=(3.2 * len(RAYS), 2.8), sharey=True, squeeze=False)
    variants = sorted({json.dumps(c["variant"], sort_keys=True) for c in cells})
    for ax, rays in zip(axes[0], RAYS):
        for v in variants:
            mine = [c for c in cells if c["rays"] == rays and json.dumps(c["variant"], sort_keys=True) == v]
            pts = [(w, np.mean([_efficiency(c, w) for c in mine])) for w in WIDTHS if mine]
            if pts:
                ax.plot(*zip(*pts), marker="o", markersize=3, label=_label(json.loads(v)))
        ax.set_xscale("log", base=2)
        ax.set_xticks(WIDTHS, [str(w) for w in WIDTHS])
        ax.set_ylim(0, 1.05)
        ax.set_title(rays)
        ax.set_xlabel("SIMD width")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("SIMD efficiency")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _section_table(cells):
    """Rows of scene, structure, rays, variant and the efficiency at every width."""
    rows = []
    for c in sorted(cells, key=lambda c: (c["scene"], STRUCTURES.index(c["structure"]), RAYS.index(c["rays"]),
                                          json.dumps(c["variant"], sort_keys=True))):
        rows.append([c["scene"], c["structure"], c["rays"], _label(c["variant"])]
                    + [f"{_efficiency(c, w):.3f}" for w in WIDTHS])
    return rows


def _value(cell, width, key="efficiency"):
    return next((r[key] for r in cell["rows"] if r["width"] == width), None)


def _findings(section, cells):
    """What the section's figures show, in words computed from them."""
    by_variant = {}
    for c in cells:
        by_variant.setdefault(_label(c["variant"]), []).append(c)
    means = {v: {w: float(np.mean([_efficiency(c, w) for c in cs])) for w in WIDTHS} for v, cs in by_variant.items()}
    best64 = max(means, key=lambda v: means[v][64])
    worst64 = min(means, key=lambda v: means[v][64])
    text = [f"Averaged over scenes, structures and ray types, {best64} gives the highest efficiency at W = 64 "
            f"({means[best64][64]:.3f}) and {worst64} the lowest ({means[worst64][64]:.3f}); at W = 4 they give "
            f"{means[best64][4]:.3f} and {means[worst64][4]:.3f}."]
    structures = sorted({c["structure"] for c in cells}, key=STRUCTURES.index)
    if section == "loops":
        per = []
        for x in structures:
            m = {v: np.mean([_efficiency(c, 64) for c in cs if c["structure"] == x]) for v, cs in by_variant.items()
                 if any(c["structure"] == x for c in cs)}
            per.append(f"{x}: " + ", ".join(f"{v} {e:.3f}" for v, e in m.items()))
        text.append("By structure, at W = 64 (means over scenes and ray types): " + "; ".join(per) + ".")
    counts = {}
    for c in cells:
        counts.setdefault((c["scene"], c["structure"], c["rays"]), set()).add(_label(c["variant"]))
    every = set().union(*counts.values())
    missing = [f"{' '.join(k)} ({', '.join(sorted(every - v))})" for k, v in sorted(counts.items()) if every - v]
    if missing:
        text.append("Cells not made (the means leave them out): " + "; ".join(missing) + ".")
    if section == "repacking" and "none" in by_variant:
        best4 = max(means, key=lambda v: means[v][4])
        lowest = min(_efficiency(c, 4) for c in by_variant[best4])
        worst_cell = min(by_variant[best4], key=lambda c: _efficiency(c, 4))
        text.append(f"The reference study expected re-packing to bring 4- and 8-wide SIMD near full utilisation: "
                    f"with the best policy here ({best4}) the mean efficiency is {means[best4][4]:.3f} at W = 4 "
                    f"(without re-packing {means['none'][4]:.3f}) and {means[best4][8]:.3f} at W = 8 "
                    f"({means['none'][8]:.3f}); its lowest cell at W = 4 is {lowest:.3f} "
                    f"({worst_cell['scene']} {worst_cell['structure']} {worst_cell['rays']}). Re-packing at the "
                    "loop head only leaves the divergence inside an iteration (interior node or leaf, the voxel "
                    "loop, push and pop) as it was.")
        lines = {v: float(np.mean([_value(c, 32, "lines_per_request") for c in cs])) for v, cs in by_variant.items()}
        text.append("Sectors per memory request at W = 32 (what mixing rays costs in coalescing): "
                    + ", ".join(f"{v} {x:.2f}" for v, x in lines.items()) + ". Re-packed runs have no cache "
                    "model (their warps exchange lanes), so the table has no hit rates.")
    return " ".join(text)


def _half(row, key):
    """Half-width of a row's 95 % interval of ``key``, in the quantity's units (0 for a whole frame)."""
    low, high = row.get(f"{key}_ci") or (row[key], row[key])
    return (high - low) / 2


def _structure_rows(cells):
    """(cell, row) per cell and width of the structures section, by scene, rays, preset, width and structure."""
    order = {x: i for i, x in enumerate(_section_structures("structures"))}
    presets = list(PRESET_WIDTHS)
    pairs = [(c, r) for c in cells for r in c["rows"]]
    return sorted(pairs, key=lambda cr: (cr[0]["scene"], RAYS.index(cr[0]["rays"]),
                                        presets.index(cr[0]["variant"]["preset"]), cr[1]["width"],
                                        order[cr[0]["structure"]]))


def _machine(cell, row):
    return f"{cell['variant']['preset']} W = {row['width']}"


def _structures_table(cells):
    mib = 2**20
    rows = []
    for c, r in _structure_rows(cells):
        rows.append([c["scene"], c["rays"], c["variant"]["preset"], str(r["width"]), c["structure"],
                     f"{r['efficiency']:.3f} ± {_half(r, 'efficiency'):.3f}",
                     f"{r['efficiency_unweighted']:.3f}", f"{r['nodes_per_ray']:.1f}", f"{r['voxels_per_ray']:.1f}",
                     f"{100 * r['l1_hit_rate']:.1f}", f"{100 * r['l2_hit_rate']:.1f}", f"{r['bytes_per_ray']:.0f}",
                     f"{c['tree_bytes'] / mib:.1f}"])
    return table(["scene", "rays", "preset", "W", "structure", "efficiency", "unweighted", "nodes / ray",
                  "voxels / ray", "L1 %", "L2 %", "bytes / ray", "tree MiB"], rows)


def _structures_figure(cells, path):
    """Efficiency against bytes fetched per ray: a panel per ray type, a colour per structure, a marker per
    preset and width, one point per scene."""
    plt = _pyplot()
    structures = [x for x in _section_structures("structures") if any(c["structure"] == x for c in cells)]
    machines = list(dict.fromkeys(_machine(c, r) for c, r in _structure_rows(cells)))
    markers = dict(zip(machines, "os^vDP"))
    colours = dict(zip(structures, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    fig, axes = plt.subplots(1, len(RAYS), figsize=(3.4 * len(RAYS), 3.0), sharey=True, squeeze=False)
    for ax, rays in zip(axes[0], RAYS):
        for c, r in _structure_rows(cells):
            if c["rays"] == rays:
                ax.scatter(r["bytes_per_ray"], r["efficiency"], color=colours[c["structure"]],
                           marker=markers[_machine(c, r)], s=18)
        ax.set_xscale("log")
        ax.set_ylim(0, 1.05)
        ax.set_title(rays)
        ax.set_xlabel("bytes fetched per ray (L1)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("SIMD efficiency")
    handles = ([plt.Line2D([], [], color=colours[x], marker="o", linestyle="", label=x) for x in structures]
               + [plt.Line2D([], [], color="grey", marker=markers[m], linestyle="", label=m) for m in machines])
    axes[0][-1].legend(handles=handles, fontsize=6)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _structures_findings(cells):
    """What the structures section's figures show, and which structure they point to, in words made of them."""
    pairs = _structure_rows(cells)
    machines = list(dict.fromkeys(_machine(c, r) for c, r in pairs))
    structures = [x for x in _section_structures("structures") if any(c["structure"] == x for c in cells)]

    # Means over the (scene, ray type) pairs every structure has on a machine, so that all are ranked alike.
    have = {}
    for c, r in pairs:
        have.setdefault((_machine(c, r), c["structure"]), set()).add((c["scene"], c["rays"]))
    common = {m: set.intersection(*[have.get((m, x), set()) for x in structures]) for m in machines}

    def mean(key, structure, machine):
        """The mean of a row's ``key`` (a column, or a function of the row)."""
        get = key if callable(key) else lambda r: r[key]
        values = [get(r) for c, r in pairs if c["structure"] == structure and _machine(c, r) == machine
                  and (c["scene"], c["rays"]) in common[machine]]
        return float(np.mean(values)) if values else None

    text = []
    for m in machines:
        eff = {x: mean("efficiency", x, m) for x in structures if mean("efficiency", x, m) is not None}
        ranked = sorted(eff, key=eff.get, reverse=True)
        text.append(f"{m}: mean efficiency over scenes and ray types " +
                    ", ".join(f"{x} {eff[x]:.3f}" for x in ranked) + ".")
    main = next((m for m in machines if m == "gcn-w9100 W = 64"), machines[0])
    traffic = {x: mean("bytes_per_ray", x, main) for x in structures if mean("bytes_per_ray", x, main) is not None}
    text.append(f"Bytes fetched per ray ({main}, means): " + ", ".join(f"{x} {traffic[x]:.0f}"
                                                                     for x in sorted(traffic, key=traffic.get)) + ".")
    sizes = {}
    for c in cells:
        sizes.setdefault(c["scene"], {})[c["structure"]] = c["tree_bytes"]
    for scene, by in sorted(sizes.items()):
        beside = [f"{x} {by[x] / by[base]:.0%} of {base}" for x, base in (("bvh4", "bvh"), ("bvh8", "bvh"),
                                                                           ("svdag", "octree"))
                  if x in by and base in by]
        if beside:
            text.append(f"Tree bytes, {scene}: " + ", ".join(beside) + ".")
    same = [(a, b) for a in cells for b in cells if a["structure"] == "octree" and b["structure"] == "svdag"
            and (a["scene"], a["rays"], a["variant"]) == (b["scene"], b["rays"], b["variant"])]
    if same:
        gap = max(abs(ra["efficiency"] - rb["efficiency"]) for a, b in same for ra, rb in zip(a["rows"], b["rows"]))
        l1 = np.mean([rb["l1_hit_rate"] - ra["l1_hit_rate"] for a, b in same for ra, rb in zip(a["rows"], b["rows"])])
        text.append(f"The DAG against the octree: the largest efficiency difference over {len(same)} cell pairs is "
                    f"{gap:.3g} (the same kernel walks the same cells), the L1 hit rate {100 * l1:+.1f} points on "
                    "average" + (" (its nodes are shared, so more of them are in the cache)." if l1 > 0 else "."))
    rdna = next((m for m in machines if m.startswith("rx7900xtx W = 32")), main)
    eff = {x: mean("efficiency", x, rdna) for x in structures if mean("efficiency", x, rdna) is not None}
    traffic = {x: mean("bytes_per_ray", x, rdna) for x in eff}
    half = {x: mean(lambda r: _half(r, "efficiency"), x, rdna) for x in eff}
    fullest, lightest = max(eff, key=eff.get), min(traffic, key=traffic.get)
    # Within 0.02 of the best, or within the two intervals' half-widths where they are wider: not told apart.
    close = [x for x in eff if eff[x] >= eff[fullest] - max(0.02, half[x] + half[fullest])]
    pick = min(close, key=traffic.get)
    text.append(f"Which to pick, from these figures alone ({rdna}): {fullest} keeps warps fullest ({eff[fullest]:.3f}), "
                f"{lightest} fetches the fewest bytes per ray ({traffic[lightest]:.0f}). Of the structures within "
                f"0.02 of the best efficiency, or within their intervals of it ({', '.join(close)}), {pick} fetches "
                f"the fewest bytes ({traffic[pick]:.0f} per ray): a renderer on today's GPUs should pick {pick}"
                + ("." if pick == fullest else f", giving up {eff[fullest] - eff[pick]:.3f} of efficiency to "
                                                  f"{fullest} for {traffic[fullest] / traffic[pick]:.1f}x fewer "
                                                  "bytes than it fetches."))
    return " ".join(text)


def _structures_part(out, cells):
    """The structures section: what its cells are, what they show, a figure and the table."""
    made = {BeyondScene(**{**c["settings"], "image": tuple(c["settings"]["image"])}) for c in cells}
    scenes = "; ".join(f"{s.name} at {s.resolution}, {s.image[0]} x {s.image[1]}, {s.spp} samples of soft and AO "
                       "rays, " + (f"{s.sample:.0%} of the work-groups" if s.sample < 1 else "whole frames")
                       for s in sorted(made, key=lambda s: s.name))
    figure = out / "structures.png"
    _structures_figure(cells, figure)
    return [f"## {TITLES['structures']}",
            f"Scenes: {scenes}. Every structure of `voxtrace build`, every ray type, on the `gcn-w9100` preset at "
            "W = 32 and 64 (gfx701 weights) and RDNA 3's `rx7900xtx` at W = 32 (gfx1100) and `rx7900xtx-w64` at "
            "W = 64 (gfx1100-w64), each with its caches. Efficiency carries its 95 % interval from the sampling "
            "design (± half its width); nodes (interior and leaves) and voxels per ray and bytes per ray (sectors "
            "that reached L1) are over the rays traced; tree MiB is both buffers. Every ray type takes the nearest "
            "hit: the other structures stop at their first, the wide BVHs, whose quantised boxes may overlap, go on "
            "until nothing nearer is left (an any-hit shadow ray would stop at its first).",
            _structures_findings(cells), f"![structures]({figure.name})", _structures_table(cells)]


def write_beyond_report(out, scene_list=SCENES):
    """``REPORT.md`` and its figures from the cells in ``out`` (made over the scenes of ``scene_list``)."""
    out = Path(out)
    cells = _cells(out)
    present = [s for s in SECTIONS if any(c["section"] == s for c in cells)]
    commits = sorted({(c.get("commit") or "unknown")[:12] for c in cells})
    classic = {c["scene"] for c in cells if c["section"] != "structures"}
    parts = ["# Beyond the study: " + ", ".join(TITLES[s].split(" (")[0][0].lower() + TITLES[s].split(" (")[0][1:]
                                                for s in present),
             "Made by `voxtrace beyond -o reports/beyond --scenes ../shared/scenes`; its cells were made at commit "
             f"{', '.join(f'`{c}`' for c in commits)} and this report at `{(git_commit() or 'unknown')[:12]}`. "
             f"Every cell of the lane-map, loop and re-packing sections is one frame simulated at W = "
             f"{', '.join(map(str, WIDTHS))} "
             "with the `gcn-w9100` preset's caches and gfx701 weights: each loop variant's own table "
             "(`traversal/kernels/weights/gfx701*.toml`), the default lane map's for every lane map (for gfx701 only "
             "the entry block differs between maps).",
             "Scenes: " + "; ".join(f"{s.name} at {s.resolution}, {s.image[0]} x {s.image[1]}, {s.spp} samples "
                                    f"of soft and AO rays" + (f", sampled {s.sample:g}" if s.sample < 1 else "")
                                    for s in scene_list if s.name in classic and s not in STRUCTURE_SCENES) + "."]
    if not classic:
        parts.pop()
    for section in SECTIONS:
        mine = [c for c in cells if c["section"] == section]
        if not mine:
            continue
        if section == "structures":
            parts += _structures_part(out, mine)
            continue
        parts.append(f"## {TITLES[section]}")
        parts.append(_findings(section, mine))
        figure = out / f"{section}.png"
        _figure(mine, section, figure)
        parts.append(f"![{section}]({figure.name})")
        parts.append(table(["scene", "structure", "rays", "variant"] + [f"W = {w}" for w in WIDTHS],
                            _section_table(mine)))
    with atomic_path(out / "REPORT.md") as tmp:
        tmp.write_text("\n\n".join(parts) + "\n")
