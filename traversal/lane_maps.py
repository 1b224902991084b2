"""Lane maps: which pixel each work-item of a launch traces, and so which pixels share a warp.

The one definition of a launch's shape, for the kernels and the host alike:
the kernels' ``vx_pixel_of`` and the work-group defines are generated from it
(:func:`opencl_header`, selected at build time by
:attr:`traversal.program.KernelOptions.lane_map`), the host's
:meth:`LaneMap.pixel_of` runs the same arithmetic in numba, and the launch
(work-items per frame, work-group size) and the simulator's dispatch groups
(:class:`simt.cache.CacheModel`) take their sizes from it.

A map is a work-group of ``group_w x group_h`` pixels, one work-item each,
and the order of the work-items inside it: Morton (x from the even bits of
the local id, y from the odd ones; square power-of-two groups) or rows.
Work-groups tile the image in row-major order; the work-items of a group
past the image's right or bottom edge trace nothing.  Warps are runs of
consecutive work-items, so a map fixes the pixel shape of a warp at every
SIMD width:

==========  ========  =======  ==========================================
name        group     order    64 / 32 / 16 / 8 consecutive work-items
==========  ========  =======  ==========================================
morton8     8 x 8     Morton   8x8, 8x4, 4x4, 4x2: the most compact at
                               every width (the default)
rows8       8 x 8     rows     8x8, 8x4, 8x2, 8x1
wg16        16 x 16   rows     16x4, 16x2, 16x1, 8x1: a GCN GPU's 256-item
                               work-groups
scanline    64 x 1    rows     64x1, 32x1, 16x1, 8x1: a scanline launch
==========  ========  =======  ==========================================
"""

from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.util.errors import InputError


@dataclass(frozen=True)
class LaneMap:
    """One way of laying a launch's work-items over the image.

    Attributes
    ----------
    name : str
    group_w, group_h : int
        Work-group shape, pixels.
    morton : bool
        Work-items in Morton order inside the group (else in rows).
    doc : str
    """

    name: str
    group_w: int
    group_h: int
    morton: bool
    doc: str

    def __post_init__(self):
        if self.morton and (self.group_w != self.group_h or self.group_w & (self.group_w - 1)):
            raise ValueError(f"lane map {self.name}: Morton order needs a square power-of-two group")

    @property
    def group_items(self):
        """Work-items per work-group (the launch's local size, the simulator's dispatch group)."""
        return self.group_w * self.group_h

    @property
    def define(self):
        """The build define selecting this map (none for the default, which the header falls back to)."""
        return None if self.name == DEFAULT_LANE_MAP else f"VX_LANE_MAP_{self.name.upper()}"

    def groups(self, width, height):
        """Work-groups across and down an image of ``width x height`` pixels."""
        return -(-int(width) // self.group_w), -(-int(height) // self.group_h)

    def work_items(self, width, height):
        """Global work size: whole work-groups covering the image."""
        gx, gy = self.groups(width, height)
        return gx * gy * self.group_items

    def pixel_of(self, gid, width):
        """``vx_pixel_of``: the pixel (x, y) of work-item ``gid`` in an image ``width`` pixels wide."""
        x, y = pixel_of(gid, width, self.group_w, self.group_h, self.morton)
        return int(x), int(y)

    def pixels(self, first, count, width, height):
        """(count, 2) int32: the pixel of work-items ``first .. first+count``; (-1, -1) past the image."""
        return _pixels(first, count, width, height, self.group_w, self.group_h, self.morton)


DEFAULT_LANE_MAP = "morton8"

LANE_MAPS = {m.name: m for m in (
    LaneMap("morton8", 8, 8, True, "8x8 work-groups, Morton order inside: every warp a compact block"),
    LaneMap("rows8", 8, 8, False, "8x8 work-groups in row order: warps of 8-pixel rows"),
    LaneMap("wg16", 16, 16, False, "16x16 work-groups of 256 in row order (GCN-like): 64 lanes a 16x4 strip"),
    LaneMap("scanline", 64, 1, False, "64x1 work-groups: every warp a run of one scanline"),
)}
"""The lane maps by name (see the module docstring)."""


def get_lane_map(name=None):
    """The :class:`LaneMap` named ``name`` (default :data:`DEFAULT_LANE_MAP`); InputError naming the choices."""
    name = DEFAULT_LANE_MAP if name is None else name
    if name not in LANE_MAPS:
        raise InputError(f"unknown lane map {name!r}; choose one of {', '.join(LANE_MAPS)}")
    return LANE_MAPS[name]


@nb.njit(cache=True)
def pixel_of(gid, width, group_w, group_h, morton):
    """The pixel (x, y) of work-item ``gid`` under the map ``(group_w, group_h, morton)``: ``vx_pixel_of``."""
    items = group_w * group_h
    groups_x = (width + group_w - 1) // group_w
    g = gid // items
    lid = gid % items
    if morton:
        lx = 0
        ly = 0
        bit = 0
        while (1 << bit) < group_w:
            lx |= ((lid >> (2 * bit)) & 1) << bit
            ly |= ((lid >> (2 * bit + 1)) & 1) << bit
            bit += 1
    else:
        lx = lid % group_w
        ly = lid // group_w
    return (g % groups_x) * group_w + lx, (g // groups_x) * group_h + ly


@nb.njit(cache=True)
def _pixels(first, count, width, height, group_w, group_h, morton):
    xy = np.empty((count, 2), dtype=np.int32)
    for i in range(count):
        x, y = pixel_of(first + i, width, group_w, group_h, morton)
        inside = x < width and y < height
        xy[i, 0] = x if inside else -1
        xy[i, 1] = y if inside else -1
    return xy


def _local_c(m):
    """C expressions of a work-item's (x, y) inside its group from its local id ``l``."""
    if not m.morton:
        return "(l) % VX_GROUP_W", "(l) / VX_GROUP_W"
    bits = m.group_w.bit_length() - 1
    x = " | ".join(f"(((l) >> {i}) & {1 << i}u)" if i else "((l) & 1u)" for i in range(bits))
    y = " | ".join(f"(((l) >> {i + 1}) & {1 << i}u)" for i in range(bits))
    return x, y


def opencl_header():
    """OpenCL C text: every map's ``VX_GROUP_W``/``VX_GROUP_H`` and local decode under its define, and
    ``vx_pixel_of``."""
    lines = ["/* Generated by traversal/lane_maps.py: work-item to pixel, shared with the host.",
             " * Work-group g covers the group_w x group_h pixels of group g of the image (groups in",
             " * row-major order); local id l maps to a pixel inside it in the map's order. */"]
    default = get_lane_map()
    others = [m for m in LANE_MAPS.values() if m is not default]
    for k, m in enumerate(others):
        lines.append(f"#{'elif' if k else 'if'} defined({m.define})  /* {m.name}: {m.doc} */")
        lines += _map_lines(m)
    lines.append(f"#else  /* {default.name}, the default: {default.doc} */")
    lines += _map_lines(default)
    lines += [
        "#endif",
        "#define VX_GROUP_ITEMS (VX_GROUP_W * VX_GROUP_H)",
        "",
        "inline int2 vx_pixel_of(uint gid, uint width)",
        "{",
        "    uint groups_x = (width + VX_GROUP_W - 1u) / VX_GROUP_W;",
        "    uint g = gid / VX_GROUP_ITEMS, l = gid % VX_GROUP_ITEMS;",
        "    uint lx = VX_LOCAL_X(l), ly = VX_LOCAL_Y(l);",
        "    return (int2)((int)((g % groups_x) * VX_GROUP_W + lx), (int)((g / groups_x) * VX_GROUP_H + ly));",
        "}",
    ]
    return "\n".join(lines) + "\n"


def _map_lines(m):
    x, y = _local_c(m)
    return [f"#define VX_GROUP_W {m.group_w}u",
            f"#define VX_GROUP_H {m.group_h}u", f"#define VX_LOCAL_X(l) ({x})", f"#define VX_LOCAL_Y(l) ({y})"]
