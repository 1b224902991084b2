"""Ray re-packing: the replay at P = 1, a plain-Python model of the policy, conservation, and a frame's gain."""

import math
from collections import Counter

import numpy as np
import pytest

from experiments.cli import main
from experiments.scene_input import resolve_scene
from simt.addresses import MemoryLayout
from simt.repack import POLICIES, simulate_repacked

from simt.warps import TraceError, simulate_warps
from stack_rules import diverge
from test_simt import CFG, NO_MEMORY, as_steps, as_traces, random_walks
from frames import simulate

BYTES = np.array([36 if n == "interior" else CFG.memory_bytes.get(n, 0) for n in CFG.names])


def needed(lanes, first, width, home):
    """The fewest warps that hold ``lanes`` of a pool starting at lane ``first``."""
    if home:
        return max(Counter((lane - first) % width for lane in lanes).values())
    return math.ceil(len(lanes) / width)


def reference_repack(blocks, lengths, width, pool_warps, policy):
    """The policy of simt.repack's docstring written out with Python lists and sets.

    Returns the steps (warp id, block, slots) in issue order, [warps made, regroups, lanes moved], and each
    lane's executed blocks.
    """
    ipdom, vexit, loop = CFG.ipdom(), CFG.exit, CFG.block("loop")
    always, home = policy == "wavefront", policy == "dwf"
    steps, stats = [], [0, 0, 0]
    ran = {lane: [] for lane in range(len(lengths))}
    per_pool = width * pool_warps
    for first in range(0, len(lengths), per_pool):
        last = min(first + per_pool, len(lengths))
        pos = dict.fromkeys(range(first, last), 0)

        def at(lane):
            return int(blocks[lane, pos[lane]]) if pos[lane] < lengths[lane] else vexit

        warps = []

        def new_warp(slots, stack):
            warps.append({"id": stats[0], "slots": slots, "stack": stack, "parked": False, "fresh": False})
            stats[0] += 1
            return warps[-1]

        for w0 in range(first, last, width):
            slots = {j: w0 + j for j in range(width) if w0 + j < last}
            active = {j for j, lane in slots.items() if lengths[lane] > 0}
            new_warp(slots, [[at(slots[min(active)]) if active else vexit, vexit, active]])
        while warps:
            running = [w for w in warps if not w["parked"]]
            if running:
                w = running[0]
                stack, slots = w["stack"], w["slots"]
                while stack:
                    pc, rpc, mask = stack[-1]
                    if pc in (rpc, vexit):
                        stack.pop()
                        continue
                    if pc == loop and not w["fresh"] and (always or len(mask) < width):
                        w["parked"] = True
                        break
                    w["fresh"] = False
                    steps.append((w["id"], pc, frozenset(mask)))
                    for j in mask:
                        assert at(slots[j]) == pc
                        ran[slots[j]].append(pc)
                        pos[slots[j]] += 1
                    diverge(stack, pc, mask, lambda j: at(slots[j]), ipdom)
                if not stack:
                    warps.remove(w)
                continue
            # Barrier: everyone is parked at the loop head.  Where each lane resumes: (block, warp, slot).
            where = {}
            for w in warps:
                seen = set()
                for pc, _, mask in reversed(w["stack"]):
                    where.update({w["slots"][j]: (pc, w, j) for j in mask - seen})
                    seen |= mask
            loop_lanes = [w["slots"][j] for w in warps for j in w["stack"][-1][2]]
            if needed(loop_lanes, first, width, home) < len(warps):
                stats[1] += 1
                for p in [loop] + sorted({pc for pc, _, _ in where.values()} - {loop, vexit}):
                    lanes = sorted(lane for lane, (pc, _, _) in where.items() if pc == p)
                    at_p = Counter(id(where[lane][1]) for lane in lanes)
                    everyone = [w for w in warps if at_p[id(w)] == len(set().union(*(e[2] for e in w["stack"])))]
                    receivers = sorted(everyone, key=lambda w: (-at_p[id(w)], w["id"]))[:needed(lanes, first,
                                                                                              width, home)]
                    for w in [w for w in warps if at_p[id(w)] and not any(w is r for r in receivers)]:
                        gone = {where[lane][2] for lane in lanes if where[lane][1] is w}
                        for entry in w["stack"]:
                            entry[2] -= gone
                        w["stack"] = [e for e in w["stack"] if e[2]]
                        if not w["stack"]:
                            warps.remove(w)
                    for lane in lanes:
                        if any(where[lane][1] is r for r in receivers):
                            continue
                        stats[2] += 1
                        for t in receivers + [None]:
                            if t is None:
                                t = new_warp({}, [[p, vexit, set()]])
                                receivers.append(t)
                            used = set().union(*(e[2] for e in t["stack"]))
                            free = [j for j in range(width) if j not in used]
                            home_slot = (lane - first) % width
                            j = (home_slot if home_slot in free else None) if home else (free[0] if free else None)
                            if j is not None:
                                break
                        t["slots"][j] = lane
                        for entry in t["stack"]:
                            entry[2].add(j)
            for w in warps:
                w["parked"], w["fresh"] = False, True
    return steps, stats, ran


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("width", [1, 3, 8, 32, 70])
def test_a_pool_of_one_warp_is_the_plain_replay(width, policy):
    blocks, lengths = random_walks(61, seed=200 + width)
    offsets = np.random.default_rng(width).integers(0, 1 << 16, blocks.shape).astype(np.uint32)
    traces = as_traces(blocks, lengths, offsets)
    plain = simulate_warps(traces, width, CFG, MemoryLayout([0, 1 << 20], [36, 2], BYTES, 32), warp0=5)
    steps, stats = simulate_repacked(traces, width, CFG, MemoryLayout([0, 1 << 20], [36, 2], BYTES, 32), 1, policy,
                                     warp0=5)
    for k in ("warp", "block", "active", "mask", "line_start", "lines"):
        np.testing.assert_array_equal(getattr(steps, k), getattr(plain, k), err_msg=k)
    assert (stats.warps, stats.regroups, stats.lanes_moved) == (-(-len(lengths) // width), 0, 0)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("width, pool_warps, n_lanes", [(1, 4, 23), (3, 2, 40), (4, 4, 61), (8, 3, 100),
                                                         (13, 5, 130), (64, 2, 150), (70, 3, 180)])
def test_re_packing_matches_a_plain_python_model_step_by_step(width, pool_warps, n_lanes, policy):
    blocks, lengths = random_walks(n_lanes, seed=width * 7 + pool_warps, max_len=150)
    steps, stats = simulate_repacked(as_traces(blocks, lengths), width, CFG,
                                     MemoryLayout([0, 0], [1, 1], NO_MEMORY, 64), pool_warps, policy)
    ref_steps, ref_stats, ran = reference_repack(blocks, lengths, width, pool_warps, policy)
    assert as_steps(steps, width) == ref_steps
    assert [stats.warps, stats.regroups, stats.lanes_moved] == ref_stats
    if pool_warps > 1 and width > 1:
        assert stats.regroups > 0 and stats.lanes_moved > 0
    # Every lane ran its whole trace, in order, once.
    for lane in range(n_lanes):
        assert ran[lane] == blocks[lane, :lengths[lane]].tolist()


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("width, pool_warps", [(2, 7), (5, 3), (16, 4), (32, 8), (100, 2)])
def test_re_packing_issues_every_event_once(width, pool_warps, policy):
    blocks, lengths = random_walks(300, seed=300 + width + pool_warps)
    steps, stats = simulate_repacked(as_traces(blocks, lengths), width, CFG,
                                     MemoryLayout([0, 0], [1, 1], NO_MEMORY, 64), pool_warps, policy)
    assert steps.active.sum() == lengths.sum()
    assert sum(bin(int(x)).count("1") for x in steps.mask.ravel()) == lengths.sum()
    assert np.all((steps.active >= 1) & (steps.active <= width))
    # Per block too (the replay checks each lane's next event is its warp's block: order within a lane).
    per_block = np.bincount(steps.block, weights=steps.active, minlength=len(CFG.names))
    expected = np.bincount(np.concatenate([blocks[i, :n] for i, n in enumerate(lengths)]), minlength=len(CFG.names))
    np.testing.assert_array_equal(per_block, expected)
    assert stats.warps >= -(-len(lengths) // width)


def test_re_packing_finds_a_transition_outside_the_graph():
    blocks, lengths = random_walks(40, seed=2)
    blocks[9, 1] = CFG.block("voxel")
    with pytest.raises(TraceError, match="lane 9: entry -> voxel"):
        simulate_repacked(as_traces(blocks, lengths), 4, CFG, MemoryLayout([0, 0], [1, 1], NO_MEMORY, 64), 3)


def test_re_packing_raises_the_efficiency_of_an_ao_frame():
    room = resolve_scene("builtin:room", 64)
    kw = dict(spp=4, image=(32, 32), batch_items=256)
    plain = simulate(room, "octree", "ao", [32], **kw)[0]
    for policy in POLICIES:
        row = simulate(room, "octree", "ao", [32], repack=4, repack_policy=policy, **kw)[0]
        assert row["steps"] < plain["steps"], policy
        assert row["efficiency_loop"] > plain["efficiency_loop"] + 0.02, policy
        # The frame's, weighed with the code outside the loop too, rises with the two policies that fill warps
        # whole; DWF's gain in the loop did not outweigh the rest on this frame (0.286 against 0.289).
        assert row["efficiency"] > plain["efficiency"] or policy == "dwf", policy
        assert row["events"] == plain["events"] and row["regroups"] > 0 and row["lanes_moved"] > 0
        assert row["repack_pool"] == 4 and row["repack_policy"] == policy
        assert np.isnan(row["l1_hit_rate"]) and row["lines"] > 0
    # A pool of one warp: the plain frame, but for what the cache model gives.
    one = simulate(room, "octree", "ao", [32], repack=1, **kw)[0]
    cache = {"l1_hit_rate", "l2_hit_rate", "l2_bytes", "dram_bytes", "resident_warps_mean", "occupancy"}
    assert all(np.isnan(one[k]) for k in cache)
    assert all(np.isnan(one[k + "_ci"]).all() for k in ("l1_hit_rate", "l2_hit_rate"))
    same = [k for k in plain if k.removesuffix("_ci") not in cache and "seconds" not in k]
    np.testing.assert_equal({k: one[k] for k in same}, {k: plain[k] for k in same})


def test_re_packing_a_while_while_frame_in_pools_of_one_is_its_replay():
    room = resolve_scene("builtin:room", 32)
    kw = dict(spp=2, image=(16, 16), batch_items=256, loop="while-while")
    plain = simulate(room, "octree", "ao", [32], **kw)[0]
    one = simulate(room, "octree", "ao", [32], repack=1, **kw)[0]
    cache = {"l1_hit_rate", "l2_hit_rate", "l2_bytes", "dram_bytes", "resident_warps_mean", "occupancy"}
    same = [k for k in plain if k.removesuffix("_ci") not in cache and "seconds" not in k]
    np.testing.assert_equal({k: one[k] for k in same}, {k: plain[k] for k in same})
    four = simulate(room, "octree", "ao", [32], repack=4, **kw)[0]
    assert four["events"] == plain["events"] and four["block_lanes"] == plain["block_lanes"]
    assert four["steps"] < plain["steps"] and four["regroups"] > 0


def test_simulate_repack_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "builtin:room", "--res", "32", "--structure", "bvh", "--rays", "primary",
                 "--width", "16", "--height", "16", "--simd", "8", "--repack", "4", "--quiet", "-o", str(out)]) == 0
    assert "regroups" in capsys.readouterr().out
    assert (out / "summary").is_dir()
