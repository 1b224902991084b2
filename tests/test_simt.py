"""The SIMT simulator: an obviously correct replay, lane conservation, the cache model, real kernel traces."""

import json
from collections import OrderedDict, deque

import numpy as np
import pyarrow.parquet as pq
import pytest

from experiments.scene_input import resolve_scene
from simt.addresses import MemoryLayout, buffer_units
from accel.util.arrays import ArrayPool
from simt.cache import CacheModel, Replayed, lru_access
from simt.presets import CacheLevel, GpuPreset, get_preset
from simt.reconvergence import GraphArrays, TraceArrays, WorkQueues, own_warps, step_buffers
from simt.datasets import VERSION
from simt.run import LANE_COUNTS, _active_histogram, _warp_index
from simt.warps import TraceError, WarpSteps, _simulate, simulate_warps
from traversal.traces import CHUNK, LaneTraces, chunks_needed
from accel.util.errors import InputError
from accel.builders.trees import TRAVERSAL_KERNELS, build_tree
from traversal.camera import make_view
from traversal.cfg import LOOPS, ControlFlowGraph, kernel_cfg
from traversal.lane_maps import get_lane_map
from traversal.tracer import COUNTER_NAMES, Tracer

from stack_rules import diverge
from frames import simulate
from traversal.frame import FrameOptions

CFG = kernel_cfg()
NO_MEMORY = np.zeros(len(CFG.names), dtype=np.int64)
GROUP = get_lane_map().group_items


def as_traces(blocks, lengths, index=None):
    """Lanes of blocks (and element indices), packed as the traced kernels write events."""
    ev = np.zeros(blocks.shape + (2,), dtype=np.uint32)
    ev[:, :, 0] = blocks
    if index is not None:
        ev[:, :, 1] = index
    return LaneTraces.from_dense(ev, lengths)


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
            diverge(stack, pc, mask, at, ipdom)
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
    result = simulate_warps(as_traces(blocks, lengths), width, CFG, MemoryLayout([0, 0], [1, 1], NO_MEMORY, 64))
    assert as_steps(result, width) == reference_replay(blocks, lengths, width)


@pytest.mark.parametrize("width", [1, 2, 7, 16, 64, 100])
def test_every_event_is_issued_exactly_once(width):
    blocks, lengths = random_walks(50, seed=100 + width)
    result = simulate_warps(as_traces(blocks, lengths), width, CFG, MemoryLayout([0, 0], [1, 1], NO_MEMORY, 64))
    assert result.active.sum() == lengths.sum()
    bits = sum(bin(int(x)).count("1") for x in result.mask.ravel())
    assert bits == lengths.sum()
    if width == 1:
        assert np.all(result.active == 1)


@pytest.mark.parametrize("width", [1, 16, 64, 96])
@pytest.mark.parametrize("broken", [False, True])
def test_warps_of_their_own_traces_replay_as_the_general_turns_replay_them(width, broken):
    # The loop for lanes that run their own traces against run_turns, which persistent threads and
    # re-packing use, on the same words: the same steps, or the same lane named where one breaks the graph.
    blocks, lengths = random_walks(4 * width + 3, seed=width)
    if broken:
        blocks[3 * width + 1, lengths[3 * width + 1] // 2] = CFG.block("entry")
    memory = MemoryLayout([0, 0], [1, 1], np.array([36 if n == "interior" else 0 for n in CFG.names]), 32).checked()
    graph = GraphArrays.of(CFG)
    words = TraceArrays.of(as_traces(blocks, lengths, np.arange(blocks.size, dtype=np.uint32).reshape(blocks.shape)),
                           graph, memory)
    own = own_warps(words, width, graph, memory, 5, step_buffers(width, words, memory))
    general = _simulate(words, width, graph, memory, 5, 1, WorkQueues.own_traces(words.lengths, GROUP),
                        step_buffers(width, words, memory))
    assert own[1].tolist() == general[1].tolist() and (own[1][0] >= 0) == broken
    if not broken:
        for a, b in zip(own[0], general[0]):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("n", [63, 99])
def test_a_warp_whose_stack_outgrows_its_room_resumes_where_it_stopped(n):
    # A chain of n / 3 diamonds: a step needs room for as many targets as the graph has blocks, more than a new
    # stack's, so every warp stops at its first step, for a deeper stack, and goes on from there.  With 99
    # blocks a step finds its targets among its block's successors, not as bits of one word.
    edges = np.zeros((n + 1, n + 1), dtype=bool)
    for top in range(0, n, 3):
        edges[top, [top + 1, top + 2]] = True
        edges[[top + 1, top + 2], min(top + 3, n)] = True
    cfg = ControlFlowGraph(tuple(f"b{k}" for k in range(n)), ("",) * n, np.full(n, -1, np.int8), {}, edges)
    rng = np.random.default_rng(3)
    lengths = np.full(40, 2 * n // 3)
    blocks = np.array([[top + int(rng.integers(1, 3)) * half for top in range(0, n, 3) for half in (0, 1)]
                       for _ in lengths], dtype=np.uint8)
    memory = MemoryLayout([0, 0], [1, 1], np.zeros(n, dtype=np.int64), 32).checked()
    graph = GraphArrays.of(cfg)
    words = TraceArrays.of(as_traces(blocks, lengths), graph, memory)
    own = own_warps(words, 16, graph, memory, 0, step_buffers(16, words, memory))
    general = _simulate(words, 16, graph, memory, 0, 1, WorkQueues.own_traces(words.lengths, GROUP),
                        step_buffers(16, words, memory))
    assert own[1][0] == general[1][0] == -1
    for a, b in zip(own[0], general[0]):
        np.testing.assert_array_equal(a, b)
    # Each warp runs every diamond's top with all its lanes and each side with the lanes that took it.
    steps = WarpSteps(*own[0])
    assert steps.active.sum() == lengths.sum() and (steps.block[steps.active == 16] % 3 == 0).all()


def test_a_transition_outside_the_graph_is_an_error():
    blocks, lengths = random_walks(4, seed=1)
    blocks[2, 1] = CFG.block("voxel")
    with pytest.raises(TraceError, match="lane 2: entry -> voxel"):
        simulate_warps(as_traces(blocks, lengths), 4, CFG, MemoryLayout([0, 0], [1, 1], NO_MEMORY, 64))


def test_the_first_lane_to_break_the_graph_is_named_when_a_later_one_is_not_where_its_warp_is():
    blocks, lengths = random_walks(4, seed=1)
    blocks[1, 1] = CFG.block("voxel")
    blocks[2, 0] = CFG.block("loop")
    with pytest.raises(TraceError, match="lane 1: entry -> voxel"):
        simulate_warps(as_traces(blocks, lengths), 4, CFG, MemoryLayout([0, 0], [1, 1], NO_MEMORY, 64))


def test_the_declared_loop_reconverges_every_iteration():
    ipdom = CFG.ipdom()
    assert CFG.names[ipdom[CFG.block("loop")]] == "next"
    assert CFG.names[ipdom[CFG.block("cont")]] == "join"
    assert CFG.names[ipdom[CFG.block("next")]] == "join"
    assert CFG.names[ipdom[CFG.block("join")]] == "done"
    assert CFG.names[ipdom[CFG.block("done")]] == "store"


PCFG = kernel_cfg("persistent")


def _to_block(cfg, target):
    """Per block, the fewest transitions to block ``target`` (inf where it can not get there)."""
    n = len(cfg.names)
    dist = np.full(n, np.inf)
    dist[cfg.block(target)] = 0
    for _ in range(n):
        for a in range(n):
            for b in np.nonzero(cfg.edges[a, :n])[0]:
                dist[a] = min(dist[a], dist[b] + 1)
    return dist


def persistent_traces(n_lanes, group, seed, owners, max_len=80):
    """Persistent-thread lane traces as a device records them: (block, index) events per work-item.

    Each work-group's rays are random paths of the graph from ``sample`` up
    to the next ``fetch`` (over several iterations of the loop), taken in
    queue order by the group's first work-item (``owners="first"``, as a CPU
    runs a group) or by random ones; every work-item starts with ``entry``,
    ``head`` and a fetch, and ends with a fetch past the queue, ``step``,
    ``join`` and ``exit``.
    """
    rng = np.random.default_rng(seed)
    b = PCFG.block
    dist = _to_block(PCFG, "fetch")
    succ = [[o for o in np.nonzero(PCFG.edges[x, :-1])[0] if o != b("exit")] for x in range(len(PCFG.names))]
    lanes = [[(b("entry"), 0), (b("head"), 0)] for _ in range(n_lanes)]
    for g0 in range(0, n_lanes, group):
        members = list(range(g0, min(g0 + group, n_lanes)))
        n_rays = int(rng.integers(0, 3 * len(members)))
        for k in range(n_rays):
            path = [b("sample")]
            while True:
                options = succ[path[-1]]
                if len(path) > max_len:
                    options = [o for o in options if dist[o] < dist[path[-1]]]
                nxt = int(rng.choice(options))
                if nxt == b("fetch"):
                    break
                path.append(nxt)
            lane = members[0] if owners == "first" else int(rng.choice(members))
            lanes[lane] += [(b("fetch"), k)] + [(e, 0) for e in path]
        for lane in members:
            lanes[lane] += [(b("fetch"), n_rays + int(rng.integers(0, group)))] + \
                [(b(x), 0) for x in ("step", "join", "exit")]
    cap = max(map(len, lanes))
    ev = np.zeros((n_lanes, cap, 2), dtype=np.uint32)
    for i, events in enumerate(lanes):
        ev[i, :len(events)] = events
    return LaneTraces.from_dense(ev, [len(e) for e in lanes]), lanes


def reference_persistent_replay(lanes, width, group):
    """The persistent replay of simt.warps written out with Python lists: rays dealt at fetch steps.

    Each lane runs its own events up to its first fetch; at every fetch it takes the next ray of its
    work-group's queue (the events after the fetch that took it on the device, up to the next fetch), lanes of
    a step in lane order, or, the queue empty, its own events after its last fetch.  The warps of
    max(width, group) lanes take turns one step each.
    """
    ipdom, exit_v, fetch = PCFG.ipdom(), PCFG.exit, PCFG.block("fetch")
    queues, tails, todo = {}, {}, {}
    for lane, events in enumerate(lanes):
        fetches = [i for i, (e, _) in enumerate(events) if e == fetch]
        todo[lane] = deque(e for e, _ in events[:fetches[0] + 1])
        tails[lane] = [e for e, _ in events[fetches[-1] + 1:]]
        for i, end in zip(fetches, fetches[1:]):
            queues.setdefault(lane // group, {})[events[i][1]] = [e for e, _ in events[i + 1:end + 1]]
    queues = {g: deque(q[k] for k in range(len(q))) for g, q in queues.items()}

    def at(lane):
        return todo[lane][0] if todo[lane] else exit_v

    def advance(lane):
        if todo[lane].popleft() == fetch and not todo[lane]:
            q = queues.get(lane // group)
            todo[lane].extend(q.popleft() if q else tails[lane])

    steps = {}
    set_lanes = max(width, group)
    for first in range(0, len(lanes), set_lanes):
        warps = [list(range(a, min(a + width, len(lanes)))) for a in range(first, min(first + set_lanes, len(lanes)),
                                                                           width)]
        stacks = [[[at(w[0]), exit_v, set(w)]] for w in warps]
        g = 0
        while any(stacks):
            stack = stacks[g]
            if not stack:
                g = (g + 1) % len(warps)
                continue
            pc, rpc, mask = stack[-1]
            if pc in (rpc, exit_v):
                stack.pop()
                continue
            assert all(at(lane) == pc for lane in mask)
            warp = warps[g][0] // width
            steps.setdefault(warp, []).append((warp, pc, frozenset(j - warp * width for j in mask)))
            for lane in sorted(mask):
                advance(lane)
            diverge(stack, pc, mask, at, ipdom)
            g = (g + 1) % len(warps)
    return [s for w in sorted(steps) for s in steps[w]]


@pytest.mark.parametrize("owners", ["first", "random"])
@pytest.mark.parametrize("width", [1, 2, 4, 8, 16, 24])
def test_persistent_threads_deal_the_queue_like_a_plain_python_replay(width, owners):
    traces, lanes = persistent_traces(44, 8, seed=width, owners=owners)
    result = simulate_warps(traces, width, PCFG, MemoryLayout([0, 0], [1, 1], np.zeros(len(PCFG.names), np.int64), 64),
                            work_group=8)
    assert as_steps(result, width) == reference_persistent_replay(lanes, width, 8)
    # Every event is issued once, whoever traced it.
    assert result.active.sum() == traces.lengths.sum()


def test_a_lane_done_early_takes_the_next_ray_of_its_group():
    # Two lanes, one group: lane 0's first ray is long, so lane 1 takes the second and the third ray while lane
    # 0 still traverses; every iteration the two meet at join.
    b = PCFG.block

    def ray(iterations, hit):
        events = ["sample", "root", "step"]
        for _ in range(iterations - 1):
            events += ["loop", "interior", "next", "cont", "join", "head", "step"]
        events += ["loop", "leaf", "next", "done", "hit" if hit else "miss", "store", "join", "head"]
        return events

    lane0 = ["entry", "head"]
    for k, events in enumerate([ray(6, True), ray(1, False), ray(2, False)]):
        lane0 += ["fetch"] + events
    lane0 += ["fetch", "step", "join", "exit"]
    lanes = [[(b(e), 0) for e in lane0], [(b(e), 0) for e in ("entry", "head", "fetch", "step", "join", "exit")]]
    fetches = [i for i, (e, _) in enumerate(lanes[0]) if e == b("fetch")]
    for k, i in enumerate(fetches):
        lanes[0][i] = (b("fetch"), k)
    lanes[1][2] = (b("fetch"), 3)
    ev = np.zeros((2, len(lanes[0]), 2), dtype=np.uint32)
    for i, e in enumerate(lanes):
        ev[i, :len(e)] = e
    traces = LaneTraces.from_dense(ev, [len(e) for e in lanes])
    result = simulate_warps(traces, 2, PCFG, MemoryLayout([0, 0], [1, 1], np.zeros(len(PCFG.names), np.int64), 64),
                            work_group=2)
    steps = as_steps(result, 2)
    # Both take a ray at once; lane 1 runs the short one (one iteration) and then the last (two) while lane 0
    # traces its long one (six), and finds the queue empty before lane 0 does.
    assert [lanes for _, block, lanes in steps if block == b("sample")] == [frozenset({0, 1}), frozenset({1})]
    assert [lanes for _, block, lanes in steps if block == b("fetch")] == [frozenset({0, 1}), frozenset({1}),
                                                                            frozenset({1}), frozenset({0})]
    # Every iteration both lanes meet at join, until lane 1 leaves after its fourth; lane 0 runs its long ray's
    # last two and the one of its empty fetch alone.
    assert [lanes for _, block, lanes in steps if block == b("join")] == [frozenset({0, 1})] * 4 + [frozenset({0})] * 3
    assert result.active.sum() == traces.lengths.sum()


def test_a_queue_position_taken_twice_is_a_trace_error():
    traces, lanes = persistent_traces(16, 8, seed=3, owners="first")
    pool = traces.pool.copy()
    fetch = PCFG.block("fetch")
    at = [i for i in range(len(pool)) if pool[i, 0] == fetch]
    pool[at[1], 1] = pool[at[0], 1]
    with pytest.raises(TraceError, match="a fetch of queue position 0, taken twice or past"):
        simulate_warps(LaneTraces(pool, traces.start, traces.lengths, traces.chunk), 4, PCFG,
                       MemoryLayout([0, 0], [1, 1], np.zeros(len(PCFG.names), np.int64), 64), work_group=8)


@pytest.mark.parametrize("width", [3, 48, 96])
def test_persistent_threads_need_widths_that_tile_the_work_group(width):
    traces, _ = persistent_traces(16, 8, seed=1, owners="first")
    with pytest.raises(InputError, match=f"SIMD width {width}: persistent threads share a work-group's queue "
                                         "of 64 lanes"):
        simulate_warps(traces, width, PCFG, MemoryLayout([0, 0], [1, 1], np.zeros(len(PCFG.names), np.int64), 64))


class PythonLRU:
    """Line-tagged LRU sets with a set of valid sectors per line (one sector per line: a plain LRU)."""

    def __init__(self, sets, ways, sectors_per_line=1):
        self.sets = [OrderedDict() for _ in range(sets)]
        self.ways = ways
        self.spl = sectors_per_line

    def access(self, sector):
        line, k = divmod(sector, self.spl)
        s = self.sets[line % len(self.sets)]
        if line in s:
            s.move_to_end(line)
            hit = k in s[line]
            s[line].add(k)
            return hit
        if len(s) == self.ways:
            s.popitem(last=False)
        s[line] = {k}
        return False


@pytest.mark.parametrize("spl", [1, 4])
def test_cache_agrees_with_a_brute_force_lru(spl):
    rng = np.random.default_rng(5)
    for sets, ways in ((1, 4), (8, 2), (16, 8)):
        ref = PythonLRU(sets, ways, spl)
        # Two caches in one array, as the units' L1s are: the second's sets after the first's.
        other = PythonLRU(sets, ways, spl)
        tags = np.full((2 * sets, ways), -1, dtype=np.int64)
        valid = np.zeros((2 * sets, ways), dtype=np.int64)
        stream = rng.integers(0, sets * ways * spl * 3, 5000)
        which = rng.integers(0, 2, len(stream))
        got = [lru_access(tags, valid, int(sector), spl, sets, int(c) * sets) for sector, c in zip(stream, which)]
        assert got == [(other if c else ref).access(int(sector)) for sector, c in zip(stream, which)]


def synthetic_steps(n_warps, width, seed, max_steps=12, n_sectors=600, equal=None):
    """Warps of random lengths (or ``equal`` steps each) whose steps request 0..3 random sectors."""
    rng = np.random.default_rng(seed)
    lengths = np.full(n_warps, equal) if equal else rng.integers(1, max_steps + 1, n_warps)
    warp = np.repeat(np.arange(n_warps), lengths)
    per_step = [np.unique(rng.integers(0, n_sectors, rng.integers(0, 4))) for _ in warp]
    line_start = np.r_[0, np.cumsum([len(x) for x in per_step])].astype(np.int64)
    lines = np.concatenate(per_step).astype(np.int64)
    return WarpSteps(warp, np.zeros(len(warp), np.int16), np.ones(len(warp), np.int32),
                     np.zeros((len(warp), (width + 63) // 64), np.uint64), line_start, lines)


def reference_issue(steps, width, group_items, n_cu, resident):
    """Dispatch and issue written out with Python lists: (step, unit, unit's resident warps) in issue order."""
    warps = {}
    for s, w in enumerate(steps.warp):
        warps.setdefault(int(w), []).append(s)
    groups = []
    for w in sorted(warps):
        if groups and groups[-1][0] == w * width // group_items:
            groups[-1][1].append(w)
        else:
            groups.append((w * width // group_items, [w]))
    queue = deque(ws for _, ws in groups)
    slots = [[None] * resident for _ in range(n_cu)]
    waiting = [deque() for _ in range(n_cu)]
    turn, after = [0] * n_cu, 0

    def dispatch():
        nonlocal after
        while queue:
            need = min(len(queue[0]), resident)
            fits = [c for c in list(range(after, n_cu)) + list(range(after))
                    if not waiting[c] and slots[c].count(None) >= need]
            if not fits:
                return
            c = fits[0]
            after = (c + 1) % n_cu
            for w in queue.popleft():
                if None in slots[c]:
                    slots[c][slots[c].index(None)] = [w, 0]
                else:
                    waiting[c].append(w)

    issued, c = [], 0
    dispatch()
    while any(x is not None for unit in slots for x in unit):
        unit, c = c, (c + 1) % n_cu
        if all(x is None for x in slots[unit]):
            continue
        while slots[unit][turn[unit]] is None:
            turn[unit] = (turn[unit] + 1) % resident
        r = turn[unit]
        turn[unit] = (r + 1) % resident
        w, k = slots[unit][r]
        issued.append((warps[w][k], unit, sum(x is not None for x in slots[unit])))
        if k + 1 < len(warps[w]):
            slots[unit][r][1] = k + 1
        else:
            slots[unit][r] = [waiting[unit].popleft(), 0] if waiting[unit] else None
            dispatch()
    return issued


def replay_in_parts(model, steps, cuts):
    """Replay ``steps`` cut before the warps ``cuts``; the results placed by step of ``steps`` (a Replayed)."""
    bounds = [0] + [int(np.searchsorted(steps.warp, c)) for c in cuts] + [len(steps)]
    parts = [model.replay(steps.take((np.arange(len(steps)) >= a) & (np.arange(len(steps)) < b)),
                          final=k == len(bounds) - 2) for k, (a, b) in enumerate(zip(bounds, bounds[1:]))]
    done = Replayed.concatenate(parts)
    assert sorted(done.steps.warp.tolist()) == steps.warp.tolist()
    # A call returns the warps that finished in it, older ones among them: put them back in warp order.
    return Replayed.concatenate([done.take(done.steps.warp == w) for w in np.unique(steps.warp)])


def tiny_preset(n_cu, resident, width, sector_bytes=None):
    line = 64 if sector_bytes is None else 128
    return GpuPreset("tiny", width, n_cu, resident, CacheLevel(8 * line, line, 2, sector_bytes),
                     CacheLevel(64 * line, line, 4, sector_bytes), "gfx701")


@pytest.mark.parametrize("width, n_cu, resident, sector_bytes, cuts, base",
                         [(8, 3, 10, None, [37], 0), (24, 2, 5, 32, [13, 14], 0), (64, 5, 3, 32, [20], 0),
                          (96, 3, 4, None, [7], 0), (4, 2, 6, None, [50], 0), (32, 4, 2, 32, [], 0),
                          # More slots than a word of the occupancy mask: slots 64..69 hold warps.
                          (4, 1, 80, None, [50], 0),
                          # Sectors past 32 bits from warp 30 on: the steps' records in 64 bits from then on.
                          (8, 3, 10, None, [20, 37], (1 << 33) - 100)])
def test_dispatch_issue_and_caches_agree_with_a_brute_force_model(width, n_cu, resident, sector_bytes, cuts, base):
    steps = synthetic_steps(70, width, seed=width + n_cu)
    steps.lines[steps.line_start[np.searchsorted(steps.warp, 30)]:] += base
    check_against_brute_force(steps, width, n_cu, resident, sector_bytes, cuts)


def test_a_run_of_steps_without_sectors_longer_than_a_record_counts_is_issued_whole():
    # A warp of 2^16 + 20 steps that read nothing but its first, one past 2^16 sector-less steps and its last,
    # beside two short warps: its run is split into two records, and the model issues and hits as brute force.
    n = (1 << 16) + 20
    warp = np.r_[np.zeros(n, np.int64), np.full(3, 1), np.full(4, 2)]
    sectors = [[] for _ in warp]
    sectors[0], sectors[(1 << 16) + 2], sectors[n - 1] = [5, 9], [5], [9, 700]
    for s in range(n, len(warp)):
        sectors[s] = [5 + s % 3]
    line_start = np.r_[0, np.cumsum([len(x) for x in sectors])].astype(np.int64)
    steps = WarpSteps(warp, np.zeros(len(warp), np.int16), np.ones(len(warp), np.int32),
                      np.zeros((len(warp), 1), np.uint64), line_start, np.concatenate(sectors).astype(np.int64))
    check_against_brute_force(steps, 64, 1, 2, None, [1, 2])
    lean = CacheModel(tiny_preset(1, 2, 64), 64, GROUP, per_step=False)
    full = CacheModel(tiny_preset(1, 2, 64), 64, GROUP)
    for a, b in ((0, 1), (1, 2), (2, 3)):
        part = steps.take((steps.warp >= a) & (steps.warp < b))
        got, want = lean.replay(part, final=b == 3), full.replay(part, final=b == 3).warp_hits()
        for name in ("warp", "l1", "l2"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def check_against_brute_force(steps, width, n_cu, resident, sector_bytes, cuts):
    """Replay ``steps`` cut before the warps ``cuts`` and check the issue order, units, occupancy and every
    sector's hits against :func:`reference_issue` and :class:`PythonLRU`."""
    preset = tiny_preset(n_cu, resident, width, sector_bytes)
    model = CacheModel(preset, width, GROUP)
    got = replay_in_parts(model, steps, cuts)
    ref = reference_issue(steps, width, GROUP, n_cu, resident)
    assert [s for s, _, _ in ref] == np.argsort(got.rank).tolist()
    assert [c for _, c, _ in ref] == got.cu[np.argsort(got.rank)].tolist()
    assert model.resident_sum == sum(n for _, _, n in ref) and model.issued == len(steps)
    assert 0 < model.occupancy <= 1
    spl = preset.l1.sectors_per_line
    l1 = [PythonLRU(preset.l1.sets, preset.l1.ways, spl) for _ in range(n_cu)]
    l2 = PythonLRU(preset.l2.sets, preset.l2.ways, spl)
    for s, c, _ in ref:
        for q in range(steps.line_start[s], steps.line_start[s + 1]):
            hit1 = l1[c].access(int(steps.lines[q]))
            assert got.line_l1[q] == hit1
            assert got.line_l2[q] == (not hit1 and l2.access(int(steps.lines[q])))
    for s in range(len(steps)):
        a, b = steps.line_start[s], steps.line_start[s + 1]
        assert (got.step_l1[s], got.step_l2[s]) == (got.line_l1[a:b].sum(), got.line_l2[a:b].sum())


@pytest.mark.parametrize("width, n_cu, resident, sector_bytes, group, base",
                         [(8, 3, 10, None, GROUP, 0), (24, 2, 5, 32, GROUP, 0), (64, 5, 3, 32, GROUP, 1 << 33),
                          (16, 2, 2, None, 256, 0), (128, 3, 4, None, GROUP, (1 << 32) - 300)])
def test_the_lean_cache_model_returns_the_full_ones_hits_per_warp_holding_only_steps_not_issued(
        width, n_cu, resident, sector_bytes, group, base):
    steps = synthetic_steps(400, width, seed=width + 7 * n_cu, max_steps=30)
    # Sectors of the later warps past 32 bits: the lean model holds sectors in 32 bits only while they fit.
    steps.lines[steps.line_start[np.searchsorted(steps.warp, 200)]:] += base
    preset = tiny_preset(n_cu, resident, width, sector_bytes)
    full, lean = CacheModel(preset, width, group), CacheModel(preset, width, group, per_step=False)
    cuts = list(range(0, 400, 23)) + [400]
    slots, group_warps = n_cu * resident, -(-group // width)
    arena = live_words = 0
    for k, (a, b) in enumerate(zip(cuts, cuts[1:])):
        part = steps.take((steps.warp >= a) & (steps.warp < b))
        last = b == 400
        want, got = full.replay(part, final=last).warp_hits(), lean.replay(part, final=last)
        # The same warps finish in the same call, with the hits of their steps.
        for name in ("warp", "l1", "l2"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        assert (lean.issued, lean.resident_sum) == (full.issued, full.resident_sum)
        # Every step handed in is either issued or held, once; and what is held is the resident warps' and
        # the work-groups' still waiting, not the batches'.
        held = lean.held
        handed = int(np.count_nonzero(steps.warp < b))
        assert lean.issued + int(held.left.sum()) == handed
        # Read back, the held records are the steps not issued: a resident warp's first steps without sectors
        # waiting in its slot, then a record per step with sectors and the steps without that follow it.
        rest = full.held.steps
        waiting = {int(w): int(n) for w, n in zip(lean.slot_warp.ravel(), lean.slot_run.ravel()) if w >= 0}
        live_lines = []
        for w, at, end, left in zip(held.warp, held.begin, held.end, held.left):
            n_steps = waiting.get(int(w), 0)
            while at < end:
                head = int(held.stream[at])
                n, run = head & 0xFFFF, head >> 16
                live_lines.append(held.stream[at + 1:at + 1 + n])
                n_steps += 1 + run
                at += 1 + n
            assert n_steps == left
        np.testing.assert_array_equal(np.concatenate([np.zeros(0, held.stream.dtype)] + live_lines),
                                      rest.steps.take(rest.rank < 0).lines)
        np.testing.assert_array_equal(held.warp, np.unique(rest.steps.warp))
        assert len(held.warp) <= slots + n_cu * max(0, group_warps - resident) + (0 if last else group_warps)
        # The arena: at most as many dead words as live ones before a batch is appended (a step takes a word at
        # most, a sector one), then room doubled where it grows; it keeps its largest room.
        arena = max(arena, 2 * (2 * live_words + len(part) + len(part.lines)))
        live_words = int((held.end - held.begin).sum())
        assert len(held.stream) <= arena
        assert lean.held_bytes <= 8 * (arena + 6 * len(held.warp)) + 64
        if not last:
            assert held.stream.dtype == (np.int64 if steps.lines[:steps.line_start[handed]].max() >= 1 << 32
                                         else np.uint32)
    assert lean.held_bytes < 100 and len(lean.held.warp) == 0


@pytest.mark.parametrize("lane_map", ["morton8", "wg16"])
@pytest.mark.parametrize("width", [8, 16, 32, 64])
def test_a_work_group_runs_on_one_compute_unit(width, lane_map):
    items = get_lane_map(lane_map).group_items
    n_warps = 50 * items // width
    steps = synthetic_steps(n_warps, width, seed=width)
    preset = get_preset("gcn-w9100")
    got = replay_in_parts(CacheModel(preset, width, items), steps, [n_warps // 3, n_warps // 2 + 1])
    group = got.steps.warp * width // items
    for g in np.unique(group):
        assert len(np.unique(got.cu[group == g])) == 1
    # Work-groups fill units round-robin: the first 44 go to units 0..43.
    first_cu = [got.cu[group == g][0] for g in range(44)]
    assert first_cu == list(range(44))


def test_occupancy_of_two_units_of_four_warps_running_sixteen_equal_warps():
    # Each unit runs two waves of four 10-step warps: every step sees four resident warps except the last
    # three, which see 3, 2 and 1.
    length = 10
    model = CacheModel(tiny_preset(2, 4, 64), 64, GROUP)
    model.replay(synthetic_steps(16, 64, seed=0, equal=length), final=True)
    assert model.issued == 16 * length
    assert model.occupancy == pytest.approx((32 * length - 6) / (32 * length))


@pytest.mark.parametrize("per_step", [True, False])
def test_a_replay_of_no_warps_holding_none_finishes_none(per_step):
    model = CacheModel(tiny_preset(1, 1, 64), 64, GROUP, per_step=per_step)
    done = model.replay(WarpSteps.empty(64), final=True)
    assert len(done.steps if per_step else done.warp) == 0 and model.issued == 0
    steps = synthetic_steps(3, 64, seed=1)
    model.replay(steps, final=True)
    assert model.issued == len(steps)


def test_replay_needs_warps_in_order():
    model = CacheModel(tiny_preset(1, 1, 64), 64, GROUP)
    steps = synthetic_steps(4, 64, seed=1)
    model.replay(steps.take(steps.warp >= 2))
    with pytest.raises(ValueError, match="comes after"):
        model.replay(steps.take(steps.warp < 2))


def test_replay_refuses_a_step_of_more_sectors_than_a_record_holds():
    steps = synthetic_steps(2, 64, seed=1, equal=1)
    many = WarpSteps(steps.warp, steps.block, steps.active, steps.mask, np.array([0, 1 << 16, (1 << 16) + 1]),
                     np.arange((1 << 16) + 1, dtype=np.int64))
    with pytest.raises(ValueError, match="a step of 65536 sectors"):
        CacheModel(tiny_preset(1, 1, 64), 64, GROUP, per_step=False).replay(many)


def test_cache_model_sees_lines_in_issue_order():
    preset = GpuPreset("tiny", 4, 1, 1, CacheLevel(256, 64, 2), CacheLevel(1024, 64, 4), "gfx701")
    blocks, lengths = random_walks(12, seed=3)
    offsets = np.random.default_rng(0).integers(0, 4096, blocks.shape).astype(np.uint32)
    bytes_ = np.array([36 if n == "interior" else CFG.memory_bytes.get(n, 0) for n in CFG.names])
    steps = simulate_warps(as_traces(blocks, lengths, offsets), 4, CFG, MemoryLayout([0, 1 << 20], [1, 1], bytes_, 64))
    done = CacheModel(preset, 4, GROUP).replay(steps, final=True)
    np.testing.assert_array_equal(done.steps.lines, steps.lines)
    l1, l2 = PythonLRU(preset.l1.sets, preset.l1.ways), PythonLRU(preset.l2.sets, preset.l2.ways)
    for s in np.argsort(done.rank):
        for q in range(steps.line_start[s], steps.line_start[s + 1]):
            hit1 = l1.access(int(steps.lines[q]))
            assert done.line_l1[q] == hit1
            if not hit1:
                assert done.line_l2[q] == l2.access(int(steps.lines[q]))


def test_a_read_is_coalesced_into_every_sector_it_touches():
    blocks, lengths = random_walks(20, seed=4)
    interior = CFG.block("interior")
    offsets = np.full(blocks.shape, 31, dtype=np.uint32)
    bytes_ = np.array([36 if n == "interior" else 0 for n in CFG.names])
    steps = simulate_warps(as_traces(blocks, lengths, offsets), 1, CFG, MemoryLayout([0, 0], [1, 1], bytes_, 32))
    reads = steps.block == interior
    assert reads.any()
    # Bytes 31..66 lie in sectors 0, 1 and 2.
    assert all(steps.lines[a:b].tolist() == [0, 1, 2]
               for a, b in zip(steps.line_start[:-1][reads], steps.line_start[1:][reads]))


def test_element_indices_are_scaled_to_addresses_in_64_bits():
    # Node 2^27 of 36 B nodes starts at byte 4.8 G: index x size in 32 bits would wrap to 536 M.
    blocks, lengths = random_walks(16, seed=5)
    interior, leaf = CFG.block("interior"), CFG.block("leaf")
    index = np.where(blocks == interior, (1 << 27) + 7 * np.arange(blocks.shape[1]), 3).astype(np.uint32)
    base, unit = np.array([0, 1 << 33]), np.array([36, 2])
    bytes_ = np.array([36 if n == "interior" else CFG.memory_bytes.get(n, 0) for n in CFG.names])
    steps = simulate_warps(as_traces(blocks, lengths, index), 1, CFG, MemoryLayout(base, unit, bytes_, 32))
    assert steps.lines.max() * 32 > 1 << 32
    pos = 0
    for lane in range(len(lengths)):
        for k in range(lengths[lane]):
            b = blocks[lane, k]
            assert steps.block[pos] == b
            got = steps.lines[steps.line_start[pos]:steps.line_start[pos + 1]].tolist()
            m = CFG.memory[b]
            if m >= 0:
                a = int(base[m]) + int(index[lane, k]) * int(unit[m])
                assert got == list(range(a // 32, (a + int(bytes_[b]) - 1) // 32 + 1)), (lane, k)
            else:
                assert got == []
            pos += 1
    assert (steps.block == interior).any() and (steps.block == leaf).any()


@pytest.fixture(scope="module")
def room():
    return resolve_scene("builtin:room", 64)


@pytest.mark.parametrize("structure", TRAVERSAL_KERNELS)
def test_trace_counts_equal_the_kernels_own_counters_and_hits_do_not_change(room, structure):
    tracer = Tracer(build_tree(room.grid, structure))
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 24, 16)
    counted = tracer.trace(view, FrameOptions("soft", spp=3, stack_size=2), repeats=0, counters=True)
    traced = tracer.traced_pass(view, FrameOptions("soft", spp=3, stack_size=2))
    traces = traced.run(0, traced.n_items)
    voxel, t = traced.results()
    np.testing.assert_array_equal(voxel, counted.voxel)
    np.testing.assert_array_equal(t, counted.t)
    lengths = traces.lengths
    per_pixel = counted.counters.reshape(view.width * view.height, 3, 7).sum(axis=1)
    names = {"interior": "interior", "leaves": "leaves", "voxels": "voxels", "pushes": "pushes", "pops": "pops",
             "drops": "drops", "restarts": "restarts"}
    for gid in range(traced.n_items):
        x, y = get_lane_map().pixel_of(gid, view.width)
        if x >= view.width or y >= view.height:
            assert lengths[gid] == 2
            continue
        seq = traces.lane(gid)[:, 0] & 0xFF
        for lane_name, counter in names.items():
            expected = per_pixel[y * view.width + x, COUNTER_NAMES.index(counter)]
            assert np.count_nonzero(seq == CFG.block(LANE_COUNTS[lane_name])) == expected, (gid, lane_name)


@pytest.mark.parametrize("structure", TRAVERSAL_KERNELS)
def test_memory_events_carry_node_and_word_indices(room, structure):
    tree = build_tree(room.grid, structure)
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 16, 16)
    traced = Tracer(tree).traced_pass(view, FrameOptions("primary"))
    traces = traced.run(0, traced.n_items)
    interior, leaf, voxel = CFG.block("interior"), CFG.block("leaf"), CFG.block("voxel")
    seen = set()
    for lane in range(traced.n_items):
        ev = traces.lane(lane)
        blocks, index = ev[:, 0] & 0xFF, ev[:, 1].astype(np.int64)
        assert np.all(index[blocks == interior] < len(tree.nodes))
        # A leaf event names the leaf's count word; its voxel events name the words of each (x, y, z).
        for k in np.nonzero(blocks == leaf)[0]:
            w = index[k]
            n = int(tree.leaves[w])
            assert blocks[k + 1:k + 1 + n].tolist() == [voxel] * n
            assert index[k + 1:k + 1 + n].tolist() == [w + 1 + 3 * i for i in range(n)]
        seen.update(blocks.tolist())
    assert {interior, leaf, voxel} <= seen


def test_a_pool_that_runs_out_is_traced_again_not_truncated(room):
    tracer = Tracer(build_tree(room.grid, "bvh"))
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 16, 16)
    traced = tracer.traced_pass(view, FrameOptions("primary"))
    ample = traced.run(0, traced.n_items, pool_chunks=chunks_needed([4096] * traced.n_items)).compact()[0]
    # Only each lane's first chunk: every lane longer than one chunk runs out.
    short = traced.run(0, traced.n_items, pool_chunks=traced.n_items)
    assert short.lengths.max() > CHUNK
    np.testing.assert_array_equal(short.lengths, ample.lengths)
    for lane in range(traced.n_items):
        np.testing.assert_array_equal(short.lane(lane), ample.lane(lane))
    # Bounded: only the first work-groups whose chunks fit come back, the same traces.
    group = 64
    per_group = np.maximum(-(-ample.lengths // (CHUNK - 1)), 1).reshape(-1, group).sum(axis=1)
    limit = int(per_group[:2].sum())
    part = traced.run(0, traced.n_items, pool_chunks=traced.n_items, max_chunks=limit)
    assert len(part) == 2 * group < traced.n_items
    for lane in range(len(part)):
        np.testing.assert_array_equal(part.lane(lane), ample.lane(lane))


def chunked(events, rng):
    """The lanes' ``events`` ((n, 2) uint32 each) in a pool laid out as the kernel lays it: first chunks in lane
    order, later chunks in a shuffled order."""
    lengths = np.array([len(ev) for ev in events])
    extra = np.maximum(-(-lengths // (CHUNK - 1)) - 1, 0)
    order = rng.permutation(int(extra.sum())) + len(lengths)
    pool = np.zeros((chunks_needed(lengths) * CHUNK, 2), dtype=np.uint32)
    k = 0
    for lane, ev in enumerate(events):
        slot = lane * CHUNK
        for e in range(len(ev)):
            if slot % CHUNK == CHUNK - 1:
                pool[slot] = (order[k], 0)
                slot = order[k] * CHUNK
                k += 1
            pool[slot] = ev[e]
            slot += 1
    return LaneTraces(pool, np.arange(len(lengths)) * CHUNK, lengths, CHUNK)


def test_chunked_traces_read_as_their_contiguous_copy():
    rng = np.random.default_rng(5)
    lengths = rng.integers(0, 4 * CHUNK, 50)
    lengths[:3] = [0, CHUNK - 1, CHUNK]
    events = [rng.integers(0, 1 << 32, (n, 2), dtype=np.uint64).astype(np.uint32) for n in lengths]
    traces = chunked(events, rng)
    compact, begin = traces.compact()
    np.testing.assert_array_equal(compact.pool, np.concatenate(events))
    np.testing.assert_array_equal(np.diff(begin), lengths)
    for lane, ev in enumerate(events):
        np.testing.assert_array_equal(traces.lane(lane), ev)
    expected = np.zeros((len(lengths), 256), dtype=np.int32)
    for lane, ev in enumerate(events):
        np.add.at(expected[lane], ev[:, 0] & 0xFF, 1)
    np.testing.assert_array_equal(traces.block_counts(256), expected)
    # Concatenated, chunked and compact parts (a compact one taken as it is, a slice of one copied) hold the
    # lanes' events in order.
    assert compact.is_compact() and not traces.is_compact() and not compact.lanes(1, 3).is_compact()
    joined = LaneTraces.concatenate([traces.lanes(2, 5), compact, compact.lanes(1, 3)])
    assert joined.is_compact()
    np.testing.assert_array_equal(joined.pool, np.concatenate(events[2:5] + events + events[1:3]))


@pytest.mark.parametrize("sector_bytes", [32, 64])
def test_decoded_words_hold_each_events_block_its_lanes_next_block_and_the_sectors_it_reads(sector_bytes):
    rng = np.random.default_rng(sector_bytes)
    lengths = rng.integers(0, 3 * CHUNK, 40)
    lengths[:3] = [0, 1, CHUNK]
    events = [np.stack([rng.integers(0, len(CFG.names), n), rng.integers(0, 1 << 32, n, dtype=np.uint64)],
                       axis=1).astype(np.uint32) for n in lengths]
    base, unit = np.array([0, 1 << 33]), np.array([36, 2])
    bytes_ = np.array([36 if n == "interior" else CFG.memory_bytes.get(n, 0) for n in CFG.names])
    graph = GraphArrays.of(CFG)
    words = TraceArrays.of(chunked(events, rng), graph, MemoryLayout(base, unit, bytes_, sector_bytes).checked())
    assert words.start.tolist() == np.r_[0, np.cumsum(lengths)[:-1]].tolist()
    for lane, ev in enumerate(events):
        got = words.code[words.start[lane]:words.start[lane] + lengths[lane]]
        for e, (block, index) in enumerate(ev.tolist()):
            after = ev[e + 1, 0] if e + 1 < len(ev) else len(CFG.names)
            m = CFG.memory[block]
            if m >= 0:
                first = int(base[m]) + index * int(unit[m])
                last = first + int(bytes_[block]) - 1
                sectors, high = last // sector_bytes - first // sector_bytes + 1, first // sector_bytes
            else:
                sectors, high = 0, index
            w = int(got[e])
            assert (w & 0xFF, w >> 8 & 0xFF, w >> 16 & 0xF, w >> 20) == (block, after, sectors, high), (lane, e)


@pytest.mark.parametrize("warp0", [0, 3])
def test_an_event_of_no_block_of_the_graph_is_a_trace_error_naming_its_lane(warp0):
    blocks, lengths = random_walks(6, seed=9)
    blocks[4, lengths[4] // 2] = len(CFG.names) + 3
    bytes_ = np.zeros(len(CFG.names), dtype=np.int64)
    with pytest.raises(TraceError, match=f"lane {4 + 4 * warp0}: an event of block {len(CFG.names) + 3},"):
        simulate_warps(as_traces(blocks, lengths), 4, CFG, MemoryLayout([0, 0], [1, 1], bytes_, 32), warp0=warp0)


def test_a_read_that_may_span_more_sectors_than_a_word_counts_is_refused():
    bytes_ = np.where(np.array(CFG.names) == "interior", 15 * 32, 0)
    blocks, lengths = random_walks(4, seed=2)
    with pytest.raises(ValueError, match="may span more than 15 sectors of 32 B"):
        simulate_warps(as_traces(blocks, lengths), 4, CFG, MemoryLayout([0, 0], [1, 1], bytes_, 32))


def test_an_array_pool_lends_disjoint_arrays_and_lends_memory_given_back_again():
    pool = ArrayPool()
    a, b = pool.empty((100, 2), np.int64), pool.empty(300, np.int16)
    assert a.shape == (100, 2) and a.dtype == np.int64 and b.shape == (300,) and pool.lent == 2
    a[:] = 1
    b[:] = 2
    assert (a == 1).all() and not np.shares_memory(a, b)
    pool.give_back(a)
    # The smallest buffer given back that is large enough (with its eighth more): a's 1800 bytes for 1000, none
    # for 4000.
    c, d = pool.empty(1000, np.uint8), pool.empty(4000, np.uint8)
    assert np.shares_memory(c, a) and not np.shares_memory(d, a) and not np.shares_memory(c, b)
    pool.give_back(b, c, d)
    # Three lent at most at once: three kept, all lent again, the largest first.
    e, f, g = pool.empty(4000, np.uint8), pool.empty(1500, np.uint8), pool.empty(600, np.uint8)
    assert pool.lent == 3 and np.shares_memory(e, d) and np.shares_memory(f, a) and np.shares_memory(g, b)
    h = pool.empty(10, np.uint8)
    pool.give_back(e, f, g, h)
    # Four lent at once now: of five buffers given back, the smallest (h's, then i's) is not kept.
    i = pool.empty(10, np.uint8)
    j = pool.empty(10_000, np.uint8)
    assert np.shares_memory(i, h)
    pool.give_back(i, j)
    assert pool.lent == 0
    kept = [pool.empty(n, np.uint8) for n in (10_000, 4000, 1500, 600, 10)]
    assert np.shares_memory(kept[0], j) and np.shares_memory(kept[1], d) and np.shares_memory(kept[2], a)
    assert np.shares_memory(kept[3], b) and not np.shares_memory(kept[4], h)


def test_a_frame_cut_into_many_batches_counts_and_hits_as_one_batch(room):
    # Small batches lend the step buffers given back by the batches before (simt.run's ArrayPool).
    kw = dict(spp=3, image=(32, 24))
    many = simulate(room, "bvh", "ao", [16, 64], batch_items=128, **kw)
    one = simulate(room, "bvh", "ao", [16, 64], batch_items=1 << 20, **kw)
    for a, b in zip(many, one):
        for key in ("events", "steps", "efficiency", "efficiency_unweighted", "lines", "l1_hit_rate", "l2_hit_rate",
                    "resident_warps_mean", "block_steps", "block_lanes"):
            assert a[key] == b[key], key


def test_a_simulated_frame_writes_datasets_pandas_reads(room, tmp_path):
    widths = [1, 16, 64, 96]
    rows = simulate(room, "octree", "ao", widths, out=tmp_path, spp=2, image=(24, 16), lane_events="0,1",
                          batch_items=128, step_datasets=True)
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
    unit = buffer_units(build_tree(room.grid, "octree"))
    memory = events["buffer"] >= 0
    assert memory.any()
    np.testing.assert_array_equal(events["offset"][memory], events["index"][memory] * unit[events["buffer"][memory]])
    assert len(columns(tmp_path / "cache_trace")["line"]) > 0
    assert columns(tmp_path / "cfg")["name"].tolist() == list(CFG.names)
    assert sorted(columns(tmp_path / "summary")["width"]) == widths
    part = next((tmp_path / "warp_steps").glob("**/*.parquet"))
    meta = pq.read_schema(part).metadata
    assert json.loads(meta[b"voxtrace.format"]) == "warp_steps"
    assert json.loads(meta[b"voxtrace.format_version"]) == VERSION


@pytest.mark.parametrize("loop", LOOPS)
def test_every_loop_variant_simulates_a_frame_issuing_every_event_once(room, tmp_path, loop):
    widths = [1, 16, 64, 128]
    rows = simulate(room, "bvh", "ao", widths, out=tmp_path, spp=3, image=(24, 16), batch_items=128,
                          step_datasets=True, loop=loop)
    cfg = kernel_cfg(loop)
    assert columns(tmp_path / "cfg")["name"].tolist() == list(cfg.names)
    steps = columns(tmp_path / "warp_steps")
    for row in rows:
        assert row["loop"] == loop and row["weights"] == "gfx701"
        mine = steps["width"] == row["width"]
        # Whichever lane the replay dealt an event to, it is issued once.
        assert steps["active"][mine].sum() == row["events"] == sum(row["block_lanes"])
        assert mine.sum() == row["steps"]
    # Every ray (3 per pixel with a primary hit) started once, in every variant; with persistent threads each
    # lane also fetched once more than it took rays, finding the queue empty.
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 24, 16)
    primary = Tracer(build_tree(room.grid, "bvh")).trace(view, FrameOptions("primary"), repeats=0).primary_voxel
    n_rays = 3 * int((primary[:, 0] >= 0).sum())
    for row in rows:
        assert row["block_lanes"][cfg.block("sample")] == n_rays
        if "fetch" in cfg.names:
            assert row["block_lanes"][cfg.block("fetch")] == n_rays + row["lanes"]
    assert rows[0]["efficiency"] == 1.0


def test_persistent_threads_need_widths_that_tile_the_work_group_before_anything_is_traced(room, tmp_path):
    with pytest.raises(InputError, match="SIMD width 48: persistent threads share a work-group's queue of 64"):
        simulate(room, "bvh", "ao", [32, 48], out=tmp_path, spp=2, image=(8, 8), loop="persistent")
    assert not any(tmp_path.iterdir())


def columns(path):
    """A Hive-partitioned dataset as numpy columns (partition keys included)."""
    table = pq.read_table(path)
    return {name: np.asarray(table.column(name).to_pylist()) for name in table.column_names
            if name not in ("mask", "mask_wide", "successors", "successor_weights")}


def test_a_summary_row_has_exactly_the_columns_simt_datasets_describes(room):
    from simt.datasets import REPACK_COLUMNS, SUMMARY_COLUMNS

    plain = simulate(room, "bvh", "primary", [32], image=(16, 8))[0]
    assert list(plain) == list(SUMMARY_COLUMNS)
    repacked = simulate(room, "bvh", "primary", [32], image=(16, 8), repack=2)[0]
    assert set(repacked) == set(SUMMARY_COLUMNS) | set(REPACK_COLUMNS)


def test_summaries_of_whole_sampled_and_re_packed_runs_in_one_folder_read_as_one_table(room, tmp_path):
    # Their values differ in kind (a whole frame lists no sampled units, a re-packed run's L2 bytes are nan), yet
    # each file has the types simt.datasets declares, so a reader merges them: the whole frame's file first.
    from simt.datasets import REPACK_COLUMNS, SUMMARY_COLUMNS

    simulate(room, "bvh", "ao", [32], out=tmp_path, spp=2, image=(16, 8))
    simulate(room, "bvh", "primary", [32], out=tmp_path, image=(32, 16), sample=0.5)
    simulate(room, "bvh", "shadow", [32], out=tmp_path, image=(16, 8), repack=2)
    types = {name: kind for name, (kind, _) in {**SUMMARY_COLUMNS, **REPACK_COLUMNS}.items()}
    files = sorted((tmp_path / "summary").rglob("*.parquet"))
    assert len(files) == 3
    for path in files:
        schema = pq.read_schema(path)
        assert {name: schema.field(name).type for name in schema.names} == {name: types[name] for name in schema.names}
    table = pq.read_table(tmp_path / "summary")
    listed = dict(zip(table.column("rays").to_pylist(), map(len, table.column("sampled_units").to_pylist())))
    assert listed["ao"] == listed["shadow"] == 0 < listed["primary"] and len(listed) == 3


@pytest.mark.parametrize("sample", [1.0, 0.4])
def test_widths_replayed_together_give_each_width_alone_to_the_byte(room, tmp_path, sample):
    # The widths share one thread pool (their warps, counts and cache models interleaved): each width's figures
    # and datasets are those of a run of that width alone.
    widths = [16, 32, 64]
    kw = dict(spp=4, image=(64, 48), batch_items=640, sample=sample)
    together = simulate(room, "kd", "ao", widths, out=tmp_path / "all", **kw)
    for w, row in zip(widths, together):
        (alone,) = simulate(room, "kd", "ao", [w], out=tmp_path / f"w{w}", **kw)
        # (compared as text: the efficiency of a block never run is nan, which equals nothing)
        assert repr(sorted((k, v) for k, v in row.items() if "seconds" not in k)) == \
            repr(sorted((k, v) for k, v in alone.items() if "seconds" not in k))
        for name in ("warps", "blocks", "units") if sample < 1 else ("warps", "blocks"):
            mine = sorted((tmp_path / "all" / name).rglob(f"width={w}/*.parquet"))
            theirs = sorted((tmp_path / f"w{w}" / name).rglob(f"width={w}/*.parquet"))
            assert [p.read_bytes() for p in mine] == [p.read_bytes() for p in theirs] and mine


@pytest.mark.parametrize("in_order", [True, False])
def test_warps_rows_count_as_numpy_does(in_order):
    # The warps dataset's grouping: a replay's steps come warp by warp (one pass), re-packed ones need not.
    rng = np.random.default_rng(3)
    warp = np.repeat(rng.choice(1000, 40, replace=False), rng.integers(1, 60, 40)).astype(np.int64)
    warp = np.sort(warp) if in_order else warp
    active = rng.integers(0, 33, len(warp)).astype(np.int32)
    ids, index = _warp_index(warp)
    want_ids, want_index = np.unique(warp, return_inverse=True)
    assert np.array_equal(ids, want_ids) and np.array_equal(index, want_index)
    hist = np.zeros((len(ids), 33), np.int32)
    np.add.at(hist, (index, active), 1)
    assert np.array_equal(_active_histogram(index, active, len(ids), 32), hist)
