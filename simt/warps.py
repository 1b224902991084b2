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

from accel.util.arrays import grow
from accel.util.errors import InputError, OptionError
from traversal.lane_maps import get_lane_map
from traversal.traces import next_slot


class TraceError(ValueError):
    """A lane's trace does not follow the kernel's control-flow graph."""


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


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_DE_BRUIJN = np.uint64(0x03F79D71B4CB0A89)
_DE_BRUIJN_BIT = np.zeros(64, dtype=np.int64)
_DE_BRUIJN_BIT[(((1 << np.arange(64, dtype=object)) * int(_DE_BRUIJN)) % (1 << 64) >> 58).astype(np.int64)] = np.arange(64)


@nb.njit(cache=True, inline="always")
def _bit_index(low):
    """The index of the single set bit of ``low`` (uint64)."""
    return _DE_BRUIJN_BIT[(low * _DE_BRUIJN) >> np.uint64(58)]


@nb.njit(cache=True)
def _step_buffers(n_words):
    """Empty per-step outputs (warp, block, active, mask words, sector range) and sectors, with room to grow."""
    cap = 1024
    s_lines = np.empty(cap + 1, dtype=np.int64)
    s_lines[0] = 0
    return np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int16), np.empty(cap, dtype=np.int32), \
        np.empty((cap, n_words), dtype=np.uint64), s_lines, np.empty(4096, dtype=np.int64)


@nb.njit(cache=True)
def _more_steps(s_warp, s_block, s_active, s_mask, s_lines, n):
    """The per-step outputs with room for at least ``n`` steps."""
    s_warp = grow(s_warp, n)
    return s_warp, grow(s_block, n), grow(s_active, n), grow(s_mask, n), grow(s_lines, s_warp.shape[0] + 1)


@nb.njit(cache=True)
def _targets(exit_block, n_words):
    """A step's targets: the lanes going to each block (mask words), the blocks taken, and which are."""
    return np.zeros((exit_block + 1, n_words), dtype=np.uint64), np.empty(exit_block + 1, dtype=np.int64), \
        np.zeros(exit_block + 1, dtype=np.bool_)


@nb.njit(cache=True)
def _sector_list(width, mem_bytes, sector_bytes):
    """Room for the sectors one step of ``width`` lanes can read (``mem_bytes`` per block), and
    ``log2(sector_bytes)``: sector sizes are powers of two, so a lane's sector is a shift, not a division."""
    sector_shift = 0
    while (1 << sector_shift) < sector_bytes:
        sector_shift += 1
    return np.empty(width * (max(mem_bytes.max(), 1) // sector_bytes + 2), dtype=np.int64), sector_shift


@nb.njit(cache=True, inline="always")
def _sort_descending(a, n):
    """Sort ``a[:n]`` in place, descending (insertion: a step has few targets)."""
    for q in range(1, n):
        v = a[q]
        i = q - 1
        while i >= 0 and a[i] < v:
            a[i + 1] = a[i]
            i -= 1
        a[i + 1] = v


@nb.njit(cache=True, inline="always")
def _open_stack(pool, start, lengths, runs, lanes, n_lanes, width, state0, left, slot, spc, srpc, smask, g,
                exit_block):
    """Stack ``g``'s one entry for the warp of lanes ``lanes .. lanes+width-1`` (those below ``n_lanes``), in
    slot order: the lanes with events, at the first one's block, reconverging at the virtual exit.

    Sets each lane's events left (``runs[lane]``) and next pool slot (``start[lane]``) at ``lane - state0``.
    """
    one = np.uint64(1)
    srpc[g, 0] = exit_block
    spc[g, 0] = exit_block
    for k in range(smask.shape[2]):
        smask[g, 0, k] = 0
    for j in range(width):
        lane = lanes + j
        i = lane - state0
        left[i] = 0
        if lane < n_lanes and lengths[lane] > 0:
            left[i] = runs[lane]
            smask[g, 0, j // 64] |= one << np.uint64(j % 64)
            slot[i] = start[lane]
            if spc[g, 0] == exit_block:
                spc[g, 0] = pool[slot[i], 0] & 0xFF


@nb.njit(cache=True, nogil=True)
def _simulate(pool, start, lengths, chunk, n_lanes, width, ipdom, edges, exit_block, memory, mem_bytes, addr_base,
              addr_unit, sector_bytes, warp0, set_warps, fetch, runs, tail_slot, tail_len, group_lanes, queue_first,
              queue_slot, queue_len):
    """Replay every warp of a batch (lane traces as :class:`traversal.traces.LaneTraces` holds them).

    Masks are words of 64 lanes and a step visits only its active lanes (by
    their set bits), so a step costs its active lanes, not the width.

    Warps are replayed ``set_warps`` at a time, taking turns one step each;
    the steps are returned warp by warp.  With ``fetch >= 0`` (persistent
    threads, see :func:`simulate_warps`) a lane runs ``runs[lane]`` events of
    its own trace, up to its first fetch; at every fetch it then takes the
    next ray of its work-group's queue (``queue_slot`` and ``queue_len`` of
    the group's entries from ``queue_first``: its events up to the next
    fetch), or, the queue empty, its own trace's events after its last fetch
    (``tail_slot``, ``tail_len``).

    Returns per step: warp, block, active lanes, mask words, sector range;
    the sectors; an error triple (lane, from, to) or (-1, ...).
    """
    n_words = (width + 63) // 64
    n_warps = (n_lanes + width - 1) // width
    s_warp, s_block, s_active, s_mask, s_lines, lines = _step_buffers(n_words)
    n_steps = 0
    n_lines = 0
    error = np.full(3, -1, dtype=np.int64)
    # Each warp of a set has its own reconvergence stack.
    depth_cap = 64
    depth = np.zeros(set_warps, dtype=np.int64)
    spc = np.empty((set_warps, depth_cap), dtype=np.int64)
    srpc = np.empty((set_warps, depth_cap), dtype=np.int64)
    smask = np.zeros((set_warps, depth_cap, n_words), dtype=np.uint64)
    tmask, taken, is_taken = _targets(exit_block, n_words)
    # Per lane of the set: events left of the run it is on, and the slot of its next one.
    left = np.zeros(set_warps * width, dtype=np.int64)
    slot = np.zeros(set_warps * width, dtype=np.int64)
    n_groups = len(queue_first) - 1
    queue_next = queue_first[:-1].copy()
    tmp, sector_shift = _sector_list(width, mem_bytes, sector_bytes)
    # Open addressing at most half full: a power of two of at least twice the sectors a step can read.
    hash_bits = 1
    while (1 << hash_bits) < 2 * tmp.shape[0]:
        hash_bits += 1
    hash_mask = (1 << hash_bits) - 1
    hash_shift = np.uint64(64 - hash_bits)
    seen = np.empty(1 << hash_bits, dtype=np.int64)
    seen_step = np.full(1 << hash_bits, -1, dtype=np.int64)
    one = np.uint64(1)
    for w0 in range(0, n_warps, set_warps):
        set_begin = n_steps
        live = 0
        for g in range(set_warps):
            depth[g] = 0
            if w0 + g >= n_warps:
                continue
            _open_stack(pool, start, lengths, runs, (w0 + g) * width, n_lanes, width, w0 * width, left, slot, spc,
                        srpc, smask, g, exit_block)
            depth[g] = 1
            live += 1
        g = 0
        while live > 0:
            if depth[g] == 0:
                g = (g + 1) % set_warps
                continue
            first = (w0 + g) * width
            lane0 = g * width
            top = depth[g] - 1
            pc = spc[g, top]
            if pc == srpc[g, top] or pc == exit_block:
                depth[g] -= 1
                if depth[g] == 0:
                    live -= 1
                continue
            if n_steps + 1 >= s_warp.shape[0]:
                s_warp, s_block, s_active, s_mask, s_lines = _more_steps(s_warp, s_block, s_active, s_mask, s_lines,
                                                                         n_steps + 2)
            active = 0
            n_tmp = 0
            n_taken = 0
            mem = memory[pc]
            span = mem_bytes[pc] - 1 + sector_bytes
            base = addr_base[max(mem, 0)]
            unit = addr_unit[max(mem, 0)]
            for k in range(n_words):
                m = smask[g, top, k]
                s_mask[n_steps, k] = m
                while m:
                    low = m & (~m + one)
                    m ^= low
                    j = k * 64 + _bit_index(low)
                    lane = first + j
                    here = slot[lane0 + j]
                    if (pool[here, 0] & 0xFF) != pc:
                        error[0], error[1], error[2] = lane, pc, pool[here, 0] & 0xFF
                        return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], \
                            s_lines[:n_steps + 1], lines[:n_lines], error
                    active += 1
                    if mem >= 0:
                        # The event holds an element index: scaled in 64 bits, it stays right past 4 GiB.
                        a = base + np.int64(pool[here, 1]) * unit
                        # A read may cross sectors (a 36 B node spans up to three of 32 B).  The step's distinct
                        # sectors are kept in a hash set stamped with the step, so none is cleared or sorted twice.
                        for sector in range(a >> sector_shift, (a + span) >> sector_shift):
                            if n_tmp and tmp[n_tmp - 1] == sector:
                                continue
                            h = np.int64((np.uint64(sector) * _GOLDEN) >> hash_shift)
                            while seen_step[h] == n_steps and seen[h] != sector:
                                h = (h + 1) & hash_mask
                            if seen_step[h] != n_steps:
                                seen_step[h] = n_steps
                                seen[h] = sector
                                tmp[n_tmp] = sector
                                n_tmp += 1
                    rest = left[lane0 + j] - 1
                    if rest == 0 and pc == fetch:
                        # Lanes take the queue's rays in lane order, as an atomic counter hands them out.
                        q = lane // group_lanes
                        if q < n_groups and queue_next[q] < queue_first[q + 1]:
                            here = queue_slot[queue_next[q]]
                            rest = queue_len[queue_next[q]]
                            queue_next[q] += 1
                        else:
                            here = tail_slot[lane]
                            rest = tail_len[lane]
                        slot[lane0 + j] = here
                        t = np.int64(pool[here, 0] & 0xFF) if rest > 0 else exit_block
                    elif rest > 0:
                        here = next_slot(pool, here, chunk)
                        slot[lane0 + j] = here
                        t = np.int64(pool[here, 0] & 0xFF)
                    else:
                        t = exit_block
                    left[lane0 + j] = rest
                    if not edges[pc, t]:
                        error[0], error[1], error[2] = lane, pc, t
                        return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], \
                            s_lines[:n_steps + 1], lines[:n_lines], error
                    if not is_taken[t]:
                        is_taken[t] = True
                        taken[n_taken] = t
                        n_taken += 1
                    tmask[t, k] |= low
            s_warp[n_steps] = warp0 + w0 + g
            s_block[n_steps] = pc
            s_active[n_steps] = active
            if n_tmp > 0:
                # Coalesced: the distinct sectors, ascending (sorted in place: no allocation per step).
                srt = tmp[:n_tmp]
                srt.sort()
                lines = grow(lines, n_lines + n_tmp)
                lines[n_lines:n_lines + n_tmp] = srt
                n_lines += n_tmp
            n_steps += 1
            s_lines[n_steps] = n_lines
            for q in range(n_taken):
                is_taken[taken[q]] = False
            # The set's warps take turns, one step each.
            g_next = (g + 1) % set_warps
            if n_taken == 1:
                spc[g, top] = taken[0]
                for k in range(n_words):
                    tmask[taken[0], k] = 0
                g = g_next
                continue
            r = ipdom[pc]
            if srpc[g, top] == r:
                depth[g] -= 1
            else:
                spc[g, top] = r
            # Targets are pushed in descending block id (the lowest runs first).
            _sort_descending(taken, n_taken)
            for q in range(n_taken):
                t = taken[q]
                if t != r:
                    if depth[g] == spc.shape[1]:
                        spc, srpc, smask = _deeper(spc, srpc, smask, depth[g] + 1)
                    spc[g, depth[g]] = t
                    srpc[g, depth[g]] = r
                    for k in range(n_words):
                        smask[g, depth[g], k] = tmask[t, k]
                    depth[g] += 1
                for k in range(n_words):
                    tmask[t, k] = 0
            if depth[g] == 0:
                live -= 1
            g = g_next
        if set_warps > 1:
            _by_warp(s_warp, s_block, s_active, s_mask, s_lines, lines, set_begin, n_steps)
    return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], s_lines[:n_steps + 1], \
        lines[:n_lines], error


@nb.njit(cache=True)
def _deeper(c_spc, c_srpc, c_smask, need):
    """Reconvergence stacks (pc, reconvergence pc, mask words of each entry) with room for ``need`` entries (at
    least twice as deep), the entries kept."""
    d = max(need, 2 * c_spc.shape[1])
    spc = np.empty((c_spc.shape[0], d), dtype=c_spc.dtype)
    srpc = np.empty((c_spc.shape[0], d), dtype=c_srpc.dtype)
    smask = np.zeros((c_spc.shape[0], d, c_smask.shape[2]), dtype=c_smask.dtype)
    spc[:, :c_spc.shape[1]] = c_spc
    srpc[:, :c_spc.shape[1]] = c_srpc
    smask[:, :c_spc.shape[1]] = c_smask
    return spc, srpc, smask


@nb.njit(cache=True)
def _by_warp(s_warp, s_block, s_active, s_mask, s_lines, lines, a, b):
    """Reorder steps ``a .. b-1`` (with their lines) warp by warp, each warp's in their order (stable)."""
    order = np.argsort(s_warp[a:b], kind="mergesort") + a
    warp, block, active, mask = s_warp[order], s_block[order], s_active[order], s_mask[order]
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
    s_warp[a:b] = warp
    s_block[a:b] = block
    s_active[a:b] = active
    s_mask[a:b] = mask
    s_lines[a:b + 1] = starts
    lines[line0:line0 + n] = new_lines


@nb.njit(cache=True)
def _queues(pool, start, lengths, chunk, fetch, sample, group_lanes):
    """The work-groups' queues of rays in a persistent-threads trace (see :func:`simulate_warps`).

    A fetch took a ray where the next event is ``sample``.

    Returns
    -------
    runs : (L,) int64
        Events of each lane's own trace up to and including its first fetch
        (all of them where it has none).
    tail_slot, tail_len : (L,) int64
        Each lane's events after its last fetch (the one that found its
        queue empty): their first slot and number.
    queue_first : (G+1,) int64
        Where each work-group's rays start in ``queue_slot`` and ``queue_len``.
    queue_slot, queue_len : (R,) int64
        Per ray, in queue order: the slot of its first event (the one after
        the fetch that took it) and its events up to and including the next
        fetch.
    error : (2,) int64
        (lane, queue position) of a fetch that breaks the queue (a position
        taken twice, or past the group's rays), else (-1, -1).
    """
    n = len(lengths)
    n_groups = (n + group_lanes - 1) // group_lanes
    runs = lengths.copy()
    tail_slot = np.zeros(n, dtype=np.int64)
    tail_len = np.zeros(n, dtype=np.int64)
    counts = np.zeros(n_groups + 1, dtype=np.int64)
    error = np.full(2, -1, dtype=np.int64)
    # Pass 1: the rays of each group, and each lane's first and last fetch.
    for lane in range(n):
        here = start[lane]
        for e in range(lengths[lane]):
            if e:
                here = next_slot(pool, here, chunk)
            if (pool[here, 0] & 0xFF) == fetch:
                if runs[lane] == lengths[lane]:
                    runs[lane] = e + 1
                if e + 1 < lengths[lane]:
                    after = next_slot(pool, here, chunk)
                    tail_slot[lane] = after
                    tail_len[lane] = lengths[lane] - e - 1
                    if (pool[after, 0] & 0xFF) == sample:
                        counts[lane // group_lanes + 1] += 1
                else:
                    tail_len[lane] = 0
    queue_first = np.cumsum(counts)
    queue_slot = np.full(queue_first[-1], -1, dtype=np.int64)
    queue_len = np.zeros(queue_first[-1], dtype=np.int64)
    # Pass 2: each ray at its queue position, its length once the next fetch is found.
    for lane in range(n):
        here = start[lane]
        at = -1
        for e in range(lengths[lane]):
            if e:
                here = next_slot(pool, here, chunk)
            if (pool[here, 0] & 0xFF) != fetch:
                continue
            if at >= 0:
                queue_len[at] = e - queue_len[at]
                at = -1
            if e + 1 < lengths[lane] and (pool[next_slot(pool, here, chunk), 0] & 0xFF) == sample:
                q = lane // group_lanes
                k = np.int64(pool[here, 1])
                if k >= queue_first[q + 1] - queue_first[q] or queue_slot[queue_first[q] + k] >= 0:
                    error[0], error[1] = lane, k
                    return runs, tail_slot, tail_len, queue_first, queue_slot, queue_len, error
                at = queue_first[q] + k
                queue_slot[at] = next_slot(pool, here, chunk)
                queue_len[at] = e
        if at >= 0:
            # A ray whose trace ends without a fetch after it: it runs to the end of the trace.
            queue_len[at] = lengths[lane] - 1 - queue_len[at]
    return runs, tail_slot, tail_len, queue_first, queue_slot, queue_len, error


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
    """

    def __init__(self, warp, block, active, mask, line_start, lines):
        self.warp = warp
        self.block = block
        self.active = active
        self.mask = mask
        self.line_start = line_start
        self.lines = lines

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
                         self.lines[line_idx]), line_idx

    @classmethod
    def concatenate(cls, parts):
        """The steps of ``parts`` one after the other."""
        line_start, base = [np.zeros(1, dtype=np.int64)], 0
        for part in parts:
            line_start.append(part.line_start[1:] + base)
            base += len(part.lines)
        return cls(np.concatenate([p.warp for p in parts]), np.concatenate([p.block for p in parts]),
                   np.concatenate([p.active for p in parts]), np.concatenate([p.mask for p in parts]),
                   np.concatenate(line_start), np.concatenate([p.lines for p in parts]))


def simulate_warps(traces, width, cfg, addr_base, addr_unit, block_bytes, sector_bytes, warp0=0, work_group=None):
    """Replay the warps of ``width`` lanes over a batch of lane traces.

    Parameters
    ----------
    traces : traversal.traces.LaneTraces
        Each lane's events in order, as the traced kernels write them:
        ``block | buffer << 8`` and, for a memory event, the index of the
        element it reads in its buffer.
    width : int
        SIMD width, 1..1024.
    cfg : traversal.cfg.ControlFlowGraph
        The graph of the loop variant that made the traces.
    addr_base : (n_buffers,) int64
        Byte address of each buffer.
    addr_unit : (n_buffers,) int64
        Bytes per element of each buffer: a memory event reads from byte
        ``addr_base[b] + index * addr_unit[b]``, computed in 64 bits.
    block_bytes : (B,) int64
        Bytes each memory block reads.
    sector_bytes : int
        Coalescing granule, bytes, a power of two: the caches' sector size
        (their line size where lines have no sectors).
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
        If a lane's trace leaves the control-flow graph, or a fetch breaks
        its work-group's queue.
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
    width = check_width(width)
    if sector_bytes <= 0 or sector_bytes & (sector_bytes - 1):
        raise ValueError(f"sector size {sector_bytes} is not a power of two")
    pool, chunk = traces.pool, int(traces.chunk)
    start = np.asarray(traces.start, dtype=np.int64)
    lengths = np.asarray(traces.lengths, dtype=np.int64)
    n_warps = -(-len(lengths) // width)
    fetch = cfg.block("fetch") if "fetch" in cfg.names else -1
    work_group = get_lane_map().group_items if work_group is None else int(work_group)
    set_warps = 1
    if fetch >= 0:
        check_persistent_width(width, work_group)
        if warp0 * width % work_group:
            raise ValueError(f"warp {warp0} of {width} lanes does not start a work-group")
        set_warps = max(1, work_group // width)
    # Sets of warps are independent: replay contiguous runs of them on numba's threads (the loop releases the GIL).
    n_sets = -(-n_warps // set_warps)
    n_chunks = max(1, min(nb.get_num_threads(), n_sets // 64))
    bounds = [min(n_sets * k // n_chunks * set_warps, n_warps) for k in range(n_chunks + 1)]
    args = (cfg.ipdom(), cfg.edges, cfg.exit, cfg.memory, np.asarray(block_bytes, dtype=np.int64),
            np.asarray(addr_base, dtype=np.int64), np.asarray(addr_unit, dtype=np.int64), int(sector_bytes))

    def run(k):
        a, b = bounds[k] * width, min(bounds[k + 1] * width, len(lengths))
        if fetch >= 0:
            *queues, error = _queues(pool, start[a:b], lengths[a:b], chunk, fetch, cfg.block("sample"), work_group)
            if error[0] >= 0:
                return None, (a + error[0], error[1])
        else:
            none = np.zeros(0, np.int64)
            queues = (lengths[a:b], none, none, np.zeros(1, np.int64), none, none)
        runs, tail_slot, tail_len, queue_first, queue_slot, queue_len = queues
        return _simulate(pool, start[a:b], lengths[a:b], chunk, b - a, int(width), *args, int(warp0 + bounds[k]),
                         set_warps, fetch, runs, tail_slot, tail_len, work_group, queue_first, queue_slot,
                         queue_len), None

    if n_chunks == 1:
        parts = [run(0)]
    else:
        with ThreadPoolExecutor(n_chunks) as executor:
            parts = list(executor.map(run, range(n_chunks)))
    for k, (part, bad_fetch) in enumerate(parts):
        if bad_fetch is not None:
            lane, position = bad_fetch
            raise TraceError(f"lane {warp0 * width + lane}: a fetch of queue position {position}, taken twice or "
                             "past its work-group's rays")
        error = part[-1]
        if error[0] >= 0:
            names = cfg.names + ("(end of trace)",)
            raise TraceError(f"lane {(warp0 + bounds[k]) * width + error[0]}: {names[error[1]]} -> "
                             f"{names[error[2]]} is not an edge of the control-flow graph (or the lane is not "
                             "where its warp is)")
    return WarpSteps.concatenate([WarpSteps(*part[:-1]) for part, _ in parts])
