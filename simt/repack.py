"""Ray re-packing: warps of a pool regrouped at the traversal-loop head (numba).

The replay of :mod:`simt.warps` keeps each warp's lanes for the whole
frame.  Here the warps of a *pool* of ``P`` consecutive warps (lanes
``kPW ... (k+1)PW - 1``) exchange lanes at the head of the traversal loop
(:data:`traversal.cfg.LOOP_HEADER`), as dynamic warp formation does in
hardware (Fung et al. 2007) and a wavefront tracer does in software by
compacting its ray queue between iterations.  Pools are independent of each
other; ``P = 1`` is the replay of :mod:`simt.warps`, step for step.

Warps
    A warp (a *context*) has ``W`` slots and its own reconvergence stack,
    run by exactly the rules of :mod:`simt.warps`; a slot holds a lane (with
    its own trace position) or nothing.  The pool starts with the static
    warps: warp ``w`` holds lanes ``wW + j`` in slot ``j``.  Warps get ids in
    the order they are made (the static warps first), and those ids are the
    ``warp`` of their steps; a warp whose stack empties is gone.
Parking
    A warp whose top entry is about to run the loop head *parks* there,
    without issuing it, if
    ``dwf``, ``compact``: that entry has fewer than ``W`` active lanes (a
    full warp runs on);
    ``wavefront``: always (every iteration ends at a barrier).
    A warp that has issued no step since the last barrier does not park (so
    every barrier is followed by progress).
Scheduling
    The running warp with the lowest id runs until it parks or ends; then the
    next.  When no warp of the pool is running and some are parked, the pool
    is at a *barrier*: every warp still alive is parked at the loop head.
    (The order changes which steps come first, not which steps there are:
    a warp's steps between two barriers depend on its state only.)
Barrier
    A lane of a parked warp *resumes* at the block of the topmost entry of
    its warp's stack that holds it: the loop head for the lanes of the top
    entries (the *loop lanes*); a reconvergence point for the lanes that
    wait lower (rays that have left the loop wait at ``done``, work-items
    that have finished at ``exit``).  Let ``m`` be the parked warps and
    ``n`` the fewest warps that can hold the ``K`` loop lanes: ``ceil(K /
    W)`` where a lane may take any slot (``compact``, ``wavefront``); the
    most loop lanes of one home slot (a lane's slot in its static warp)
    where lanes keep their home slot (``dwf``).  If ``n < m`` the pool *regroups*; otherwise
    every warp resumes as it was (so a pool of one warp never regroups).
Regrouping
    The lanes are regrouped by the block they resume at: the loop lanes
    first, then the lanes of each other block in block order (a finished
    lane, at the virtual exit, stays where it is).  For a block ``b`` whose
    lanes need ``n_b`` warps at the fewest (counted as above):

    * *Receivers*: of the warps all of whose lanes resume at ``b``, the
      ``n_b`` with the most of them (ties to the lower id) keep their lanes,
      slots and stacks.
    * Every other warp gives up its lanes at ``b``: they leave all its stack
      entries, the entries left empty are deleted (an empty entry's children
      are empty, so what stays above it reconverges below it) and a warp
      left with no lanes is gone.
    * The lanes given up are *moved*, in lane order, into the receivers in
      rank order, then into new warps made as needed (ids after all others;
      one entry: ``b``, reconverging at the virtual exit).  ``compact``,
      ``wavefront``: a lane takes the lowest free slot of the first warp that
      has one (lanes are compacted).  ``dwf``: a lane keeps its home slot and goes to the
      first warp where it is free (Fung's DWF keeps a thread in its home
      SIMD lane so that its registers stay in their bank; moving a ray to
      another slot is what a software queue does, through memory).  Either
      way exactly ``n_b`` warps then hold the lanes at ``b``.
    * A moved lane joins every entry of its new warp's stack: from ``b``
      every path reaches each of that stack's reconvergence points (the
      warp's own lanes took such a path from the branch that set them), so
      the lane reconverges there with the warp's lanes.

    So loop lanes fill as few warps as they can, and the lanes whose rays
    ended go on, packed too, to shade, store and start their next sample
    instead of waiting for the rays they were with.  Then every warp
    resumes.

Costs: a *regroup* is a barrier that regroups; *lanes moved* are the lanes
that changed warp (in hardware DWF a change of warp moves no data, in a
software re-packer it writes and reads the ray's state).  Steps are
:class:`simt.warps.WarpSteps` in issue order, each with the sectors its
lanes read coalesced as in :mod:`simt.warps`, so efficiency and lines per
request compare with the replay's; re-packed warps mix rays of several
static warps, which is where their extra memory traffic shows.

A warp's set-up, first stack entry and growth are those of
:mod:`simt.warps`; the issue of one step (:func:`_issue`, :func:`_coalesce`,
:func:`_branch`) repeats the replay's inlined loop, because the replay calling
one such helper (with its hash set of sectors and its queues) ran 1.2-1.7x
slower (numba 0.68, one thread, on captured frames), and ``P = 1`` here is
tested equal to it, step for step.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.util.arrays import grow
from accel.util.errors import InputError
from traversal.traces import next_slot

from .warps import (TraceError, WarpSteps, _bit_index, _deeper, _more_steps, _open_stack, _sector_list,
                    _sort_descending, _step_buffers, _targets, check_width)

POLICIES = {"dwf": (False, True), "compact": (False, False), "wavefront": (True, False)}
"""Re-packing policies (see the module's docstring): (park at every loop head, lanes keep their home slot)."""

MAX_POOL = 1024

_FREE, _RUNNING, _PARKED = 0, 1, 2


def check_pool(pool_warps, policy="dwf"):
    """Validate a pool size (warps, 1..1024) and a policy name; raises :class:`InputError`."""
    if isinstance(pool_warps, bool) or not isinstance(pool_warps, (int, np.integer)) \
            or not 1 <= pool_warps <= MAX_POOL:
        raise InputError(f"re-packing pool of {pool_warps!r} warps is outside 1..{MAX_POOL}")
    if policy not in POLICIES:
        raise InputError(f"re-packing policy {policy!r}: use {', '.join(POLICIES)}")
    return int(pool_warps), policy


@nb.njit(cache=True, inline="always")
def _issue(pool, chunk, lane_of, state0, left, slot, words, pc, edges, exit_block, mem, span, base, unit,
           sector_shift, tmp, tmask, taken, is_taken, error):
    """Run block ``pc`` for the slots set in ``words``, as :func:`simt.warps._simulate` does.

    Slot ``j`` holds lane ``lane_of[j]`` whose events left and next pool
    slot are ``left[lane - state0]`` and ``slot[lane - state0]``.  Appends the sectors read to ``tmp``; sets the
    lanes going to target ``t`` in ``tmask[t]`` and lists the targets in
    ``taken`` (marked in ``is_taken``).

    Returns (active lanes, sectors in ``tmp``, targets taken); active is -1
    after an error, with ``error`` set to (lane, from, to).
    """
    one = np.uint64(1)
    active = 0
    n_tmp = 0
    n_taken = 0
    for k in range(words.shape[0]):
        m = words[k]
        while m:
            low = m & (~m + one)
            m ^= low
            lane = lane_of[k * 64 + _bit_index(low)]
            i = lane - state0
            here = slot[i]
            if (pool[here, 0] & 0xFF) != pc:
                error[0], error[1], error[2] = lane, pc, pool[here, 0] & 0xFF
                return -1, n_tmp, n_taken
            active += 1
            if mem >= 0:
                a = base + np.int64(pool[here, 1]) * unit
                for sector in range(a >> sector_shift, (a + span) >> sector_shift):
                    if n_tmp == 0 or tmp[n_tmp - 1] != sector:
                        tmp[n_tmp] = sector
                        n_tmp += 1
            left[i] -= 1
            if left[i] > 0:
                here = next_slot(pool, here, chunk)
                slot[i] = here
                t = np.int64(pool[here, 0] & 0xFF)
            else:
                t = exit_block
            if not edges[pc, t]:
                error[0], error[1], error[2] = lane, pc, t
                return -1, n_tmp, n_taken
            if not is_taken[t]:
                is_taken[t] = True
                taken[n_taken] = t
                n_taken += 1
            tmask[t, k] |= low
    return active, n_tmp, n_taken


@nb.njit(cache=True, inline="always")
def _coalesce(tmp, n_tmp, lines, n_lines):
    """Append the distinct sectors of ``tmp[:n_tmp]``, ascending, to ``lines``; returns (lines, their count)."""
    if n_tmp > 0:
        srt = tmp[:n_tmp]
        srt.sort()
        lines = grow(lines, n_lines + n_tmp)
        lines[n_lines] = srt[0]
        n_lines += 1
        for q in range(1, n_tmp):
            if srt[q] != srt[q - 1]:
                lines[n_lines] = srt[q]
                n_lines += 1
    return lines, n_lines


@nb.njit(cache=True, inline="always")
def _branch(spc, srpc, smask, depth, pc, ipdom, taken, n_taken, tmask, is_taken):
    """A stack after its top entry ran ``pc`` and its lanes went to ``taken[:n_taken]`` (rules of :mod:`simt.warps`).

    The stack must have room for ``n_taken`` more entries.  Clears ``tmask``
    and ``is_taken`` of the targets; returns the new depth.
    """
    top = depth - 1
    for q in range(n_taken):
        is_taken[taken[q]] = False
    if n_taken == 1:
        spc[top] = taken[0]
        for k in range(tmask.shape[1]):
            tmask[taken[0], k] = 0
        return depth
    r = ipdom[pc]
    if srpc[top] == r:
        depth -= 1
    else:
        spc[top] = r
    _sort_descending(taken, n_taken)
    for q in range(n_taken):
        t = taken[q]
        if t != r:
            spc[depth] = t
            srpc[depth] = r
            for k in range(tmask.shape[1]):
                smask[depth, k] = tmask[t, k]
            depth += 1
        for k in range(tmask.shape[1]):
            tmask[t, k] = 0
    return depth


@nb.njit(cache=True)
def _popcount(words):
    n = 0
    for k in range(words.shape[0]):
        m = words[k]
        while m:
            m &= m - np.uint64(1)
            n += 1
    return n


@nb.njit(cache=True)
def _more_contexts(c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order):
    """Twice the room for warps: the arrays grown, new warps free."""
    n = c_state.shape[0]
    c_lane, c_spc, c_srpc, c_smask = grow(c_lane, 2 * n), grow(c_spc, 2 * n), grow(c_srpc, 2 * n), grow(c_smask, 2 * n)
    c_depth, c_id, c_state, c_fresh, order = grow(c_depth, 2 * n), grow(c_id, 2 * n), grow(c_state, 2 * n), \
        grow(c_fresh, 2 * n), grow(order, 2 * n)
    c_state[n:] = _FREE
    c_lane[n:] = -1
    return c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order


@nb.njit(cache=True)
def _new_warp(state, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order, n_order, stats):
    """A free warp (grown room if none is) made ``state``, not fresh, with the next id (``stats[0]``) and a stack of
    one entry (to set), listed last in ``order[:n_order]``.

    Returns the warp and the warp arrays.
    """
    c = 0
    while c < c_state.shape[0] and c_state[c] != _FREE:
        c += 1
    if c == c_state.shape[0]:
        c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order = _more_contexts(
            c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order)
    c_state[c] = state
    c_fresh[c] = False
    c_id[c] = stats[0]
    stats[0] += 1
    order[n_order] = c
    c_depth[c] = 1
    return c, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order


@nb.njit(cache=True)
def _drop_lanes(spc, srpc, smask, depth, words):
    """Take the slots set in ``words`` out of every entry of a stack, delete the entries left empty; the new depth.

    An empty entry's children are empty too, so what stays above it only
    reconverges below it: deleting it keeps the stack's meaning.
    """
    out = 0
    for d in range(depth):
        empty = True
        for k in range(words.shape[0]):
            smask[d, k] &= ~words[k]
            if smask[d, k]:
                empty = False
        if not empty:
            spc[out] = spc[d]
            srpc[out] = srpc[d]
            for k in range(words.shape[0]):
                smask[out, k] = smask[d, k]
            out += 1
    return out


@nb.njit(cache=True)
def _regroup(first, n_here, width, home, loop_block, exit_block, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id,
             c_state, c_fresh, order, n_order, targets, stats):
    """A barrier of the pool whose lanes start at ``first`` (see the module's docstring); every live warp is parked.

    Returns the warp arrays (grown if new warps needed room) and the number
    of live warps; ``stats`` counts warps made, regroups and lanes moved.
    """
    n_words = (width + 63) // 64
    one = np.uint64(1)
    # Where each lane of the pool resumes (-1: in no warp), its warp and slot.
    where = np.full(n_here, -1, dtype=np.int64)
    owner = np.empty(n_here, dtype=np.int64)
    slot_of = np.empty(n_here, dtype=np.int64)
    remaining = np.zeros(c_state.shape[0], dtype=np.int64)
    present = np.zeros(exit_block + 1, dtype=np.bool_)
    seen = np.zeros(n_words, dtype=np.uint64)
    per_slot = np.zeros(width, dtype=np.int64)
    n_loop = 0
    for i in range(n_order):
        c = order[i]
        seen[:] = 0
        for d in range(c_depth[c] - 1, -1, -1):
            for k in range(n_words):
                m = c_smask[c, d, k] & ~seen[k]
                seen[k] |= m
                while m:
                    low = m & (~m + one)
                    m ^= low
                    j = k * 64 + _bit_index(low)
                    lane = c_lane[c, j] - first
                    where[lane], owner[lane], slot_of[lane] = c_spc[c, d], c, j
                    remaining[c] += 1
                    present[c_spc[c, d]] = True
                    if d == c_depth[c] - 1:
                        n_loop += 1
                        per_slot[lane % width] += 1
    need = per_slot.max() if home else (n_loop + width - 1) // width
    if need >= n_order:
        return c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order, n_order
    stats[1] += 1
    words = np.zeros(n_words, dtype=np.uint64)
    at_p = np.zeros(c_state.shape[0], dtype=np.int64)
    # The loop lanes first, then the lanes waiting at each block, by block id; finished lanes stay put.
    for g in range(exit_block + 1):
        p = loop_block if g == 0 else g - 1 if g - 1 < loop_block else g
        if p == exit_block or not present[p]:
            continue
        if at_p.shape[0] < c_state.shape[0]:
            at_p = np.zeros(c_state.shape[0], dtype=np.int64)
            remaining = grow(remaining, c_state.shape[0])
        at_p[:] = 0
        per_slot[:] = 0
        n_p = 0
        for lane in range(n_here):
            if where[lane] == p:
                at_p[owner[lane]] += 1
                per_slot[lane % width] += 1
                n_p += 1
        need = per_slot.max() if home else (n_p + width - 1) // width
        # Receivers: warps whose lanes all resume at p, the most first, ties to the lower id (`order` is by id).
        n_recv = 0
        for i in range(n_order):
            c = order[i]
            if at_p[c] == 0 or at_p[c] != remaining[c]:
                continue
            q = n_recv
            while q > 0 and at_p[targets[q - 1]] < at_p[c]:
                q -= 1
            if q == need:
                continue
            n_recv = min(n_recv + 1, need)
            for q2 in range(n_recv - 1, q, -1):
                targets[q2] = targets[q2 - 1]
            targets[q] = c
        # The other warps give up their lanes at p.
        i = 0
        while i < n_order:
            c = order[i]
            keep = at_p[c] == 0
            for q in range(n_recv):
                keep |= targets[q] == c
            if keep:
                i += 1
                continue
            words[:] = 0
            for lane in range(n_here):
                if where[lane] == p and owner[lane] == c:
                    words[slot_of[lane] // 64] |= one << np.uint64(slot_of[lane] % 64)
            c_depth[c] = _drop_lanes(c_spc[c], c_srpc[c], c_smask[c], c_depth[c], words)
            remaining[c] -= at_p[c]
            if c_depth[c] == 0:
                c_state[c] = _FREE
                for i2 in range(i, n_order - 1):
                    order[i2] = order[i2 + 1]
                n_order -= 1
            else:
                i += 1
        # Their lanes, in lane order, into the receivers in rank order, then into new warps.
        n_used = n_recv
        t_first = 0
        for lane in range(n_here):
            if where[lane] != p:
                continue
            moved = True
            for q in range(n_recv):
                moved &= owner[lane] != targets[q]
            if not moved:
                continue
            stats[2] += 1
            t_i = 0 if home else t_first
            while True:
                if t_i == n_used:
                    c, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order = _new_warp(
                        _PARKED, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order, n_order,
                        stats)
                    n_order += 1
                    c_spc[c, 0] = p
                    c_srpc[c, 0] = exit_block
                    c_smask[c, 0] = 0
                    targets[t_i] = c
                    n_used += 1
                c = targets[t_i]
                words[:] = 0
                for d in range(c_depth[c]):
                    for k in range(n_words):
                        words[k] |= c_smask[c, d, k]
                j = lane % width if home else 0
                if not home:
                    while j < width and words[j // 64] >> np.uint64(j % 64) & one:
                        j += 1
                if j < width and not words[j // 64] >> np.uint64(j % 64) & one:
                    break
                t_i += 1
            t_first = t_i
            c_lane[c, j] = first + lane
            for d in range(c_depth[c]):
                c_smask[c, d, j // 64] |= one << np.uint64(j % 64)
    return c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order, n_order


@nb.njit(cache=True, nogil=True)
def _repack(pool, start, lengths, chunk, n_lanes, width, pool_warps, loop_block, always, home, ipdom, edges,
            exit_block, memory, mem_bytes, addr_base, addr_unit, sector_bytes):
    """Replay every pool of a batch under the policy of the module's docstring.

    ``always``: park at every loop head (else only with fewer than ``width``
    active lanes); ``home``: lanes keep their home slot (else any slot).

    Returns per step: warp (ids from 0 in this batch), block, active lanes,
    mask words, sector range; the sectors; an error triple (lane, from, to)
    or (-1, ...); and (warps made, regroups, lanes moved).
    """
    n_words = (width + 63) // 64
    per_pool = width * pool_warps
    s_warp, s_block, s_active, s_mask, s_lines, lines = _step_buffers(n_words)
    n_steps = 0
    n_lines = 0
    error = np.full(3, -1, dtype=np.int64)
    stats = np.zeros(3, dtype=np.int64)
    tmask, taken, is_taken = _targets(exit_block, n_words)
    tmp, sector_shift = _sector_list(width, mem_bytes, sector_bytes)
    # Per lane of the pool: events left and next pool slot.
    left = np.zeros(per_pool, dtype=np.int64)
    slot = np.zeros(per_pool, dtype=np.int64)
    # The warps: slot -> lane (an index of lengths), stacks, id, state; `order` lists the live ones by id.
    n_ctx = 2 * pool_warps + 2
    c_lane = np.full((n_ctx, width), -1, dtype=np.int64)
    c_spc = np.empty((n_ctx, 8), dtype=np.int64)
    c_srpc = np.empty((n_ctx, 8), dtype=np.int64)
    c_smask = np.zeros((n_ctx, 8, n_words), dtype=np.uint64)
    c_depth = np.zeros(n_ctx, dtype=np.int64)
    c_id = np.zeros(n_ctx, dtype=np.int64)
    c_state = np.zeros(n_ctx, dtype=np.int8)
    c_fresh = np.zeros(n_ctx, dtype=np.bool_)
    order = np.empty(n_ctx, dtype=np.int64)
    # The receivers and new warps of one group of a barrier: at most pool_warps (a pool has pool_warps lanes of
    # each home slot).
    targets = np.empty(pool_warps, dtype=np.int64)
    for first in range(0, n_lanes, per_pool):
        n_here = min(per_pool, n_lanes - first)
        n_order = 0
        for w in range((n_here + width - 1) // width):
            c, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order = _new_warp(
                _RUNNING, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order, n_order, stats)
            n_order += 1
            for j in range(width):
                lane = first + w * width + j
                c_lane[c, j] = lane if lane < first + n_here else -1
            _open_stack(pool, start, lengths, lengths, first + w * width, first + n_here, width, first, left, slot,
                        c_spc, c_srpc, c_smask, c, exit_block)
        while n_order > 0:
            c = -1
            for i in range(n_order):
                if c_state[order[i]] == _RUNNING:
                    c = order[i]
                    break
            if c >= 0:
                while c_depth[c] > 0:
                    top = c_depth[c] - 1
                    pc = c_spc[c, top]
                    if pc == c_srpc[c, top] or pc == exit_block:
                        c_depth[c] = top
                        continue
                    if pc == loop_block and not c_fresh[c] and (always or _popcount(c_smask[c, top]) < width):
                        c_state[c] = _PARKED
                        break
                    c_fresh[c] = False
                    if n_steps + 1 >= s_warp.shape[0]:
                        s_warp, s_block, s_active, s_mask, s_lines = _more_steps(s_warp, s_block, s_active, s_mask,
                                                                                 s_lines, n_steps + 2)
                    mem = memory[pc]
                    for k in range(n_words):
                        s_mask[n_steps, k] = c_smask[c, top, k]
                    active, n_tmp, n_taken = _issue(
                        pool, chunk, c_lane[c], first, left, slot, c_smask[c, top], pc, edges, exit_block,
                        mem, mem_bytes[pc] - 1 + sector_bytes, addr_base[max(mem, 0)], addr_unit[max(mem, 0)],
                        sector_shift, tmp, tmask, taken, is_taken, error)
                    if active < 0:
                        return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], \
                            s_lines[:n_steps + 1], lines[:n_lines], error, stats
                    s_warp[n_steps] = c_id[c]
                    s_block[n_steps] = pc
                    s_active[n_steps] = active
                    lines, n_lines = _coalesce(tmp, n_tmp, lines, n_lines)
                    n_steps += 1
                    s_lines[n_steps] = n_lines
                    if c_depth[c] + n_taken > c_spc.shape[1]:
                        c_spc, c_srpc, c_smask = _deeper(c_spc, c_srpc, c_smask, c_depth[c] + n_taken)
                    c_depth[c] = _branch(c_spc[c], c_srpc[c], c_smask[c], c_depth[c], pc, ipdom, taken, n_taken,
                                         tmask, is_taken)
                if c_depth[c] == 0:
                    c_state[c] = _FREE
                    i = 0
                    while order[i] != c:
                        i += 1
                    for i in range(i, n_order - 1):
                        order[i] = order[i + 1]
                    n_order -= 1
                continue
            # A barrier: every live warp is parked at the loop head.
            c_lane, c_spc, c_srpc, c_smask, c_depth, c_id, c_state, c_fresh, order, n_order = _regroup(
                first, n_here, width, home, loop_block, exit_block, c_lane, c_spc, c_srpc, c_smask, c_depth, c_id,
                c_state, c_fresh, order, n_order, targets, stats)
            for i in range(n_order):
                c_state[order[i]] = _RUNNING
                c_fresh[order[i]] = True
    return s_warp[:n_steps], s_block[:n_steps], s_active[:n_steps], s_mask[:n_steps], s_lines[:n_steps + 1], \
        lines[:n_lines], error, stats


@dataclass
class RepackStats:
    """What re-packing did over some pools.

    Attributes
    ----------
    warps : int
        Warps made (the static warps and those regrouping made).
    regroups : int
        Barriers that regrouped lanes.
    lanes_moved : int
        Lanes that changed warp, summed over the regroups.
    """

    warps: int = 0
    regroups: int = 0
    lanes_moved: int = 0


def simulate_repacked(traces, width, pool_warps, cfg, addr_base, addr_unit, block_bytes, sector_bytes,
                      policy="dwf", warp0=0, lane0=0):
    """Replay pools of ``pool_warps`` warps of ``width`` lanes with re-packing at the traversal-loop head.

    Parameters
    ----------
    traces, width, cfg, addr_base, addr_unit, block_bytes, sector_bytes
        As :func:`simt.warps.simulate_warps`.
    pool_warps : int
        Warps per pool, 1..1024; pool ``k`` holds lanes ``k * pool_warps * width`` on.
    policy : str
        One of :data:`POLICIES`.
    warp0 : int
        Id of the batch's first warp; warps are numbered on in the order they are made.
    lane0 : int
        Index of the batch's first lane in the frame (for error messages).

    Returns
    -------
    (simt.warps.WarpSteps, RepackStats)
        The steps, pool after pool, each pool's in issue order (a warp's
        steps need not be contiguous); and the costs.

    Raises
    ------
    TraceError
        If a lane's trace leaves the control-flow graph.
    """
    width = check_width(width)
    pool_warps, policy = check_pool(pool_warps, policy)
    if sector_bytes <= 0 or sector_bytes & (sector_bytes - 1):
        raise ValueError(f"sector size {sector_bytes} is not a power of two")
    pool, chunk = traces.pool, int(traces.chunk)
    start = np.asarray(traces.start, dtype=np.int64)
    lengths = np.asarray(traces.lengths, dtype=np.int64)
    per_pool = width * pool_warps
    n_pools = -(-len(lengths) // per_pool)
    # Pools are independent: replay contiguous runs of them on numba's threads (the loop releases the GIL).
    n_chunks = max(1, min(nb.get_num_threads(), n_pools // 16))
    bounds = [n_pools * k // n_chunks for k in range(n_chunks + 1)]
    args = (cfg.block("loop"), *POLICIES[policy], cfg.ipdom(), cfg.edges, cfg.exit, cfg.memory,
            np.asarray(block_bytes, dtype=np.int64), np.asarray(addr_base, dtype=np.int64),
            np.asarray(addr_unit, dtype=np.int64), int(sector_bytes))

    def run(k):
        a, b = bounds[k] * per_pool, min(bounds[k + 1] * per_pool, len(lengths))
        return _repack(pool, start[a:b], lengths[a:b], chunk, b - a, width, pool_warps, *args)

    if n_chunks == 1:
        parts = [run(0)]
    else:
        with ThreadPoolExecutor(n_chunks) as executor:
            parts = list(executor.map(run, range(n_chunks)))
    stats, out = RepackStats(), []
    for k, part in enumerate(parts):
        error = part[6]
        if error[0] >= 0:
            names = cfg.names + ("(end of trace)",)
            raise TraceError(f"lane {lane0 + bounds[k] * per_pool + error[0]}: {names[error[1]]} -> "
                             f"{names[error[2]]} is not an edge of the control-flow graph (or the lane is not "
                             "where its warp is)")
        made, regroups, moved = (int(x) for x in part[7])
        out.append(WarpSteps(part[0] + (warp0 + stats.warps), *part[1:6]))
        stats.warps += made
        stats.regroups += regroups
        stats.lanes_moved += moved
    return WarpSteps.concatenate(out), stats
