"""Where the simulated warps read: the byte address of every memory event, and the sector size that coalesces them.

A memory event of the traced kernels records the buffer it reads (one of
:data:`traversal.cfg.BUFFERS`) and the index of an element in it, not a
byte offset, so that no offset wraps in 32 bits.  A :class:`MemoryLayout`
turns that into bytes on the host, in 64 bits.
"""

from typing import NamedTuple

import numpy as np

from traversal.cfg import BUFFERS

_BUFFER_ALIGN = 1 << 12


class MemoryLayout(NamedTuple):
    """Where a kernel's blocks read, and the granule their reads coalesce in.

    A memory event of buffer ``b`` with element index ``i`` in a block that
    reads ``n`` bytes covers bytes ``addr_base[b] + i * addr_unit[b]`` to
    that plus ``n - 1``.  The numba replays take it as it is: build one by
    hand with lists and pass it through :meth:`checked` (the public replays
    do) to get the dtypes they need.

    Attributes
    ----------
    addr_base : (n_buffers,) int64
        Byte address of each buffer of :data:`traversal.cfg.BUFFERS`.
    addr_unit : (n_buffers,) int64
        Bytes per element of each buffer.
    block_bytes : (B,) int64
        Bytes each block of the control-flow graph reads (0 for a block that
        reads nothing).
    sector_bytes : int
        Coalescing granule, bytes, a power of two: the caches' sector size
        (their line size where lines have no sectors).
    """

    addr_base: np.ndarray
    addr_unit: np.ndarray
    block_bytes: np.ndarray
    sector_bytes: int

    def checked(self):
        """This layout with int64 arrays and an int sector size; ValueError unless the sector size is a power of
        two."""
        sector_bytes = int(self.sector_bytes)
        if sector_bytes <= 0 or sector_bytes & (sector_bytes - 1):
            raise ValueError(f"sector size {sector_bytes} is not a power of two")
        return MemoryLayout(*(np.asarray(a, dtype=np.int64) for a in self[:3]), sector_bytes)


def buffer_units(tree):
    """Bytes per element of each buffer of :data:`traversal.cfg.BUFFERS`: how the host scales an event's index.

    The traced kernels record the node index (nodes) or the ushort word index
    (leaves), not bytes, so that no offset wraps in 32 bits.
    """
    units = {"nodes": tree.layout.size, "leaves": tree.leaves.itemsize}
    return np.array([units[b] for b in BUFFERS], dtype=np.int64)


def memory_layout(tree, cfg, sector_bytes):
    """Where the warps of kernel graph ``cfg`` over ``tree`` read, coalesced in sectors of ``sector_bytes``.

    The nodes are at address 0 and the leaves after them, on a 4 KiB
    boundary; an interior block reads one node (``tree.layout.size``
    bytes), every other block the bytes of ``cfg.memory_bytes``.

    Returns
    -------
    MemoryLayout
        With :func:`buffer_units` as ``addr_unit``.
    """
    nodes_bytes = -(-tree.nodes.nbytes // _BUFFER_ALIGN) * _BUFFER_ALIGN
    block_bytes = np.array([tree.layout.size if n == "interior" else cfg.memory_bytes.get(n, 0) for n in cfg.names],
                           dtype=np.int64)
    return MemoryLayout(np.array([0, nodes_bytes], dtype=np.int64), buffer_units(tree), block_bytes,
                        int(sector_bytes))
