"""The cache model: work-groups dispatched to compute units, per-unit L1s and a shared L2, LRU (numba).

Dispatch
    The warps whose first work-item lies in work-group ``g`` (``group_items``
    work-items, the launch's lane map's: 64, or 256 for ``wg16``) form one
    dispatch group: the work-group's ``G/W`` warps where ``W`` divides ``G``,
    a single warp (one slot) where ``W > G``.  Groups go out in
    order; each goes to the first compute unit, round-robin from the one after
    the last unit served, with free warp slots for all of its warps; when none
    has room the dispatcher waits until warps finish (slots free per warp).  A
    group larger than a whole unit (``W * resident_warps < G``) goes to a unit
    that is free of waiting warps and has ``resident_warps`` slots free, and
    its other warps enter the unit's slots as its warps finish.
Issue
    Units take turns; at its turn a unit with resident warps issues one step
    of the next of them (round-robin over its slots).  That order of steps is
    the order in which their coalesced requests reach the caches: each sector
    is looked up in its unit's L1, and on a miss in the L2.
Carry-over
    :meth:`CacheModel.replay` is given a frame's warps batch by batch.  It
    runs until the dispatcher needs a work-group the batches so far do not
    complete, then pauses; unfinished warps keep their remaining steps for the
    next call, and units their resident warps, so the order and the hits do
    not depend on how the frame was cut into batches.  Memory stays bounded by
    the resident warps plus a batch.  Unless asked for per-step results
    (``per_step``), the model returns hits per finished warp and holds of an
    unfinished warp only its hits so far and the sectors of the steps it has
    not issued yet (an issued step's hits are final), in an arena that
    holds at most as many words no warp needs as words it does before a
    batch is appended, and doubles its room when it grows, where the
    per-step results hold the whole warp, its masks and each step's issue
    order, unit and hits, until it finishes.
Step records
    The issue loop reads a warp's steps as one stream of words
    (:func:`_encode`): a record per step that requests sectors (a word of
    their count and of the steps without sectors that follow it, then the
    sectors), 4 bytes a word while every sector index fits in 32 bits, 8
    after.  A step without sectors, two of three, reads no memory at all,
    and a warp's next record is one line the CPU fetches ahead: the issue
    order interleaves every resident warp, and reading each step's offset
    and sectors from two arrays of the whole batch took seven tenths of the
    model's time (W = 16, the bench's AO frame), the lookups a tenth.
Sectors
    Requests are in sectors (:attr:`simt.presets.CacheLevel.sector_bytes`);
    caches are tagged by line, with a valid bit per sector.  A sector of a
    line present but not valid is a miss that fetches that sector only, as
    NVIDIA's L1 and L2 do; where the sector is the line this is a plain LRU
    cache.  Hit rates are thus sector hit rates (Nsight Compute's
    ``l1tex__t_sector_hit_rate``, ``lts__t_sector_hit_rate``).
"""

from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np

from accel.util.arrays import grown
from accel.util.bits import prefetch, trailing_zeros

from .reconvergence import next_in_round
from .warps import WarpSteps


@nb.njit(cache=True, inline="always")
def lru_access(tags, valid, sector, sectors_per_line, sets, first):
    """Look one sector up in one cache, the sets ``first .. first+sets-1`` of ``tags`` and ``valid``; insert it
    on a miss.  True on a hit.

    Parameters
    ----------
    tags, valid : (n, ways) int64
        Each set's line tags from the most recently used to the least
        (-1 empty, at the end), and per-way bit masks of the valid sectors
        (bit ``k`` for the line's sector ``k``; not kept where a line is
        one sector).
    sector : int
        Address / sector size.
    sectors_per_line : int
        1..63.
    sets, first : int
        The cache's sets, and where they start (the L1s of all units are
        one array: a unit's, taken as a view, would cost reference counts at
        every lookup).
    """
    # Divisions cost more than the lookup: a sector that is its line, and sets a power of two, take none.
    line, bit = sector, np.int64(1)
    if sectors_per_line > 1:
        line = sector // sectors_per_line
        bit <<= sector - line * sectors_per_line
    s = first + (line & (sets - 1) if sets & (sets - 1) == 0 else line % sets)
    # Ways in recency order, not stamped: a hit is mostly among the first ways, where a stamp per way made every
    # lookup read them all; on a miss the least recent way, the last, goes.
    ways = tags.shape[1]
    w = 0
    while w < ways - 1 and tags[s, w] != line:
        w += 1
    hit = tags[s, w] == line
    for v in range(w, 0, -1):
        tags[s, v] = tags[s, v - 1]
    tags[s, 0] = line
    if sectors_per_line == 1:
        # A line of one sector is valid while present: its bits are never read.
        return hit
    bits = valid[s, w] if hit else np.int64(0)
    for v in range(w, 0, -1):
        valid[s, v] = valid[s, v - 1]
    valid[s, 0] = bits | bit
    return hit and (bits & bit) != 0


# Slots of the scalar state that _run carries between calls.
_NEXT, _NEXT_CU, _ISSUE_CU, _ISSUED, _RESIDENT_SUM = range(5)


class Cache(NamedTuple):
    """One cache level's lines, LRU, as :func:`lru_access` reads them; the L1s have a leading axis per unit.

    Attributes
    ----------
    tags, valid : ([n_cu,] sets, ways) int64
        Line tags, each set's most recent first (-1 empty), and per-way bit masks of the valid sectors (not
        kept where a line is one sector).
    """

    tags: np.ndarray
    valid: np.ndarray

    @classmethod
    def empty(cls, shape):
        """No lines, in ``shape`` ([n_cu,] sets, ways)."""
        return cls(*(np.full(shape, v, dtype=np.int64) for v in (-1, 0)))


class Units(NamedTuple):
    """The compute units' warp slots and dispatch state, updated in place by :func:`_run`.

    Attributes
    ----------
    slot_warp : (n_cu, resident) int64
        The warp in each slot (an index of the call's warps), or -1.
    slot_pos : (n_cu, resident) int64
        The step it issues next.
    slot_at : (n_cu, resident) int64
        The word of its stream (:attr:`CallWarps.stream`) where its next record starts.
    slot_run : (n_cu, resident) int64
        Steps without sectors it issues before it reads that record.
    turn : (n_cu,) int64
        The slot a unit looks at first for its next issue (round-robin).
    wait_next, wait_end : (n_cu,) int64
        The warps of a unit's last group still waiting for a slot: ``wait_next .. wait_end - 1``.
    state : (5,) int64
        The scalar state (``_NEXT`` ... ``_RESIDENT_SUM``).
    """

    slot_warp: np.ndarray
    slot_pos: np.ndarray
    slot_at: np.ndarray
    slot_run: np.ndarray
    turn: np.ndarray
    wait_next: np.ndarray
    wait_end: np.ndarray
    state: np.ndarray


class CallWarps(NamedTuple):
    """The warps of one :func:`_run`, their steps contiguous per warp.

    Attributes
    ----------
    ids : (K,) int64
        Global ids, ascending.
    step_begin, step_end : (K,) int64
        Each warp's range of steps (ascending and disjoint; steps between
        them belong to no warp of the call): with per-step results, indices
        of the results' steps; without, a count only.
    stream_begin : (K,) int64
        Where each warp's records start in ``stream``: those of its steps
        from ``step_begin`` on.
    line_start : (S+1,) int64
        With per-step results, each step's range of their sectors (without, a single zero, never read).
    stream : (N,) uint32 or int64
        The warps' step records (:func:`_encode`).
    """

    ids: np.ndarray
    step_begin: np.ndarray
    step_end: np.ndarray
    stream_begin: np.ndarray
    line_start: np.ndarray
    stream: np.ndarray


_STEP_RESULTS = ("rank", "cu", "step_l1", "step_l2", "line_l1", "line_l2")
"""The per-step and per-sector results of a :class:`Replayed`, as :class:`StepHits` holds them."""

StepHits = NamedTuple("StepHits", [(name, np.ndarray) for name in _STEP_RESULTS])
StepHits.__doc__ = """The arrays of :class:`Replayed` that :func:`_run` writes, with their names."""


class Hits(NamedTuple):
    """What :func:`_run` writes: hits per warp, and per step and sector where ``per_step``.

    Attributes
    ----------
    warp_l1, warp_l2 : (K,) int64
        Sectors of each warp's steps that hit in L1, and that missed L1 but hit L2.
    warp_done : (K,) bool
        The warp finished.
    per_step : bool
        Write ``steps``.
    steps : StepHits
        Each step's issue position, unit and hits, and each sector's (as
        :class:`Replayed`); empty without ``per_step``.
    """

    warp_l1: np.ndarray
    warp_l2: np.ndarray
    warp_done: np.ndarray
    per_step: bool
    steps: StepHits


@nb.njit(cache=True, inline="always")
def _occupied(occupied, c, r):
    """The first slot of unit ``c`` at or after slot ``r``, round the slots, that holds a warp: ``occupied[c]``
    has a bit per slot (slot ``r`` at bit ``r % 64`` of word ``r // 64``), and at least one is set.

    The scan it replaces, slot by slot, took a fifth of the model's time where units hold few warps."""
    n_words = occupied.shape[1]
    k = r >> 6
    m = occupied[c, k] & (~np.uint64(0) << np.uint64(r & 63))
    while not m:
        k = k + 1 if k + 1 < n_words else 0
        m = occupied[c, k]
    return (k << 6) + trailing_zeros(m)


@nb.njit(cache=True)
def _dispatch(warps, width, group_items, final, units, n_res, occupied):
    """Hand out work-groups (of ``group_items`` work-items, warps of ``width``) while a unit has room; ``n_res``
    counts each unit's resident warps, and ``occupied`` has a bit set per slot that holds one (:func:`_occupied`).
    False to pause: the next group is not complete yet."""
    n_warps = warps.ids.shape[0]
    n_cu, resident = units.slot_warp.shape
    state = units.state
    while True:
        h = state[_NEXT]
        if h == n_warps:
            return final
        g = warps.ids[h] * width // group_items
        e = h + 1
        while e < n_warps and warps.ids[e] * width // group_items == g:
            e += 1
        if e == n_warps and not final:
            return False
        need = min(e - h, resident)
        u = -1
        for k in range(n_cu):
            c = (state[_NEXT_CU] + k) % n_cu
            if units.wait_next[c] == units.wait_end[c] and resident - n_res[c] >= need:
                u = c
                break
        if u < 0:
            return True
        w = h
        for r in range(resident):
            if w == e:
                break
            if units.slot_warp[u, r] < 0:
                units.slot_warp[u, r] = w
                units.slot_pos[u, r] = warps.step_begin[w]
                units.slot_at[u, r] = warps.stream_begin[w]
                units.slot_run[u, r] = 0
                occupied[u, r >> 6] |= np.uint64(1) << np.uint64(r & 63)
                n_res[u] += 1
                w += 1
        units.wait_next[u] = w
        units.wait_end[u] = e
        state[_NEXT] = e
        state[_NEXT_CU] = (u + 1) % n_cu


@nb.njit(cache=True, nogil=True)
def _run(warps, width, group_items, final, units, l1, l2, sectors_per_line, hits):
    """Dispatch and issue until the warps run out or the dispatcher pauses (see the module's docstring).

    Warp and step indices are local to this call's warps.  ``units``, the
    caches ``l1`` and ``l2`` (lines of ``sectors_per_line`` sectors) and
    ``hits`` are updated in place.
    """
    # The arrays out of their tuples once: a field taken in the loop costs reference counts per step (numba 0.68).
    slot_warp, slot_pos, slot_at, slot_run, turn, wait_next, wait_end, state = units
    step_begin, step_end, stream_begin, line_start, stream = \
        warps.step_begin, warps.step_end, warps.stream_begin, warps.line_start, warps.stream
    warp_l1, warp_l2, warp_done, per_step, (rank, step_cu, step_l1, step_l2, line_l1, line_l2) = hits
    n_cu, resident = slot_warp.shape
    l1_sets, l2_sets = l1.tags.shape[1], l2.tags.shape[0]
    ways = l1.tags.shape[2]
    l1_tags, l1_valid = l1.tags.reshape(n_cu * l1_sets, ways), l1.valid.reshape(n_cu * l1_sets, ways)
    l2_tags, l2_valid = l2
    n_res = np.zeros(n_cu, dtype=np.int64)
    occupied = np.zeros((n_cu, (resident + 63) >> 6), dtype=np.uint64)
    for c in range(n_cu):
        for r in range(resident):
            if slot_warp[c, r] >= 0:
                n_res[c] += 1
                occupied[c, r >> 6] |= np.uint64(1) << np.uint64(r & 63)
    if not _dispatch(warps, width, group_items, final, units, n_res, occupied):
        return
    total = n_res.sum()
    # The counters in locals, stored once at the end: in the array, each step's updates waited on the last's.
    c, issued, resident_sum = state[_ISSUE_CU], state[_ISSUED], state[_RESIDENT_SUM]
    while total > 0:
        u = c
        c = next_in_round(c, n_cu)
        if n_res[u] == 0:
            continue
        r = _occupied(occupied, u, turn[u])
        turn[u] = next_in_round(r, resident)
        s = slot_pos[u, r]
        w = slot_warp[u, r]
        if per_step:
            rank[s] = issued
            step_cu[s] = u
        issued += 1
        resident_sum += n_res[u]
        if slot_run[u, r] > 0:
            slot_run[u, r] -= 1
        else:
            at = slot_at[u, r]
            head = np.int64(stream[at])
            n = head & _COUNT_MASK
            slot_run[u, r] = head >> _COUNT_BITS
            first = line_start[s] if per_step else 0
            for j in range(n):
                sector = np.int64(stream[at + 1 + j])
                if lru_access(l1_tags, l1_valid, sector, sectors_per_line, l1_sets, u * l1_sets):
                    warp_l1[w] += 1
                    if per_step:
                        line_l1[first + j] = True
                        step_l1[s] += 1
                elif lru_access(l2_tags, l2_valid, sector, sectors_per_line, l2_sets, 0):
                    warp_l2[w] += 1
                    if per_step:
                        line_l2[first + j] = True
                        step_l2[s] += 1
            slot_at[u, r] = at + 1 + n
            # The warp's next record is read after every other resident warp's steps: asked for now (a twentieth
            # of the model's time at W = 64).
            prefetch(stream, at + 1 + n)
        slot_pos[u, r] = s + 1
        if s + 1 == step_end[w]:
            warp_done[w] = True
            if wait_next[u] < wait_end[u]:
                slot_warp[u, r] = wait_next[u]
                slot_pos[u, r] = step_begin[wait_next[u]]
                slot_at[u, r] = stream_begin[wait_next[u]]
                slot_run[u, r] = 0
                wait_next[u] += 1
            else:
                slot_warp[u, r] = -1
                occupied[u, r >> 6] &= ~(np.uint64(1) << np.uint64(r & 63))
                n_res[u] -= 1
            if not _dispatch(warps, width, group_items, final, units, n_res, occupied):
                break
            total = n_res.sum()
    state[_ISSUE_CU], state[_ISSUED], state[_RESIDENT_SUM] = c, issued, resident_sum


# A record's first word: the sectors of its step, and from bit 16 the steps without sectors after it.
_COUNT_BITS = 16
_COUNT_MASK = (1 << _COUNT_BITS) - 1
_RUN_MAX = (1 << 16) - 1


@nb.njit(cache=True, nogil=True)
def _encode(line_start, lines, first, last, stream, at):
    """The steps ``first[k] .. last[k] - 1`` of each warp ``k`` (their sectors ``lines[line_start[s]:
    line_start[s + 1]]``) as records in ``stream`` from word ``at`` on: a record per step with sectors (and per
    warp's first step, and after :data:`_RUN_MAX` steps without), its word ``n | run << 16`` (``n`` sectors,
    ``run`` steps without sectors after it), then the sectors.  Returns (K+1,) the words where each warp's
    records start, then where the last ends; ``stream`` needs room for a word per step and per sector.
    """
    starts = np.empty(first.shape[0] + 1, dtype=np.int64)
    for k in range(first.shape[0]):
        starts[k] = at
        head, n, run = -1, 0, 0
        for s in range(first[k], last[k]):
            a, b = line_start[s], line_start[s + 1]
            if head >= 0 and a == b and run < _RUN_MAX:
                run += 1
                continue
            if head >= 0:
                stream[head] = n | run << _COUNT_BITS
            head, n, run = at, b - a, 0
            at += 1
            for q in range(a, b):
                stream[at] = lines[q]
                at += 1
        if head >= 0:
            stream[head] = n | run << _COUNT_BITS
    starts[first.shape[0]] = at
    return starts


@nb.njit(cache=True, nogil=True)
def _compact(stream, begin, end):
    """Move the words ``begin[k] .. end[k] - 1`` of each warp ``k`` (ranges ascending and disjoint) to the front
    of ``stream``, in order, in place; ``begin`` and ``end`` follow them.  Returns the words kept."""
    # Every write lands at or before what is still to be read.
    t = 0
    for k in range(begin.shape[0]):
        b, e = begin[k], end[k]
        begin[k] = t
        for p in range(b, e):
            stream[t] = stream[p]
            t += 1
        end[k] = t
    return t


@dataclass
class WarpHits:
    """The sectors of each finished warp that hit in the caches (what the lean :class:`CacheModel` returns).

    Attributes
    ----------
    warp : (K,) int64
        Global ids of the warps, ascending.
    l1, l2 : (K,) int64
        Sectors of each warp's steps that hit in L1, and that missed L1 but hit L2.
    """

    warp: np.ndarray
    l1: np.ndarray
    l2: np.ndarray


@dataclass
class Replayed:
    """Steps of the warps that finished in one :meth:`CacheModel.replay` call, in warp order.

    Attributes
    ----------
    steps : simt.warps.WarpSteps
        Their steps (whole warps, each warp's steps contiguous and in order).
    rank : (S,) int64
        Issue position of each step in the frame (0, 1, ... over all calls).
    cu : (S,) int32
        Compute unit that issued it.
    step_l1, step_l2 : (S,) int32
        Sectors of each step that hit in L1, and that missed L1 but hit L2.
    line_l1, line_l2 : (M,) bool
        The same per requested sector.
    """

    steps: WarpSteps
    rank: np.ndarray
    cu: np.ndarray
    step_l1: np.ndarray
    step_l2: np.ndarray
    line_l1: np.ndarray
    line_l2: np.ndarray

    @classmethod
    def fresh(cls, steps):
        """``steps`` with nothing issued yet."""
        n, m = len(steps), len(steps.lines)
        return cls(steps, np.full(n, -1, np.int64), np.full(n, -1, np.int32), np.zeros(n, np.int32),
                   np.zeros(n, np.int32), np.zeros(m, np.bool_), np.zeros(m, np.bool_))

    def take(self, keep):
        """The steps where ``keep`` (S,) bool is set (whole warps)."""
        idx = np.flatnonzero(keep)
        steps, line_idx = self.steps.select(idx)
        return Replayed(steps, self.rank[idx], self.cu[idx], self.step_l1[idx], self.step_l2[idx],
                        self.line_l1[line_idx], self.line_l2[line_idx])

    @classmethod
    def concatenate(cls, parts):
        """The steps of ``parts`` one after the other."""
        return cls(WarpSteps.concatenate([p.steps for p in parts]),
                   *(np.concatenate([getattr(p, k) for p in parts])
                     for k in _STEP_RESULTS))

    def step_hits(self):
        """The per-step and per-sector arrays, as :func:`_run` writes them (the same arrays)."""
        return StepHits(*(getattr(self, k) for k in _STEP_RESULTS))

    def warp_hits(self):
        """The hits summed per warp: a :class:`WarpHits`."""
        warp = self.steps.warp
        if len(warp) == 0:
            return WarpHits(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))
        first = np.flatnonzero(np.r_[True, warp[1:] != warp[:-1]])
        return WarpHits(warp[first], *(np.add.reduceat(v.astype(np.int64), first)
                                       for v in (self.step_l1, self.step_l2)))


@dataclass
class _Held:
    """What a :class:`CacheModel` holds of its unfinished warps between calls.

    Attributes
    ----------
    warp : (P,) int64
        Their global ids, ascending.
    begin, end : (P,) int64
        Without per-step results, each one's words of ``stream``: the
        records (:func:`_encode`) of its steps not issued yet; with them,
        its steps in ``steps``, issued ones among them (ascending, disjoint).
    left : (P,) int64
        Steps not issued yet (without per-step results).
    l1, l2 : (P,) int64
        Hits of their steps issued so far.
    stream : (N,) uint32 or int64
        Without per-step results, an arena whose first ``n_words`` are in
        use, in 32 bits while every sector so far fits, holding only the
        records of steps not issued yet (an issued step's hits are in
        ``l1``, ``l2``).  Batches are appended to the arena, and it is
        compacted when it holds more words no warp needs than words it
        does: each record is then copied about once, however many calls its
        warp waits for, where copying every held step at every call cost
        more than the model's lookups (a 1280 x 720 frame's resident warps
        are twenty batches).
    n_words : int
    steps : Replayed or None
        With per-step results, the held steps whole, issued ones among them.
    """

    warp: np.ndarray
    begin: np.ndarray
    end: np.ndarray
    left: np.ndarray
    l1: np.ndarray
    l2: np.ndarray
    stream: np.ndarray
    n_words: int = 0
    steps: Replayed = None

    @classmethod
    def empty(cls, width, per_step):
        """No warps held, at SIMD width ``width``; with the per-step results' arrays where ``per_step``."""
        none = np.zeros(0, np.int64)
        steps = Replayed.fresh(WarpSteps.empty(width)) if per_step else None
        return cls(none, none, none, none, none, none, np.zeros(0, np.uint32), 0, steps)

    @property
    def nbytes(self):
        """Bytes of the arrays held."""
        arrays = [self.warp, self.begin, self.end, self.left, self.l1, self.l2, self.stream]
        if self.steps is not None:
            s = self.steps
            arrays += [s.steps.warp, s.steps.block, s.steps.active, s.steps.mask, s.steps.line_start, s.steps.lines,
                       s.steps.successors, s.rank, s.cu, s.step_l1, s.step_l2, s.line_l1, s.line_l2]
        return sum(a.nbytes for a in arrays if a is not None)

    def appended(self, steps, first, wide):
        """The arena (without per-step results) with the records of ``steps`` (a :class:`~simt.warps.WarpSteps`
        whose warps start at the steps ``first``) after its words in use, compacted first where it holds more
        dead words than live ones, and in 64 bits where ``wide``; and where each of their warps' records start,
        then where the last ends."""
        begin, end = self.begin.copy(), self.end.copy()
        stream, n_words = self.stream, self.n_words
        if n_words - int((end - begin).sum()) > n_words // 2:
            n_words = _compact(stream, begin, end)
        if wide and stream.dtype != np.int64:
            stream = stream[:n_words].astype(np.int64)
        need = n_words + len(steps) + len(steps.lines)
        if need > len(stream):
            stream = grown(stream[:n_words], max(need, 2 * len(stream)))
        starts = _encode(steps.line_start, steps.lines, first, np.append(first[1:], len(steps)), stream, n_words)
        return _Held(self.warp, begin, end, self.left, self.l1, self.l2, stream, int(starts[-1])), starts


class CacheModel:
    """Dispatch, issue and the caches of a :class:`~simt.presets.GpuPreset` at one SIMD width, over a frame.

    Parameters
    ----------
    preset : simt.presets.GpuPreset
    width : int
        SIMD width of the warps it is given.
    group_items : int
        Work-items per work-group: the lane map's
        (:attr:`traversal.lane_maps.LaneMap.group_items`).
    per_step : bool
        Return each step's issue order, unit and hits (a :class:`Replayed`),
        holding every step of an unfinished warp until it finishes; without
        it, return the hits per warp (a :class:`WarpHits`) and hold only the
        sectors of the steps not issued yet: a few bytes per step of the
        resident warps' rest, not the whole of their steps.

    Attributes
    ----------
    issued : int
        Steps issued so far.
    resident_sum : int
        Sum, over the issued steps, of the resident warps of the issuing unit
        (the issuing warp included).
    held_bytes : int
        Bytes of the unfinished warps' steps held between calls.
    """

    def __init__(self, preset, width, group_items, per_step=True):
        self.preset, self.width, self.group_items = preset, int(width), int(group_items)
        self.per_step = bool(per_step)
        l1, l2, n_cu, r = preset.l1, preset.l2, preset.compute_units, preset.resident_warps
        self.l1 = Cache.empty((n_cu, l1.sets, l1.ways))
        self.l2 = Cache.empty((l2.sets, l2.ways))
        # Between calls slots hold global warp ids and the offset of the next step among the warp's held ones.
        self.slot_warp = np.full((n_cu, r), -1, dtype=np.int64)
        self.slot_pos = np.zeros((n_cu, r), dtype=np.int64)
        # Without per-step results, the steps without sectors a resident warp issues before its next record.
        self.slot_run = np.zeros((n_cu, r), dtype=np.int64)
        self.turn = np.zeros(n_cu, dtype=np.int64)
        self.wait_next = np.zeros(n_cu, dtype=np.int64)
        self.wait_end = np.zeros(n_cu, dtype=np.int64)
        # _NEXT holds the global id of the first warp not dispatched.
        self.state = np.zeros(5, dtype=np.int64)
        self.held = _Held.empty(self.width, self.per_step)
        # Warps must come in order across calls; the last one handed in so far.
        self.last_warp = -1
        # The largest sector handed in so far: whether held sectors fit in 32 bits.
        self.sector_max = -1

    @property
    def issued(self):
        return int(self.state[_ISSUED])

    @property
    def resident_sum(self):
        return int(self.state[_RESIDENT_SUM])

    @property
    def held_bytes(self):
        return self.held.nbytes

    @property
    def resident_warps_mean(self):
        """Mean resident warps of a unit over its issue slots (steps it issued); nan before any."""
        return self.resident_sum / self.issued if self.issued else float("nan")

    @property
    def occupancy(self):
        """Achieved occupancy: :attr:`resident_warps_mean` / ``resident_warps``, in (0, 1].

        The time average over the cycles in which a unit has warps, as Nsight
        Compute's ``sm__warps_active.avg.pct_of_peak_sustained_active``: a
        unit with resident warps issues one step per turn.
        """
        return self.resident_warps_mean / self.preset.resident_warps

    def replay(self, steps, final=False):
        """Send a batch's warps through dispatch, issue and the caches; return the warps that finished.

        Parameters
        ----------
        steps : simt.warps.WarpSteps
            Complete warps, each with at least one step, numbered after every
            warp of the previous calls.
        final : bool
            No more warps follow: run every warp to its end.

        Returns
        -------
        Replayed or WarpHits
            The warps that finished in this call (of this batch or earlier
            ones): their steps with per-step results, or (without
            ``per_step``) their hits.
        """
        if len(steps) and steps.warp[0] <= self.last_warp:
            raise ValueError(f"warp {steps.warp[0]} comes after warp {self.last_warp}")
        most = int(np.diff(steps.line_start).max()) if len(steps) else 0
        if most > _COUNT_MASK:
            raise ValueError(f"a step of {most} sectors: a record holds at most {_COUNT_MASK}")
        if len(steps):
            self.last_warp = int(steps.warp[-1])
        if len(steps.lines):
            self.sector_max = max(self.sector_max, int(steps.lines.max()))
        wide = self.sector_max >= 1 << 32
        h = self.held
        first = np.flatnonzero(np.r_[True, steps.warp[1:] != steps.warp[:-1]]) if len(steps) else \
            np.zeros(0, np.int64)
        if self.per_step:
            n_held = len(h.steps.steps)
            work = Replayed.concatenate([h.steps, Replayed.fresh(steps)]) if n_held else Replayed.fresh(steps)
            line_start = work.steps.line_start
            begin = np.concatenate([h.begin, first + n_held]).astype(np.int64)
            end = np.concatenate([h.end, first[1:] + n_held, [n_held + len(steps)] if len(steps) else []]
                                 ).astype(np.int64)
        else:
            h, starts = h.appended(steps, first, wide)
            line_start = np.zeros(1, np.int64)
            # Steps are counted, not held: a warp's run from its first step not issued.
            n_left = np.concatenate([h.left, np.diff(np.append(first, len(steps)))]).astype(np.int64)
            end = np.cumsum(n_left)
            begin = end - n_left
            stream_begin = np.concatenate([h.begin, starts[:-1]]).astype(np.int64)
            stream_end = np.concatenate([h.end, starts[1:]]).astype(np.int64)
        warp_ids = np.concatenate([h.warp, steps.warp[first]])
        if not len(warp_ids):
            # Nothing held and nothing handed in: nothing to issue.
            none = np.zeros(0, np.int64)
            return Replayed.fresh(WarpSteps.empty(self.width)) if self.per_step else WarpHits(none, none, none)
        warp_l1, warp_l2 = (np.concatenate([a, np.zeros(len(first), np.int64)]) for a in (h.l1, h.l2))
        warp_done = np.zeros(len(warp_ids), np.bool_)
        step_hits = work.step_hits() if self.per_step else Replayed.fresh(WarpSteps.empty(self.width)).step_hits()
        hits = Hits(warp_l1, warp_l2, warp_done, self.per_step, step_hits)
        # Global ids to this call's indices and back (every id held is among warp_ids).
        held = self.slot_warp >= 0
        slot_warp = np.where(held, np.searchsorted(warp_ids, self.slot_warp), -1)
        slot_pos = np.where(held, begin[np.maximum(slot_warp, 0)] + self.slot_pos, 0)
        slot_run = self.slot_run.copy()
        if self.per_step:
            # The records of every warp's steps from the next it issues.
            after = begin.copy()
            after[slot_warp[held]] = slot_pos[held]
            stream = np.empty(len(work.steps) + len(work.steps.lines), np.int64 if wide else np.uint32)
            stream_begin = _encode(line_start, work.steps.lines, after, end, stream, 0)[:-1]
        else:
            stream = h.stream[:h.n_words]
        slot_at = np.where(held, stream_begin[np.maximum(slot_warp, 0)], 0)
        wait_next = np.searchsorted(warp_ids, self.wait_next)
        wait_end = np.searchsorted(warp_ids, self.wait_end)
        state = self.state.copy()
        state[_NEXT] = np.searchsorted(warp_ids, state[_NEXT])
        _run(CallWarps(warp_ids, begin, end, stream_begin, line_start, stream), self.width, self.group_items, final,
             Units(slot_warp, slot_pos, slot_at, slot_run, self.turn, wait_next, wait_end, state), self.l1, self.l2,
             self.preset.l1.sectors_per_line, hits)
        ids = np.append(warp_ids, warp_ids[-1] + 1 if len(warp_ids) else self.state[_NEXT])
        held = slot_warp >= 0
        # Where each warp's held steps begin from now on: without per-step results its issued steps go.
        keep_from = begin.copy()
        if not self.per_step:
            keep_from[slot_warp[held]] = slot_pos[held]
        self.slot_warp = np.where(held, ids[np.maximum(slot_warp, 0)], -1)
        self.slot_pos = np.where(held, slot_pos - keep_from[np.maximum(slot_warp, 0)], 0)
        # With per-step results each call writes the records afresh, from each warp's next step.
        self.slot_run = np.where(held, slot_run, 0) if not self.per_step else np.zeros_like(slot_run)
        self.wait_next, self.wait_end = ids[wait_next], ids[wait_end]
        state[_NEXT] = ids[state[_NEXT]]
        self.state = state
        left = ~warp_done
        if self.per_step:
            done = np.repeat(warp_done, end - begin)
            rest = work.take(~done)
            kept_start = np.r_[0, np.cumsum((end - begin)[left])].astype(np.int64)
            self.held = _Held(warp_ids[left], kept_start[:-1], kept_start[1:], None, warp_l1[left], warp_l2[left],
                              None, steps=rest)
            return work.take(done)
        at = stream_begin.copy()
        at[slot_warp[held]] = slot_at[held]
        self.held = _Held(warp_ids[left], at[left], stream_end[left], (end - keep_from)[left], warp_l1[left],
                          warp_l2[left], h.stream, h.n_words) if left.any() or not final else \
            _Held.empty(self.width, False)
        return WarpHits(warp_ids[warp_done], warp_l1[warp_done], warp_l2[warp_done])
