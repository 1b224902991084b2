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

A lane whose trace has ended is at the virtual exit block, which
post-dominates every block.  A transition missing from the control-flow graph
is an error (:class:`TraceError`).
"""

from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np

from accel.util.arrays import grow
from accel.util.errors import InputError


class TraceError(ValueError):
    """A lane's trace does not follow the kernel's control-flow graph."""


MAX_WIDTH = 1024


def check_width(width):
    """Validate a SIMD width, raising :class:`InputError` unless it is in 1..1024."""
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or not 1 <= width <= MAX_WIDTH:
        raise InputError(f"SIMD width {width!r} is outside 1..{MAX_WIDTH}")
    return int(width)


@nb.njit(cache=True, nogil=True)
def _simulate(events, lengths, n_lanes, width, ipdom, edges, exit_block, memory, mem_bytes, addr_base,
              addr_unit, sector_bytes, warp0):
    """Replay every warp of a batch.

    Returns per step: warp, block, active lanes, mask words, sector range;
    the sectors; an error triple (lane, from, to) or (-1, ...).
    """
    n_words = (width + 63) // 64
    n_warps = (n_lanes + width - 1) // width
    cap = 1024
    s_warp = np.empty(cap, dtype=np.int64)
    s_block = np.empty(cap, dtype=np.int16)
    s_active = np.empty(cap, dtype=np.int32)
    s_mask = np.empty((cap, n_words), dtype=np.uint64)
    s_lines = np.empty(cap + 1, dtype=np.int64)
    lines = np.empty(4096, dtype=np.int64)
    n_steps = 0
    n_lines = 0
    s_lines[0] = 0
    error = np.full(3, -1, dtype=np.int64)
    depth_cap = 64
    spc = np.empty(depth_cap, dtype=np.int64)
    srpc = np.empty(depth_cap, dtype=np.int64)
    smask = np.empty((depth_cap, width), dtype=np.bool_)
    pos = np.zeros(width, dtype=np.int64)
    nxt = np.empty(width, dtype=np.int64)
    tmp = np.empty(width * (max(mem_bytes.max(), 1) // sector_bytes + 2), dtype=np.int64)
    for w in range(n_warps):
        first = w * width
        depth = 1
        spc[0] = 0
        srpc[0] = exit_block
        for j in range(width):
            pos[j] = 0
            smask[0, j] = False
            if first + j < n_lanes:
                smask[0, j] = lengths[first + j] > 0
        spc[0] = exit_block
        for j in range(width):
            if smask[0, j]:
                spc[0] = events[first + j, 0, 0] & 0xFF
                break
        while depth > 0:
            top = depth - 1
            pc = spc[top]
            if pc == srpc[top] or pc == exit_block:
                depth -= 1
                continue
            if n_steps + 1 >= s_warp.shape[0]:
                s_warp = grow(s_warp, n_steps + 2)
                s_block = grow(s_block, n_steps + 2)
                s_active = grow(s_active, n_steps + 2)
                s_mask = grow(s_mask, n_steps + 2)
                s_lines = grow(s_lines, s_warp.shape[0] + 1)
            active = 0
            for k in range(n_words):
                s_mask[n_steps, k] = 0
            n_tmp = 0
            for j in range(width):
                if not smask[top, j]:
                    continue
                lane = first + j
                if (events[lane, pos[j], 0] & 0xFF) != pc:
                    error[0], error[1], error[2] = lane, pc, events[lane, pos[j], 0] & 0xFF
                    return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], \
                        s_lines[:n_steps + 1], lines[:n_lines], error
                active += 1
                s_mask[n_steps, j // 64] |= np.uint64(1) << np.uint64(j % 64)
                if memory[pc] >= 0:
                    # The event holds an element index: scaled in 64 bits, it stays right past 4 GiB.
                    a = addr_base[memory[pc]] + np.int64(events[lane, pos[j], 1]) * addr_unit[memory[pc]]
                    # A read may cross sectors (a 36 B node spans up to three of 32 B).
                    for sector in range(a // sector_bytes, (a + mem_bytes[pc] - 1) // sector_bytes + 1):
                        tmp[n_tmp] = sector
                        n_tmp += 1
                p = pos[j] + 1
                nxt[j] = (events[lane, p, 0] & 0xFF) if p < lengths[lane] else exit_block
                pos[j] = p
                if not edges[pc, nxt[j]]:
                    error[0], error[1], error[2] = lane, pc, nxt[j]
                    return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], \
                        s_lines[:n_steps + 1], lines[:n_lines], error
            s_warp[n_steps] = warp0 + w
            s_block[n_steps] = pc
            s_active[n_steps] = active
            if n_tmp > 0:
                srt = np.sort(tmp[:n_tmp])
                lines = grow(lines, n_lines + n_tmp)
                lines[n_lines] = srt[0]
                n_lines += 1
                for q in range(1, n_tmp):
                    if srt[q] != srt[q - 1]:
                        lines[n_lines] = srt[q]
                        n_lines += 1
            n_steps += 1
            s_lines[n_steps] = n_lines
            # Where do the active lanes go next?
            target = -1
            diverged = False
            for j in range(width):
                if smask[top, j]:
                    if target < 0:
                        target = nxt[j]
                    elif nxt[j] != target:
                        diverged = True
            if not diverged:
                spc[top] = target
                continue
            r = ipdom[pc]
            base_mask = smask[top].copy()
            if srpc[top] == r:
                depth -= 1
            else:
                spc[top] = r
            for t in range(exit_block, -1, -1):
                if t == r:
                    continue
                any_lane = False
                for j in range(width):
                    if base_mask[j] and nxt[j] == t:
                        any_lane = True
                        break
                if not any_lane:
                    continue
                if depth == spc.shape[0]:
                    spc = grow(spc, depth + 1)
                    srpc = grow(srpc, depth + 1)
                    smask = grow(smask, depth + 1)
                spc[depth] = t
                srpc[depth] = r
                for j in range(width):
                    smask[depth, j] = base_mask[j] and nxt[j] == t
                depth += 1
    return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], s_lines[:n_steps + 1], \
        lines[:n_lines], error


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
        n_lines = np.diff(self.line_start)
        return WarpSteps(self.warp[keep], self.block[keep], self.active[keep], self.mask[keep],
                         np.r_[0, np.cumsum(n_lines[keep])].astype(np.int64),
                         self.lines[np.repeat(keep, n_lines)])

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


def simulate_warps(events, lengths, width, cfg, addr_base, addr_unit, block_bytes, sector_bytes, warp0=0):
    """Replay the warps of ``width`` lanes over a batch of lane traces.

    Parameters
    ----------
    events : (L, cap, 2) uint32
        Each lane's events in order, as the traced kernels write them:
        ``block | buffer << 8`` and, for a memory event, the index of the
        element it reads in its buffer (entries past a lane's length are
        ignored).
    lengths : (L,) int
        Events per lane.
    width : int
        SIMD width, 1..1024.
    cfg : traversal.cfg.ControlFlowGraph
    addr_base : (n_buffers,) int64
        Byte address of each buffer.
    addr_unit : (n_buffers,) int64
        Bytes per element of each buffer: a memory event reads from byte
        ``addr_base[b] + index * addr_unit[b]``, computed in 64 bits.
    block_bytes : (B,) int64
        Bytes each memory block reads.
    sector_bytes : int
        Coalescing granule, bytes: the caches' sector size (their line size
        where lines have no sectors).
    warp0 : int
        Global index of the batch's first warp.

    Returns
    -------
    WarpSteps

    Raises
    ------
    TraceError
        If a lane's trace leaves the control-flow graph.
    """
    width = check_width(width)
    events = np.ascontiguousarray(events, dtype=np.uint32)
    lengths = np.asarray(lengths, dtype=np.int64)
    n_warps = -(-len(lengths) // width)
    # Warps are independent: replay contiguous runs of them on numba's threads (the loop releases the GIL).
    n_chunks = max(1, min(nb.get_num_threads(), n_warps // 64))
    bounds = [n_warps * k // n_chunks for k in range(n_chunks + 1)]
    args = (cfg.ipdom(), cfg.edges, cfg.exit, cfg.memory, np.asarray(block_bytes, dtype=np.int64),
            np.asarray(addr_base, dtype=np.int64), np.asarray(addr_unit, dtype=np.int64), int(sector_bytes))

    def run(k):
        a, b = bounds[k] * width, min(bounds[k + 1] * width, len(lengths))
        return _simulate(events[a:b], lengths[a:b], b - a, int(width), *args, int(warp0 + bounds[k]))

    if n_chunks == 1:
        parts = [run(0)]
    else:
        with ThreadPoolExecutor(n_chunks) as pool:
            parts = list(pool.map(run, range(n_chunks)))
    for k, part in enumerate(parts):
        error = part[-1]
        if error[0] >= 0:
            names = cfg.names + ("(end of trace)",)
            raise TraceError(f"lane {(warp0 + bounds[k]) * width + error[0]}: {names[error[1]]} -> "
                             f"{names[error[2]]} is not an edge of the control-flow graph (or the lane is not "
                             "where its warp is)")
    return WarpSteps.concatenate([WarpSteps(*part[:-1]) for part in parts])
