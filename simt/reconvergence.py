"""The reconvergence (SIMT) stacks of warps and the buffers their steps go to: the replay both simulators share (numba).

:mod:`simt.warps` replays static warps and :mod:`simt.repack` warps that
exchange lanes at the loop head; both run their warps by the stack rules of
:mod:`simt.warps`'s docstring, here:

* :class:`TraceArrays`: a batch's traces decoded once, for every width, into
  a word per event (its block, its lane's next block, its sectors);
* :func:`own_warps`: warps whose lanes each run their own trace, one warp
  after the other;
* :func:`open_stack`: a warp's one entry, its lanes at the start of their
  traces;
* :func:`run_turns`: warps taking turns, one step each, until their stacks
  are empty or one parks at the loop head (:class:`Turns`).  A step runs
  lane by lane (its event, its sectors, its next block, or at a fetch the
  next ray of a work-group's queue: :class:`WorkQueues`), is recorded in
  :class:`StepBuffers`, and leaves the stack as the rules say.

The arrays travel in named tuples, and the loop takes them out once: numba
(0.68) counts the references to an array taken from a tuple, or held in a
tuple that is passed or reassigned, at every step, which doubled the
replay's time; it prunes those of plain arrays in a function with a single
return.  For the same reason the two loops each record their steps and
move their stacks in code of their own: as helpers that took the step's
arrays, even ones numba inlined, those cost a third of a replay (the
helper that adds a lane's sectors, :func:`_add_sectors`, measured no
cost).  A mask is words of 64 slots, slot
``j`` at bit ``j % 64`` of word ``j // 64``; a warp's slot table
(:class:`WarpTable`) says which lane each slot holds.
"""

from typing import NamedTuple

import numba as nb
import numpy as np

from accel.util.arrays import grow
from accel.util.bits import popcount, prefetch, trailing_zeros
from traversal.cfg import SUCCESSOR_COLUMNS
from traversal.traces import event_words, next_event_slot

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


class TraceError(ValueError):
    """A lane's trace does not follow the kernel's control-flow graph."""


class TraceArrays(NamedTuple):
    """The lane traces of a batch as the replays read them: each event decoded once into one word
    (:meth:`of`), a lane's events contiguous.

    Attributes
    ----------
    code : (N,) int64
        Per event: its block (bits 0-7), the block of the lane's next event
        or the virtual exit after its last (bits 8-15), the sectors it reads
        (bits 16-19) and, from bit 20, the first of them, or where it reads
        none its index word (a fetch's queue position).
    start : (L,) int64
        Index in ``code`` of each lane's first event.
    lengths : (L,) int64
        Events per lane.
    """

    code: np.ndarray
    start: np.ndarray
    lengths: np.ndarray

    @classmethod
    def of(cls, traces, graph, memory, executor=None, parts=1, lane0=0):
        """The events of ``traces`` (a :class:`traversal.traces.LaneTraces`) decoded for the graph ``graph``
        (:class:`GraphArrays`) and the sectors of ``memory`` (a :class:`simt.addresses.MemoryLayout` already
        ``checked()``), in ``parts`` runs of about as many events on ``executor`` where given.  A
        :class:`TraceArrays` is returned as it is: the caller decoded it for this graph and memory.

        Every width replays a batch from the same words, so that a lane's
        next block and an event's sectors, found here, are found once per
        batch rather than once per width (a third of a replay's work per
        lane).  Raises :class:`TraceError` for an event of no block of the
        graph, naming its lane as the frame's (``lane0`` plus its index
        here, or ``lane0[index]`` where ``lane0`` is an array), and
        ValueError where a read may span more sectors, or a graph has more
        blocks, than a word holds.
        """
        if isinstance(traces, TraceArrays):
            return traces
        if sectors_per_read(memory) > _SECTORS_MASK:
            raise ValueError(f"a read of {memory.block_bytes.max()} B may span more than {_SECTORS_MASK} sectors "
                             f"of {memory.sector_bytes} B")
        if graph.exit_block > _BLOCK_MASK:
            raise ValueError(f"a graph of {graph.exit_block} blocks: the replay takes at most {_BLOCK_MASK}")
        lengths = np.asarray(traces.lengths, dtype=np.int64)
        start = np.zeros(len(lengths), dtype=np.int64)
        np.cumsum(lengths[:-1], out=start[1:])
        code = np.empty(int(lengths.sum()), dtype=np.int64)
        args = (traces.pool, np.asarray(traces.start, dtype=np.int64), lengths, int(traces.chunk), start, code,
                graph.buffer, graph.exit_block, memory)
        parts = max(parts, 1) if executor is not None else 1
        # Runs of lanes of about as many events: lanes range from a few events to thousands.
        total = int(lengths.sum())
        bounds = np.searchsorted(start, [total * k // parts for k in range(parts)]).tolist() + [len(lengths)]
        runs = [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a] or [(0, 0)]
        bad = [_decode(*args, *runs[0])] if len(runs) == 1 else \
            [done.result() for done in [executor.submit(_decode, *args, a, b) for a, b in runs]]
        for lane, block in bad:
            if lane >= 0:
                name = lane0[lane] if np.ndim(lane0) else lane0 + lane
                raise TraceError(f"lane {name}: an event of block {block}, which the control-flow graph of "
                                 f"{graph.exit_block} blocks does not have")
        return cls(code, start, lengths)

    def lanes(self, a, b):
        """Lanes ``a .. b-1``, sharing the words."""
        return TraceArrays(self.code, self.start[a:b], self.lengths[a:b])


_BLOCK_MASK, _SECTORS_MASK = 0xFF, 0xF
_NEXT_SHIFT, _SECTORS_SHIFT, _INDEX_SHIFT = 8, 16, 20


@nb.njit(cache=True, inline="always")
def word_block(word):
    """The block of an event's word (:class:`TraceArrays`)."""
    return word & _BLOCK_MASK


@nb.njit(cache=True, inline="always")
def word_next(word):
    """The block after an event's word: its lane's next event's, or the virtual exit."""
    return word >> _NEXT_SHIFT & _BLOCK_MASK


@nb.njit(cache=True, inline="always")
def word_index(word):
    """An event's first sector, or where it reads none its index word."""
    return word >> _INDEX_SHIFT


@nb.njit(cache=True, nogil=True)
def _decode(pool, pool_start, lengths, chunk, start, code, buffer, exit_block, memory, a, b):
    """Lanes ``a .. b-1`` of a pool's traces (:class:`traversal.traces.LaneTraces`' arrays) into ``code`` from
    ``start`` (see :class:`TraceArrays`); ``buffer`` is each block's buffer (-1: none).  Returns (lane, block)
    of the first event of no block of the graph, which stops it, else (-1, -1)."""
    events = event_words(pool)
    addr_base, addr_unit, block_bytes, sector_bytes = memory
    shift = 0
    while (1 << shift) < sector_bytes:
        shift += 1
    for lane in range(a, b):
        n = lengths[lane]
        if n == 0:
            continue
        here, out = pool_start[lane], start[lane]
        event = events[np.uint64(here)]
        for e in range(n):
            block = np.int64(event & 0xFF)
            if block >= exit_block:
                return lane, block
            after, to = event, exit_block
            if e + 1 < n:
                here = next_event_slot(events, here, chunk)
                after = events[np.uint64(here)]
                to = np.int64(after & 0xFF)
            word = block | to << _NEXT_SHIFT
            mem = buffer[block]
            if mem < 0:
                word |= np.int64(event >> 32) << _INDEX_SHIFT
            else:
                # The event holds an element index: scaled in 64 bits, it stays right past 4 GiB.  A read may cross
                # sectors (a 36 B node spans up to three of 32 B).
                first = addr_base[mem] + np.int64(event >> 32) * addr_unit[mem]
                last = first + block_bytes[block] - 1
                word |= ((last >> shift) - (first >> shift) + 1) << _SECTORS_SHIFT | (first >> shift) << _INDEX_SHIFT
            code[out + e] = word
            event = after
    return -1, -1


class GraphArrays(NamedTuple):
    """A kernel's control-flow graph as the replays read it (:class:`traversal.cfg.ControlFlowGraph`).

    Attributes
    ----------
    ipdom : (B+1,) int64
        Immediate post-dominator of each block, the virtual exit's itself.
    edges : (B+1, B+1) bool
        ``edges[a, b]``: block ``b`` may follow block ``a``.
    exit_block : int
        Id of the virtual exit block, ``B``.
    buffer : (B,) int8
        Buffer each block reads (-1: none).
    successor_column : (B+1, B+1) int8
        ``successor_column[a, b]``: where a step of ``a`` counts the lanes
        that go on to ``b`` (:meth:`traversal.cfg.ControlFlowGraph.successor_columns`).
    successors : (B+1, S) int64
        The blocks that may follow each block, ascending, then -1s; ``S`` is
        the most any block has.
    """

    ipdom: np.ndarray
    edges: np.ndarray
    exit_block: int
    buffer: np.ndarray
    successor_column: np.ndarray
    successors: np.ndarray

    @classmethod
    def of(cls, cfg):
        """The arrays of a :class:`traversal.cfg.ControlFlowGraph`."""
        edges = np.asarray(cfg.edges, dtype=bool)
        successors = np.full((len(edges), max(1, edges.sum(axis=1).max())), -1, dtype=np.int64)
        for a in range(len(edges)):
            after = np.flatnonzero(edges[a])
            successors[a, :len(after)] = after
        return cls(cfg.ipdom(), edges, cfg.exit, cfg.memory, cfg.successor_columns(), successors)


class WorkQueues(NamedTuple):
    """How the lanes of a batch get their events (see :func:`simt.warps.simulate_warps`).

    Attributes
    ----------
    fetch : int
        Block id of the fetch of persistent threads, or -1: each lane runs
        its own trace (``runs`` are the lengths, the queues are empty).
    group_lanes : int
        Lanes of a work-group: the scope of a queue.
    runs : (L,) int64
        Events of each lane's own trace up to and including its first fetch
        (all of them where it has none).
    tail_slot, tail_len : (L,) int64
        Each lane's events after its last fetch (the one that found its
        queue empty): the index of the first in :attr:`TraceArrays.code`, and how many.
    queue_first : (G+1,) int64
        Where each work-group's rays start in ``queue_slot`` and ``queue_len``.
    queue_slot, queue_len : (R,) int64
        Per ray, in queue order: the index of its first event's word (the
        one after the fetch that took it) and its events up to and including
        the next fetch.
    queue_next : (G,) int64
        The next ray of each work-group's queue, advanced as lanes take them.
    """

    fetch: int
    group_lanes: int
    runs: np.ndarray
    tail_slot: np.ndarray
    tail_len: np.ndarray
    queue_first: np.ndarray
    queue_slot: np.ndarray
    queue_len: np.ndarray
    queue_next: np.ndarray

    @classmethod
    def own_traces(cls, lengths, group_lanes):
        """No queues: each of the lanes of ``lengths`` runs its whole trace."""
        none = np.zeros(0, np.int64)
        return cls(-1, group_lanes, lengths, none, none, np.zeros(1, np.int64), none, none, none)


class StepBuffers(NamedTuple):
    """A replay's steps so far, with room to grow (every array has at least as many rows as it holds).

    Attributes
    ----------
    warp : (cap,) int64
        Warp of each step.
    block : (cap,) int16
    active : (cap,) int32
        Active lanes of each step.
    mask : (cap, n_words) uint64
        Active slots of each step.
    line_start : (cap+1,) int64
        Step ``s``'s sectors are ``lines[line_start[s]:line_start[s+1]]``; ``line_start[0]`` is 0.
    lines : (M,) int64
        The steps' distinct sectors, each step's ascending.
    successors : (cap, D) int16
        Per step, the lanes that go on to each successor of its block (in
        the columns of :attr:`GraphArrays.successor_column`).
    count : (1,) int64
        The steps recorded.
    """

    warp: np.ndarray
    block: np.ndarray
    active: np.ndarray
    mask: np.ndarray
    line_start: np.ndarray
    lines: np.ndarray
    successors: np.ndarray
    count: np.ndarray


class Stacks(NamedTuple):
    """The reconvergence stacks of several warps: entry ``d`` of warp ``g`` at ``[g, d]``.

    Attributes
    ----------
    pc : (n, cap) int64
        Block each entry runs next.
    reconverge : (n, cap) int64
        Its reconvergence pc: the entry is popped when ``pc`` reaches it.
    mask : (n, cap, n_words) uint64
        Its active slots.
    depth : (n,) int64
        Entries of each stack.
    """

    pc: np.ndarray
    reconverge: np.ndarray
    mask: np.ndarray
    depth: np.ndarray


class LanePositions(NamedTuple):
    """Where lanes ``first, first+1, ...`` of a batch stand in their traces; lane ``first + i`` at ``[i]``.

    Attributes
    ----------
    left : (n,) int64
        Events left of the run the lane is on (its own trace, or a ray it took).
    slot : (n,) int64
        Index of its next event's word in :attr:`TraceArrays.code`.
    first : int
        The batch's lane at index 0.
    """

    left: np.ndarray
    slot: np.ndarray
    first: int


class StepScratch(NamedTuple):
    """Room for what one step of up to ``W`` lanes finds, reused step after step.

    Attributes
    ----------
    target_mask : (B+1, n_words) uint64
        The slots going to each block (cleared once the stack has taken them).
    taken : (B+1,) int64
        The blocks taken, ascending.
    sectors : (n,) int64
        The step's distinct sectors, in the order found.
    error : (3,) int64
        (lane, from block, to block) of a lane that left the graph, else -1s.
    hashed, hashed_step : (2^k,) int64
        An open-addressing hash set of the step's sectors, at most half full:
        an entry holds a sector of this step where ``hashed_step`` is the step's
        index, so none is cleared between steps.
    hash_mask : int
        ``2^k - 1``.
    hash_shift : uint64
        ``64 - k``: a sector's slot is the top ``k`` bits of its product with the golden ratio.
    """

    target_mask: np.ndarray
    taken: np.ndarray
    sectors: np.ndarray
    error: np.ndarray
    hashed: np.ndarray
    hashed_step: np.ndarray
    hash_mask: int
    hash_shift: np.uint64


class WarpTable(NamedTuple):
    """Warps in flight, warp ``g`` at ``[g]``: what :func:`run_turns` reads of them.

    Attributes
    ----------
    lane : (n, W) int64
        The lane in each slot (an index of the batch's lanes), or -1.
    stacks : Stacks
        Their reconvergence stacks.
    id : (n,) int64
        The id their steps carry.
    """

    lane: np.ndarray
    stacks: Stacks
    id: np.ndarray


class Turns(NamedTuple):
    """How warps of a :class:`WarpTable` take turns in :func:`run_turns`.

    Attributes
    ----------
    order : (k,) int64
        The warps, in turn order.
    one_step : bool
        A turn is one step, round and round (:mod:`simt.warps`); else each
        warp, in order, runs until its stack is empty or it parks
        (:mod:`simt.repack`).
    park_block : int
        The block a warp parks at before issuing it (the loop head; not
        with ``one_step``), or -1.
    park_always : bool
        Park there whatever the entry's lanes (else only with fewer than ``W``).
    fresh : (n,) bool
        Warps that have issued no step since the last barrier: they do not
        park (cleared as they issue).
    """

    order: np.ndarray
    one_step: bool
    park_block: int
    park_always: bool
    fresh: np.ndarray


@nb.njit(cache=True, inline="always")
def next_in_round(i, n):
    """``(i + 1) % n`` for ``0 <= i < n``, without the division: a step's turn (and the cache model's unit and
    slot) advance once a step, where a division costs a tenth of the loop."""
    i += 1
    return i if i < n else 0


def step_buffers(width, traces, memory, pool=None):
    """No steps yet, at SIMD width ``width``, with room for every step that ``traces`` (:class:`TraceArrays`)
    can make, reading as ``memory`` says; the arrays lent by ``pool`` (an :class:`accel.util.arrays.ArrayPool`)
    where given, to be given back with :func:`give_back_steps`.

    A step runs at least one event, so the batch's events bound its steps,
    and their reads its sectors (with a step's more: the room a step must
    find before it runs).  The arrays are numpy's, made here, not in
    a numba loop: numpy asks the kernel for huge pages, and the untouched
    rest of each array costs neither memory nor page faults, where numba's
    arrays, grown as the steps come, cost a fault every 4 KiB (a fifth of a
    replay at W = 16).
    """
    empty = np.empty if pool is None else pool.empty
    cap = int(traces.lengths.sum()) + 2
    line_start = empty(cap + 1, dtype=np.int64)
    line_start[0] = 0
    return StepBuffers(empty(cap, dtype=np.int64), empty(cap, dtype=np.int16), empty(cap, dtype=np.int32),
                       empty((cap, (width + 63) // 64), dtype=np.uint64), line_start,
                       empty((cap + width) * sectors_per_read(memory), dtype=np.int64),
                       empty((cap, SUCCESSOR_COLUMNS), dtype=np.int16), np.zeros(1, dtype=np.int64))


def give_back_steps(pool, steps):
    """Give the arrays of ``steps`` (:func:`step_buffers`' with ``pool``) back to ``pool``: nothing may read the
    steps after."""
    pool.give_back(*steps[:-1])


@nb.njit(cache=True)
def sectors_per_read(memory):
    """The most sectors one lane's read spans (``memory``: :class:`simt.addresses.MemoryLayout`): a read may
    cross sectors (a 36 B node spans up to three of 32 B)."""
    return max(memory.block_bytes.max(), 1) // memory.sector_bytes + 2


@nb.njit(cache=True)
def _with_room(steps, n_sectors):
    """``steps`` with room for one more step, of ``n_sectors`` sectors (the same arrays where they have it)."""
    n_steps = steps.count[0]
    warp = grow(steps.warp, n_steps + 2)
    return StepBuffers(warp, grow(steps.block, n_steps + 2), grow(steps.active, n_steps + 2),
                       grow(steps.mask, n_steps + 2), grow(steps.line_start, warp.shape[0] + 1),
                       grow(steps.lines, steps.line_start[n_steps] + n_sectors),
                       grow(steps.successors, n_steps + 2), steps.count)


@nb.njit(cache=True)
def trimmed(steps):
    """The steps recorded: (warp, block, active, mask, line_start, lines, successors), views of ``steps``."""
    n_steps = steps.count[0]
    return steps.warp[:n_steps], steps.block[:n_steps], steps.active[:n_steps], steps.mask[:n_steps], \
        steps.line_start[:n_steps + 1], steps.lines[:steps.line_start[n_steps]], steps.successors[:n_steps]


@nb.njit(cache=True)
def new_stacks(n, cap, n_words):
    """``n`` empty stacks with room for ``cap`` entries each (masks of ``n_words`` words, zero)."""
    return Stacks(np.empty((n, cap), dtype=np.int64), np.empty((n, cap), dtype=np.int64),
                  np.zeros((n, cap, n_words), dtype=np.uint64), np.zeros(n, dtype=np.int64))


@nb.njit(cache=True)
def _deeper(stacks, need):
    """``stacks`` with room for ``need`` entries each (at least twice as deep), the entries and depths kept."""
    n, cap = stacks.pc.shape
    d = max(need, 2 * cap)
    pc = np.empty((n, d), dtype=stacks.pc.dtype)
    reconverge = np.empty((n, d), dtype=stacks.reconverge.dtype)
    mask = np.zeros((n, d, stacks.mask.shape[2]), dtype=stacks.mask.dtype)
    pc[:, :cap] = stacks.pc
    reconverge[:, :cap] = stacks.reconverge
    mask[:, :cap] = stacks.mask
    return Stacks(pc, reconverge, mask, stacks.depth)


@nb.njit(cache=True)
def step_scratch(width, exit_block, memory):
    """Room for one step of ``width`` lanes of a graph whose exit is ``exit_block``, reading as ``memory``
    (a :class:`simt.addresses.MemoryLayout`) says: a lane reads at most ``block_bytes.max()`` bytes."""
    n_words = (width + 63) // 64
    sectors = np.empty(width * sectors_per_read(memory), dtype=np.int64)
    # Open addressing at most half full: a power of two of at least twice the sectors a step can read.
    hash_bits = 1
    while (1 << hash_bits) < 2 * sectors.shape[0]:
        hash_bits += 1
    return StepScratch(np.zeros((exit_block + 1, n_words), dtype=np.uint64), np.empty(exit_block + 1, dtype=np.int64),
                       sectors, np.full(3, -1, dtype=np.int64),
                       np.empty(1 << hash_bits, dtype=np.int64), np.full(1 << hash_bits, -1, dtype=np.int64),
                       (1 << hash_bits) - 1, np.uint64(64 - hash_bits))


@nb.njit(cache=True, inline="always")
def _sorted_into(found, n, out, at):
    """``found[:n]`` ascending into ``out[at:at+n]`` (``found`` is reordered where ``n`` is large)."""
    # A step has a few sectors: an insertion sort beats numba's sort (its call and slices cost a quarter of the
    # replay, 100 ns a step); quicksort where a wide, incoherent step has many.
    if n > 32:
        _sort_into(found, n, out, at)
        return
    for a in range(n):
        v = found[a]
        b = at + a - 1
        while b >= at and out[b] > v:
            out[b + 1] = out[b]
            b -= 1
        out[b + 1] = v


@nb.njit(cache=True)
def _sort_into(found, n, out, at):
    srt = found[:n]
    srt.sort()
    out[at:at + n] = srt


@nb.njit(cache=True)
def open_stack(traces, runs, lanes, n_lanes, width, positions, stacks, g, exit_block):
    """Stack ``g``'s one entry for the warp of lanes ``lanes .. lanes+width-1`` (those below ``n_lanes``) in
    slots ``0 .. width-1``: the lanes with events, at the first one's block, reconverging at the virtual exit.

    Sets each lane's events left (``runs[lane]``) and next slot (its trace's first) in ``positions``.
    """
    one = np.uint64(1)
    stacks.reconverge[g, 0] = exit_block
    stacks.pc[g, 0] = exit_block
    for k in range(stacks.mask.shape[2]):
        stacks.mask[g, 0, k] = 0
    for j in range(width):
        lane = lanes + j
        i = lane - positions.first
        positions.left[i] = 0
        if lane < n_lanes and traces.lengths[lane] > 0:
            positions.left[i] = runs[lane]
            stacks.mask[g, 0, j // 64] |= one << np.uint64(j % 64)
            positions.slot[i] = traces.start[lane]
            if stacks.pc[g, 0] == exit_block:
                stacks.pc[g, 0] = word_block(traces.code[positions.slot[i]])
    stacks.depth[g] = 1


@nb.njit(cache=True)
def _take_ray(traces, queues, positions, i, exit_block):
    """Lane ``positions.first + i`` at a fetch: the block of the first event of the next ray of its
    work-group's queue, or, the queue empty, of its own events after its last fetch (``exit_block`` if none)."""
    lane = i + positions.first
    q = lane // queues.group_lanes
    queue_next = queues.queue_next
    # Lanes take the queue's rays in lane order, as an atomic counter hands them out.
    if q < queue_next.shape[0] and queue_next[q] < queues.queue_first[q + 1]:
        here = queues.queue_slot[queue_next[q]]
        rest = queues.queue_len[queue_next[q]]
        queue_next[q] += 1
    else:
        here = queues.tail_slot[lane]
        rest = queues.tail_len[lane]
    positions.slot[i] = here
    positions.left[i] = rest
    return word_block(traces.code[here]) if rest > 0 else exit_block


# What _turns stopped for.
_DONE, _OFF_GRAPH, _NO_ROOM = range(3)


@nb.njit(cache=True)
def run_turns(traces, graph, queues, positions, table, turns, steps, scratch):
    """Run warps of ``table`` taking ``turns`` until every one's stack is empty or it parks; append their steps
    to ``steps``.

    A step runs the top entry's block ``pc`` for its lanes, visiting only
    its active slots (by their set bits), so it costs its active lanes, not
    the width.  Every lane must be at ``pc``; it reads its event's sectors
    and moves on to its next event, or at a fetch (``queues.fetch``) to its
    next ray (:func:`_take_ray`).  The step keeps its distinct sectors,
    ascending, and the stack follows the rules of :mod:`simt.warps`.

    Returns the table (its stacks deeper where they needed room), the steps
    (grown where they needed room) and False after an error, with
    ``scratch.error`` set to (lane, from, to).
    """
    q = 0
    while True:
        status, q = _turns(traces, graph, queues, positions, table, turns, steps, scratch, q)
        if status != _NO_ROOM:
            return table, steps, status == _DONE
        steps = _with_room(steps, scratch.sectors.shape[0])
        need = table.stacks.depth[turns.order].max() + scratch.taken.shape[0]
        if need > table.stacks.pc.shape[1]:
            table = WarpTable(table.lane, _deeper(table.stacks, need), table.id)


@nb.njit(cache=True)
def _turns(traces, graph, queues, positions, table, turns, steps, scratch, q):
    """:func:`run_turns` from the turn of warp ``turns.order[q]``, until it is done (``_DONE``), meets an error
    (``_OFF_GRAPH``), or a step may not fit in ``steps`` or a stack (``_NO_ROOM``: then nothing of that step is
    done).  Returns that and the turn to go on from.
    """
    # Every array out of its tuple once, here, and no tuple assigned in the loops: either costs reference counts
    # that numba does not prune, per step or lane (twice the replay's time, numba 0.68).
    code = traces.code
    left, slot, first = positions
    ipdom, edges, exit_block, buffer, column, successors = graph
    target_mask, taken, found, error, hashed, hashed_step, hash_mask, hash_shift = scratch
    hash_mask = np.uint64(hash_mask)
    lane, (spc, rpc, smask, depth), ids = table
    s_warp, s_block, s_active, s_mask, line_start, lines, s_succ, count = steps
    order, one_step, park_block, park_always, fresh = turns
    fetch = queues.fetch
    width, n_words, n_columns = lane.shape[1], smask.shape[2], s_succ.shape[1]
    one = np.uint64(1)
    n_turns = order.shape[0]
    max_sectors, max_targets = found.shape[0], taken.shape[0]
    # A step's targets as bits of a word where the graph has fewer than 64 blocks: found by their bits, not by
    # looking at each successor's lanes (a twentieth of the own loop's time).
    small = exit_block < 64
    n_steps = count[0]
    # Warps that have yet to end or park (those before the turn have, unless each turn is one step).
    live = 0
    for k in range(0 if one_step else q, n_turns):
        live += depth[order[k]] > 0
    while live > 0:
        g = order[q]
        top = depth[g] - 1
        if top < 0:
            q = next_in_round(q, n_turns)
            continue
        if n_steps + 1 >= s_warp.shape[0] or line_start[n_steps] + max_sectors > lines.shape[0] or \
                top + 1 + max_targets > spc.shape[1]:
            return _NO_ROOM, q
        pc = spc[g, top]
        if pc == rpc[g, top] or pc == exit_block:
            depth[g] = top
            live -= top == 0
            continue
        if pc == park_block and not fresh[g] and (park_always or _active(smask, g, top) < width):
            live -= 1
            q = next_in_round(q, n_turns)
            continue
        fresh[g] = False
        mem = buffer[pc]
        active = 0
        n_sectors = 0
        n_taken = 0
        taken_bits = np.uint64(0)
        upc, ug = np.uint64(pc), np.uint64(g)
        for k in range(n_words):
            uk = np.uint64(k)
            m = smask[ug, np.uint64(top), uk]
            # The word's lanes whose next block is no successor of pc: noted without a branch, checked once the
            # word is done (a branch per lane on its target cost a misprediction wherever lanes diverge).
            bad = np.uint64(0)
            while m:
                low = m & (~m + one)
                m ^= low
                # Unsigned indices: numba wraps a signed index that may be negative, three instructions and a
                # spilled length per array read, a fifth of a lane's.
                ln = lane[ug, np.uint64(k * 64 + trailing_zeros(low))]
                i = np.uint64(ln - first)
                here = slot[i]
                word = code[np.uint64(here)]
                if word_block(word) != pc:
                    if bad:
                        return _first_off_graph(error, lane, positions, code, g, k, bad, pc, exit_block), q
                    return _off_graph(error, ln, pc, word_block(word)), q
                active += 1
                if mem >= 0:
                    n_sectors = _add_sectors(word, found, n_sectors, hashed, hashed_step, hash_mask, hash_shift,
                                             n_steps)
                if pc == fetch and left[i] == 1:
                    t = _take_ray(traces, queues, positions, np.int64(i), exit_block)
                else:
                    left[i] -= 1
                    slot[i] = here + 1
                    # A warp's lanes read as many streams of words, more than the CPU's prefetcher follows at
                    # W = 64: two lines ahead, asked for here, cost a fifth less there.
                    prefetch(code, here + 16)
                    t = word_next(word) if left[i] > 0 else exit_block
                ut = np.uint64(t)
                bad |= low & (np.uint64(edges[upc, ut]) - one)
                target_mask[ut, uk] |= low
                taken_bits |= one << (ut & np.uint64(63))
            if bad:
                return _first_off_graph(error, lane, positions, code, g, k, bad, pc, exit_block), q
        # The blocks taken, ascending: from the lanes' bits where the graph's blocks are fewer than 64, else pc's
        # successors that some lane goes on to.
        if small:
            while taken_bits:
                taken[n_taken] = trailing_zeros(taken_bits)
                taken_bits &= taken_bits - one
                n_taken += 1
        else:
            for x in range(successors.shape[1]):
                t = successors[pc, x]
                if t < 0:
                    break
                on = np.uint64(0)
                for k in range(n_words):
                    on |= target_mask[t, k]
                if on:
                    taken[n_taken] = t
                    n_taken += 1
        # The step recorded, its sectors coalesced: distinct, ascending.
        s_warp[n_steps] = ids[g]
        s_block[n_steps] = pc
        s_active[n_steps] = active
        for k in range(n_words):
            s_mask[n_steps, k] = smask[g, top, k]
        # The lanes going on to each successor: what the code on the way there runs with.
        # Column by column: a row assigned at once is a call to memset, a step's only call; and written once, not
        # cleared first, where the lanes go on together (6-11 % of the own loop's time).
        if n_taken == 1:
            only = column[pc, taken[0]]
            for c in range(n_columns):
                s_succ[n_steps, c] = active if c == only else 0
        else:
            for c in range(n_columns):
                s_succ[n_steps, c] = 0
            for x in range(n_taken):
                t = taken[x]
                on = 0
                for k in range(n_words):
                    on += popcount(target_mask[t, k])
                s_succ[n_steps, column[pc, t]] = on
        n_lines = line_start[n_steps]
        _sorted_into(found, n_sectors, lines, n_lines)
        n_steps += 1
        line_start[n_steps] = n_lines + n_sectors
        count[0] = n_steps
        if n_taken == 1:
            # No divergence: the entry moves on.
            spc[g, top] = taken[0]
            for k in range(n_words):
                target_mask[taken[0], k] = 0
        else:
            depth[g] = _diverge(spc, rpc, smask, g, depth[g], ipdom[pc], taken, n_taken, target_mask)
            live -= depth[g] == 0
        if one_step:
            q = next_in_round(q, n_turns)
    return _DONE, q


def own_warps(traces, width, graph, memory, warp0, steps):
    """Replay the warps of lanes that each run their own trace (no fetch), warp ``k`` the lanes ``kW .. kW+W-1``
    of ``traces`` (:class:`TraceArrays`), into ``steps`` (:func:`step_buffers`): warp after warp, each to its
    end, numbered from ``warp0``.

    The steps of :func:`run_turns` with one warp at a time, from a loop
    with none of the turns, lane table and queues that persistent threads
    and re-packing need (they cost it a third of its time), a lane's place
    in its trace kept by its slot.  ``steps`` must have no steps and at
    least :func:`step_buffers`' room for ``traces``: the loop checks none.
    Returns the steps (:func:`trimmed`) and an error triple (lane, from,
    to) or (-1, ...).
    """
    events = int(traces.lengths.sum())
    if steps.count[0] or len(steps.warp) < events + 1 or len(steps.line_start) < events + 2 or \
            len(steps.lines) < (events + width) * sectors_per_read(memory):
        raise ValueError(f"step buffers of {len(steps.warp)} rows, {steps.count[0]} used, for {events} events")
    return _own_warps(traces, width, graph, step_scratch(width, graph.exit_block, memory), warp0, steps)


@nb.njit(cache=True, nogil=True)
def _own_warps(traces, width, graph, scratch, warp0, steps):
    stacks = new_stacks(1, 64, (width + 63) // 64)
    place = np.empty(stacks.mask.shape[2] * 64, dtype=np.int64)
    left = np.empty_like(place)
    w, status = 0, _NO_ROOM
    while status == _NO_ROOM:
        status, w = _own_turns(traces, width, graph, scratch, warp0, steps, stacks, place, left, w)
        if status == _NO_ROOM:
            stacks = _deeper(stacks, stacks.pc.shape[1] + scratch.taken.shape[0])
    return trimmed(steps), scratch.error


@nb.njit(cache=True, nogil=True)
def _own_turns(traces, width, graph, scratch, warp0, steps, stacks, place, left, w):
    """:func:`own_warps` from warp ``w`` (resumed where its stack, ``stacks``' one, holds entries; ``place``:
    where each slot's lane stands; ``left``: room for :func:`open_stack`'s events left, which no step reads) until
    the warps are done (``_DONE``), one leaves the graph (``_OFF_GRAPH``) or its stack has no room for a step's
    entries (``_NO_ROOM``).  Returns that and the warp to go on from.

    The steps need no room checked: a step runs at least one event, and :func:`step_buffers` has a row per
    event and room for one more step's sectors past theirs.
    """
    # The arrays out of their tuples once, and a single return (see the module's docstring).
    code, _, lengths = traces
    ipdom, edges, exit_block, buffer, column, successors = graph
    target_mask, taken, found, error, hashed, hashed_step, hash_mask, hash_shift = scratch
    hash_mask = np.uint64(hash_mask)
    spc, rpc, smask, depths = stacks
    s_warp, s_block, s_active, s_mask, line_start, lines, s_succ, count = steps
    n_lanes, n_words, room = lengths.shape[0], smask.shape[2], spc.shape[1] - taken.shape[0]
    one = np.uint64(1)
    small = exit_block < 64
    n_steps = count[0]
    status = _DONE
    while status == _DONE and w * width < n_lanes:
        lane0 = w * width
        depth = depths[0]
        if depth == 0:
            # The warp's one entry, a lane's place kept by its slot (once a warp: no step's cost).
            open_stack(traces, lengths, lane0, n_lanes, width, LanePositions(left, place, lane0), stacks, 0,
                       exit_block)
            depth = 1
        while depth > 0:
            top = depth - 1
            pc = spc[0, top]
            if pc == rpc[0, top] or pc == exit_block:
                depth = top
                continue
            if depth > room:
                status = _NO_ROOM
                break
            mem = buffer[pc]
            active = 0
            n_sectors = 0
            taken_bits = np.uint64(0)
            upc = np.uint64(pc)
            for k in range(n_words):
                uk = np.uint64(k)
                m = smask[0, top, k]
                # Slots whose next block is no successor of pc: checked once the word is done (see _turns).
                bad = np.uint64(0)
                while m:
                    low = m & (~m + one)
                    m ^= low
                    j = np.uint64(k * 64 + trailing_zeros(low))
                    here = place[j]
                    word = code[np.uint64(here)]
                    if word_block(word) != pc:
                        if not bad:
                            status = _off_graph(error, lane0 + np.int64(j), pc, word_block(word))
                        break
                    place[j] = here + 1
                    # Two lines ahead in the lane's words (see _turns).
                    prefetch(code, here + 16)
                    active += 1
                    if mem >= 0:
                        n_sectors = _add_sectors(word, found, n_sectors, hashed, hashed_step, hash_mask,
                                                 hash_shift, n_steps)
                    ut = np.uint64(word_next(word))
                    bad |= low & (np.uint64(edges[upc, ut]) - one)
                    target_mask[ut, uk] |= low
                    taken_bits |= one << (ut & np.uint64(63))
                if bad:
                    # The first slot that left the graph: its last word names where it went.
                    first_bad = k * 64 + trailing_zeros(bad)
                    status = _off_graph(error, lane0 + first_bad, pc, word_next(code[place[first_bad] - 1]))
                if status != _DONE:
                    break
            if status != _DONE:
                break
            # The step recorded and the stack moved on as in _turns, written out again (see the module's
            # docstring: as helpers they cost a third of this loop's time).
            n_taken = 0
            if small:
                while taken_bits:
                    taken[n_taken] = trailing_zeros(taken_bits)
                    taken_bits &= taken_bits - one
                    n_taken += 1
            else:
                for x in range(successors.shape[1]):
                    t = successors[pc, x]
                    if t < 0:
                        break
                    on = np.uint64(0)
                    for k in range(n_words):
                        on |= target_mask[t, k]
                    if on:
                        taken[n_taken] = t
                        n_taken += 1
            s_warp[n_steps] = warp0 + w
            s_block[n_steps] = pc
            s_active[n_steps] = active
            for k in range(n_words):
                s_mask[n_steps, k] = smask[0, top, k]
            if n_taken == 1:
                only = column[pc, taken[0]]
                for c in range(s_succ.shape[1]):
                    s_succ[n_steps, c] = active if c == only else 0
            else:
                for c in range(s_succ.shape[1]):
                    s_succ[n_steps, c] = 0
                for x in range(n_taken):
                    t = taken[x]
                    on = 0
                    for k in range(n_words):
                        on += popcount(target_mask[t, k])
                    s_succ[n_steps, column[pc, t]] = on
            n_lines = line_start[n_steps]
            _sorted_into(found, n_sectors, lines, n_lines)
            n_steps += 1
            line_start[n_steps] = n_lines + n_sectors
            if n_taken == 1:
                spc[0, top] = taken[0]
                for k in range(n_words):
                    target_mask[taken[0], k] = 0
            else:
                depth = _diverge(spc, rpc, smask, 0, depth, ipdom[pc], taken, n_taken, target_mask)
        depths[0] = depth
        w += status == _DONE
    count[0] = n_steps
    return status, w


@nb.njit(cache=True, inline="always")
def _add_sectors(word, found, n_sectors, hashed, hashed_step, hash_mask, hash_shift, stamp):
    """Add the sectors an event's ``word`` reads to the step's ``found[:n_sectors]`` (in the order found, each
    once); returns how many it has now.

    The step's sectors are kept in an open-addressing hash set (``hashed``,
    ``hashed_step``, ``hash_mask`` as uint64, ``hash_shift``: a
    :class:`StepScratch`'s) whose entries hold a sector of this step where
    their stamp is ``stamp``, so that none is cleared between steps.
    """
    one = np.uint64(1)
    first_sector = word_index(word)
    for sector in range(first_sector, first_sector + (word >> _SECTORS_SHIFT & _SECTORS_MASK)):
        # Lanes of a step mostly read what the lane before read.
        if n_sectors and found[np.uint64(n_sectors - 1)] == sector:
            continue
        h = (np.uint64(sector) * _GOLDEN) >> hash_shift
        while hashed_step[h] == stamp and hashed[h] != sector:
            h = (h + one) & hash_mask
        if hashed_step[h] != stamp:
            hashed_step[h] = stamp
            hashed[h] = sector
            found[np.uint64(n_sectors)] = sector
            n_sectors += 1
    return n_sectors


@nb.njit(cache=True, inline="always")
def _active(mask, g, top):
    """The slots set in entry ``top`` of stack ``g`` (``mask`` of :class:`Stacks`)."""
    n = 0
    for k in range(mask.shape[2]):
        n += popcount(mask[g, top, k])
    return n


@nb.njit(cache=True, inline="always")
def _off_graph(error, lane, a, b):
    """Note in ``error`` that ``lane`` went from block ``a`` to ``b``, no edge of the graph (or was not at the
    warp's block ``a``); ``_OFF_GRAPH``."""
    error[0], error[1], error[2] = lane, a, b
    return _OFF_GRAPH


@nb.njit(cache=True)
def _first_off_graph(error, lane, positions, code, g, k, bad, pc, exit_block):
    """:func:`_off_graph` for the first lane of word ``k`` of warp ``g``'s slots set in ``bad``: a lane that has
    gone on to a block that cannot follow ``pc`` (the next event of its trace, or the exit if none is left)."""
    ln = lane[g, k * 64 + trailing_zeros(bad)]
    i = ln - positions.first
    to = word_block(code[positions.slot[i]]) if positions.left[i] > 0 else exit_block
    return _off_graph(error, ln, pc, to)


@nb.njit(cache=True)
def _diverge(pc, reconverge, mask, g, depth, r, taken, n_taken, target_mask):
    """Stack ``g`` (of ``pc``, ``reconverge``, ``mask``: :class:`Stacks`) of ``depth`` entries, with room for
    ``n_taken`` more, after its top entry ran and its slots went to the several blocks ``taken[:n_taken]``
    (ascending; ``target_mask`` of each), ``r`` the branch's immediate post-dominator: its depth now.

    The entry's pc becomes ``r`` (or the entry is popped if it already
    reconverges at ``r``), and an entry per target other than ``r`` is
    pushed, reconverging at ``r``, in descending block id (the lowest runs
    first).  Clears the targets' masks.
    """
    # One return, none early: numba then prunes every reference count of the arrays.
    top = depth - 1
    if reconverge[g, top] == r:
        depth -= 1
    else:
        pc[g, top] = r
    # The targets are ascending: pushed from the last, the lowest ends on top.
    for q in range(n_taken - 1, -1, -1):
        t = taken[q]
        if t != r:
            pc[g, depth] = t
            reconverge[g, depth] = r
            for k in range(mask.shape[2]):
                mask[g, depth, k] = target_mask[t, k]
            depth += 1
        for k in range(mask.shape[2]):
            target_mask[t, k] = 0
    return depth
