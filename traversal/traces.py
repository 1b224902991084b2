"""Per-lane event traces of a traced pass, as the kernels lay them out: chunks in one pool.

A traced kernel (``VX_TRACE``) appends each work-item's events to chunks of
:data:`CHUNK` slots in one pool.  Work-item ``i`` of a launch starts in chunk
``i``; when it has filled ``CHUNK - 1`` slots of a chunk it takes the next
free chunk from a global counter (one atomic per chunk, none for short
traces) and writes that chunk's index, as ``(index, 0)``, in the last slot.
So a lane's events are a linked list of chunks, the pool holds only the
events and a slot per chunk, however unequal the traces (a soft-shadow frame
has sky pixels with 2 events beside rays with thousands), and the host reads
it where the kernel wrote it.  The per-lane slices of a fixed length that
this replaces were sized by the longest trace, up to 50 times the mean.

:class:`LaneTraces` is that pool with each lane's first slot and length;
contiguous traces (a lane's events one after the other) are the same with a
chunk longer than any pool, so every consumer reads both alike.
"""

from dataclasses import dataclass

import numba as nb
import numpy as np

CHUNK = 32
"""Slots per chunk of the trace pool (the last one links to the next chunk); a power of two."""

CONTIGUOUS = 1 << 62
"""The chunk length of traces whose lanes' events are contiguous: no slot is ever a link."""


def opencl_header():
    """The ``#define`` of the chunk length, for the kernels' source."""
    return f"#define VX_TRACE_CHUNK {CHUNK}u\n"


def chunks_needed(lengths):
    """Pool chunks that traces of ``lengths`` (L,) events take: one per lane, and one per ``CHUNK - 1`` events
    past the first chunk's."""
    lengths = np.asarray(lengths, dtype=np.int64)
    return len(lengths) + int(np.maximum(-(-lengths // (CHUNK - 1)) - 1, 0).sum())


@nb.njit(cache=True, inline="always")
def next_slot(pool, slot, chunk):
    """The slot after ``slot`` of a lane that has an event there (follows a chunk's link)."""
    slot += 1
    # Chunks are powers of two: a mask, not a division, per event.
    if slot & (chunk - 1) == chunk - 1:
        return np.int64(pool[slot, 0]) * chunk
    return slot


_LOW_WORD = np.uint64(0xFFFFFFFF)


@nb.njit(cache=True, inline="always")
def event_words(pool):
    """The (N, 2) uint32 pool as (N,) uint64, one load per event: the block word in the low half, the index in
    the high half (the byte order of the hosts numba targets: little-endian)."""
    return pool.view(np.uint64).reshape(pool.shape[0])


@nb.njit(cache=True, inline="always")
def next_event_slot(words, slot, chunk):
    """:func:`next_slot` over :func:`event_words` (``slot`` int64)."""
    slot += 1
    if slot & (chunk - 1) == chunk - 1:
        return np.int64(words[np.uint64(slot)] & _LOW_WORD) * chunk
    return slot


@nb.njit(cache=True)
def _gather(pool, start, lengths, chunk, lanes, out_start):
    out = np.empty((out_start[-1], 2), dtype=np.uint32)
    for k in range(len(lanes)):
        slot = start[lanes[k]]
        o = out_start[k]
        for e in range(lengths[lanes[k]]):
            if e:
                slot = next_slot(pool, slot, chunk)
            out[o + e, 0] = pool[slot, 0]
            out[o + e, 1] = pool[slot, 1]
    return out


def _count_blocks(pool, start, lengths, chunk, n_blocks):
    out = np.zeros((len(lengths), n_blocks), dtype=np.int32)
    for lane in nb.prange(len(lengths)):
        slot = start[lane]
        for e in range(lengths[lane]):
            if e:
                slot = next_slot(pool, slot, chunk)
            out[lane, pool[slot, 0] & 0xFF] += 1
    return out


# One loop, compiled twice: a parallel region waits for numba's threads to be scheduled, which beside a frame's
# replay threads cost 3 ms a call, more than counting a work-group's events (a sampled frame traces its units a
# work-group at a time); a batch of many events is counted in parallel.
_block_counts_serial = nb.njit(cache=True)(_count_blocks)
_block_counts_parallel = nb.njit(cache=True, parallel=True)(_count_blocks)
PARALLEL_EVENTS = 1 << 20
"""Events of a batch from which its blocks are counted on numba's threads."""


@dataclass
class LaneTraces:
    """The events of ``L`` lanes.

    Attributes
    ----------
    pool : (N, 2) uint32
        Events as the kernels write them: ``block | buffer << 8`` and, for a
        memory event, the index of the element it reads; and chunk links.
    start : (L,) int64
        Slot of each lane's first event.
    lengths : (L,) int64
        Events per lane.
    chunk : int
        Slots per chunk (:data:`CHUNK`, or :data:`CONTIGUOUS`).
    """

    pool: np.ndarray
    start: np.ndarray
    lengths: np.ndarray
    chunk: int = CONTIGUOUS

    def __len__(self):
        return len(self.lengths)

    @classmethod
    def from_dense(cls, events, lengths):
        """Traces of an (L, cap, 2) array, lane ``i``'s events in ``events[i, :lengths[i]]``."""
        events = np.ascontiguousarray(events, dtype=np.uint32)
        n, cap = events.shape[:2]
        return cls(events.reshape(n * cap, 2), np.arange(n, dtype=np.int64) * cap,
                   np.asarray(lengths, dtype=np.int64))

    def lanes(self, a, b):
        """Lanes ``a .. b-1``, sharing this pool."""
        return LaneTraces(self.pool, self.start[a:b], self.lengths[a:b], self.chunk)

    def compact(self, lanes=None):
        """A contiguous copy of ``lanes`` (int array; default all), independent of this pool.

        Returns
        -------
        (LaneTraces, (L'+1,) int64)
            The copy, and where each lane's events begin in its pool (the
            last entry is the total).
        """
        lanes = np.arange(len(self), dtype=np.int64) if lanes is None else np.asarray(lanes, dtype=np.int64)
        out_start = np.zeros(len(lanes) + 1, dtype=np.int64)
        np.cumsum(self.lengths[lanes], out=out_start[1:])
        pool = _gather(self.pool, self.start, self.lengths, self.chunk, lanes, out_start)
        return LaneTraces(pool, out_start[:-1], self.lengths[lanes].copy()), out_start

    def is_compact(self):
        """Whether the pool holds exactly the lanes' events, one lane after the other (as :meth:`compact` makes)."""
        n = int(self.lengths.sum())
        return self.chunk == CONTIGUOUS and len(self.pool) == n and (len(self) == 0 or (
            self.start[0] == 0 and np.array_equal(self.start[1:], np.cumsum(self.lengths[:-1]))))

    def lane(self, i):
        """(n, 2) uint32: lane ``i``'s events in order."""
        return self.compact([i])[0].pool

    def block_counts(self, n_blocks):
        """(L, n_blocks) int32: how often each lane ran each block."""
        count = _block_counts_parallel if self.lengths.sum() >= PARALLEL_EVENTS else _block_counts_serial
        return count(self.pool, self.start, self.lengths, self.chunk, n_blocks)

    @classmethod
    def concatenate(cls, parts):
        """One contiguous copy of the lanes of ``parts``, one after the other."""
        copies = [p if p.is_compact() else p.compact()[0] for p in parts]
        offset = np.cumsum([0] + [len(c.pool) for c in copies[:-1]])
        return cls(np.concatenate([c.pool for c in copies]).reshape(-1, 2),
                   np.concatenate([c.start + o for c, o in zip(copies, offset)]),
                   np.concatenate([c.lengths for c in copies]))
