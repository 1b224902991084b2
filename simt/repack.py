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
    run by the rules of :mod:`simt.warps` (:mod:`simt.reconvergence`); a slot holds a lane (with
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

A warp's stack, the issue of its steps and their record are those of
:mod:`simt.warps`, through the primitives of :mod:`simt.reconvergence`
(a warp's slot table says which lane each slot holds); parking, barriers
and regrouping are this module's own.  ``P = 1`` is tested equal to
:mod:`simt.warps`, step for step.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np

from accel.util.arrays import grow
from accel.util.bits import trailing_zeros
from accel.util.errors import InputError

from .reconvergence import (GraphArrays, LanePositions, Stacks, TraceArrays, Turns, WarpTable, WorkQueues,
                            new_stacks, open_stack, run_turns, step_buffers, step_scratch, trimmed)
from .warps import TraceError, WarpSteps, check_width

POLICIES = {"dwf": (False, True), "compact": (False, False), "wavefront": (True, False)}
"""Re-packing policies (see the module's docstring): (park at every loop head, lanes keep their home slot)."""

MAX_POOL = 1024

_FREE, _LIVE = 0, 1


def check_pool(pool_warps, policy="dwf"):
    """Validate a pool size (warps, 1..1024) and a policy name; raises :class:`InputError`."""
    if isinstance(pool_warps, bool) or not isinstance(pool_warps, (int, np.integer)) \
            or not 1 <= pool_warps <= MAX_POOL:
        raise InputError(f"re-packing pool of {pool_warps!r} warps is outside 1..{MAX_POOL}")
    if policy not in POLICIES:
        raise InputError(f"re-packing policy {policy!r}: use {', '.join(POLICIES)}")
    return int(pool_warps), policy


class Policy(NamedTuple):
    """Where and when warps park, and where moved lanes go (see the module's docstring).

    Attributes
    ----------
    loop_block : int
        The traversal loop's head, where warps park.
    always : bool
        Park at every loop head (else only with fewer than ``W`` active lanes).
    home : bool
        Lanes keep their home slot (else take any free slot).
    """

    loop_block: int
    always: bool
    home: bool


class Contexts(NamedTuple):
    """The warps of a pool (contexts), warp ``c`` at ``[c]``; free ones are reused for the warps made later.

    Attributes
    ----------
    lane : (n, W) int64
        The lane in each slot (an index of the batch's lanes), or -1.
    stacks : simt.reconvergence.Stacks
        Their reconvergence stacks.
    id : (n,) int64
        Each warp's id (the ``warp`` of its steps).
    state : (n,) int8
        Free or live.
    fresh : (n,) bool
        Has issued no step since the last barrier (so it does not park).
    order : (n,) int64
        The live warps by id, in ``order[:n_order]``.
    """

    lane: np.ndarray
    stacks: Stacks
    id: np.ndarray
    state: np.ndarray
    fresh: np.ndarray
    order: np.ndarray


class Resumes(NamedTuple):
    """Where each lane of a pool resumes at a barrier, lane ``first + i`` at ``[i]``.

    Attributes
    ----------
    block : (n,) int64
        The block of the topmost entry of its warp's stack that holds it (-1: in no warp).
    warp : (n,) int64
        Its warp (context).
    slot : (n,) int64
        Its slot there.
    """

    block: np.ndarray
    warp: np.ndarray
    slot: np.ndarray


@nb.njit(cache=True)
def _new_contexts(n, width, n_words):
    """Room for ``n`` warps of ``width`` slots, all free, their stacks ``n_words`` words wide."""
    return Contexts(np.full((n, width), -1, dtype=np.int64), new_stacks(n, 8, n_words), np.zeros(n, dtype=np.int64),
                    np.zeros(n, dtype=np.int8), np.zeros(n, dtype=np.bool_), np.empty(n, dtype=np.int64))


@nb.njit(cache=True)
def _more_contexts(ctx):
    """Twice the room for warps: the arrays grown, new warps free."""
    n = ctx.state.shape[0]
    st = ctx.stacks
    ctx = Contexts(grow(ctx.lane, 2 * n), Stacks(grow(st.pc, 2 * n), grow(st.reconverge, 2 * n), grow(st.mask, 2 * n),
                                                 grow(st.depth, 2 * n)),
                   grow(ctx.id, 2 * n), grow(ctx.state, 2 * n), grow(ctx.fresh, 2 * n), grow(ctx.order, 2 * n))
    ctx.state[n:] = _FREE
    ctx.lane[n:] = -1
    return ctx


@nb.njit(cache=True)
def _new_warp(ctx, n_order, stats):
    """A free warp (grown room if none is) made live, not fresh, with the next id (``stats[0]``) and a stack of
    one entry (to set), listed last in ``ctx.order[:n_order]``.

    Returns the warp and the contexts.
    """
    c = 0
    while c < ctx.state.shape[0] and ctx.state[c] != _FREE:
        c += 1
    if c == ctx.state.shape[0]:
        ctx = _more_contexts(ctx)
    ctx.state[c] = _LIVE
    ctx.fresh[c] = False
    ctx.id[c] = stats[0]
    stats[0] += 1
    ctx.order[n_order] = c
    ctx.stacks.depth[c] = 1
    return c, ctx


@nb.njit(cache=True)
def _unlist(order, n_order, i):
    """Take ``order[i]`` out of ``order[:n_order]`` (the rest keep their order); the live warps left."""
    for i2 in range(i, n_order - 1):
        order[i2] = order[i2 + 1]
    return n_order - 1


@nb.njit(cache=True)
def _drop_lanes(stacks, c, words):
    """Take the slots set in ``words`` out of every entry of stack ``c``, delete the entries left empty.

    An empty entry's children are empty too, so what stays above it only
    reconverges below it: deleting it keeps the stack's meaning.
    """
    out = 0
    for d in range(stacks.depth[c]):
        empty = True
        for k in range(words.shape[0]):
            stacks.mask[c, d, k] &= ~words[k]
            if stacks.mask[c, d, k]:
                empty = False
        if not empty:
            stacks.pc[c, out] = stacks.pc[c, d]
            stacks.reconverge[c, out] = stacks.reconverge[c, d]
            for k in range(words.shape[0]):
                stacks.mask[c, out, k] = stacks.mask[c, d, k]
            out += 1
    stacks.depth[c] = out


@nb.njit(cache=True)
def _fewest(per_slot, n, home):
    """The fewest warps that hold ``n`` lanes, ``per_slot[j]`` of home slot ``j``."""
    return per_slot.max() if home else (n + per_slot.shape[0] - 1) // per_slot.shape[0]


@nb.njit(cache=True)
def _resume_points(first, n_here, ctx, n_order, exit_block, home):
    """Where the ``n_here`` lanes of the pool from lane ``first`` resume (every live warp parked).

    Returns their :class:`Resumes`, the lanes each warp holds, whether a
    lane resumes at each block, and the fewest warps that hold the loop
    lanes (those of the top entries).
    """
    width = ctx.lane.shape[1]
    n_words = ctx.stacks.mask.shape[2]
    one = np.uint64(1)
    where = np.full(n_here, -1, dtype=np.int64)
    owner = np.empty(n_here, dtype=np.int64)
    slot_of = np.empty(n_here, dtype=np.int64)
    remaining = np.zeros(ctx.state.shape[0], dtype=np.int64)
    present = np.zeros(exit_block + 1, dtype=np.bool_)
    seen = np.zeros(n_words, dtype=np.uint64)
    per_slot = np.zeros(width, dtype=np.int64)
    n_loop = 0
    for i in range(n_order):
        c = ctx.order[i]
        seen[:] = 0
        top = ctx.stacks.depth[c] - 1
        for d in range(top, -1, -1):
            for k in range(n_words):
                m = ctx.stacks.mask[c, d, k] & ~seen[k]
                seen[k] |= m
                while m:
                    low = m & (~m + one)
                    m ^= low
                    j = k * 64 + trailing_zeros(low)
                    lane = ctx.lane[c, j] - first
                    where[lane], owner[lane], slot_of[lane] = ctx.stacks.pc[c, d], c, j
                    remaining[c] += 1
                    present[ctx.stacks.pc[c, d]] = True
                    if d == top:
                        n_loop += 1
                        per_slot[lane % width] += 1
    return Resumes(where, owner, slot_of), remaining, present, _fewest(per_slot, n_loop, home)


@nb.njit(cache=True)
def _count_at(resumes, p, home, at_p, per_slot):
    """Count the lanes resuming at block ``p`` of each warp into ``at_p`` (and of each home slot into
    ``per_slot``); the fewest warps that hold them."""
    at_p[:] = 0
    per_slot[:] = 0
    n_p = 0
    for lane in range(resumes.block.shape[0]):
        if resumes.block[lane] == p:
            at_p[resumes.warp[lane]] += 1
            per_slot[lane % per_slot.shape[0]] += 1
            n_p += 1
    return _fewest(per_slot, n_p, home)


@nb.njit(cache=True)
def _receivers(order, n_order, at_p, remaining, need, targets):
    """Into ``targets``, the ``need`` at most of the live warps all of whose ``remaining`` lanes resume at a block
    (``at_p`` of them), the most first, ties to the lower id (``order`` is by id); returns how many."""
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
    return n_recv


@nb.njit(cache=True)
def _give_up(ctx, n_order, resumes, p, at_p, remaining, receivers):
    """Every live warp with lanes resuming at block ``p`` but not among ``receivers`` takes them out of its stack
    (see :func:`_drop_lanes`); one left empty is freed.  Returns the live warps left."""
    words = np.zeros(ctx.stacks.mask.shape[2], dtype=np.uint64)
    one = np.uint64(1)
    i = 0
    while i < n_order:
        c = ctx.order[i]
        keep = at_p[c] == 0
        for q in range(receivers.shape[0]):
            keep |= receivers[q] == c
        if keep:
            i += 1
            continue
        words[:] = 0
        for lane in range(resumes.block.shape[0]):
            if resumes.block[lane] == p and resumes.warp[lane] == c:
                words[resumes.slot[lane] // 64] |= one << np.uint64(resumes.slot[lane] % 64)
        _drop_lanes(ctx.stacks, c, words)
        remaining[c] -= at_p[c]
        if ctx.stacks.depth[c] == 0:
            ctx.state[c] = _FREE
            n_order = _unlist(ctx.order, n_order, i)
        else:
            i += 1
    return n_order


@nb.njit(cache=True)
def _free_slot(stacks, c, width, j, home, words):
    """A free slot of warp ``c`` (of ``width`` slots) for a lane of home slot ``j``: ``j`` itself (``home``), else
    the lowest free one; -1 if there is none.  ``words`` is room for a mask."""
    one = np.uint64(1)
    words[:] = 0
    for d in range(stacks.depth[c]):
        for k in range(words.shape[0]):
            words[k] |= stacks.mask[c, d, k]
    if not home:
        j = 0
        while j < width and words[j // 64] >> np.uint64(j % 64) & one:
            j += 1
    if j < width and not words[j // 64] >> np.uint64(j % 64) & one:
        return j
    return -1


@nb.njit(cache=True)
def _move_lanes(first, home, exit_block, ctx, n_order, resumes, p, targets, n_recv, stats):
    """The lanes resuming at block ``p`` outside the receivers ``targets[:n_recv]``, in lane order, into the
    receivers in rank order, then into new warps (parked, one entry: ``p``, reconverging at the virtual exit),
    each into a free slot (:func:`_free_slot`); each joins every entry of its new warp's stack.

    Returns the contexts (grown if new warps needed room) and the live warps.
    """
    width = ctx.lane.shape[1]
    words = np.zeros(ctx.stacks.mask.shape[2], dtype=np.uint64)
    one = np.uint64(1)
    n_used = n_recv
    t_first = 0
    for lane in range(resumes.block.shape[0]):
        if resumes.block[lane] != p:
            continue
        moved = True
        for q in range(n_recv):
            moved &= resumes.warp[lane] != targets[q]
        if not moved:
            continue
        stats[2] += 1
        t_i = 0 if home else t_first
        while True:
            if t_i == n_used:
                c, ctx = _new_warp(ctx, n_order, stats)
                n_order += 1
                ctx.stacks.pc[c, 0] = p
                ctx.stacks.reconverge[c, 0] = exit_block
                ctx.stacks.mask[c, 0] = 0
                targets[t_i] = c
                n_used += 1
            c = targets[t_i]
            j = _free_slot(ctx.stacks, c, width, lane % width, home, words)
            if j >= 0:
                break
            t_i += 1
        t_first = t_i
        ctx.lane[c, j] = first + lane
        for d in range(ctx.stacks.depth[c]):
            ctx.stacks.mask[c, d, j // 64] |= one << np.uint64(j % 64)
    return ctx, n_order


@nb.njit(cache=True)
def _regroup(first, n_here, policy, exit_block, ctx, n_order, targets, stats):
    """A barrier of the pool of the ``n_here`` lanes from ``first`` (see the module's docstring); every live warp
    is parked.  ``targets`` is room for a block's receivers and new warps.

    Returns the contexts (grown if new warps needed room) and the number of
    live warps; ``stats`` counts warps made, regroups and lanes moved.
    """
    resumes, remaining, present, need = _resume_points(first, n_here, ctx, n_order, exit_block, policy.home)
    if need >= n_order:
        return ctx, n_order
    stats[1] += 1
    at_p = np.zeros(ctx.state.shape[0], dtype=np.int64)
    per_slot = np.zeros(ctx.lane.shape[1], dtype=np.int64)
    # The loop lanes first, then the lanes waiting at each block, by block id; finished lanes stay put.
    for g in range(exit_block + 1):
        p = policy.loop_block if g == 0 else g - 1 if g - 1 < policy.loop_block else g
        if p == exit_block or not present[p]:
            continue
        if at_p.shape[0] < ctx.state.shape[0]:
            at_p = np.zeros(ctx.state.shape[0], dtype=np.int64)
            remaining = grow(remaining, ctx.state.shape[0])
        need = _count_at(resumes, p, policy.home, at_p, per_slot)
        n_recv = _receivers(ctx.order, n_order, at_p, remaining, need, targets)
        n_order = _give_up(ctx, n_order, resumes, p, at_p, remaining, targets[:n_recv])
        ctx, n_order = _move_lanes(first, policy.home, exit_block, ctx, n_order, resumes, p, targets, n_recv, stats)
    return ctx, n_order


@nb.njit(cache=True, nogil=True)
def _repack(traces, width, pool_warps, policy, graph, memory, queues, steps):
    """Replay every pool of a batch (``traces``: :class:`~simt.reconvergence.TraceArrays`) under ``policy``, each
    lane running its own trace (``queues``: :meth:`~simt.reconvergence.WorkQueues.own_traces`), into ``steps``
    (:func:`~simt.reconvergence.step_buffers`).

    Returns the steps (:func:`simt.reconvergence.trimmed`; warp ids from 0
    in this batch); an error triple (lane, from, to) or (-1, ...); and
    (warps made, regroups, lanes moved).
    """
    n_lanes = traces.lengths.shape[0]
    n_words = (width + 63) // 64
    per_pool = width * pool_warps
    stats = np.zeros(3, dtype=np.int64)
    scratch = step_scratch(width, graph.exit_block, memory)
    # Per lane of the pool: events left and next pool slot.
    left = np.zeros(per_pool, dtype=np.int64)
    slot = np.zeros(per_pool, dtype=np.int64)
    ctx = _new_contexts(2 * pool_warps + 2, width, n_words)
    # The receivers and new warps of one group of a barrier: at most pool_warps (a pool has pool_warps lanes of
    # each home slot).
    targets = np.empty(pool_warps, dtype=np.int64)
    for first in range(0, n_lanes, per_pool):
        n_here = min(per_pool, n_lanes - first)
        positions = LanePositions(left, slot, first)
        n_order = 0
        for w in range((n_here + width - 1) // width):
            c, ctx = _new_warp(ctx, n_order, stats)
            n_order += 1
            for j in range(width):
                lane = first + w * width + j
                ctx.lane[c, j] = lane if lane < first + n_here else -1
            open_stack(traces, queues.runs, first + w * width, first + n_here, width, positions, ctx.stacks, c,
                       graph.exit_block)
        while n_order > 0:
            # The warps run by id, each until it parks or ends; then those parked are at a barrier.
            table, steps, ok = run_turns(traces, graph, queues, positions,
                                         WarpTable(ctx.lane, ctx.stacks, ctx.id),
                                         Turns(ctx.order[:n_order], False, policy.loop_block, policy.always,
                                               ctx.fresh), steps, scratch)
            if not ok:
                return trimmed(steps), scratch.error, stats
            ctx = Contexts(ctx.lane, table.stacks, ctx.id, ctx.state, ctx.fresh, ctx.order)
            i = 0
            while i < n_order:
                if ctx.stacks.depth[ctx.order[i]] == 0:
                    ctx.state[ctx.order[i]] = _FREE
                    n_order = _unlist(ctx.order, n_order, i)
                else:
                    i += 1
            if n_order:
                ctx, n_order = _regroup(first, n_here, policy, graph.exit_block, ctx, n_order, targets, stats)
                ctx.fresh[ctx.order[:n_order]] = True
    return trimmed(steps), scratch.error, stats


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


def simulate_repacked(traces, width, cfg, memory, pool_warps, policy="dwf", warp0=0, lane0=0):
    """Replay pools of ``pool_warps`` warps of ``width`` lanes with re-packing at the traversal-loop head.

    Parameters
    ----------
    traces, width, cfg, memory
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
        If a lane's trace leaves the control-flow graph (or has an event
        of no block of it).
    ValueError
        If the sector size is not a power of two, or a read may span more
        than 15 sectors.
    """
    width = check_width(width)
    pool_warps, policy = check_pool(pool_warps, policy)
    memory = memory.checked()
    graph = GraphArrays.of(cfg)
    traces = TraceArrays.of(traces, graph, memory)
    n_lanes = len(traces.lengths)
    per_pool = width * pool_warps
    n_pools = -(-n_lanes // per_pool)
    # Pools are independent: replay contiguous runs of them on numba's threads (the loop releases the GIL).
    n_chunks = max(1, min(nb.get_num_threads(), n_pools // 16))
    bounds = [n_pools * k // n_chunks for k in range(n_chunks + 1)]
    rules = Policy(cfg.block("loop"), *POLICIES[policy])

    def run(k):
        a, b = bounds[k] * per_pool, min(bounds[k + 1] * per_pool, n_lanes)
        batch = traces.lanes(a, b)
        return _repack(batch, width, pool_warps, rules, graph, memory, WorkQueues.own_traces(batch.lengths, per_pool),
                       step_buffers(width, batch, memory))

    if n_chunks == 1:
        parts = [run(0)]
    else:
        with ThreadPoolExecutor(n_chunks) as executor:
            parts = list(executor.map(run, range(n_chunks)))
    stats, out = RepackStats(), []
    for k, (steps, error, counts) in enumerate(parts):
        if error[0] >= 0:
            names = cfg.names + ("(end of trace)",)
            raise TraceError(f"lane {lane0 + bounds[k] * per_pool + error[0]}: {names[error[1]]} -> "
                             f"{names[error[2]]} is not an edge of the control-flow graph (or the lane is not "
                             "where its warp is)")
        made, regroups, moved = (int(x) for x in counts)
        out.append(WarpSteps(steps[0] + (warp0 + stats.warps), *steps[1:]))
        stats.warps += made
        stats.regroups += regroups
        stats.lanes_moved += moved
    return WarpSteps.concatenate(out), stats
