"""Warps replayed from per-lane block traces with a reconvergence stack (numba).

A lane is a work-item; warp ``k`` of width ``W`` holds the lanes ``kW ...
kW+W-1`` of the batch (a last, partial warp has its missing lanes inactive).
Each warp keeps a stack of (pc, reconvergence pc, active mask) entries, as
GPGPU-Sim models pre-Volta GPUs:

* the top entry runs its block ``pc`` for its active lanes (one *step*);
  every active lane must have ``pc`` as its next event;
* if all of them continue to one block, ``pc`` becomes that block;
* if they diverge, the entry's ``pc`` becomes the branch's immediate
  post-dominator ``r`` (an entry whose reconvergence pc already is ``r`` is
  replaced instead of kept), and one entry per target other than ``r`` is
  pushed with reconvergence pc ``r``; targets are pushed in descending block
  id, so **the path to the lowest block id runs first**;
* an entry whose ``pc`` reaches its reconvergence pc is popped.

Persistent-thread traces (a ``fetch`` block) are dealt again: see
:func:`simulate_warps`.

A lane whose trace has ended is at the virtual exit block, which
post-dominates every block.  A transition missing from the control-flow graph
is an error (:class:`TraceError`).
"""

from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np

from accel.util.errors import InputError, OptionError
from traversal.cfg import SUCCESSOR_COLUMNS
from traversal.lane_maps import get_lane_map

from .reconvergence import (GraphArrays, LanePositions, TraceArrays, TraceError, Turns, WarpTable, WorkQueues,
                            give_back_steps, new_stacks, open_stack, own_warps, run_turns, step_buffers, step_scratch,
                            trimmed, word_block, word_index, word_next)


MAX_WIDTH = 1024


def check_width(width):
    """Validate a SIMD width, raising :class:`InputError` unless it is in 1..1024."""
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or not 1 <= width <= MAX_WIDTH:
        raise InputError(f"SIMD width {width!r} is outside 1..{MAX_WIDTH}")
    return int(width)


def check_persistent_width(width, work_group, loop="persistent"):
    """Validate a SIMD width for persistent threads (loop variant ``loop``), whose queue is a work-group's
    (``work_group`` lanes): :class:`OptionError` unless the width divides the work-group or is a multiple of it."""
    if work_group % width and width % work_group:
        raise OptionError("{loop} {variant}: SIMD width {width}: persistent threads share a work-group's queue of "
                          "{lanes} lanes, so the width must divide {lanes} or be a multiple of it",
                          variant=loop, width=width, lanes=work_group)
    return width


@nb.njit(cache=True, nogil=True)
def _simulate(traces, width, graph, memory, warp0, set_warps, queues, steps):
    """Replay every warp of a persistent-threads batch (``traces``: :class:`~simt.reconvergence.TraceArrays`),
    warps from ``warp0``, into ``steps`` (:func:`~simt.reconvergence.step_buffers`); warps whose lanes run their
    own traces replay in :func:`~simt.reconvergence.own_warps`.

    Warps are replayed ``set_warps`` at a time, taking turns one step each
    (:func:`~simt.reconvergence.run_turns`); the steps are returned warp by
    warp.  Lanes get their events as ``queues`` (a
    :class:`~simt.reconvergence.WorkQueues`) deals them.

    Returns the steps (:func:`~simt.reconvergence.trimmed`) and an error
    triple (lane, from, to) or (-1, ...).
    """
    n_lanes = traces.lengths.shape[0]
    n_warps = (n_lanes + width - 1) // width
    scratch = step_scratch(width, graph.exit_block, memory)
    # Each warp of a set has its own slots and reconvergence stack; each lane of the set its place in its trace.
    table = WarpTable(np.empty((set_warps, width), dtype=np.int64), new_stacks(set_warps, 64, (width + 63) // 64),
                      np.empty(set_warps, dtype=np.int64))
    # The set's warps take turns, one step each (and never park).
    turns = Turns(np.arange(set_warps), True, -1, False, np.zeros(set_warps, dtype=np.bool_))
    left = np.zeros(set_warps * width, dtype=np.int64)
    slot = np.zeros(set_warps * width, dtype=np.int64)
    for w0 in range(0, n_warps, set_warps):
        positions = LanePositions(left, slot, w0 * width)
        set_begin = steps.count[0]
        for g in range(set_warps):
            table.stacks.depth[g] = 0
            if w0 + g < n_warps:
                table.id[g] = warp0 + w0 + g
                for j in range(width):
                    table.lane[g, j] = (w0 + g) * width + j
                open_stack(traces, queues.runs, (w0 + g) * width, n_lanes, width, positions, table.stacks, g,
                           graph.exit_block)
        table, steps, ok = run_turns(traces, graph, queues, positions, table, turns, steps, scratch)
        if not ok:
            break
        if set_warps > 1:
            _by_warp(steps, set_begin, steps.count[0])
    return trimmed(steps), scratch.error


@nb.njit(cache=True)
def _by_warp(steps, a, b):
    """Reorder steps ``a .. b-1`` of ``steps`` (with their lines) warp by warp, each warp's in their order
    (stable)."""
    s_lines, lines = steps.line_start, steps.lines
    order = np.argsort(steps.warp[a:b], kind="mergesort") + a
    warp, block, active, mask = steps.warp[order], steps.block[order], steps.active[order], steps.mask[order]
    successors = steps.successors[order]
    line0 = s_lines[a]
    new_lines = np.empty(s_lines[b] - line0, dtype=np.int64)
    starts = np.empty(b - a + 1, dtype=np.int64)
    starts[0] = line0
    n = 0
    for i in range(b - a):
        s = order[i]
        for x in range(s_lines[s], s_lines[s + 1]):
            new_lines[n] = lines[x]
            n += 1
        starts[i + 1] = line0 + n
    steps.warp[a:b] = warp
    steps.block[a:b] = block
    steps.active[a:b] = active
    steps.mask[a:b] = mask
    steps.successors[a:b] = successors
    s_lines[a:b + 1] = starts
    lines[line0:line0 + n] = new_lines


@nb.njit(cache=True)
def _queues(traces, fetch, sample, group_lanes):
    """The work-groups' queues of rays in a persistent-threads trace (see :func:`simulate_warps`): a fetch
    (block ``fetch``) took a ray where the next event is ``sample``; a queue serves ``group_lanes`` lanes.

    Returns
    -------
    queues : WorkQueues
        Every ray still in its queue.
    error : (2,) int64
        (lane, queue position) of a fetch that breaks the queue (a position
        taken twice, or past the group's rays), else (-1, -1).
    """
    code, start, lengths = traces
    n = len(lengths)
    n_groups = (n + group_lanes - 1) // group_lanes
    runs = lengths.copy()
    tail_slot = np.zeros(n, dtype=np.int64)
    tail_len = np.zeros(n, dtype=np.int64)
    counts = np.zeros(n_groups + 1, dtype=np.int64)
    # The rays of each group, and each lane's first and last fetch.
    for lane in range(n):
        for e in range(lengths[lane]):
            word = code[start[lane] + e]
            if word_block(word) == fetch:
                if runs[lane] == lengths[lane]:
                    runs[lane] = e + 1
                if e + 1 < lengths[lane]:
                    tail_slot[lane] = start[lane] + e + 1
                    tail_len[lane] = lengths[lane] - e - 1
                    if word_next(word) == sample:
                        counts[lane // group_lanes + 1] += 1
                else:
                    tail_len[lane] = 0
    queue_first = np.cumsum(counts)
    queue_slot, queue_len, error = _place_rays(traces, fetch, sample, group_lanes, queue_first)
    return WorkQueues(fetch, group_lanes, runs, tail_slot, tail_len, queue_first, queue_slot, queue_len,
                      queue_first[:-1].copy()), error


@nb.njit(cache=True)
def _place_rays(traces, fetch, sample, group_lanes, queue_first):
    """The rays of :func:`_queues` at their queue positions (``queue_first``: where each group's start).

    Returns the index of each ray's first word and its events (see
    :class:`WorkQueues`), and the error of :func:`_queues`.
    """
    code, start, lengths = traces
    queue_slot = np.full(queue_first[-1], -1, dtype=np.int64)
    queue_len = np.zeros(queue_first[-1], dtype=np.int64)
    error = np.full(2, -1, dtype=np.int64)
    # Each ray at its queue position, its length once the next fetch is found.
    for lane in range(len(lengths)):
        at = -1
        for e in range(lengths[lane]):
            word = code[start[lane] + e]
            if word_block(word) != fetch:
                continue
            if at >= 0:
                queue_len[at] = e - queue_len[at]
                at = -1
            if e + 1 < lengths[lane] and word_next(word) == sample:
                q = lane // group_lanes
                # A fetch reads no memory: its word holds its queue position.
                k = word_index(word)
                if k >= queue_first[q + 1] - queue_first[q] or queue_slot[queue_first[q] + k] >= 0:
                    error[0], error[1] = lane, k
                    return queue_slot, queue_len, error
                at = queue_first[q] + k
                queue_slot[at] = start[lane] + e + 1
                queue_len[at] = e
        if at >= 0:
            # A ray whose trace ends without a fetch after it: it runs to the end of the trace.
            queue_len[at] = lengths[lane] - 1 - queue_len[at]
    return queue_slot, queue_len, error


@nb.njit(cache=True)
def _line_index(line_start, idx):
    """The lines of steps ``idx`` in order, and where each step's lines start among them."""
    start = np.empty(len(idx) + 1, dtype=np.int64)
    start[0] = 0
    for k in range(len(idx)):
        start[k + 1] = start[k] + line_start[idx[k] + 1] - line_start[idx[k]]
    out = np.empty(start[-1], dtype=np.int64)
    for k in range(len(idx)):
        base = line_start[idx[k]]
        for q in range(start[k + 1] - start[k]):
            out[start[k] + q] = base + q
    return out, start


class WarpSteps:
    """The steps of some warps at one width.

    Attributes
    ----------
    warp : (S,) int64
        Global warp index of each step.
    block : (S,) int16
    active : (S,) int32
        Active lanes of the step.
    mask : (S, ceil(W/64)) uint64
        Active-lane mask, lane ``j`` at bit ``j % 64`` of word ``j // 64``.
    line_start : (S+1,) int64
        Steps' ranges in ``lines``.
    lines : (M,) int64
        Distinct sectors (byte address // sector size) each memory step
        requested, coalesced; the caches map a sector to its line.
    successors : (S, D) int16
        Per step, the lanes that go on to each successor of its block, in
        the columns of :meth:`traversal.cfg.ControlFlowGraph.successor_columns`;
        zeros for steps made without them (by hand), which then weigh no edge.
    """

    def __init__(self, warp, block, active, mask, line_start, lines, successors=None):
        if successors is None:
            successors = np.zeros((len(block), SUCCESSOR_COLUMNS), np.int16)
        self.warp = warp
        self.block = block
        self.active = active
        self.mask = mask
        self.line_start = line_start
        self.lines = lines
        self.successors = successors

    def __len__(self):
        return len(self.block)

    @classmethod
    def empty(cls, width):
        """No steps, at SIMD width ``width``."""
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int16), np.zeros(0, np.int32),
                   np.zeros((0, (width + 63) // 64), np.uint64), np.zeros(1, np.int64), np.zeros(0, np.int64))

    def take(self, keep):
        """The steps where ``keep`` (S,) bool is set, in order, with their lines."""
        return self.select(np.flatnonzero(keep))[0]

    def select(self, idx):
        """The steps ``idx`` (int array, ascending), with their lines; and the indices of those lines here."""
        line_idx, line_start = _line_index(self.line_start, idx)
        return WarpSteps(self.warp[idx], self.block[idx], self.active[idx], self.mask[idx], line_start,
                         self.lines[line_idx], self.successors[idx]), line_idx

    @classmethod
    def concatenate(cls, parts):
        """The steps of ``parts`` one after the other."""
        line_start, base = [np.zeros(1, dtype=np.int64)], 0
        for part in parts:
            line_start.append(part.line_start[1:] + base)
            base += len(part.lines)
        return cls(np.concatenate([p.warp for p in parts]), np.concatenate([p.block for p in parts]),
                   np.concatenate([p.active for p in parts]), np.concatenate([p.mask for p in parts]),
                   np.concatenate(line_start), np.concatenate([p.lines for p in parts]),
                   np.concatenate([p.successors for p in parts]))


def simulate_warps(traces, width, cfg, memory, warp0=0, work_group=None):
    """Replay the warps of ``width`` lanes over a batch of lane traces.

    Parameters
    ----------
    traces : traversal.traces.LaneTraces or simt.reconvergence.TraceArrays
        Each lane's events in order, as the traced kernels write them:
        ``block | buffer << 8`` and, for a memory event, the index of the
        element it reads in its buffer; or those decoded for ``cfg`` and
        ``memory`` (:meth:`~simt.reconvergence.TraceArrays.of`), which
        several widths can share.
    width : int
        SIMD width, 1..1024.
    cfg : traversal.cfg.ControlFlowGraph
        The graph of the loop variant that made the traces.
    memory : simt.addresses.MemoryLayout
        Where each memory event reads (its byte addresses computed in 64
        bits), and the sector size its warp's reads coalesce in.
    warp0 : int
        Global index of the batch's first warp.
    work_group : int, optional
        Work-items of a work-group (the launch's local size,
        :attr:`traversal.lane_maps.LaneMap.group_items`; default the default
        lane map's): the scope of a persistent-threads queue.

    Returns
    -------
    WarpSteps

    Raises
    ------
    TraceError
        If a lane's trace leaves the control-flow graph (or has an event
        of no block of it), or a fetch breaks its work-group's queue.
    ValueError
        If the sector size is not a power of two, or a read may span more
        than 15 sectors.
    InputError
        For persistent threads at a width that neither divides the
        work-group nor is a multiple of it.

    Notes
    -----
    Persistent threads (a graph with a ``fetch`` block): which lane traces
    which ray is decided by timing, so the tracing device's assignment (on
    a CPU, where a work-group's work-items run one after the other, the
    first takes every ray) is not replayed.  Each fetch event records its
    position in the work-group's queue, and a ray's events run from the
    fetch that took it to the next fetch; the replay deals the rays again:
    a lane at a fetch step takes the queue's next ray, lanes of a step in
    lane order, or, if none is left, goes on with the events that followed
    its own last fetch (to its end).  The warps of a work-group share
    its queue, so they are replayed together, taking turns one step each
    (equal issue rates: a model of the warp scheduler).
    """
    replay = WarpReplay(traces, width, cfg, memory, warp0, work_group)
    if replay.n_chunks == 1:
        return replay.steps([replay.chunk(0)])
    with ThreadPoolExecutor(replay.n_chunks) as executor:
        return replay.steps(list(executor.map(replay.chunk, range(replay.n_chunks))))


class WarpReplay:
    """:func:`simulate_warps` in parts: the batch's warps in ``n_chunks`` runs of whole warp sets, which
    replay independently (:meth:`chunk`, on any thread: the core releases the GIL), and their steps joined
    (:meth:`steps`).  The parameters are :func:`simulate_warps`'s; ``chunks`` is at most how many runs (default
    numba's threads), each of at least 64 sets.  With ``pool`` (an :class:`accel.util.arrays.ArrayPool`) the
    runs' step buffers are its, and :meth:`give_back` returns them once nothing reads the steps.
    """

    def __init__(self, traces, width, cfg, memory, warp0=0, work_group=None, chunks=None, pool=None):
        self.pool, self.lent = pool, []
        self.width = width = check_width(width)
        self.memory = memory.checked()
        self.graph = GraphArrays.of(cfg)
        self.traces = traces = TraceArrays.of(traces, self.graph, self.memory, lane0=warp0 * width)
        self.n_lanes = n_lanes = len(traces.lengths)
        n_warps = -(-n_lanes // width)
        self.cfg, self.warp0 = cfg, warp0
        self.fetch = fetch = cfg.block("fetch") if "fetch" in cfg.names else -1
        self.work_group = work_group = get_lane_map().group_items if work_group is None else int(work_group)
        self.set_warps = 1
        if fetch >= 0:
            if self.graph.buffer[fetch] >= 0:
                # A fetch's word holds its queue position only where it reads no memory (TraceArrays).
                raise ValueError(f"the fetch block of {cfg.loop!r} reads memory: its words hold no queue position")
            check_persistent_width(width, work_group)
            if warp0 * width % work_group:
                raise ValueError(f"warp {warp0} of {width} lanes does not start a work-group")
            self.set_warps = max(1, work_group // width)
        n_sets = -(-n_warps // self.set_warps)
        self.n_chunks = max(1, min(nb.get_num_threads() if chunks is None else chunks, n_sets // 64))
        self.bounds = [min(n_sets * k // self.n_chunks * self.set_warps, n_warps) for k in range(self.n_chunks + 1)]

    def chunk(self, k):
        """Replay run ``k`` of the warps: the result of :func:`~simt.reconvergence.own_warps` (or, for persistent
        threads, :func:`_simulate`), and (lane, position) of a broken queue."""
        width, bounds = self.width, self.bounds
        a, b = bounds[k] * width, min(bounds[k + 1] * width, self.n_lanes)
        batch = self.traces.lanes(a, b)
        steps = step_buffers(width, batch, self.memory, self.pool)
        if self.pool is not None:
            self.lent.append(steps)
        if self.fetch < 0:
            return own_warps(batch, width, self.graph, self.memory, int(self.warp0 + bounds[k]), steps), None
        queues, error = _queues(batch, self.fetch, self.cfg.block("sample"), self.work_group)
        if error[0] >= 0:
            return None, (a + error[0], error[1])
        return _simulate(batch, width, self.graph, self.memory, int(self.warp0 + bounds[k]), self.set_warps,
                         queues, steps), None

    def give_back(self):
        """Give the runs' step buffers back to the pool: the steps (:meth:`steps`) may no longer be read."""
        for steps in self.lent:
            give_back_steps(self.pool, steps)
        self.lent = []

    def steps(self, parts):
        """The :class:`WarpSteps` of the runs' results ``parts`` (in run order); :class:`TraceError` where a lane
        left the graph or a fetch broke its queue."""
        width, warp0 = self.width, self.warp0
        for k, (part, bad_fetch) in enumerate(parts):
            if bad_fetch is not None:
                lane, position = bad_fetch
                raise TraceError(f"lane {warp0 * width + lane}: a fetch of queue position {position}, taken twice "
                                 "or past its work-group's rays")
            error = part[1]
            if error[0] >= 0:
                names = self.cfg.names + ("(end of trace)",)
                raise TraceError(f"lane {(warp0 + self.bounds[k]) * width + error[0]}: {names[error[1]]} -> "
                                 f"{names[error[2]]} is not an edge of the control-flow graph (or the lane is not "
                                 "where its warp is)")
        if len(parts) == 1:
            # One run's steps are its buffers' own: no copy.
            return WarpSteps(*parts[0][0][0])
        return WarpSteps.concatenate([WarpSteps(*part[0]) for part, _ in parts])
