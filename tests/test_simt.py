"""The SIMT simulator: an obviously correct replay, lane conservation, the cache model, real kernel traces."""

import json
from collections import OrderedDict

import numpy as np
import pyarrow.parquet as pq
import pytest

from experiments.scene_input import resolve_scene
from simt.cache import CacheModel, issue_order, lru_access
from simt.presets import CacheLevel, GpuPreset
from simt.run import LANE_COUNTS, simulate_frame
from simt.warps import TraceError, simulate_warps
from accel.trees import build_tree
from traversal.camera import make_view
from traversal.cfg import kernel_cfg
from traversal.rays import pixel_of
from traversal.tracer import COUNTER_NAMES, Tracer

CFG = kernel_cfg()
NO_MEMORY = np.zeros(len(CFG.names), dtype=np.int64)


def as_events(blocks, offsets=None):
    """Blocks (and byte offsets) packed as the traced kernels write them."""
    ev = np.zeros(blocks.shape + (2,), dtype=np.uint32)
    ev[:, :, 0] = blocks
    if offsets is not None:
        ev[:, :, 1] = offsets
    return ev


def random_walks(n_lanes, seed, max_len=400):
    """Random paths through the kernels' graph from entry to exit (lanes of any length)."""
    rng = np.random.default_rng(seed)
    exit_block = CFG.block("exit")
    succ = [np.nonzero(CFG.edges[b, :-1])[0] for b in range(len(CFG.names))]
    paths = []
    for _ in range(n_lanes):
        path = [CFG.block("entry")]
        while path[-1] != exit_block:
            options = succ[path[-1]]
            if len(path) > max_len and exit_block in options:
                options = [exit_block]
            path.append(int(rng.choice(options)))
        paths.append(path)
    cap = max(map(len, paths))
    blocks = np.zeros((n_lanes, cap), dtype=np.uint8)
    for i, p in enumerate(paths):
        blocks[i, :len(p)] = p
    return blocks, np.array([len(p) for p in paths])


def reference_replay(blocks, lengths, width):
    """The reconvergence-stack rules of simt.warps, written out with Python lists."""
    ipdom, exit_v = CFG.ipdom(), CFG.exit
    steps = []
    for first in range(0, len(lengths), width):
        lanes = list(range(first, min(first + width, len(lengths))))
        pos = {lane: 0 for lane in lanes}

        def at(lane):
            return int(blocks[lane, pos[lane]]) if pos[lane] < lengths[lane] else exit_v

        stack = [[at(lanes[0]), exit_v, set(lanes)]]
        while stack:
            pc, rpc, mask = stack[-1]
            if pc in (rpc, exit_v):
                stack.pop()
                continue
            assert all(at(lane) == pc for lane in mask)
            steps.append((first // width, pc, frozenset(j - first for j in mask)))
            for lane in mask:
                pos[lane] += 1
            targets = {at(lane) for lane in mask}
            if len(targets) == 1:
                stack[-1][0] = targets.pop()
                continue
            r = int(ipdom[pc])
            if rpc == r:
                stack.pop()
            else:
                stack[-1][0] = r
            for t in sorted(targets - {r}, reverse=True):
                stack.append([t, r, {lane for lane in mask if at(lane) == t}])
    return steps


def as_steps(result, width):
    out = []
    for w, b, words in zip(result.warp, result.block, result.mask):
        lanes = frozenset(j for j in range(width) if int(words[j // 64]) >> (j % 64) & 1)
        out.append((int(w), int(b), lanes))
    return out


@pytest.mark.parametrize("width", [1, 3, 5, 8, 13, 32, 70])
def test_simulator_matches_a_plain_python_replay(width):
    blocks, lengths = random_walks(41, seed=width)
    result = simulate_warps(as_events(blocks), lengths, width, CFG, [0, 0], NO_MEMORY, 64)
    assert as_steps(result, width) == reference_replay(blocks, lengths, width)


@pytest.mark.parametrize("width", [1, 2, 7, 16, 64, 100])
def test_every_event_is_issued_exactly_once(width):
    blocks, lengths = random_walks(50, seed=100 + width)
    result = simulate_warps(as_events(blocks), lengths, width, CFG, [0, 0], NO_MEMORY, 64)
    assert result.active.sum() == lengths.sum()
    bits = sum(bin(int(x)).count("1") for x in result.mask.ravel())
    assert bits == lengths.sum()
    if width == 1:
        assert np.all(result.active == 1)


def test_a_transition_outside_the_graph_is_an_error():
    blocks, lengths = random_walks(4, seed=1)
    blocks[2, 1] = CFG.block("voxel")
    with pytest.raises(TraceError, match="lane 2: entry -> voxel"):
        simulate_warps(as_events(blocks), lengths, 4, CFG, [0, 0], NO_MEMORY, 64)


def test_the_declared_loop_reconverges_every_iteration():
    ipdom = CFG.ipdom()
    assert CFG.names[ipdom[CFG.block("loop")]] == "next"
    assert CFG.names[ipdom[CFG.block("cont")]] == "loop"
    assert CFG.names[ipdom[CFG.block("next")]] == "done"
    assert CFG.names[ipdom[CFG.block("done")]] == "store"


class PythonLRU:
    def __init__(self, sets, ways):
        self.sets = [OrderedDict() for _ in range(sets)]
        self.ways = ways

    def access(self, line):
        s = self.sets[line % len(self.sets)]
        if line in s:
            s.move_to_end(line)
            return True
        if len(s) == self.ways:
            s.popitem(last=False)
        s[line] = True
        return False


def test_cache_agrees_with_a_brute_force_lru():
    rng = np.random.default_rng(5)
    for sets, ways in ((1, 4), (8, 2), (16, 8)):
        ref = PythonLRU(sets, ways)
        tags = np.full((sets, ways), -1, dtype=np.int64)
        stamps = np.full((sets, ways), -1, dtype=np.int64)
        stream = rng.integers(0, sets * ways * 3, 5000)
        got = [lru_access(tags, stamps, int(line), sets, t) for t, line in enumerate(stream)]
        assert got == [ref.access(int(line)) for line in stream]


def test_issue_order_interleaves_warps_and_keeps_each_warps_order():
    warp_start = np.array([0, 5, 7, 12, 20])
    order = issue_order(warp_start, np.array([0, 1, 0, 1]), 2, 2)
    assert sorted(order) == list(range(20))
    for w in range(4):
        mine = [s for s in order if warp_start[w] <= s < warp_start[w + 1]]
        assert mine == list(range(warp_start[w], warp_start[w + 1]))
    # Unit 0 runs warps 0 and 2, unit 1 warps 1 and 3; units alternate, each cycling its warps.
    assert list(order[:4]) == [0, 5, 7, 12]


def test_cache_model_sees_lines_in_issue_order():
    preset = GpuPreset("tiny", 4, 1, 1, CacheLevel(256, 64, 2), CacheLevel(1024, 64, 4), "gfx701")
    blocks, lengths = random_walks(12, seed=3)
    offsets = np.random.default_rng(0).integers(0, 4096, blocks.shape).astype(np.uint32)
    bytes_ = np.array([36 if n == "interior" else CFG.memory_bytes.get(n, 0) for n in CFG.names])
    steps = simulate_warps(as_events(blocks, offsets), lengths, 4, CFG, [0, 1 << 20], bytes_, 64)
    order, step_l1, step_l2, line_l1, line_l2 = CacheModel(preset).replay(steps)
    l1, l2 = PythonLRU(preset.l1.sets, preset.l1.ways), PythonLRU(preset.l2.sets, preset.l2.ways)
    for s in order:
        for q in range(steps.line_start[s], steps.line_start[s + 1]):
            hit1 = l1.access(int(steps.lines[q]))
            assert line_l1[q] == hit1
            if not hit1:
                assert line_l2[q] == l2.access(int(steps.lines[q]))


@pytest.fixture(scope="module")
def room():
    return resolve_scene("builtin:room", 64)


@pytest.mark.parametrize("structure", ["bvh", "kd", "octree"])
def test_trace_counts_equal_the_kernels_own_counters_and_hits_do_not_change(room, structure):
    tracer = Tracer(build_tree(room.grid, structure))
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 24, 16)
    counted = tracer.trace(view, "soft", spp=3, repeats=0, counters=True, stack_size=2)
    traced = tracer.traced_pass(view, "soft", spp=3, stack_size=2)
    events, lengths = traced.run(0, traced.n_items, 8)
    voxel, t = traced.results()
    np.testing.assert_array_equal(voxel, counted.voxel)
    np.testing.assert_array_equal(t, counted.t)
    blocks = events[:, :, 0] & 0xFF
    per_pixel = counted.counters.reshape(view.width * view.height, 3, 7).sum(axis=1)
    names = {"interior": "interior", "leaves": "leaves", "voxels": "voxels", "pushes": "pushes", "pops": "pops",
             "drops": "drops", "restarts": "restarts"}
    for gid in range(traced.n_items):
        x, y = pixel_of(gid, view.width)
        if x >= view.width or y >= view.height:
            assert lengths[gid] == 2
            continue
        seq = blocks[gid, :lengths[gid]]
        for lane_name, counter in names.items():
            expected = per_pixel[y * view.width + x, COUNTER_NAMES.index(counter)]
            assert np.count_nonzero(seq == CFG.block(LANE_COUNTS[lane_name])) == expected, (gid, lane_name)


def test_short_slices_are_traced_again_not_truncated(room):
    tracer = Tracer(build_tree(room.grid, "bvh"))
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 16, 16)
    traced = tracer.traced_pass(view, "primary")
    short, short_len = traced.run(0, traced.n_items, 4)
    short, short_len = short.copy(), short_len.copy()
    long_, long_len = traced.run(0, traced.n_items, 4096)
    np.testing.assert_array_equal(short_len, long_len)
    assert short.shape[1] == short_len.max() > 4
    for lane in range(traced.n_items):
        np.testing.assert_array_equal(short[lane, :short_len[lane]], long_[lane, :long_len[lane]])


def test_a_simulated_frame_writes_datasets_pandas_reads(room, tmp_path):
    widths = [1, 16, 64, 96]
    rows = simulate_frame(room, "octree", "ao", widths, out=tmp_path, spp=2, image=(24, 16), lane_events="0,1",
                          batch_items=128)
    by_width = {r["width"]: r for r in rows}
    assert by_width[1]["efficiency"] == 1.0
    assert all(0 < r["efficiency"] <= 1 and 0 <= r["l1_hit_rate"] <= 1 for r in rows)
    steps = columns(tmp_path / "warp_steps")
    lanes = columns(tmp_path / "lanes")
    assert len(lanes["lane"]) == rows[0]["lanes"] and lanes["events"].sum() == rows[0]["events"]
    for w in widths:
        mine = steps["width"] == w
        assert steps["active"][mine].sum() == lanes["events"].sum()
        assert mine.sum() == by_width[w]["steps"]
    table = pq.read_table(tmp_path / "warp_steps")
    for m, mw, a, w in zip(table.column("mask").to_pylist(), table.column("mask_wide").to_pylist(),
                           steps["active"], steps["width"]):
        bits = bin(m).count("1") if w <= 64 else sum(bin(b).count("1") for b in mw)
        assert bits == a
    warps = pq.read_table(tmp_path / "warps")
    for hist, n, w in zip(warps.column("active_histogram").to_pylist(), warps.column("steps").to_pylist(),
                          warps.column("width").to_pylist()):
        assert len(hist) == w + 1 and sum(hist) == n and hist[0] == 0
    events = columns(tmp_path / "lane_events")
    assert set(events["lane"] // 64) == {0, 1}
    assert len(columns(tmp_path / "cache_trace")["line"]) > 0
    assert columns(tmp_path / "cfg")["name"].tolist() == list(CFG.names)
    assert sorted(columns(tmp_path / "summary")["width"]) == widths
    part = next((tmp_path / "warp_steps").glob("**/*.parquet"))
    meta = pq.read_schema(part).metadata
    assert json.loads(meta[b"voxtrace.format"]) == "warp_steps" and json.loads(meta[b"voxtrace.format_version"]) == 1


def columns(path):
    """A Hive-partitioned dataset as numpy columns (partition keys included)."""
    table = pq.read_table(path)
    return {name: np.asarray(table.column(name).to_pylist()) for name in table.column_names
            if name not in ("mask", "mask_wide", "successors")}
