"""The reconvergence (SIMT) stack of a warp, and the buffers its steps go to: the rules both replays share (numba).

:mod:`simt.warps` replays static warps and :mod:`simt.repack` warps that
exchange lanes at the loop head; both run a warp by the stack rules of
:mod:`simt.warps`'s docstring, with the primitives here:

* :func:`open_stack`: a warp's first entry;
* :func:`advance`, :func:`take_target`, :func:`add_sectors`: what a lane
  does in a step (the lane loop itself stays with each replay: its lanes
  map to slots in its own way);
* :func:`append_step`: the step recorded, its sectors coalesced;
* :func:`branch`: the stack after the step (the path to the lowest block id
  runs first).

Each replay inlines the per-step ones (``inline="always"``), so sharing
them costs no call per step.  A mask is words of 64 slots, slot ``j`` at bit
``j % 64`` of word ``j // 64``.
"""

from typing import NamedTuple

import numba as nb
import numpy as np

from accel.util.arrays import grow
from traversal.traces import next_slot

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_DE_BRUIJN = np.uint64(0x03F79D71B4CB0A89)
_DE_BRUIJN_BIT = np.zeros(64, dtype=np.int64)
_DE_BRUIJN_BIT[(((1 << np.arange(64, dtype=object)) * int(_DE_BRUIJN)) % (1 << 64) >> 58).astype(np.int64)] = np.arange(64)


class TraceArrays(NamedTuple):
    """The lane traces of a batch, as numba takes them (:class:`traversal.traces.LaneTraces`'s arrays).

    Attributes
    ----------
    pool : (N, 2) uint32
        Events (``block | buffer << 8``, element index) and chunk links.
    start : (L,) int64
        Slot of each lane's first event.
    lengths : (L,) int64
        Events per lane.
    chunk : int
        Slots per chunk.
    """

    pool: np.ndarray
    start: np.ndarray
    lengths: np.ndarray
    chunk: int

    @classmethod
    def of(cls, traces):
        """The arrays of a :class:`traversal.traces.LaneTraces`, with int64 starts and lengths."""
        return cls(traces.pool, np.asarray(traces.start, dtype=np.int64), np.asarray(traces.lengths, dtype=np.int64),
                   int(traces.chunk))

    def lanes(self, a, b):
        """Lanes ``a .. b-1``, sharing the pool."""
        return TraceArrays(self.pool, self.start[a:b], self.lengths[a:b], self.chunk)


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
    """

    ipdom: np.ndarray
    edges: np.ndarray
    exit_block: int
    buffer: np.ndarray

    @classmethod
    def of(cls, cfg):
        """The arrays of a :class:`traversal.cfg.ControlFlowGraph`."""
        return cls(cfg.ipdom(), cfg.edges, cfg.exit, cfg.memory)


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
    """

    warp: np.ndarray
    block: np.ndarray
    active: np.ndarray
    mask: np.ndarray
    line_start: np.ndarray
    lines: np.ndarray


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
        Pool slot of its next event.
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
        The slots going to each block (cleared by :func:`branch`).
    taken : (B+1,) int64
        The blocks taken, in the order first taken.
    is_taken : (B+1,) bool
    sectors : (n,) int64
        The step's distinct sectors, in the order found.
    sector_shift : int
        ``log2(sector_bytes)``: sector sizes are powers of two, so a lane's sector is a shift, not a division.
    hashed, hashed_step : (2^k,) int64
        An open-addressing hash set of the step's sectors, at most half full:
        an entry holds a sector of this step where ``hashed_step`` is the step's
        stamp, so none is cleared between steps.
    hash_mask : int
        ``2^k - 1``.
    hash_shift : uint64
        ``64 - k``: a sector's slot is the top ``k`` bits of its product with the golden ratio.
    error : (3,) int64
        (lane, from block, to block) of a lane that left the graph, else -1s.
    """

    target_mask: np.ndarray
    taken: np.ndarray
    is_taken: np.ndarray
    sectors: np.ndarray
    sector_shift: int
    hashed: np.ndarray
    hashed_step: np.ndarray
    hash_mask: int
    hash_shift: np.uint64
    error: np.ndarray


@nb.njit(cache=True, inline="always")
def bit_index(low):
    """The index of the single set bit of ``low`` (uint64)."""
    return _DE_BRUIJN_BIT[(low * _DE_BRUIJN) >> np.uint64(58)]


@nb.njit(cache=True)
def step_buffers(n_words):
    """No steps yet, with room for some, masks of ``n_words`` words."""
    cap = 1024
    line_start = np.empty(cap + 1, dtype=np.int64)
    line_start[0] = 0
    return StepBuffers(np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int16), np.empty(cap, dtype=np.int32),
                       np.empty((cap, n_words), dtype=np.uint64), line_start, np.empty(4096, dtype=np.int64))


@nb.njit(cache=True)
def more_steps(steps, n):
    """``steps`` with room for at least ``n`` steps (their sectors as they are)."""
    warp = grow(steps.warp, n)
    return StepBuffers(warp, grow(steps.block, n), grow(steps.active, n), grow(steps.mask, n),
                       grow(steps.line_start, warp.shape[0] + 1), steps.lines)


@nb.njit(cache=True, inline="always")
def append_step(steps, n_steps, warp, pc, words, active, sectors, n_sectors):
    """Record step ``n_steps``: ``warp`` ran block ``pc`` for the slots set in ``words`` (``active`` of them)
    and read the distinct ``sectors[:n_sectors]``, which it sorts in place.

    Returns ``steps``, grown where it had no room.
    """
    if n_steps + 1 >= steps.warp.shape[0]:
        steps = more_steps(steps, n_steps + 2)
    steps.warp[n_steps] = warp
    steps.block[n_steps] = pc
    steps.active[n_steps] = active
    for k in range(words.shape[0]):
        steps.mask[n_steps, k] = words[k]
    n_lines = steps.line_start[n_steps]
    if n_sectors > 0:
        # Coalesced: the distinct sectors, ascending (sorted in place: no allocation per step).
        srt = sectors[:n_sectors]
        srt.sort()
        if n_lines + n_sectors > steps.lines.shape[0]:
            steps = StepBuffers(steps.warp, steps.block, steps.active, steps.mask, steps.line_start,
                                grow(steps.lines, n_lines + n_sectors))
        steps.lines[n_lines:n_lines + n_sectors] = srt
    steps.line_start[n_steps + 1] = n_lines + n_sectors
    return steps


@nb.njit(cache=True)
def trimmed(steps, n_steps):
    """The first ``n_steps`` steps: (warp, block, active, mask, line_start, lines), views of ``steps``."""
    return steps.warp[:n_steps], steps.block[:n_steps], steps.active[:n_steps], steps.mask[:n_steps], \
        steps.line_start[:n_steps + 1], steps.lines[:steps.line_start[n_steps]]


@nb.njit(cache=True)
def new_stacks(n, cap, n_words):
    """``n`` empty stacks with room for ``cap`` entries each (masks of ``n_words`` words, zero)."""
    return Stacks(np.empty((n, cap), dtype=np.int64), np.empty((n, cap), dtype=np.int64),
                  np.zeros((n, cap, n_words), dtype=np.uint64), np.zeros(n, dtype=np.int64))


@nb.njit(cache=True)
def deeper(stacks, need):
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
    sector_shift = 0
    while (1 << sector_shift) < memory.sector_bytes:
        sector_shift += 1
    # A read may cross sectors (a 36 B node spans up to three of 32 B).
    sectors = np.empty(width * (max(memory.block_bytes.max(), 1) // memory.sector_bytes + 2), dtype=np.int64)
    # Open addressing at most half full: a power of two of at least twice the sectors a step can read.
    hash_bits = 1
    while (1 << hash_bits) < 2 * sectors.shape[0]:
        hash_bits += 1
    return StepScratch(np.zeros((exit_block + 1, n_words), dtype=np.uint64), np.empty(exit_block + 1, dtype=np.int64),
                       np.zeros(exit_block + 1, dtype=np.bool_), sectors, sector_shift,
                       np.empty(1 << hash_bits, dtype=np.int64), np.full(1 << hash_bits, -1, dtype=np.int64),
                       (1 << hash_bits) - 1, np.uint64(64 - hash_bits), np.full(3, -1, dtype=np.int64))


@nb.njit(cache=True, inline="always")
def sort_descending(a, n):
    """Sort ``a[:n]`` in place, descending (insertion: a step has few targets)."""
    for q in range(1, n):
        v = a[q]
        i = q - 1
        while i >= 0 and a[i] < v:
            a[i + 1] = a[i]
            i -= 1
        a[i + 1] = v


@nb.njit(cache=True, inline="always")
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
                stacks.pc[g, 0] = traces.pool[positions.slot[i], 0] & 0xFF
    stacks.depth[g] = 1


@nb.njit(cache=True, inline="always")
def block_reads(graph, memory, pc):
    """How block ``pc`` reads: (buffer or -1, the buffer's base address and bytes per element, and the bytes
    from a read's first to the first sector past its last)."""
    mem = graph.buffer[pc]
    return mem, memory.addr_base[max(mem, 0)], memory.addr_unit[max(mem, 0)], \
        memory.block_bytes[pc] - 1 + memory.sector_bytes


@nb.njit(cache=True, inline="always")
def add_sectors(scratch, address, span, n_sectors, stamp):
    """Add the sectors of a read from byte ``address`` (``span``: :func:`block_reads`) to the step stamped
    ``stamp`` (unique per step), each once; returns the step's sectors now."""
    shift = scratch.sector_shift
    found, hashed, hashed_step = scratch.sectors, scratch.hashed, scratch.hashed_step
    for sector in range(address >> shift, (address + span) >> shift):
        if n_sectors and found[n_sectors - 1] == sector:
            continue
        h = np.int64((np.uint64(sector) * _GOLDEN) >> scratch.hash_shift)
        while hashed_step[h] == stamp and hashed[h] != sector:
            h = (h + 1) & scratch.hash_mask
        if hashed_step[h] != stamp:
            hashed_step[h] = stamp
            hashed[h] = sector
            found[n_sectors] = sector
            n_sectors += 1
    return n_sectors


@nb.njit(cache=True, inline="always")
def advance(traces, positions, i, exit_block):
    """Lane ``positions.first + i`` past its event: the block of its next one, or ``exit_block`` past its run."""
    positions.left[i] -= 1
    if positions.left[i] > 0:
        here = next_slot(traces.pool, positions.slot[i], traces.chunk)
        positions.slot[i] = here
        return np.int64(traces.pool[here, 0] & 0xFF)
    return exit_block


@nb.njit(cache=True, inline="always")
def off_graph(scratch, lane, a, b):
    """Note that ``lane`` went from block ``a`` to ``b``, no edge of the graph (or was not at the warp's
    block); -1, the active count of a failed step."""
    scratch.error[0], scratch.error[1], scratch.error[2] = lane, a, b
    return -1


@nb.njit(cache=True, inline="always")
def take_target(scratch, t, k, low, n_taken):
    """The slot of bit ``low`` of mask word ``k`` goes to block ``t``; returns the targets taken now."""
    if not scratch.is_taken[t]:
        scratch.is_taken[t] = True
        scratch.taken[n_taken] = t
        n_taken += 1
    scratch.target_mask[t, k] |= low
    return n_taken


@nb.njit(cache=True, inline="always")
def branch(stacks, g, pc, ipdom, scratch, n_taken):
    """Stack ``g`` after its top entry ran block ``pc`` and its slots went to ``scratch.taken[:n_taken]``.

    One target: the entry moves there.  Several: the entry's pc becomes
    ``r = ipdom[pc]`` (or the entry is popped if it already reconverges at
    ``r``), and an entry per target other than ``r`` is pushed, reconverging
    at ``r``, in descending block id (the lowest runs first).  Clears the
    targets' masks and flags in ``scratch``.

    Returns ``stacks``, deeper where they had no room.
    """
    taken, target_mask = scratch.taken, scratch.target_mask
    n_words = target_mask.shape[1]
    for q in range(n_taken):
        scratch.is_taken[taken[q]] = False
    depth = stacks.depth[g]
    top = depth - 1
    if n_taken == 1:
        stacks.pc[g, top] = taken[0]
        for k in range(n_words):
            target_mask[taken[0], k] = 0
        return stacks
    if depth + n_taken > stacks.pc.shape[1]:
        stacks = deeper(stacks, depth + n_taken)
    r = ipdom[pc]
    if stacks.reconverge[g, top] == r:
        depth -= 1
    else:
        stacks.pc[g, top] = r
    sort_descending(taken, n_taken)
    for q in range(n_taken):
        t = taken[q]
        if t != r:
            stacks.pc[g, depth] = t
            stacks.reconverge[g, depth] = r
            for k in range(n_words):
                stacks.mask[g, depth, k] = target_mask[t, k]
            depth += 1
        for k in range(n_words):
            target_mask[t, k] = 0
    stacks.depth[g] = depth
    return stacks
