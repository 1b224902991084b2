"""The study report: ``REPORT.md`` with its tables and figures, and the manifest that reproduces it.

Everything comes from the cell files and the datasets of ``voxtrace run``, so
a report can be made again (or of a study still in progress) without
tracing anything.
"""

import json
import platform
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from accel.util.atomic import atomic_path
from experiments.markdown import table
from traversal.cfg import kernel_cfg, loop_doc
from traversal.frame import light_label
from traversal.ray_types import DEFAULT_SPP

from traversal.lane_maps import get_lane_map

from .code_version import git_commit
from .cells import (Job, cell_lane_map, cell_loop, data_present, job_partition, read_cells, scene_name, settings_key,
                    study_jobs, study_keys, study_lane_maps, study_loops)

LIBRARIES = ("numpy", "numba", "pyopencl", "pyarrow", "trimesh", "scikit-image", "matplotlib", "distributed",
             "voxtrace")


def write_manifest(study, out, workers="in this process"):
    """``manifest.json``: the study file, device, library versions and git commit of this run.

    ``workers`` says where the jobs ran (``in this process``, or the cluster and its workers' threads).
    """
    from traversal.devices import choose_device

    _, info = choose_device(study.device or None)
    versions = {}
    for lib in LIBRARIES:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = None
    manifest = {
        "study": study.name, "study_file": study.source, "study_text": study.text,
        "settings": settings_key(study), "device": info.label, "device_version": info.version,
        "compute_units": info.compute_units, "workers": workers, "libraries": versions,
        "python": platform.python_version(), "machine": platform.platform(), "git_commit": git_commit(),
        "written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    with atomic_path(Path(out, "manifest.json")) as tmp:
        tmp.write_text(json.dumps(manifest, indent=2) + "\n")


def _grid_table(study, cells, value, fmt):
    """Rows scene x resolution, columns structure x ray type (the reference study's Table 1 form)."""
    index = {(c["scene_name"], c["job"]["resolution"], c["job"]["structure"], c["job"]["rays"]): c for c in cells}
    scenes = list(dict.fromkeys(c["scene_name"] for c in cells))
    header = ["scene", "res"] + [f"{s} {r}" for s in study.structures for r in study.rays]
    rows = []
    for scene in scenes:
        for res in study.resolutions:
            row = [scene, res]
            for s in study.structures:
                for r in study.rays:
                    c = index.get((scene, res, s, r))
                    row.append(fmt(value(c)) if c is not None else "–")
            if any(v != "–" for v in row[2:]):
                rows.append(row)
    return table(header, rows)


def _sampled(row):
    """Whether a summary row comes from a sampled frame (its ratios then have intervals)."""
    return row.get("units_sampled", 1) < row.get("units", 1) or row.get("samples_traced", 1) < row.get("spp", 1)


def _figure(row, key, digits):
    """A ratio of a summary row formatted, with "± h" (:func:`simt.sampling.half_width`) where it was sampled."""
    from simt.sampling import half_width

    value = row.get(key, float("nan"))
    if value is None:
        return "–"
    if not _sampled(row):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {half_width(value, row[key + '_ci']):.{digits}f}"


def _efficiencies(row):
    """The ISA-weighted, unweighted and loop-only efficiencies of a summary row, formatted ("–" where absent)."""
    keys = ("efficiency", "efficiency_unweighted", "efficiency_loop")
    return [_figure(row, k, 3) if row.get(k) is not None else "–" for k in keys]


def _mean_efficiency(rows):
    """Mean efficiency of summary rows and, where any was sampled, the half-width of its 95 % interval.

    The rows' frames are sampled independently, so the half-widths add in quadrature.
    """
    from simt.sampling import half_width

    mean = float(np.mean([r["efficiency"] for r in rows]))
    if not any(_sampled(r) for r in rows):
        return mean, None
    halves = [half_width(r["efficiency"], r["efficiency_ci"]) if _sampled(r) else 0.0 for r in rows]
    return mean, float(np.sqrt(np.sum(np.square(halves)))) / len(rows)


def _sampling(study, cells):
    """What the report says about sampling: nothing where every frame was simulated whole."""
    every = [c["summary"][0] for c in cells]
    rows = [r for r in every if _sampled(r)]
    if not rows:
        return []
    n = sorted({(r["units_sampled"], r["units"], r["samples_traced"], r["spp"]) for r in rows})
    counts = "; ".join(f"{a} of {b} units, {k} of {spp} samples per pixel" for a, b, k, spp in n)
    rays = sum(r["traced_rays"] for r in every) / max(1, sum(r["frame_rays"] for r in every))
    if rows[0]["sample_design"] == "windows":
        design = (f"dispatch windows ({rows[0]['unit_items']:,} work-items, one fill of the preset's GPU), each "
                  "after a warm-up window")
    else:
        design = (f"runs of work-groups ({rows[0]['unit_items']:,} work-items, one drawn in each stratum of "
                  "consecutive units) and, in frames of several samples per pixel, every m-th sample from a random "
                  "start per run (a two-stage design)")
    whole = [r for r in study.rays if r not in study.sample_rays]
    sampled = [r for r in study.rays if r in study.sample_rays]
    which = "each frame" if not whole else f"each frame of {', '.join(sampled)} rays ({', '.join(whole)}: whole frames)"
    return [f"Sampled: {which} asked for a fraction {study.sample:g} of its rays, drawn as {design}: {counts}; "
            f"{rays:.1%} of the rays traced in all. Every ratio is given as the estimate ± the half-width of its "
            "95 % interval over units (bootstrap-t; sampling error only, see `simt/sampling.py`). Step and request "
            "counts are those of the traced rays; `data/units` holds each sampled unit's counts. Cache hit rates of "
            "a sampled frame are those of the sampled units' own stream of requests, not estimates of the whole "
            "frame's: units drawn apart meet in the caches as neighbours they are not in the frame, so these are biased "
            "(the validation measures by how much)."]


def _commits(cells, manifest):
    """The commits that made the cells (short hashes; the manifest's where cells do not say)."""
    def short(commit):
        # The hash shortened, its "+dirty" (code changed since the commit) kept.
        sha, plus, rest = commit.partition("+")
        return sha[:10] + plus + rest

    made = sorted({(c.get("code") or {}).get("commit") or manifest.get("git_commit") or "unknown" for c in cells})
    return ", ".join(short(m) for m in made) or short(manifest.get("git_commit") or "unknown")


def _timed_samples(cells):
    """What the time table says of frames timed on a subset of each pixel's samples."""
    strides = sorted({c["timing"].get("sample_stride", 1) for c in cells} - {1})
    if not strides:
        return ""
    return (" Sampled frames of several samples a pixel are timed on as many samples as their sampled runs trace, "
            f"1 in {' or '.join(map(str, strides))} of each pixel's (samples 0, m, 2m, ...), and the time is scaled by "
            "that stride to the whole frame's (an upper bound: a pixel's own costs, its primary hit, do not scale).")


def _other_widths(study, cells):
    """The ISA-weighted efficiency tables of the widths other than the hardware's (Table 1 form)."""
    parts = []
    for w in study.simd:
        at = [c for c in cells if c["width"] == w]
        if w != study.hardware_width and at:
            parts += [f"### SIMD efficiency at W = {w} (ISA-weighted)",
                      _grid_table(study, at, lambda c: _figure(c["summary"][0], "efficiency", 3), str)]
    return parts


def _secondary_ratios(study, cells):
    """Each secondary ray type's efficiency over the primary rays' (ISA-weighted), per scene, resolution and
    structure: how far the study's light and sampling move a structure's coherency."""
    index = {(c["scene_name"], c["job"]["resolution"], c["job"]["structure"], c["job"]["rays"]):
             c["summary"][0]["efficiency"] for c in cells}
    others = [r for r in study.rays if r != "primary"]
    rows = [[s, res, x] + [f"{index[(s, res, x, r)] / index[(s, res, x, 'primary')]:.3f}"
                           if (s, res, x, r) in index else "–" for r in others]
            for s, res, x in dict.fromkeys(k[:3] for k in index) if (s, res, x, "primary") in index]
    if "primary" not in study.rays or not others or not rows:
        return []
    light = light_label(study.light)
    return [f"Efficiency of each secondary ray type over the primary rays' at W = {study.hardware_width} "
            f"(ISA-weighted; point light `{light}`, soft-shadow sampling `{study.soft_light}`):",
            table(["scene", "res", "structure"] + [f"{r} / primary" for r in others], rows)]


def _costs(study, out, cells, keys):
    """What each cell cost, in seconds, and the estimate of the cells still to run."""
    from experiments.estimate import duration, plan

    def cost(c):
        rows = c["summary"]
        return (sum(r["trace_seconds"] for r in rows), sum(r["simulate_seconds"] for r in rows),
                sum(c["timing"]["seconds"]))

    if not cells:
        return []
    totals = np.sum([cost(c) for c in cells], axis=0)
    left = [p.seconds for p in plan(study, out, keys=keys)]
    rest = "" if not left else (
        f" The {len(left)} jobs still to run: about {duration(sum(left))} by `voxtrace run {study.source} "
        "--dry-run` (from the cells done)." if all(v is not None for v in left) else "")
    return ["## Cost of each cell",
            f"Seconds of the traced pass + the replay and cache model (W = {', '.join(map(str, study.simd))} "
            "together), wall time, + the plain kernel's timed runs, device time, on the device above. Voxelising and "
            "building are not counted. In all: "
            f"{duration(totals.sum())} ({duration(totals[0])} tracing, {duration(totals[1])} replaying, "
            f"{duration(totals[2])} timing) for {len(cells)} jobs (a job: its cells of every width).{rest}",
            _grid_table(study, cells, cost, lambda v: f"{v[0]:.1f} + {v[1]:.1f} + {v[2]:.1f}")]


def _weight_tables(cells):
    """The weight tables the cells were simulated with, for the text ("unknown" for cells from before tables)."""
    names = sorted({c["summary"][0].get("weights", "unknown") for c in cells})
    return ", ".join(f"`{n}`" for n in names) if names else "–"


def _last_scene(study, cells):
    """The study's last scene (in the study's order) that has cells: the studies list their largest scene last."""
    present = {c["scene_name"] for c in cells}
    ordered = [n for n in map(scene_name, study.scenes) if n in present]
    return ordered[-1] if ordered else sorted(present)[-1]


def _model(study, cells):
    """Where each fact of the simulator's model came from, and the code that made the cells (of the study's first
    lane map and loop variant)."""
    from simt.presets import get_preset

    p = get_preset(study.presets[0])
    lanes = get_lane_map(study.lane_maps[0])
    loop = study.loops[0]
    sectors = (f"{p.l1.sector_bytes} B sectors of {p.l1.line_bytes} B lines" if p.l1.sector_bytes != p.l1.line_bytes
               else f"{p.l1.line_bytes} B lines")
    codes = sorted({(c.get("code") or {}).get("commit") or "unknown" for c in cells})
    return ["## Model", "\n".join([
        "- Control flow and reconvergence points: `traversal/kernels/cfg.toml`, the graph of the kernels as clang "
        "compiles them (edges and immediate post-dominators checked against the -O2 LLVM IR of every structure "
        f"and pass by `tests/test_compiled.py`); loop variant `{loop}`: {loop_doc(loop)}.",
        f"- Instruction weights: {_weight_tables(cells)}, counted per block and edge in the kernels compiled for "
        "the preset's target, each ray type in the kernel it runs, each instruction charged to the lanes that run "
        "it (`voxtrace weights`, `traversal/weights.py`).",
        f"- Warps and caches: preset `{p.name}`: {p.compute_units} compute units of up to {p.resident_warps} "
        f"resident warps; the warps of a work-group ({lanes.group_items} work-items, {lanes.group_w} x "
        f"{lanes.group_h} pixels: lane map `{lanes.name}`, `traversal/lane_maps.py`) share one unit and its L1; "
        f"{p.l1.size_bytes // 1024} "
        f"KiB L1 and {p.l2.size_bytes // 1024} KiB L2, LRU over {sectors} (`simt/presets.py` cites the sources).",
        f"- Code: commit {', '.join(codes)}."])]


def _block_steps(study, cells):
    """Warp steps per block of the largest resolution of the last scene: where the lanes of a warp wait together."""
    if not cells or "block_steps" not in cells[-1]["summary"][0]:
        return []
    res = max(c["job"]["resolution"] for c in cells)
    scene = _last_scene(study, [c for c in cells if c["job"]["resolution"] == res])
    index = {(c["job"]["structure"], c["job"]["rays"]): c["summary"][0] for c in cells
             if c["job"]["resolution"] == res and c["scene_name"] == scene}
    cols = [(s, r) for s in study.structures for r in study.rays if (s, r) in index]
    names = kernel_cfg(study.loops[0]).names
    rows = [[name] + [f"{index[k]['block_steps'][b]:,}" for k in cols] for b, name in enumerate(names)]
    rows.append(["warps"] + [f"{-(-index[k]['lanes'] // study.hardware_width):,}" for k in cols])
    return [f"## Warp steps per block at W = {study.hardware_width}",
            f"{scene} at {res}. A step is one block issued for the warp's active lanes; `done`, `hit`, `miss` "
            "and `store` run once per ray for the whole warp when its lanes reconverge where the traversal "
            "returns (block docs: `traversal/kernels/cfg.toml`).",
            table(["block"] + [f"{s} {r}" for s, r in cols], rows)]


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure_efficiency(study, cells, path):
    plt = _pyplot()

    fig, axes = plt.subplots(1, len(study.rays), figsize=(3.2 * len(study.rays), 3.0), sharey=True, squeeze=False)
    for ax, rays in zip(axes[0], study.rays):
        for structure in study.structures:
            widths = [1]
            effs = [1.0]
            errs = [0.0]
            for w in study.simd:
                rows = [c["summary"][0] for c in cells
                        if c["width"] == w and c["job"]["rays"] == rays and c["job"]["structure"] == structure]
                if rows:
                    mean, half = _mean_efficiency(rows)
                    widths.append(w)
                    effs.append(mean)
                    errs.append(half or 0.0)
            if len(widths) > 1:
                if any(errs):
                    ax.errorbar(widths, effs, yerr=errs, marker="o", capsize=2, label=structure)
                else:
                    ax.plot(widths, effs, marker="o", label=structure)
        ax.set_xscale("log", base=2)
        ax.set_title(rays)
        ax.set_xlabel("SIMD width")
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("SIMD efficiency")
    if axes[0][-1].get_legend_handles_labels()[0]:
        axes[0][-1].legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _heatmaps(study, out, cells, path):
    """Per-pixel traversal steps and the active lanes of the warp that traced each pixel."""
    plt = _pyplot()

    w_hw = study.hardware_width
    pick = [c for c in cells if c["width"] == w_hw and c["job"]["rays"] == study.rays[0] and data_present(out, c)]
    if not pick:
        return None
    res = max(c["job"]["resolution"] for c in pick)
    scene = _last_scene(study, [c for c in pick if c["job"]["resolution"] == res])
    chosen = {c["job"]["structure"]: c for c in pick if c["job"]["resolution"] == res and c["scene_name"] == scene}
    width, height = study.image
    fig, axes = plt.subplots(2, len(chosen), figsize=(3.6 * len(chosen), 4.6), squeeze=False)
    for k, (structure, c) in enumerate(chosen.items()):
        part = Path(out, "data")
        keys = job_partition(Job(**c["job"]), scene)
        lanes = pq.read_table(part.joinpath("lanes", *keys), columns=["lane", "x", "y", "interior", "leaves"])
        warps = pq.read_table(part.joinpath("warps", *keys, f"width={w_hw}"),
                              columns=["warp", "steps", "active_histogram"])
        x, y = lanes.column("x").to_numpy(), lanes.column("y").to_numpy()
        inside = x >= 0
        steps = np.full((height, width), np.nan)
        steps[y[inside], x[inside]] = (lanes.column("interior").to_numpy() + lanes.column("leaves").to_numpy())[inside]
        hist = warps.column("active_histogram").to_pylist()
        mean_active = {w: np.dot(np.arange(len(h)), h) / max(n, 1)
                       for w, n, h in zip(warps.column("warp").to_pylist(), warps.column("steps").to_pylist(), hist)}
        lane_ids = lanes.column("lane").to_numpy()
        active = np.full((height, width), np.nan)
        active[y[inside], x[inside]] = [mean_active[lane // w_hw] for lane in lane_ids[inside]]
        for row, (img, title, vmax) in enumerate(((steps, "nodes visited", None), (active, "active lanes", w_hw))):
            ax = axes[row][k]
            im = ax.imshow(img, cmap="magma", vmin=0, vmax=vmax)
            ax.set_title(f"{structure}: {title}", fontsize=9)
            ax.axis("off")
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    fig.suptitle(f"{scene} at {res}, {study.rays[0]} rays, W = {w_hw}", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return scene, res


def _renders(study, out, path):
    plt = _pyplot()
    from skimage.io import imread

    files = sorted(Path(out, "renders").glob("*.png"))
    if not files:
        return False
    best = {}
    for f in files:
        scene, res, rays = f.stem.rsplit("-", 2)
        if int(res) >= best.get((scene, rays), (0, None))[0]:
            best[(scene, rays)] = (int(res), f)
    scenes = list(dict.fromkeys(s for s, _ in best))
    fig, axes = plt.subplots(len(scenes), len(study.rays), figsize=(2.6 * len(study.rays), 1.6 * len(scenes)),
                             squeeze=False)
    for i, scene in enumerate(scenes):
        for j, rays in enumerate(study.rays):
            ax = axes[i][j]
            ax.axis("off")
            if (scene, rays) in best:
                ax.imshow(imread(best[(scene, rays)][1]), cmap="gray", vmin=0, vmax=255)
                ax.set_title(f"{scene} {rays}", fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return True


def _mean_value(cells, structure, rays, width, key="efficiency"):
    """Mean of a summary value over the cells of (structure, rays, width): over scenes and resolutions; None if
    there are none."""
    v = [c["summary"][0][key] for c in cells
         if c["width"] == width and c["job"]["structure"] == structure and c["job"]["rays"] == rays]
    return float(np.mean(v)) if v else None


def _figure_axis(study, cells, path, names, of):
    """Efficiency against width per value of an axis of the study (``names``; ``of(cell)`` is a cell's): a panel
    per structure and ray type, each point the mean over scenes and resolutions."""
    plt = _pyplot()

    rows, cols = len(study.structures), len(study.rays)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 2.5 * rows), sharex=True, sharey=True, squeeze=False)
    for i, structure in enumerate(study.structures):
        for j, rays in enumerate(study.rays):
            ax = axes[i][j]
            for name in names:
                mine = [c for c in cells if of(c) == name]
                pts = [(w, _mean_value(mine, structure, rays, w)) for w in study.simd]
                pts = [(1, 1.0)] + [(w, e) for w, e in pts if e is not None]
                if len(pts) > 1:
                    ax.plot(*zip(*pts), marker="o", markersize=3, label=name)
            ax.set_xscale("log", base=2)
            ax.set_ylim(0, 1.05)
            ax.grid(alpha=0.3)
            ax.set_title(f"{structure} {rays}", fontsize=9)
            if i == rows - 1:
                ax.set_xlabel("SIMD width")
            if j == 0:
                ax.set_ylabel("SIMD efficiency")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _lane_map_section(study, cells, out):
    """Efficiency by lane map and width, with its figure; nothing for a study of one lane map.

    ``cells``: of every lane map, of one loop variant.
    """
    if len(study.lane_maps) < 2:
        return []
    hw = study.hardware_width
    maps = [get_lane_map(n) for n in study.lane_maps]
    rows = []
    for s in study.structures:
        for r in study.rays:
            for m in maps:
                mine = [c for c in cells if cell_lane_map(c) == m.name]
                vals = [_mean_value(mine, s, r, w) for w in study.simd]
                l1 = _mean_value(mine, s, r, hw, "l1_hit_rate")
                if any(v is not None for v in vals):
                    rows.append([s, r, m.name] + [f"{v:.3f}" if v is not None else "–" for v in vals]
                                + [f"{l1:.2f}" if l1 is not None else "–"])
    _figure_axis(study, cells, out / "lane_maps.png", study.lane_maps, cell_lane_map)
    described = "; ".join(f"`{m.name}`: {m.doc}" for m in maps)
    return ["## Efficiency by lane map and SIMD width",
            "Which pixels share a warp (`traversal/lane_maps.py`): " + described + ". The rays and hits are the "
            "same under every map; only their grouping into warps and work-groups changes. ISA-weighted "
            f"efficiency, mean over scenes and resolutions; L1 hit rate at W = {hw}. The block weights are those "
            "of the default map's build: another map changes only the entry block's pixel arithmetic, run once "
            "per work-item.",
            table(["structure", "rays", "lane map"] + [f"W={w}" for w in study.simd] + [f"L1 W={hw}"], rows),
            "![efficiency against SIMD width per lane map](lane_maps.png)"]


def _loop_section(study, cells, out):
    """Efficiency by loop variant and width, per cell, with its figure; nothing for a study of one loop variant.

    ``cells``: of every loop variant, of one lane map.
    """
    if len(study.loops) < 2:
        return []
    hw = study.hardware_width
    index = {(c["scene_name"], c["job"]["resolution"], c["job"]["structure"], c["job"]["rays"], cell_loop(c),
              c["width"]): c["summary"][0] for c in cells}
    rows = []
    for scene in dict.fromkeys(c["scene_name"] for c in cells):
        for res in study.resolutions:
            for s in study.structures:
                for r in study.rays:
                    for loop in study.loops:
                        got = [index.get((scene, res, s, r, loop, w)) for w in study.simd]
                        if any(g is not None for g in got):
                            at_hw = index.get((scene, res, s, r, loop, hw))
                            rows.append([scene, res, s, r, loop]
                                        + [_figure(g, "efficiency", 3) if g is not None else "–" for g in got]
                                        + [_figure(at_hw, "l1_hit_rate", 2) if at_hw is not None else "–"])
    _figure_axis(study, cells, out / "loops.png", study.loops, cell_loop)
    described = " ".join(f"`{v}`: {loop_doc(v)}." for v in study.loops)
    return ["## Traversal-loop variants",
            "How a work-item gets its rays and how its traversal loop is shaped (Aila & Laine 2009; the graphs in "
            "`traversal/kernels/cfg.toml`). " + described + " Every variant traces the same rays and finds the "
            "same hits; only the blocks issued and where the lanes of a warp wait change. ISA-weighted "
            "efficiency, each variant weighed by the table of its own compiled kernels (`traversal/kernels/weights/"
            f"TARGET.LOOP.toml`, `TARGET.toml` for the default); L1 hit rate at W = {hw}; lane map "
            f"`{study.lane_maps[0]}`. The figure: the mean over scenes and resolutions.",
            table(["scene", "res", "structure", "rays", "loop"] + [f"W={w}" for w in study.simd] + [f"L1 W={hw}"],
                   rows),
            "![efficiency against SIMD width per loop variant](loops.png)"]


STUDY_DEPTH_RATIOS = {"KD / BVH": (1.38, 1.92), "BVH / octree": (2.2, 2.7)}
"""The reference study's ranges of mean leaf depth ratios: its KD trees 38–92 % deeper than its BVHs, its BVHs
120–170 % deeper than its octrees."""


def _depth_ratios(trees):
    """The mean leaf depth ratios of each scene and resolution beside the study's ranges, and the KD tree's
    levels of empty-space cuts; nothing where a study lacks the structures."""
    pairs = {"KD / BVH": ("kd", "bvh"), "BVH / octree": ("bvh", "octree")}
    rows = []
    for s, r in dict.fromkeys((s, r) for s, r, _ in trees):
        depth = {x: t["leaf_depth_mean"] for (s2, r2, x), t in trees.items() if (s2, r2) == (s, r)}
        ratios = [f"{depth[a] / depth[b]:.2f}" if a in depth and b in depth else "–" for a, b in pairs.values()]
        kd = trees.get((s, r, "kd"), {})
        rows.append([s, r, *ratios, kd.get("empty_cut_levels", "–"), kd.get("empty_cuts", "–")])
    if all(row[2:4] == ["–", "–"] for row in rows):
        return []
    ranges = ", ".join(f"{k} {lo:.2f}–{hi:.2f}" for k, (lo, hi) in STUDY_DEPTH_RATIOS.items())
    return ["Mean leaf depth ratios, beside the reference study's ranges over its scenes and resolutions "
            f"({ranges}); and the KD tree's cuts of empty space only (interior nodes with an empty leaf as a "
            "child) and the levels from the root that are all such cuts (the study: its first six levels are the "
            "scene's global bounds).",
            table(["scene", "res", *pairs, "KD empty-cut levels", "KD empty cuts"], rows)]


def write_study_report(study, out, keys=None):
    """Write ``REPORT.md`` and its figures from what the run has produced so far.

    The tables that do not compare lane maps (loop variants) are of the study's first lane map (loop variant).
    """
    out = Path(out)
    keys = study_keys(study) if keys is None else keys
    every = read_cells(study, out, keys)
    first_map = [c for c in every if cell_lane_map(c) == study.lane_maps[0]]
    first_loop = [c for c in every if cell_loop(c) == study.loops[0]]
    cells = [c for c in first_map if cell_loop(c) == study.loops[0]]
    hw = study.hardware_width
    at_hw = [c for c in cells if c["width"] == hw]
    manifest = json.loads(Path(out, "manifest.json").read_text())
    n_jobs = len(study_jobs(study))
    done = len({tuple(c["job"].values()) for c in every if c["width"] == hw})
    lanes = "" if len(study.lane_maps) < 2 else (
        f" Lane maps {', '.join(study.lane_maps)}; tables without a lane-map column are of `{study.lane_maps[0]}`.")
    lanes += "" if len(study.loops) < 2 else (
        f" Loop variants {', '.join(study.loops)}; tables without a loop column are of `{study.loops[0]}`.")
    preset = study.presets[0]
    paper = DEFAULT_SPP["ao"]
    fewer = "" if study.samples == paper else f" (the reference study: {paper})"
    parts = [
        f"# Study `{study.name}`",
        study.description,
        *_sampling(study, cells),
        f"Device: {manifest['device']} ({manifest['compute_units']} compute units). Image {study.image[0]} x "
        f"{study.image[1]}, {study.samples} rays per pixel for soft shadows and AO{fewer}, short stack of {study.stack}. "
        f"Simulated with the `{preset}` cache preset.{lanes} {done} of {n_jobs} cells done, by commit "
        f"{_commits(every, manifest)}. Reproduce with `voxtrace run {study.source}`; `manifest.json` has the "
        "versions.",
        *_model(study, at_hw),
        f"## Coherency: SIMD efficiency at W = {hw}",
        "Each cell: ISA-weighted / unweighted / traversal loop only. ISA-weighted: every block, and the code "
        "between two blocks with the lanes that go from one to the other, weighs as many "
        f"instructions as the ray type's compiled kernel issues for it (weight table {_weight_tables(at_hw)}, "
        "`traversal/kernels/weights/`; for GCN the vector-ALU instructions, so this is the reference study's "
        "Table 1 form: its hardware counters measured VALU utilisation on a 64-wide GPU). Unweighted: every "
        "block weighs 1. Loop: ISA-weighted over the blocks of the traversal loop only.",
        _grid_table(study, at_hw, lambda c: _efficiencies(c["summary"][0]), lambda v: " / ".join(v)),
        *_other_widths(study, cells),
        *_secondary_ratios(study, at_hw),
        *_block_steps(study, at_hw),
        *_costs(study, out, at_hw, keys),
        "## Execution time (ms, measured on the device)",
        "Device time of the measured pass (for secondary rays, pass 2 only), median of "
        f"{study.repeats} runs after a warm-up launch of one work-group.{_timed_samples(at_hw)}",
        _grid_table(study, at_hw, lambda c: c["timing"].get("frame_seconds", c["timing"]["median_seconds"]) * 1e3,
                    lambda v: f"{v:.1f}"),
        f"## Cache hit rates at W = {hw} (L1 / L2, achieved occupancy)",
        # Cells simulated before occupancy was modelled have none.
        _grid_table(study, at_hw, lambda c: c["summary"][0],
                    lambda r: f"{_figure(r, 'l1_hit_rate', 2)} / {_figure(r, 'l2_hit_rate', 2)} "
                              f"({r.get('occupancy', float('nan')):.2f})"),
        "## Tree statistics",
    ]
    trees = {}
    for c in at_hw:
        trees[(c["scene_name"], c["job"]["resolution"], c["job"]["structure"])] = c["tree"]
    rows = [[s, r, x, t.get("builder", "–"), t["voxels"], t["interior_nodes"], t["leaves"], t.get("empty_leaves", "–"),
             t["node_bytes"], f"{(t['interior_buffer_bytes'] + t['leaf_buffer_bytes']) / 2**20:.2f}",
             f"{t['leaf_depth_mean']:.2f}", f"{t['leaf_depth_variance']:.2f}", t["max_depth"]]
            for (s, r, x), t in trees.items()]
    parts.append("Leaf depth: mean and variance over all leaves (the KD tree's empty leaves included; root at depth "
                 "0). Builders: `accel/builders/` (the KD tree's: `--kd-builder`, the study's `kd_builder`).")
    parts.append(table(["scene", "res", "structure", "builder", "voxels", "interior", "leaves", "empty", "node B",
                         "MiB", "leaf depth", "variance", "max depth"], rows))
    parts += _depth_ratios(trees)
    parts.append("## Efficiency against SIMD width")
    parts.append("Mean over scenes and resolutions; W = 1 is 1 by definition."
                 + (" Intervals of sampled frames combined as independent." if _sampling(study, cells) else ""))
    _figure_efficiency(study, cells, out / "efficiency_vs_width.png")
    parts.append("![efficiency against SIMD width](efficiency_vs_width.png)")
    header = ["structure", "rays"] + [f"W={w}" for w in study.simd]
    rows = []
    for s in study.structures:
        for r in study.rays:
            vals = []
            for w in study.simd:
                v = [c["summary"][0] for c in cells
                     if c["width"] == w and c["job"]["structure"] == s and c["job"]["rays"] == r]
                if not v:
                    vals.append("–")
                    continue
                mean, half = _mean_efficiency(v)
                vals.append(f"{mean:.3f}" if half is None else f"{mean:.3f} ± {half:.3f}")
            rows.append([s, r] + vals)
    parts.append(table(header, rows))
    parts += _lane_map_section(study, first_loop, out)
    parts += _loop_section(study, first_map, out)
    shown = _heatmaps(study, out, cells, out / "heatmaps.png")
    if shown:
        parts.append("## Per-pixel heatmaps")
        parts.append(f"{shown[0]} at {shown[1]}, {study.rays[0]} rays: interior nodes and leaves visited per pixel, "
                     f"and the mean active lanes of the {hw}-wide warp that traced each pixel.")
        parts.append("![heatmaps](heatmaps.png)")
    if _renders(study, out, out / "renders.png"):
        parts.append("## Renders")
        parts.append("![renders](renders.png)")
    parts.append("## Data")
    steps = "`warp_steps`, " if study.step_datasets else ""
    axis = (", lane map" if study_lane_maps(study) != (None,) else "") + (
        ", loop variant" if study_loops(study) != (None,) else "")
    parts.append(f"`data/` holds the simulator's datasets ({steps}`warps`, `lanes`, `blocks`, `summary`, "
                 "`cfg`; schemas in `simt/datasets.py`), `cells/` one JSON per (scene, resolution, structure, "
                 f"rays{axis}, width), `cache/` the voxel and tree files a re-run loads instead of making them again.")
    kept = sum(not data_present(out, c) for c in at_hw)
    if kept:
        parts.append(f"{kept} of the {len(at_hw)} jobs here have their cells without their datasets (cells are "
                     "committed, `data/` is not): their figures are the cells', and a resume keeps them.")
    with atomic_path(out / "REPORT.md") as tmp:
        tmp.write_text("\n\n".join(parts) + "\n")
