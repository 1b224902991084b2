"""The cache model: per-compute-unit L1s and a shared L2, set-associative with LRU replacement (numba).

Warps are assigned to compute units round-robin (warp k to unit k mod CUs).
Each unit keeps ``resident_warps`` warps in flight and issues one step of
the next of them in turn; units take turns too.  That order of steps is the
order in which their coalesced line requests reach the caches: each line is
looked up in its unit's L1, and on a miss in the L2.  Cache state carries
over between batches;
the interleaving is computed per batch.
"""

import numba as nb
import numpy as np


@nb.njit(cache=True)
def lru_access(tags, stamps, line, sets, now):
    """Look ``line`` up in one cache (tags/stamps: (sets, ways)); insert it on a miss. True on a hit."""
    s = line % sets
    victim = 0
    for w in range(tags.shape[1]):
        if tags[s, w] == line:
            stamps[s, w] = now
            return True
        if stamps[s, w] < stamps[s, victim]:
            victim = w
    tags[s, victim] = line
    stamps[s, victim] = now
    return False


@nb.njit(cache=True)
def issue_order(warp_start, warp_cu, n_cu, resident):
    """Global order of steps: units in turn, each cycling over its resident warps, one step each.

    ``warp_start`` (n_warps + 1,) are the warps' step ranges (contiguous).
    """
    n_warps = warp_start.shape[0] - 1
    total = warp_start[n_warps]
    order = np.empty(total, dtype=np.int64)
    queue = np.full((n_cu, n_warps + 1), -1, dtype=np.int64)
    qlen = np.zeros(n_cu, dtype=np.int64)
    for w in range(n_warps):
        c = warp_cu[w]
        queue[c, qlen[c]] = w
        qlen[c] += 1
    slots = np.full((n_cu, resident), -1, dtype=np.int64)
    cursor = np.zeros((n_cu, resident), dtype=np.int64)
    head = np.zeros(n_cu, dtype=np.int64)
    turn = np.zeros(n_cu, dtype=np.int64)
    for c in range(n_cu):
        for r in range(resident):
            if head[c] < qlen[c]:
                slots[c, r] = queue[c, head[c]]
                cursor[c, r] = warp_start[slots[c, r]]
                head[c] += 1
    n = 0
    while n < total:
        for c in range(n_cu):
            for _ in range(resident):
                r = turn[c]
                turn[c] = (r + 1) % resident
                w = slots[c, r]
                if w < 0:
                    continue
                order[n] = cursor[c, r]
                n += 1
                cursor[c, r] += 1
                if cursor[c, r] == warp_start[w + 1]:
                    if head[c] < qlen[c]:
                        slots[c, r] = queue[c, head[c]]
                        cursor[c, r] = warp_start[slots[c, r]]
                        head[c] += 1
                    else:
                        slots[c, r] = -1
                break
    return order


@nb.njit(cache=True)
def _replay(order, line_start, lines, step_cu, l1_tags, l1_stamps, l1_sets, l2_tags, l2_stamps, l2_sets,
            clock, l1_hit, l2_hit, step_l1, step_l2):
    for i in range(order.shape[0]):
        s = order[i]
        c = step_cu[s]
        for q in range(line_start[s], line_start[s + 1]):
            clock += 1
            line = lines[q]
            if lru_access(l1_tags[c], l1_stamps[c], line, l1_sets, clock):
                l1_hit[q] = True
                step_l1[s] += 1
            elif lru_access(l2_tags, l2_stamps, line, l2_sets, clock):
                l2_hit[q] = True
                step_l2[s] += 1
    return clock


class CacheModel:
    """L1 per compute unit and a shared L2 of a :class:`~simt.presets.GpuPreset`, kept across batches."""

    def __init__(self, preset):
        self.preset = preset
        l1, l2 = preset.l1, preset.l2
        self.l1_tags = np.full((preset.compute_units, l1.sets, l1.ways), -1, dtype=np.int64)
        self.l1_stamps = np.full((preset.compute_units, l1.sets, l1.ways), -1, dtype=np.int64)
        self.l2_tags = np.full((l2.sets, l2.ways), -1, dtype=np.int64)
        self.l2_stamps = np.full((l2.sets, l2.ways), -1, dtype=np.int64)
        self.clock = 0

    def replay(self, steps):
        """Send a batch's requests through the caches.

        Parameters
        ----------
        steps : simt.warps.WarpSteps

        Returns
        -------
        order : (S,) int64
            Issue order of the steps.
        step_l1, step_l2 : (S,) int32
            Lines of each step that hit in L1, and that missed L1 but hit L2.
        line_l1, line_l2 : (M,) bool
            The same per requested line.
        """
        p = self.preset
        warps, starts = np.unique(steps.warp, return_index=True)
        warp_start = np.append(starts, len(steps.warp)).astype(np.int64)
        order = issue_order(warp_start, (warps % p.compute_units).astype(np.int64), p.compute_units,
                            p.resident_warps)
        step_cu = (steps.warp % p.compute_units).astype(np.int64)
        line_l1 = np.zeros(len(steps.lines), dtype=np.bool_)
        line_l2 = np.zeros(len(steps.lines), dtype=np.bool_)
        step_l1 = np.zeros(len(steps), dtype=np.int32)
        step_l2 = np.zeros(len(steps), dtype=np.int32)
        self.clock = _replay(order, steps.line_start, steps.lines, step_cu, self.l1_tags, self.l1_stamps,
                             p.l1.sets, self.l2_tags, self.l2_stamps, p.l2.sets, self.clock, line_l1, line_l2,
                             step_l1, step_l2)
        return order, step_l1, step_l2, line_l1, line_l2
