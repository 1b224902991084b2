"""Sampling by work-groups and sample indices (simt.sampling, the "work-groups" design): what it launches, that
each sample it traces is the full frame's, that taking every sample is the full frame, and the coverage of its
two-stage intervals, counted over seeds."""

import numpy as np
import pytest

from accel.builders.trees import build_tree
from accel.util.errors import OptionError
from experiments.scene_input import resolve_scene
from simt.addresses import memory_layout
from simt import run as run_module
from simt.options import SimulationOptions
from simt.presets import get_preset
from simt.sampling import Sampling, UnitCounts, ratio_interval, sample_stride
from simt.warps import simulate_warps
from traversal.camera import make_view
from traversal.cfg import target_cfg
from traversal.frame import FrameOptions
from traversal.lane_maps import get_lane_map
from traversal.tracer import TracedPass, Tracer
from frames import simulate

PRESET = get_preset("gcn-w9100")


@pytest.fixture(scope="module")
def room():
    return resolve_scene("builtin:room", 64)


def _view(room, image):
    return make_view(room.scene, room.grid.grid_to_world, room.grid.dims, *image)


def _whole(traced, samples=(0, 1)):
    traces = traced.run(0, traced.n_items, samples=samples).compact()[0]
    return traces, traced.results()


@pytest.mark.parametrize("loop", ["if-if", "persistent"])
def test_a_subset_build_taking_every_sample_traces_the_full_frame_event_for_event(room, loop):
    tracer = Tracer(build_tree(room.grid, "kd"))
    view, frame = _view(room, (40, 24)), FrameOptions("ao", 4, loop=loop, seed=3)
    (plain, (v, t)), (subset, (sv, st)) = (_whole(tracer.traced_pass(view, frame, sample_subset=k)) for k in (0, 1))
    np.testing.assert_array_equal(subset.pool, plain.pool)
    np.testing.assert_array_equal(subset.lengths, plain.lengths)
    np.testing.assert_array_equal(sv, v)
    np.testing.assert_array_equal(st, t)


def test_each_drawn_sample_is_traced_as_in_the_full_frame_and_the_others_not_at_all(room):
    tracer = Tracer(build_tree(room.grid, "bvh"))
    view, frame = _view(room, (40, 24)), FrameOptions("soft", 6, seed=8)
    _, (v, t) = _whole(tracer.traced_pass(view, frame))
    subset, (sv, st) = _whole(tracer.traced_pass(view, frame, sample_subset=True), samples=(1, 3))
    drawn = np.zeros(6, bool)
    drawn[[1, 4]] = True
    drawn = np.tile(drawn, len(v) // 6)
    np.testing.assert_array_equal(sv[drawn], v[drawn])
    np.testing.assert_array_equal(st[drawn], t[drawn])
    assert v[drawn, 3].any() and not sv[~drawn, 3].any()
    full, _ = _whole(tracer.traced_pass(view, frame))
    assert subset.lengths.sum() < full.lengths.sum()


@pytest.mark.parametrize("loop", ["if-if", "persistent"])
def test_a_plain_pass_over_a_subset_of_samples_traces_those_as_the_whole_frame_does(room, loop):
    from traversal.outputs import image

    tracer = Tracer(build_tree(room.grid, "octree"))
    view, frame = _view(room, (40, 24)), FrameOptions("ao", 6, loop=loop, seed=2)
    whole = tracer.trace(view, frame, repeats=1)
    part = tracer.trace(view, frame, repeats=1, samples=(0, 3))
    drawn = np.tile(np.arange(6) % 3 == 0, 40 * 24)
    np.testing.assert_array_equal(part.voxel[drawn], whole.voxel[drawn])
    np.testing.assert_array_equal(part.t[drawn], whole.t[drawn])
    assert not part.voxel[~drawn, 3].any() and part.n_rays * 3 == whole.n_rays and part.samples == (0, 3)
    # The picture is of the samples traced: the whole frame's where its pixels' drawn samples agree with the rest.
    free = (whole.voxel[:, 0] < 0).reshape(-1, 6)
    same = free[:, ::3].mean(axis=1) == free.mean(axis=1)
    # (pixels that see some sky and some wall among them: an average over all slots would darken them)
    assert same.sum() > 100 and (same & (free.mean(axis=1) > 0) & (free.mean(axis=1) < 1)).sum() > 10
    np.testing.assert_array_equal(image(part).ravel()[same], image(whole).ravel()[same])
    with pytest.raises(ValueError, match="divides its 6"):
        tracer.trace(view, frame, samples=(0, 4))


def test_a_sampled_run_launches_both_passes_only_over_the_units_it_draws(room, monkeypatch):
    launches, traced, first_passes = [], [], []
    run_groups = TracedPass.run_groups

    def recording(self, groups, pool_chunks=None, max_chunks=None, samples=(0, 1)):
        traces = run_groups(self, groups, pool_chunks, max_chunks, samples)
        n = len(traces) // self.lane_map.group_items
        launches.append(len(groups))
        firsts = np.broadcast_to(samples[0], len(groups))
        traced.extend((int(g), int(s), samples[1]) for g, s in zip(groups[:n], firsts[:n]))
        return traces

    monkeypatch.setattr(TracedPass, "run_groups", recording)
    from traversal import tracer as tracer_module

    first_pass = tracer_module._Frame.first_pass

    def recording_first(self, first, count):
        first_passes.append((first, count))
        return first_pass(self, first, count)

    monkeypatch.setattr(tracer_module._Frame, "first_pass", recording_first)
    image, widths = (96, 64), (16, 32, 64)
    (row, *_) = simulate(room, "octree", "ao", widths, spp=4, image=image, seed=7, sample=0.1)
    plan = Sampling(0.1).plan(row["frame_lanes"], 4, widths, PRESET, 64, 7)
    assert row["sampled_units"] == plan.chosen.tolist() and row["units_sampled"] < row["units"]
    # Every drawn work-group traced once, in order, with its unit's samples; the units in fewer launches.
    group = get_lane_map().group_items
    want = [(g, start, stride) for first, end, _, (start, stride) in plan.ranges for g in range(first // group,
                                                                                                 end // group)]
    assert traced == want and len(launches) < len(plan.ranges)
    # Pass 1 over the drawn work-items and no others.
    assert {i for first, count in first_passes for i in range(first, first + count)} == {
        i for first, end, _, _ in plan.ranges for i in range(first, end)}
    assert row["samples_traced"] == 4 // plan.stride and row["traced_lanes"] == len(want) * group
    assert row["traced_rays"] / row["frame_rays"] == pytest.approx(len(plan.chosen) / row["units"] / plan.stride,
                                                                   rel=0.05)


def test_the_split_of_a_fraction_takes_divisors_of_the_samples():
    assert [sample_stride(36, f) for f in (1.0, 0.5, 0.05, 0.02)] == [1, 2, 4, 6]
    assert sample_stride(1, 0.05) == 1 and sample_stride(36, 0.05, samples_per_pixel=12) == 3
    # Never more samples dropped than the fraction asks: with F = 0.3 a stride of 4 would trace a quarter.
    assert sample_stride(8, 0.3) == 2


@pytest.mark.parametrize("bad, field", [(dict(design="pixels"), "sample_design"),
                                        (dict(samples_per_pixel=0), "samples_per_pixel"),
                                        (dict(design="windows", samples_per_pixel=2), "samples_per_pixel")])
def test_a_bad_sampling_is_refused_naming_its_field(bad, field):
    with pytest.raises(OptionError) as caught:
        Sampling(0.5, **bad)
    assert caught.value.fields[0] == field


@pytest.mark.parametrize("k, frame, message", [
    (3, FrameOptions("ao", 4), "samples_per_pixel 3: does not divide the frame's 4 samples per pixel"),
    (3, FrameOptions("primary"), "samples_per_pixel 3: the frame traces one ray per pixel"),
    (1, FrameOptions("ao", 4), "samples_per_pixel 1 of 4 samples per pixel trace fewer rays than sample 0.5"),
    (2, FrameOptions("ao", 4, loop="persistent"), "samples_per_pixel: persistent threads run their loop once a lane")])
def test_samples_per_pixel_must_fit_the_frame(k, frame, message):
    with pytest.raises(OptionError, match=message):
        SimulationOptions((64,), sampling=Sampling(0.5, samples_per_pixel=k)).check_frame(frame)


def test_re_packing_refuses_a_sample_naming_what_made_it_one():
    from simt.options import Repacking

    with pytest.raises(OptionError, match="^repack runs no cache model .*: sample can not go with it"):
        SimulationOptions((32,), sampling=0.5, repack=Repacking(4))
    with pytest.raises(OptionError, match="^repack runs no cache model .*: samples_per_pixel can not go with it"):
        SimulationOptions((32,), sampling=Sampling(1.0, samples_per_pixel=2), repack=Repacking(4))


def test_a_gathered_batch_ends_with_a_unit_when_a_warp_is_wider_than_the_work_group(room):
    # W = 128 makes units of two work-groups; a batch of an odd number of work-groups must not cut a warp.
    rows = simulate(room, "kd", "ao", [32, 128], spp=4, image=(160, 96), sample=0.3, batch_items=192)
    whole = simulate(room, "kd", "ao", [32, 128], spp=4, image=(160, 96), sample=0.3)
    for a, b in zip(rows, whole):
        assert a["unit_items"] == 128 and a["units_sampled"] < a["units"]
        assert (a["efficiency"], a["steps"], a["l1_hit_rate"]) == pytest.approx(
            (b["efficiency"], b["steps"], b["l1_hit_rate"]), rel=1e-12)


def test_units_drawn_apart_are_replayed_in_batches_that_grow_not_one_or_two_units_at_a_time(room, monkeypatch):
    # The cache model carries its resident warps from one replay to the next: a replay per unit or two cost a
    # sampled frame four times its replay (a range is one unit, so a batch must grow past the ranges).
    replayed = []
    real = run_module._account
    monkeypatch.setattr(run_module, "_account", lambda run, st, segments, *rest: replayed.extend(
        len(seg.words.lengths) for seg in segments) or real(run, st, segments, *rest))
    (row,) = simulate(room, "bvh", "ao", [64], spp=4, image=(320, 192), sample=0.5, samples_per_pixel=4,
                      batch_items=4096)
    units = row["units_sampled"]
    assert units >= 200 and sum(replayed) == units * row["unit_items"]
    # Batches double from the first (at most 2 units) up to batch_items.
    assert len(replayed) <= 12 + units * row["unit_items"] // 4096


def test_persistent_threads_are_sampled_by_work_groups_with_every_sample(room):
    (row,) = simulate(room, "bvh", "ao", [64], spp=4, image=(64, 48), sample=0.25, loop="persistent", seed=1)
    assert row["samples_traced"] == 4 and row["units_sampled"] < row["units"]


def test_units_are_whole_work_groups_that_every_width_divides(room):
    plan = Sampling(0.5).plan(64 * 100, 4, (16, 48), PRESET, 64, 0)
    assert plan.unit_items == 192
    # Persistent threads deal a work-group's rays to its own lanes: a unit of whole work-groups keeps them.
    (row,) = simulate(room, "bvh", "ao", [128], spp=4, image=(64, 48), sample=0.25, loop="persistent-while-while",
                      seed=1)
    assert row["unit_items"] == 128 and row["units_sampled"] < row["units"]


COVERAGE_SEEDS = 200


def test_the_frames_efficiency_lies_in_at_least_90_percent_of_the_two_stage_intervals(room):
    # Per unit and per first sample, the counts of the whole frame's units traced from that sample in steps of
    # the stride: then any draw of the design (units, and a first sample for each) is a choice among them, and
    # the estimator is applied to the draws of many seeds.  Real sampled runs agree with it for two seeds.
    structure, rays, spp, image, widths, fraction = "kd", "ao", 4, (160, 96), (32, 64), 0.1
    tracer = Tracer(build_tree(room.grid, structure))
    view, frame = _view(room, image), FrameOptions(rays, spp)
    cfg = target_cfg(PRESET.target)
    weights = cfg.step_weights(structure, rays)
    in_loop = np.zeros(len(cfg.names), bool)
    in_loop[list(cfg.loop_blocks())] = True
    full = {r["width"]: r for r in simulate(room, structure, rays, widths, spp=spp, image=image, tracer=tracer)}
    design = Sampling(fraction)
    n_items = frame.lanes.work_items(*image)
    plan0 = design.plan(n_items, spp, widths, PRESET, 64, 0)
    stride, items = plan0.stride, plan0.unit_items
    assert stride == 4 and plan0.total_units == 240 and len(plan0.chosen) == 96
    expand = plan0.expansion(cfg)
    traced = tracer.traced_pass(view, frame, sample_subset=True)
    by_start = [traced.run(0, n_items, samples=(s, stride)).compact()[0] for s in range(stride)]
    sampled = {s: {r["width"]: r for r in simulate(room, structure, rays, widths, spp=spp, image=image,
                                                   tracer=tracer, sample_seed=s, sample=fraction)} for s in (1, 2)}
    for w in widths:
        sums = []
        for traces in by_start:
            steps = simulate_warps(traces, w, cfg, memory_layout(tracer.tree, cfg, PRESET.l1.sector_bytes))
            counts = UnitCounts(np.arange(plan0.total_units), items, w, weights, in_loop, expand)
            counts.count_steps(steps)
            sums.append(counts.sums)
        for metric, (ky, kx) in (("efficiency", ("weighted_active", "weighted_issued")),
                                 ("efficiency_unweighted", ("active", "lane_slots"))):
            y, x = (np.stack([s[k] for s in sums], axis=1) for k in (ky, kx))
            truth = full[w][metric]

            def estimate(seed):
                plan = design.plan(n_items, spp, widths, PRESET, 64, seed)
                start = np.concatenate([[s] * ((end - first) // items) for first, end, _, (s, _) in plan.ranges])
                yj, xj = y[plan.chosen, start], x[plan.chosen, start]
                r = yj.sum() / xj.sum()
                return r, ratio_interval(r, yj, xj, None, seed)

            for seed, rows in sampled.items():
                r, ci = estimate(seed)
                assert rows[w][metric] == pytest.approx(r, rel=1e-12)
                assert rows[w][f"{metric}_ci"] == pytest.approx(ci, rel=1e-12)
            covered, widths_ = 0, []
            for seed in range(COVERAGE_SEEDS):
                r, (lo, hi) = estimate(seed)
                covered += lo <= truth <= hi
                widths_.append(hi - lo)
            assert covered >= 0.90 * COVERAGE_SEEDS, (w, metric, covered)
            # Not so wide as to say nothing: the median half-width is under two points.
            assert np.median(widths_) / 2 < 0.02, (w, metric, np.median(widths_))


def test_bench_sampling_prints_each_design_against_the_whole_frame(capsys):
    from experiments.cli import main

    assert main(["bench", "sampling", "--res", "32", "--width", "64", "--height", "32", "--spp", "4", "--sample",
                 "0.25", "--seeds", "2", "--structure", "bvh", "--rays", "ao", "--simd", "32"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("bvh ao")]
    assert [line.split()[2] for line in lines] == ["work-groups", "samples", "windows"]
    assert all(line.endswith((" ok", " MISSED")) for line in lines)
    # The windows of gcn-w9100 are larger than this frame: its one window is the whole frame, without error.
    assert lines[2].split()[3:8] == ["100.0%", "0.00", "0.00", "0.00", "0.00"]
    # --design picks which are compared; a design a frame cannot take (samples of primary rays) is left out.
    assert main(["bench", "sampling", "--res", "32", "--width", "64", "--height", "32", "--spp", "4", "--sample",
                 "0.25", "--seeds", "2", "--structure", "bvh", "--rays", "primary", "--rays", "ao", "--simd", "32",
                 "--design", "samples", "--design", "work-groups"]) == 0
    picked = [line.split()[:3] for line in capsys.readouterr().out.splitlines() if line.startswith("bvh ")]
    assert picked == [["bvh", "primary", "work-groups"], ["bvh", "ao", "work-groups"], ["bvh", "ao", "samples"]]
