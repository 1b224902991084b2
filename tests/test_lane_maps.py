"""Lane maps: every pixel traced once under every map, the host's map is the kernels', the rays do not change."""

import numpy as np
import pyarrow.parquet as pq
import pytest

from accel.builders.trees import build_tree
from accel.util.errors import InputError
from experiments.scene_input import resolve_scene

from traversal.camera import make_view
from traversal.cfg import kernel_cfg
from traversal.lane_maps import DEFAULT_LANE_MAP, LANE_MAPS, get_lane_map, opencl_header
from traversal.program import KernelOptions
from traversal.tracer import Tracer
from frames import simulate
from traversal.frame import FrameOptions

pytest.importorskip("pyopencl")

MAPS = list(LANE_MAPS)

# The shape (columns x rows of pixels) of aligned runs of 64, 32, 16 and 8 work-items: issue 13's description of
# each launch, written down here independently of the maps' code.
SHAPES = {
    "morton8": {64: (8, 8), 32: (8, 4), 16: (4, 4), 8: (4, 2)},
    "rows8": {64: (8, 8), 32: (8, 4), 16: (8, 2), 8: (8, 1)},
    "wg16": {256: (16, 16), 64: (16, 4), 32: (16, 2), 16: (16, 1), 8: (8, 1)},
    "scanline": {64: (64, 1), 32: (32, 1), 16: (16, 1), 8: (8, 1)},
}


def all_pixels(lane_map, width, height):
    """(work_items, 2): the pixel of every work-item of a frame, the ones past the image as (-1, -1)."""
    return lane_map.pixels(0, lane_map.work_items(width, height), width, height)


@pytest.mark.parametrize("name", MAPS)
@pytest.mark.parametrize("width, height", [(20, 13), (64, 3), (17, 40), (130, 1)])
def test_every_pixel_is_traced_by_exactly_one_work_item(name, width, height):
    m = get_lane_map(name)
    xy = all_pixels(m, width, height)
    inside = xy[:, 0] >= 0
    assert inside.sum() == width * height
    np.testing.assert_array_equal(np.sort(xy[inside, 1] * width + xy[inside, 0]), np.arange(width * height))
    # Whole work-groups, as few as cover the image.
    assert len(xy) % m.group_items == 0
    assert len(xy) == -(-width // m.group_w) * -(-height // m.group_h) * m.group_items


@pytest.mark.parametrize("name", MAPS)
def test_aligned_runs_of_lanes_are_the_maps_warp_shapes(name):
    m = get_lane_map(name)
    width, height = 256, 64
    xy = all_pixels(m, width, height)
    assert (xy >= 0).all()
    for size, shape in SHAPES[name].items():
        for start in range(0, len(xy), size):
            block = xy[start:start + size]
            # A full rectangle of that shape: its bounding box has exactly `size` distinct pixels.
            assert tuple(block.max(axis=0) - block.min(axis=0) + 1) == shape, (size, start)
            assert len({tuple(p) for p in block}) == size


@pytest.mark.parametrize("name", MAPS)
def test_the_hosts_pixel_of_is_the_kernels(name):
    import pyopencl as cl

    from traversal.devices import choose_device

    device, _ = choose_device()
    ctx = cl.Context([device])
    queue = cl.CommandQueue(ctx)
    source = opencl_header() + """
__kernel void pixels(uint width, __global int2 *out)
{
    uint gid = get_global_id(0);
    out[gid] = vx_pixel_of(gid, width);
}
"""
    m = get_lane_map(name)
    program = cl.Program(ctx, source).build(options=KernelOptions("bvh", lane_map=name).defines())
    width, height = 37, 19
    n = m.work_items(width, height)
    out = np.zeros((n, 2), np.int32)
    d_out = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
    program.pixels(queue, (n,), (m.group_items,), np.uint32(width), d_out)
    cl.enqueue_copy(queue, out, d_out)
    queue.finish()
    np.testing.assert_array_equal(out, [m.pixel_of(g, width) for g in range(n)])


def test_an_unknown_lane_map_is_refused_by_name():
    with pytest.raises(InputError, match="unknown lane map 'hilbert'; choose one of morton8, rows8, wg16, scanline"):
        KernelOptions("bvh", lane_map="hilbert")
    # The default needs no define: its kernels are the ones from before lane maps, bit for bit.
    assert not any("LANE_MAP" in d for d in KernelOptions("bvh").defines())
    assert get_lane_map().name == DEFAULT_LANE_MAP == "morton8"


@pytest.fixture(scope="module")
def room():
    return resolve_scene("builtin:room", 64)


@pytest.fixture(scope="module")
def octree(room):
    return Tracer(build_tree(room.grid, "octree"))


def per_pixel_traces(tracer, view, rays, lane_map):
    """{pixel: events} of the traced pass under ``lane_map``, the pixel from the host's map; and the number of
    work-items past the image."""
    traced = tracer.traced_pass(view, FrameOptions(rays, spp=2 if rays == "ao" else None, lane_map=lane_map))
    assert traced.n_items == get_lane_map(lane_map).work_items(view.width, view.height)
    traces = traced.run(0, traced.n_items)
    xy = get_lane_map(lane_map).pixels(0, traced.n_items, view.width, view.height)
    out, outside = {}, 0
    for gid, (x, y) in enumerate(xy):
        if x < 0:
            outside += 1
            assert len(traces.lane(gid)) == 2  # entry and exit, nothing traced
            continue
        out[(int(x), int(y))] = traces.lane(gid).tobytes()
    return out, outside


@pytest.mark.parametrize("rays", ["primary", "ao"])
def test_every_lane_map_traces_the_same_rays(room, octree, rays):
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 40, 24)
    spp = 2 if rays == "ao" else None
    want = octree.trace(view, FrameOptions(rays, spp=spp, seed=5), repeats=0, counters=True)
    want_traces, _ = per_pixel_traces(octree, view, rays, DEFAULT_LANE_MAP)
    assert len(want_traces) == view.width * view.height
    for name in MAPS[1:]:
        got = octree.trace(view, FrameOptions(rays, spp=spp, seed=5, lane_map=name), repeats=0, counters=True)
        # Outputs are stored by pixel (and sample): the same hits and distances, wherever a pixel's work-item was.
        np.testing.assert_array_equal(got.primary_voxel, want.primary_voxel)
        np.testing.assert_array_equal(got.primary_t.view(np.uint32), want.primary_t.view(np.uint32))
        np.testing.assert_array_equal(got.counters, want.counters)
        if rays != "primary":
            np.testing.assert_array_equal(got.voxel, want.voxel)
            np.testing.assert_array_equal(got.t.view(np.uint32), want.t.view(np.uint32))
        # Each pixel's recorded events, found through the host's map: the kernel put that pixel there.
        traces, outside = per_pixel_traces(octree, view, rays, name)
        assert traces == want_traces
        assert outside == get_lane_map(name).work_items(view.width, view.height) - view.width * view.height


@pytest.mark.parametrize("name", MAPS)
def test_a_simulated_warp_is_the_maps_shape_scanline_one_row(room, octree, tmp_path, name):
    width, height = 100, 20
    rows = simulate(room, "octree", "primary", [64], out=tmp_path, image=(width, height), tracer=octree,
                          lane_map=name, lane_events="1")
    m = get_lane_map(name)
    assert rows[0]["lane_map"] == name and rows[0]["lanes"] == m.work_items(width, height)
    part = tmp_path / "lanes" / "scene=room" / "resolution=64" / "structure=octree" / "rays=primary"
    lanes = pq.read_table(part / f"lane_map={name}", columns=["lane", "x", "y"])
    lane, x, y = (lanes.column(k).to_numpy() for k in ("lane", "x", "y"))
    inside = x >= 0
    lane, x, y = lane[inside], x[inside], y[inside]
    assert len(lane) == width * height
    full = set()
    for warp in np.unique(lane // 64):
        mine = lane // 64 == warp
        if name == "scanline":
            assert len(np.unique(y[mine])) == 1, warp
        if mine.sum() == 64:
            full.add((int(np.ptp(x[mine])) + 1, int(np.ptp(y[mine])) + 1))
    assert full == {SHAPES[name][64]}
    # --lane-events names work-groups of the map: group 1 is work-items group..2*group.
    events = pq.read_table(tmp_path / "lane_events").column("lane").to_numpy()
    assert set(np.unique(events // m.group_items)) == {1}


@pytest.mark.parametrize("loop", ["persistent", "persistent-while-while"])
def test_persistent_threads_queue_a_work_group_of_every_lane_map(room, octree, tmp_path, loop):
    """The local queue holds a work-group of the map (256 items for wg16), and the replay deals by it."""
    view = make_view(room.scene, room.grid.grid_to_world, room.grid.dims, 40, 24)
    want = octree.trace(view, FrameOptions("ao", spp=2, seed=5), repeats=0, counters=True)
    n_rays = 2 * int((want.primary_voxel[:, 0] >= 0).sum())
    for name in MAPS:
        got = octree.trace(view, FrameOptions("ao", spp=2, seed=5, loop=loop, lane_map=name), repeats=0, counters=True)
        np.testing.assert_array_equal(got.voxel, want.voxel, err_msg=name)
        np.testing.assert_array_equal(got.t.view(np.uint32), want.t.view(np.uint32), err_msg=name)
        np.testing.assert_array_equal(got.counters, want.counters, err_msg=name)
        group = get_lane_map(name).group_items
        widths = sorted({8, 64, group, 2 * group})
        rows = simulate(room, "octree", "ao", widths, spp=2, image=(40, 24), tracer=octree, seed=5,
                              loop=loop, lane_map=name, batch_items=2 * group)
        cfg = kernel_cfg(loop)
        for row in rows:
            # Every ray started once; every lane fetched once more than the rays it was dealt.
            assert row["block_lanes"][cfg.block("sample")] == n_rays, (name, row["width"])
            assert row["block_lanes"][cfg.block("fetch")] == n_rays + row["lanes"], (name, row["width"])
            assert sum(row["block_lanes"]) == row["events"]
        bad = next(w for w in (48, 96, 192) if group % w and w % group)
        with pytest.raises(InputError, match=f"SIMD width {bad}: persistent threads share a work-group's queue "
                                             f"of {group} lanes"):
            simulate(room, "octree", "ao", [bad], spp=2, image=(40, 24), tracer=octree, loop=loop,
                           lane_map=name)
