"""Node layouts: the sizes and offsets of the reference study, and the OpenCL view of the same bytes."""

import numpy as np
import pytest

from accel.builders import layouts
from accel.builders.layouts import (BVH4_NODE, BVH8_NODE, BVH_NODE, EMPTY_CHILD, KD_NODE, LEAF_FLAG, NODE_LAYOUTS,
                                    OCTREE_NODE, REFERENCE_LIMIT, check_references, opencl_header)
from accel.builders.trees import TRAVERSAL_KERNELS, build_tree
from accel.builders.wide_bvh import WIDE_STRUCTURES
from accel.util.errors import InputError
from accel.voxels.voxelize import VoxelGrid


def offsets(layout):
    return {name: layout.dtype.fields[name][1] for name in layout.dtype.names}


def test_bvh_node_is_33_bytes_padded_to_36():
    assert BVH_NODE.size == BVH_NODE.dtype.itemsize == 36
    assert BVH_NODE.payload == 33
    assert offsets(BVH_NODE) == {"child": 0, "box": 8, "axis": 32}
    assert BVH_NODE.dtype["child"].shape == (2,) and BVH_NODE.dtype["box"].shape == (12,)
    assert BVH_NODE.dtype["box"].base == np.dtype("<u2")


def test_kd_node_is_11_bytes_padded_to_12():
    assert KD_NODE.size == KD_NODE.dtype.itemsize == 12
    assert KD_NODE.payload == 11
    assert offsets(KD_NODE) == {"child": 0, "split": 8, "axis": 10}
    assert KD_NODE.dtype["split"] == np.dtype("<u2")


def test_octree_node_is_eight_32_bit_offsets():
    assert OCTREE_NODE.size == OCTREE_NODE.dtype.itemsize == OCTREE_NODE.payload == 32
    assert offsets(OCTREE_NODE) == {"child": 0}
    assert OCTREE_NODE.dtype["child"].shape == (8,) and OCTREE_NODE.dtype["child"].base == np.dtype("<u4")


@pytest.mark.parametrize("layout, width, size", [(BVH4_NODE, 4, 52), (BVH8_NODE, 8, 92)], ids=["bvh4", "bvh8"])
def test_wide_bvh_nodes_hold_references_one_frame_and_8_bit_planes(layout, width, size):
    # width references, a 16-bit origin and three exponents, then 3 lo and 3 hi planes a child, one byte each.
    assert layout.payload == 4 * width + 6 + 3 + 6 * width and layout.size == layout.dtype.itemsize == size
    assert offsets(layout) == {"child": 0, "origin": 4 * width, "exponent": 4 * width + 6, "lo": 4 * width + 9,
                               "hi": 4 * width + 9 + 3 * width}
    assert layout.dtype["lo"].shape == layout.dtype["hi"].shape == (3 * width,)
    assert layout.dtype["lo"].base == np.dtype("u1") and layout.dtype["origin"].base == np.dtype("<u2")


def test_child_reference_flags_do_not_collide():
    assert LEAF_FLAG == 1 << 31
    assert EMPTY_CHILD & LEAF_FLAG and EMPTY_CHILD == 0xFFFFFFFF


def test_every_reference_the_limit_allows_reads_back_unambiguously():
    most = REFERENCE_LIMIT - 1
    check_references("octree", most, most)
    last_node, last_leaf = np.uint32(most - 1), np.uint32(LEAF_FLAG | (most - 1))
    assert not last_node & LEAF_FLAG and last_leaf != EMPTY_CHILD and last_leaf & ~np.uint32(LEAF_FLAG) == most - 1
    for n_nodes, n_words, what in ((most + 1, 1, "interior nodes"), (1, most + 1, "leaf-buffer words")):
        with pytest.raises(InputError, match=f"needs {most + 1} {what}, more than the {most} a 32-bit"):
            check_references("kd", n_nodes, n_words)


def small_grid():
    rng = np.random.default_rng(5)
    flat = rng.choice(40 * 40 * 40, size=2000, replace=False)
    return VoxelGrid(np.stack(np.unravel_index(flat, (40, 40, 40)), -1).astype(np.uint16), np.array([40, 40, 40]),
                     np.eye(4), 40)


# The DAG is merged from an octree and the wide BVHs collapsed from a BVH, which are refused first (the same check).
@pytest.mark.parametrize("structure", [s for s in TRAVERSAL_KERNELS if s not in WIDE_STRUCTURES])
def test_a_tree_that_would_overflow_a_child_reference_is_refused(structure, monkeypatch):
    # The limit lowered to this grid's leaf buffer stands in for a grid of a billion voxels (the
    # leaf buffer, three words per voxel, reaches it long before the nodes do).
    grid = small_grid()
    words = build_tree(grid, structure).leaves.size
    monkeypatch.setattr(layouts, "REFERENCE_LIMIT", words + 1)
    build_tree(grid, structure)
    monkeypatch.setattr(layouts, "REFERENCE_LIMIT", words)
    with pytest.raises(InputError, match=f"the {structure} tree of this grid needs {words} leaf-buffer words"):
        build_tree(grid, structure)
    # Where even three words per voxel and a header per eight overflow, nothing is built.
    monkeypatch.setattr(layouts, "REFERENCE_LIMIT", 3 * len(grid) + len(grid) // 8)
    monkeypatch.setattr(f"accel.builders.trees.build_{structure}", lambda *a: pytest.fail("built anyway"))
    with pytest.raises(InputError, match="leaf-buffer words"):
        build_tree(grid, structure)


def test_pack_zeroes_padding_and_rejects_missing_fields():
    nodes = KD_NODE.pack(child=[[1, 2]], split=[300], axis=[2])
    assert nodes.tobytes() == (b"\x01\0\0\0" b"\x02\0\0\0" b"\x2c\x01" b"\x02" b"\0")
    with pytest.raises(ValueError, match="expected fields"):
        KD_NODE.pack(child=[[1, 2]], split=[300])


def random_nodes(layout, n, rng):
    raw = rng.integers(0, 256, n * layout.size, dtype=np.uint8)
    return np.frombuffer(raw.tobytes(), dtype=layout.dtype)


KERNEL = """
__kernel void read_fields(__global const uint *nodes, __global uint *out, uint n)
{
    size_t i = get_global_id(0);
    if (i >= n) return;
    __global uint *o = out + i * FIELDS_PER_NODE;
    READ_FIELDS
}
"""


def opencl_reader(layout):
    """Kernel source that copies every field of every node through the generated accessors."""
    prefix = f"VX_{layout.name.upper()}_"
    lines, k = [], 0
    for f in layout.fields:
        for j in range(f.count):
            index = f", {j}" if f.count > 1 else ""
            lines.append(f"o[{k}] = {prefix}{f.name.upper()}(nodes, i{index});")
            k += 1
    src = KERNEL.replace("READ_FIELDS", "\n    ".join(lines)).replace("FIELDS_PER_NODE", str(k))
    return opencl_header() + src, k


@pytest.mark.parametrize("layout", NODE_LAYOUTS, ids=lambda layout: layout.name)
def test_opencl_accessors_read_the_same_bytes_as_numpy(layout):
    cl = pytest.importorskip("pyopencl")
    try:
        ctx = cl.Context(devices=[cl.get_platforms()[0].get_devices()[0]])
    except (cl.Error, IndexError) as err:
        pytest.skip(f"no OpenCL device: {err}")
    nodes = random_nodes(layout, 257, np.random.default_rng(11))
    src, per_node = opencl_reader(layout)
    queue = cl.CommandQueue(ctx)
    prog = cl.Program(ctx, src).build()
    mf = cl.mem_flags
    words = np.frombuffer(nodes.tobytes(), dtype=np.uint32)
    d_nodes = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=words)
    out = np.zeros(len(nodes) * per_node, dtype=np.uint32)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    prog.read_fields(queue, (len(nodes),), None, d_nodes, d_out, np.uint32(len(nodes)))
    cl.enqueue_copy(queue, out, d_out)
    expected = np.concatenate([np.asarray(nodes[f.name], dtype=np.uint32).reshape(len(nodes), -1)
                               for f in layout.fields], axis=1)
    np.testing.assert_array_equal(out.reshape(len(nodes), per_node), expected)
