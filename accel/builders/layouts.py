"""Byte layouts of the acceleration-structure buffers: the one definition.

Host code packs and reads nodes through the numpy dtypes made here, and the
OpenCL kernels read them through the accessor macros that
:func:`opencl_header` generates from the same tables, so a node's size or a
field's offset is written down exactly once.

Every structure has two buffers:

*interior buffer*
    An array of fixed-size interior nodes (:data:`BVH_NODE`, :data:`KD_NODE`,
    :data:`OCTREE_NODE`), little-endian, sizes a multiple of 4 bytes so that a
    kernel reads it as ``uint`` words.
*leaf buffer*
    A stream of uint16 words.  A leaf is ``count`` followed by ``count``
    voxel positions ``x, y, z`` (so ``1 + 3 * count`` words); ``count`` is
    1..8, or 0 for the KD tree's empty leaf.  The octree's and the sparse
    voxel DAG's positions are relative to the lower corner of the leaf's
    cell (a DAG's leaf has no one cell: it may be shared), the others' are
    grid positions.

*empty leaves*
    A KD split may leave one side without voxels (it cuts off empty space).
    Every such child references the same count-0 leaf, one word in the leaf
    buffer written where the first empty side was built: the kernels' leaf
    test already loops over ``count`` voxels, so an empty leaf needs no
    branch of its own, and sharing costs one word per tree instead of one
    per empty leaf.  The octree's :data:`EMPTY_CHILD` would need a new
    branch: it carries ``LEAF_FLAG``, so the KD kernel would read a leaf at
    word ``0x7FFFFFFF``.

A *child reference* is a uint32: an interior-node index, or
``LEAF_FLAG | w`` for the leaf starting at word ``w`` of the leaf buffer, or
``EMPTY_CHILD`` for an empty octree octant.  Boxes, split planes and
positions are in grid units (voxel ``(i, j, k)`` is the box
``[i, i+1] x [j, j+1] x [k, k+1]``).
"""

from dataclasses import dataclass

import numpy as np

from accel.util.errors import InputError

LEAF_FLAG = 0x80000000
"""Set in a child reference that points into the leaf buffer."""

EMPTY_CHILD = 0xFFFFFFFF
"""Child reference of an empty octree octant."""

MAX_LEAF_VOXELS = 8
"""Largest number of voxels in a leaf (the reference study's leaf size)."""

REFERENCE_LIMIT = LEAF_FLAG
"""Interior nodes, and leaf-buffer words, that a child reference can address.

A reference holds an interior-node index or ``LEAF_FLAG | w`` for a leaf at
word ``w``, so both stay below ``2**31``; with at most ``2**31 - 1`` words no
leaf starts at ``0x7FFFFFFF`` (which would read as ``EMPTY_CHILD``).  About
``2**31 / 3.2`` = 670 M voxels.
"""


def check_references(structure, n_nodes, n_words):
    """Refuse a tree whose child references would overflow their 32 bits.

    Parameters
    ----------
    structure : str
    n_nodes, n_words : int
        Interior nodes and leaf-buffer words of the tree (or lower bounds of them).

    Raises
    ------
    InputError
        If either reaches :data:`REFERENCE_LIMIT`.
    """
    limit = REFERENCE_LIMIT - 1
    for count, what in ((n_nodes, "interior nodes"), (n_words, "leaf-buffer words")):
        if count > limit:
            raise InputError(f"the {structure} tree of this grid needs {count} {what}, more than the {limit} a "
                             f"32-bit child reference addresses (bit 31 flags a leaf); lower the resolution")

_CTYPES = {"u32": ("uint", np.uint32, 4), "u16": ("ushort", np.uint16, 2), "u8": ("uchar", np.uint8, 1)}


@dataclass(frozen=True)
class Field:
    """One field of a node: ``count`` scalars of ``kind`` at byte ``offset``."""

    name: str
    kind: str
    count: int
    offset: int
    doc: str

    @property
    def nbytes(self):
        return _CTYPES[self.kind][2] * self.count


@dataclass(frozen=True)
class NodeLayout:
    """A fixed-size node: its name, byte size and fields."""

    name: str
    size: int
    fields: tuple
    doc: str

    def __post_init__(self):
        end = 0
        for f in sorted(self.fields, key=lambda f: f.offset):
            width = _CTYPES[f.kind][2]
            if f.offset % width or f.offset < end:
                raise ValueError(f"{self.name}.{f.name}: misaligned or overlapping at byte {f.offset}")
            end = f.offset + f.nbytes
        if end > self.size or self.size % 4:
            raise ValueError(f"{self.name}: fields end at byte {end}, size {self.size} is too small or not a multiple of 4")

    @property
    def payload(self):
        """Bytes used by fields (the size before padding)."""
        return sum(f.nbytes for f in self.fields)

    @property
    def dtype(self):
        """The numpy structured dtype of one node (little-endian, padded)."""
        return np.dtype({
            "names": [f.name for f in self.fields],
            "formats": [(np.dtype(_CTYPES[f.kind][1]).newbyteorder("<"), (f.count,)) if f.count > 1
                        else np.dtype(_CTYPES[f.kind][1]).newbyteorder("<") for f in self.fields],
            "offsets": [f.offset for f in self.fields],
            "itemsize": self.size,
        })

    def pack(self, **columns):
        """Pack per-field arrays into a node array.

        Parameters
        ----------
        **columns : array_like
            One array per field, shape ``(M,)`` or ``(M, count)``.

        Returns
        -------
        (M,) structured array of :attr:`dtype`, padding zeroed.
        """
        names = {f.name for f in self.fields}
        if set(columns) != names:
            raise ValueError(f"{self.name}: expected fields {sorted(names)}, got {sorted(columns)}")
        m = len(next(iter(columns.values())))
        out = np.zeros(m, dtype=self.dtype)
        for f in self.fields:
            out[f.name] = np.asarray(columns[f.name]).reshape((m, f.count) if f.count > 1 else (m,))
        return out


BVH_NODE = NodeLayout(
    "bvh_node", 36,
    (
        Field("child", "u32", 2, 0, "child references: below the split (lower coordinates), then above it"),
        Field("box", "u16", 12, 8, "per child: lo x, y, z then hi x, y, z, inclusive voxel bounds"),
        Field("axis", "u8", 1, 32, "split axis (0 = x, 1 = y, 2 = z)"),
    ),
    "BVH interior node, 33 bytes padded to 36: both children's boxes live in the parent; leaves carry no box.",
)

KD_NODE = NodeLayout(
    "kd_node", 12,
    (
        Field("child", "u32", 2, 0, "child references: below the plane, then above it"),
        Field("split", "u16", 1, 8, "split plane position; voxels with coordinate < split lie below"),
        Field("axis", "u8", 1, 10, "split axis (0 = x, 1 = y, 2 = z)"),
    ),
    "KD-tree interior node, 11 bytes padded to 12.",
)

OCTREE_NODE = NodeLayout(
    "octree_node", 32,
    (
        Field("child", "u32", 8, 0, "child references by octant: bit 0 = +x half, bit 1 = +y, bit 2 = +z"),
    ),
    "Octree interior node, 32 bytes; cell positions are implicit in the path from the root.",
)


def _wide_bvh_node(width):
    """The node of a ``width``-wide BVH with quantised child boxes (:mod:`accel.builders.wide_bvh`)."""
    planes = 3 * width
    hi = 4 * width + 9 + planes
    size = -(-(hi + planes) // 4) * 4
    return NodeLayout(
        f"bvh{width}_node", size,
        (
            Field("child", "u32", width, 0, "child references, EMPTY_CHILD in unused slots"),
            Field("origin", "u16", 3, 4 * width, "the node box's lower corner x, y, z (grid units)"),
            Field("exponent", "u8", 3, 4 * width + 6, "per axis: a plane step is 2**exponent grid units"),
            Field("lo", "u8", planes, 4 * width + 9, "per child: x, y, z of the box's lower corner, in steps "
                                                      "from origin (rounded down)"),
            Field("hi", "u8", planes, hi, "per child: x, y, z of the box's upper corner (exclusive), in steps "
                                          "from origin (rounded up)"),
        ),
        f"BVH{width} interior node, {hi + planes} bytes padded to {size}: one local frame, 8-bit child planes "
        "(Ylitie, Karras & Laine 2017).",
    )


BVH4_NODE = _wide_bvh_node(4)
BVH8_NODE = _wide_bvh_node(8)

LAYOUTS = {"bvh": BVH_NODE, "kd": KD_NODE, "octree": OCTREE_NODE, "svdag": OCTREE_NODE, "bvh4": BVH4_NODE,
           "bvh8": BVH8_NODE}
"""Interior-node layout of each structure."""

NODE_LAYOUTS = (BVH_NODE, KD_NODE, OCTREE_NODE, BVH4_NODE, BVH8_NODE)
"""Every node layout, each once: the kernels' header has accessors for all."""


def _accessor(layout, f):
    prefix = f"VX_{layout.name.upper()}_{f.name.upper()}"
    index = "(k)" if f.count > 1 else "0"
    args = "(nodes, i, k)" if f.count > 1 else "(nodes, i)"
    width = _CTYPES[f.kind][2]
    byte = f"((size_t)(i) * {layout.size}u + {f.offset}u + {width}u * {index})"
    if f.kind == "u32":
        body = f"((nodes)[{byte} >> 2])"
    else:
        mask = "0xFFFFu" if f.kind == "u16" else "0xFFu"
        body = f"(((nodes)[{byte} >> 2] >> ((uint)({byte} & 3u) << 3)) & {mask})"
    return f"#define {prefix}{args} {body}  /* {f.doc} */"


def opencl_header():
    """OpenCL C text with the layout constants and field accessors.

    Accessors take the interior buffer as ``__global const uint *nodes`` and a
    node index, e.g. ``VX_BVH_NODE_BOX(nodes, i, k)``.
    """
    lines = [
        "/* Generated by accel/builders/layouts.py: node layouts shared with the host. */",
        "#ifndef VX_LAYOUTS_H",
        "#define VX_LAYOUTS_H",
        f"#define VX_LEAF_FLAG 0x{LEAF_FLAG:08X}u",
        f"#define VX_EMPTY_CHILD 0x{EMPTY_CHILD:08X}u",
        f"#define VX_MAX_LEAF_VOXELS {MAX_LEAF_VOXELS}",
    ]
    for layout in NODE_LAYOUTS:
        lines.append(f"/* {layout.doc} */")
        lines.append(f"#define VX_{layout.name.upper()}_SIZE {layout.size}")
        lines.append(f"#define VX_{layout.name.upper()}_WORDS {layout.size // 4}")
        lines.extend(_accessor(layout, f) for f in layout.fields)
    lines.append("#endif")
    return "\n".join(lines) + "\n"
