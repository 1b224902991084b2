"""Sampled simulation by dispatch windows (simt.sampling): the windows it traces, its counts, and the coverage of
its intervals (tests/test_work_group_sampling.py: the work-groups design)."""

import gc
import weakref

import numpy as np
import pyarrow.parquet as pq
import pytest

from accel.builders.trees import build_tree
from accel.util.errors import InputError
from experiments.scene_input import resolve_scene
from simt.addresses import memory_layout
from simt.cache import CacheModel, Replayed
from simt.presets import PRESETS, CacheLevel, GpuPreset
from simt.sampling import (check_sample, check_sample_widths, choose_windows, n_windows, ratio_interval,
                           window_items)
from simt.warps import WarpSteps, simulate_warps
from traversal.camera import make_view
from traversal.cfg import target_cfg
from traversal.lane_maps import get_lane_map
from traversal.tracer import TracedPass, Tracer
from frames import simulate
from traversal.frame import FrameOptions

GROUP = get_lane_map().group_items

# Two units of four resident 64-wide warps: a window of 8 work-groups (512 work-items), so that a small
# image has many windows; small caches, so that hit rates are far from 0 and 1.
TINY = GpuPreset("tiny", width=64, compute_units=2, resident_warps=4, l1=CacheLevel(1024, 64, 2),
                 l2=CacheLevel(8192, 64, 4), target="gfx701")


@pytest.fixture(scope="module")
def room():
    return resolve_scene("builtin:room", 64)


def test_a_window_fills_every_unit_of_its_preset_once():
    for p in [TINY, *PRESETS.values()]:
        items = window_items(p, GROUP)
        assert items % GROUP == 0
        assert items // p.width == p.compute_units * p.resident_warps


def test_windows_are_drawn_by_the_seed_without_replacement():
    # ceil(F N) of N, at least MIN_WINDOWS (5), at most N.
    for total, fraction, n in [(150, 0.1, 15), (200, 0.101, 21), (9, 0.1, 5), (30, 0.5, 15), (7, 0.99, 7),
                               (3, 0.3, 3)]:
        got = choose_windows(total, fraction, seed=4)
        assert len(got) == len(np.unique(got)) == n and np.all(np.diff(got) > 0)
        assert 0 <= got.min() and got.max() < total
        np.testing.assert_array_equal(got, choose_windows(total, fraction, seed=4))
    draws = {tuple(choose_windows(150, 0.1, seed)) for seed in range(20)}
    assert len(draws) == 20
    # Every window is as likely as any other.
    hits = np.bincount(np.concatenate([choose_windows(40, 0.25, s) for s in range(2000)]), minlength=40)
    expected = 2000 * 10 / 40
    assert np.all(np.abs(hits - expected) < 5 * np.sqrt(expected))


@pytest.mark.parametrize("value", [0, 0.0, -0.1, 1.5, float("nan"), True, "0.1"])
def test_a_fraction_outside_zero_to_one_is_refused_naming_it(value):
    with pytest.raises(InputError, match="^sample "):
        check_sample(value)


def test_a_sampled_width_must_divide_the_window():
    check_sample_widths([8, 64, 128, 1024], PRESETS["gcn-w9100"], GROUP)
    with pytest.raises(InputError, match="SIMD width 96 does not divide the 112640"):
        check_sample_widths([64, 96], PRESETS["gcn-w9100"], GROUP)


def test_an_interval_has_zero_width_when_every_window_is_in_it_or_windows_agree():
    rng = np.random.default_rng(0)
    x = rng.uniform(1, 5, 12)
    y = 0.3 * x + rng.normal(0, 0.1, 12)
    r = y.sum() / x.sum()
    assert ratio_interval(r, y, x, total=12, seed=0) == [r, r]
    for n in (5, 12):
        lo, hi = ratio_interval(y[:n].sum() / x[:n].sum(), y[:n], x[:n], total=40, seed=0)
        assert lo < y[:n].sum() / x[:n].sum() < hi
    assert ratio_interval(0.3, 0.3 * x, x, total=40, seed=0) == pytest.approx([0.3, 0.3], abs=1e-15)
    # Windows of one ratio, their weighted sums apart by rounding only (0.1 * x is not 0.3 * x / 3 to the bit):
    # no spread, and no resample's rounding taken for spread.
    weights = np.array([0.1, 0.7, 1.3])
    yw, xw = x[:, None] * weights * 0.3, x[:, None] * weights
    est = yw.sum() / xw.sum()
    assert ratio_interval(est, yw.sum(axis=1), xw.sum(axis=1), total=40, seed=0) == [est, est]
    # A ratio whose denominator only one sampled window has is not bounded by the others.
    alone = np.array([0.0, 0.0, 2.0, 0.0, 0.0])
    assert np.isnan(ratio_interval(0.5, alone / 4, alone, total=40, seed=0)).all()


def test_the_cache_model_replays_warps_with_gaps_like_the_same_warps_without():
    # Sampled windows reach the cache model with the skipped windows' warp ids missing: the dispatch must
    # depend on the ids only through their work-groups and order.
    width, per_window = 16, 24
    rng = np.random.default_rng(3)
    n_warps = 5 * per_window
    lengths = rng.integers(1, 12, n_warps)
    warp = np.repeat(np.arange(n_warps), lengths)
    per_step = [np.unique(rng.integers(0, 500, rng.integers(0, 4))) for _ in warp]
    line_start = np.r_[0, np.cumsum([len(v) for v in per_step])].astype(np.int64)
    steps = WarpSteps(warp, np.zeros(len(warp), np.int16), np.ones(len(warp), np.int32),
                      np.zeros((len(warp), 1), np.uint64), line_start, np.concatenate(per_step).astype(np.int64))
    windows = np.array([1, 2, 6, 9, 10])
    gapped = WarpSteps(windows[warp // per_window] * per_window + warp % per_window, *(
        getattr(steps, k) for k in ("block", "active", "mask", "line_start", "lines")))
    preset = GpuPreset("t", 16, 3, 5, CacheLevel(512, 64, 2), CacheLevel(4096, 64, 4), "gfx701")
    results = []
    for s in (steps, gapped):
        model = CacheModel(preset, width, GROUP)
        parts = [model.replay(s.take(warp // per_window == k), final=k == 4) for k in range(5)]
        done = Replayed.concatenate(parts)
        order = np.argsort(done.steps.warp, kind="stable")
        results.append((done, order, model.resident_sum))
    (a, oa, ra), (b, ob, rb) = results
    for k in ("rank", "cu", "step_l1", "step_l2"):
        np.testing.assert_array_equal(getattr(a, k)[oa], getattr(b, k)[ob])
    assert ra == rb


def _frame(room, structure, rays, image, spp=None, seed=0):
    tracer = Tracer(build_tree(room.grid, structure))
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, *image)
    return tracer, tracer.traced_pass(view, FrameOptions(rays, spp=spp, seed=seed))


def _steps(tracer, traces, width, first):
    """Warp steps of traced work-items from ``first`` on, all in one batch."""
    cfg = target_cfg(TINY.target)
    return simulate_warps(traces, width, cfg, memory_layout(tracer.tree, cfg, TINY.l1.sector_bytes),
                          warp0=first // width)


def test_a_sampled_run_equals_the_frame_restricted_to_its_windows(room, tmp_path, monkeypatch):
    structure, rays, spp, image, widths, seed = "bvh", "ao", 2, (160, 96), [8, 64, 128], 5
    launched = []
    run_groups = TracedPass.run_groups

    def recording(self, groups, pool_chunks=None, max_chunks=None, samples=(0, 1)):
        traces = run_groups(self, groups, pool_chunks, max_chunks, samples)
        group = self.lane_map.group_items
        launched.extend((int(g) * group, group) for g in groups[:len(traces) // group])
        return traces

    monkeypatch.setattr(TracedPass, "run_groups", recording)
    tracer, traced = _frame(room, structure, rays, image, spp, seed)
    rows = simulate(room, structure, rays, widths, preset=TINY, out=tmp_path, spp=spp, image=image,
                          tracer=tracer, seed=seed, sample=0.2, sample_design="windows", batch_items=192,
                          step_datasets=True)
    items = window_items(TINY, GROUP)
    total = n_windows(traced.n_items, items)
    chosen = choose_windows(total, 0.2, seed)
    assert total == 30 and len(chosen) == 6 and np.any(np.diff(chosen) == 1) and np.any(np.diff(chosen) > 2)
    # Only the chosen windows and the window before each were traced.
    warm = sorted({k - 1 for k in chosen if k > 0} - set(chosen))
    run_windows = sorted(set(chosen) | set(warm))

    def lanes_of(windows):
        return np.concatenate([np.arange(k * items, min((k + 1) * items, traced.n_items)) for k in windows])

    np.testing.assert_array_equal(np.sort(np.concatenate([np.arange(f, f + c) for f, c in launched])),
                                  lanes_of(run_windows))
    window_lanes = lanes_of(chosen)
    traces = traced.run(0, traced.n_items).compact()[0]
    lengths = traces.lengths
    cfg = target_cfg(TINY.target)
    weights = cfg.step_weights(structure, rays)
    for row in rows:
        w = row["width"]
        assert row["sampled_units"] == chosen.tolist()
        assert (row["units"], row["units_sampled"], row["lanes"]) == (total, 6, len(window_lanes))
        assert row["traced_lanes"] == len(lanes_of(run_windows)) and row["events"] == lengths[window_lanes].sum()
        # The reference: the chosen windows and their warm-up windows, each in one piece, one after another
        # through one cache model; the warm-up windows' steps left out.
        model = CacheModel(TINY, w, GROUP)
        done = [model.replay(_steps(tracer, traces.lanes(k * items, (k + 1) * items), w, k * items),
                             final=i == len(run_windows) - 1) for i, k in enumerate(run_windows)]
        done = Replayed.concatenate(done)
        done = done.take(np.isin(done.steps.warp * w // items, chosen))
        s = done.steps
        n_lines = np.diff(s.line_start)
        l1, l2 = int(done.step_l1.sum()), int(done.step_l2.sum())
        sector = TINY.l1.sector_bytes
        assert row["steps"] == len(s)
        assert row["memory_requests"] == np.count_nonzero(n_lines) and row["lines"] == n_lines.sum()
        assert (row["l2_bytes"], row["dram_bytes"]) == ((n_lines.sum() - l1) * sector,
                                                         (n_lines.sum() - l1 - l2) * sector)
        assert row["block_steps"] == np.bincount(s.block, minlength=len(cfg.names)).tolist()
        assert row["block_lanes"] == np.bincount(s.block, weights=s.active, minlength=len(cfg.names)).tolist()
        weighted, issued = weights.per_step(s.block, s.active, s.successors, w)
        assert row["efficiency"] == pytest.approx(weighted.sum() / issued.sum(), rel=1e-12)
        assert row["l1_hit_rate"] == l1 / n_lines.sum()
        # The windows dataset splits the same counts by window.
        table = pq.read_table(next(tmp_path.glob(f"units/**/width={w}")))
        assert table.column("unit").to_pylist() == chosen.tolist()
        for name, total_ in [("lines", n_lines.sum()), ("l1_hits", l1), ("l2_hits", l2), ("active", s.active.sum())]:
            assert table.column(name).to_numpy().sum() == total_
        assert table.column("weighted_active").to_numpy().sum() == pytest.approx(weighted.sum(), rel=1e-12)
        lo, hi = row["efficiency_ci"]
        assert lo < row["efficiency"] < hi
        warps = pq.read_table(next(tmp_path.glob(f"warps/**/width={w}"))).column("warp").to_numpy()
        assert set(np.unique(warps * w // items)) == set(chosen.tolist())
        assert pq.read_table(tmp_path / "warp_steps", filters=[("width", "=", w)]).num_rows == row["steps"]
    lanes = pq.read_table(tmp_path / "lanes").column("lane").to_numpy()
    np.testing.assert_array_equal(np.sort(lanes), window_lanes)



@pytest.mark.parametrize("lane_map", ["morton8", "wg16"])
def test_a_sampled_persistent_frame_counts_the_steps_of_its_windows_in_the_full_frame(room, tmp_path, lane_map):
    """Persistent threads deal rays within a work-group, so a window's warps replay alike sampled or not."""
    structure, rays, spp, image, widths, seed, loop = "bvh", "ao", 2, (64, 48), [16, 64, 128], 3, "persistent"
    tracer = Tracer(build_tree(room.grid, structure))
    kw = dict(preset=TINY, spp=spp, image=image, tracer=tracer, seed=seed, loop=loop, lane_map=lane_map,
              batch_items=512, sample_design="windows")
    full = simulate(room, structure, rays, widths, out=tmp_path, step_datasets=True, **kw)
    sampled = simulate(room, structure, rays, widths, sample=0.5, **kw)
    steps = pq.read_table(tmp_path / "warp_steps", columns=["width", "warp", "block", "active"])
    steps = {k: steps.column(k).to_numpy() for k in ("width", "warp", "block", "active")}
    n_blocks = len(full[0]["block_steps"])
    fetch, sample = (target_cfg(TINY.target, loop).block(b) for b in ("fetch", "sample"))
    for row, whole in zip(sampled, full):
        w = row["width"]
        items = row["unit_items"]
        assert row["units_sampled"] < row["units"] == whole["units"]
        mine = (steps["width"] == w) & np.isin(steps["warp"] * w // items, row["sampled_units"])
        assert row["block_steps"] == np.bincount(steps["block"][mine], minlength=n_blocks).tolist()
        assert row["block_lanes"] == np.bincount(steps["block"][mine], weights=steps["active"][mine],
                                                 minlength=n_blocks).tolist()
        # Within the windows: every lane fetched once more than the rays it was dealt.
        assert row["block_lanes"][sample] > 0
        assert row["block_lanes"][fetch] == row["block_lanes"][sample] + row["lanes"]


@pytest.mark.parametrize("sample, preset", [(1.0, TINY), (0.5, TINY), (1.0, PRESETS["gcn-w9100"])])
def test_a_frame_without_per_step_datasets_gives_the_figures_and_warps_of_one_with_them(room, tmp_path, sample,
                                                                                       preset):
    # Without per-step datasets the cache models keep only hits per warp and the steps not issued yet, and
    # the rest is counted as warps are replayed: every figure must come out as with each step's results.
    structure, rays, spp, image, widths = "kd", "soft", 2, (96, 64), [8, 32, 64]
    tracer = Tracer(build_tree(room.grid, structure))
    kw = dict(preset=preset, spp=spp, image=image, tracer=tracer, seed=2, sample=sample, sample_design="windows",
              batch_items=320)
    full = simulate(room, structure, rays, widths, out=tmp_path / "full", step_datasets=True, **kw)
    lean = simulate(room, structure, rays, widths, out=tmp_path / "lean", **kw)
    assert 0 < full[0]["l1_hit_rate"] < 1 and (sample == 1 or full[0]["units_sampled"] < full[0]["units"])
    timing = {"seconds", "trace_seconds", "simulate_seconds"}
    for a, b in zip(full, lean):
        # (nan equal to nan: the efficiency of a block never issued)
        np.testing.assert_equal({k: v for k, v in b.items() if k not in timing},
                                {k: v for k, v in a.items() if k not in timing})
    assert not (tmp_path / "lean" / "warp_steps").exists()
    for name in ("warps", "blocks") + (("units",) if sample < 1 else ()):
        for w in widths:
            got, want = (pq.read_table(next((tmp_path / run / name).glob(f"**/width={w}"))) for run in ("lean", "full"))
            np.testing.assert_equal(got.to_pydict(), want.to_pydict(), err_msg=f"{name} at {w}")


COVERAGE_SEEDS = 200


def test_the_frame_efficiency_lies_in_95_percent_of_the_intervals_at_one_tenth(room):
    # 320 x 240 is 150 windows of the tiny preset: 15 sampled at F = 0.1.  The windows' counts come from
    # the whole frame, once; the estimator is then applied to the windows of many seeds.  The KD tree's
    # primary rays have the most skewed windows of the built-in cases (simt.sampling).
    structure, rays, image, widths, fraction = "kd", "primary", (320, 240), [8, 32, 64], 0.1
    tracer, traced = _frame(room, structure, rays, image)
    traces = traced.run(0, traced.n_items).compact()[0]
    items = window_items(TINY, GROUP)
    total = n_windows(traced.n_items, items)
    assert total == 150
    full = {r["width"]: r for r in simulate(room, structure, rays, widths, preset=TINY, image=image,
                                                   tracer=tracer)}
    weights = target_cfg(TINY.target).step_weights(structure, rays)
    sampled = {s: {r["width"]: r for r in simulate(room, structure, rays, widths, preset=TINY, image=image,
                                                         tracer=tracer, seed=s, sample=fraction,
                                                         sample_design="windows")}
               for s in (1, 2)}
    for w in widths:
        s = _steps(tracer, traces, w, 0)
        window = s.warp * w // items
        weighted, issued = weights.per_step(s.block, s.active, s.successors, w)
        counts = {"efficiency": (np.bincount(window, weights=weighted, minlength=total),
                                 np.bincount(window, weights=issued, minlength=total)),
                  "efficiency_unweighted": (np.bincount(window, weights=s.active, minlength=total),
                                            np.bincount(window, minlength=total) * float(w))}
        for metric, (y, x) in counts.items():
            truth = full[w][metric]
            assert y.sum() / x.sum() == pytest.approx(truth, rel=1e-12)
            # Real sampled runs agree with the estimator applied to their windows.
            for seed, rows in sampled.items():
                j = choose_windows(total, fraction, seed)
                assert rows[w]["sampled_units"] == j.tolist()
                r = y[j].sum() / x[j].sum()
                assert rows[w][metric] == pytest.approx(r, rel=1e-12)
                assert rows[w][f"{metric}_ci"] == pytest.approx(ratio_interval(r, y[j], x[j], total, seed),
                                                                         rel=1e-12)
            covered = 0
            for seed in range(COVERAGE_SEEDS):
                j = choose_windows(total, fraction, seed)
                r = y[j].sum() / x[j].sum()
                lo, hi = ratio_interval(r, y[j], x[j], total, seed)
                covered += lo <= truth <= hi
            # Binomial: 95 % of 200 is 190 +- 3.1.  The bounds leave room for the estimator's shortfall on skewed
            # windows (simt.sampling); intervals too wide to say anything would cover every time.
            assert 0.88 * COVERAGE_SEEDS <= covered <= 0.99 * COVERAGE_SEEDS, (w, metric, covered)


def test_simulate_prints_the_intervals_of_a_sampled_frame(tmp_path, capsys, monkeypatch):
    from experiments.cli import main

    monkeypatch.setitem(PRESETS, "tiny", TINY)
    out = tmp_path / "sim"
    assert main(["simulate", "builtin:room", "--res", "32", "--structure", "bvh", "--rays", "primary", "--width",
                 "160", "--height", "96", "--simd", "32", "--preset", "tiny", "--sample", "0.2",
                 "--sample-design", "windows", "--quiet",
                 "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    row = pq.read_table(out / "summary").to_pylist()[0]
    assert (row["units_sampled"], row["units"], row["sample"]) == (6, 30, 0.2)
    assert "sampled 6 of 30 dispatch windows" in printed
    lo, hi = row["efficiency_ci"]
    assert f"{row['efficiency']:.3f}±{max(hi - row['efficiency'], row['efficiency'] - lo):.3f}" in printed


def test_a_tracer_dropped_after_a_simulated_frame_is_freed_at_once(room):
    # A reference cycle would keep a study's previous tree (gigabytes at 8192) until Python's cycle collector ran,
    # which counts objects, not bytes: a study switching structures was killed for memory that way.
    gc.disable()
    try:
        tracer = Tracer(build_tree(room.grid, "kd"))
        simulate(room, "kd", "ao", (32,), spp=2, image=(16, 16), tracer=tracer)
        gone = weakref.ref(tracer.tree)
        del tracer
        assert gone() is None
    finally:
        gc.enable()
