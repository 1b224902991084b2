"""Six-separating voxelisation: exact small cases, a slow reference, and the 6-separation property."""

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from accel.util.errors import InputError
from accel.voxels.morton import morton_decode, morton_encode, morton_increasing
from accel.voxels.voxelize import GridFit, check_resolution, fit_grid, voxelize_triangles


def unit_grid(n):
    return GridFit(origin=np.zeros(3), voxel_size=1.0, dims=np.array([n, n, n]))


def voxel_set(codes):
    return {tuple(int(v) for v in p) for p in morton_decode(codes)}


def reference_voxels(tri, dims):
    """The 6-separating test written out over every voxel of the triangle's box, in plain numpy."""
    tri = np.asarray(tri, dtype=np.float64)
    lo = np.maximum(np.ceil(tri.min(axis=0)).astype(int) - 1, 0)
    hi = np.minimum(np.floor(tri.max(axis=0)).astype(int), np.asarray(dims) - 1)
    if np.any(lo > hi):
        return set()
    idx = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
    c = idx + 0.5
    n = np.cross(tri[1] - tri[0], tri[2] - tri[1])
    keep = np.abs((c - tri[0]) @ n) <= 0.5 * np.abs(n).max()
    for axis in range(3):
        u, w = (axis + 1) % 3, (axis + 2) % 3
        sign = 1.0 if n[axis] >= 0 else -1.0
        for i in range(3):
            e = tri[(i + 1) % 3] - tri[i]
            m = sign * np.array([-e[w], e[u]])
            d = c[:, [u, w]] - tri[i, [u, w]]
            keep &= d @ m + 0.5 * np.abs(m).max() >= 0
    return {tuple(int(v) for v in p) for p in idx[keep]}


def triangle_overlaps_boxes(tri, boxes_lo):
    """Separating-axis triangle/box overlap (Akenine-Moeller 2001) of unit boxes at ``boxes_lo``."""
    centre = boxes_lo + 0.5
    v = tri[None, :, :] - centre[:, None, :]
    edges = [tri[1] - tri[0], tri[2] - tri[1], tri[0] - tri[2]]
    axes = [np.eye(3)[k] for k in range(3)] + [np.cross(edges[0], edges[1])]
    axes += [np.cross(np.eye(3)[k], e) for k in range(3) for e in edges]
    ok = np.ones(len(boxes_lo), dtype=bool)
    for a in axes:
        if not np.any(a):
            continue
        p = v @ a
        r = 0.5 * np.abs(a).sum()
        ok &= (p.min(axis=1) <= r) & (p.max(axis=1) >= -r)
    return ok


def test_axis_aligned_quad_is_one_layer_of_the_covered_columns():
    # Spans x in [0.2, 5.7], y in [1.1, 3.9] at z = 2.3: the voxel centres within half a voxel
    # of the quad are x = 0..5, y = 1..3, z = 2.
    quad = np.array([[[0.2, 1.1, 2.3], [5.7, 1.1, 2.3], [5.7, 3.9, 2.3]],
                     [[0.2, 1.1, 2.3], [5.7, 3.9, 2.3], [0.2, 3.9, 2.3]]])
    got = voxel_set(voxelize_triangles(quad, unit_grid(8)))
    assert got == {(x, y, 2) for x in range(6) for y in range(1, 4)}


@pytest.mark.parametrize("x", range(1, 8))
def test_a_face_on_a_voxel_boundary_is_both_layers_beside_it(x):
    # Half a voxel from the centres on either side, so both pass the plane test; computed as n.c + d, a
    # rounding had failed both for most x (this quad was dropped whole at 111 of 189 placements).
    quad = np.array([[[x, 0, 0], [x, 44.8, 0], [x, 44.8, 25.6]], [[x, 0, 0], [x, 44.8, 25.6], [x, 0, 25.6]]])
    fit = GridFit(origin=np.zeros(3), voxel_size=1.0, dims=np.array([8, 45, 26]))
    got = voxel_set(voxelize_triangles(quad, fit))
    assert got == reference_voxels(quad[0], fit.dims) | reference_voxels(quad[1], fit.dims)
    assert got == {(i, y, z) for i in (x - 1, x) for y in range(45) for z in range(26)}


def test_a_box_fitted_to_the_grid_keeps_its_far_faces():
    # fit_grid puts the mesh's far corner on the grid's far faces, where only the layer inside remains.
    box = trimesh.creation.box(extents=[1.0, 0.7, 0.4])
    box.apply_translation([0.5, 0.35, 0.2])
    fit = fit_grid(box.vertices.min(axis=0), box.vertices.max(axis=0), 64)
    positions = morton_decode(voxelize_triangles(box.triangles, fit))
    for axis in range(3):
        near = int((positions[:, axis] == 0).sum())
        assert near > 0 and int((positions[:, axis] == fit.dims[axis] - 1).sum()) == near, axis


def test_cube_surface_is_the_shell_of_a_5x5x5_block():
    box = trimesh.creation.box(extents=[4.3, 4.3, 4.3])
    box.apply_translation([0.3 + 2.15] * 3)
    got = voxel_set(voxelize_triangles(box.triangles, unit_grid(8)))
    block = {(x, y, z) for x in range(5) for y in range(5) for z in range(5)}
    inner = {(x, y, z) for x in range(1, 4) for y in range(1, 4) for z in range(1, 4)}
    assert got == block - inner
    assert len(got) == 98


def test_sloped_triangle_has_one_voxel_per_covered_column():
    # Dominant axis z (slope below 45 degrees): every column holds exactly one voxel, and where
    # the column's centre lies inside the projected triangle it is the voxel the plane crosses there.
    tri = np.array([[1.2, 1.7, 3.1], [14.6, 2.9, 6.4], [4.4, 13.8, 9.2]])
    got = voxel_set(voxelize_triangles(tri[None], unit_grid(16)))
    assert got == reference_voxels(tri, (16, 16, 16))
    n = np.cross(tri[1] - tri[0], tri[2] - tri[1])
    columns = {}
    for x, y, z in got:
        columns.setdefault((x, y), []).append(z)
    assert all(len(zs) == 1 for zs in columns.values())
    inside = 0
    for x in range(16):
        for y in range(16):
            p = np.array([x + 0.5, y + 0.5])
            edge = []
            for i in range(3):
                (ex, ey), (px, py) = tri[(i + 1) % 3, :2] - tri[i, :2], p - tri[i, :2]
                edge.append(ex * py - ey * px)
            if min(edge) > 0:
                inside += 1
                zplane = tri[0, 2] - (n[0] * (p[0] - tri[0, 0]) + n[1] * (p[1] - tri[0, 1])) / n[2]
                assert columns[(x, y)] == [int(np.floor(zplane))]
    assert inside > 40


def test_random_triangles_match_the_reference():
    rng = np.random.default_rng(7)
    for _ in range(200):
        scale = rng.choice([0.3, 2.0, 9.0])
        base = rng.uniform(0, 20, 3)
        tri = base + rng.normal(0, scale, (3, 3))
        got = voxel_set(voxelize_triangles(tri[None], unit_grid(24)))
        assert got == reference_voxels(tri, (24, 24, 24))


def test_every_voxel_overlaps_some_triangle():
    mesh = trimesh.creation.icosphere(2, radius=9.0)
    mesh.apply_translation([10.3, 10.1, 9.7])
    tris = mesh.triangles
    codes = voxelize_triangles(tris, unit_grid(24))
    lo = morton_decode(codes).astype(np.float64)
    hit = np.zeros(len(lo), dtype=bool)
    for tri in tris:
        hit |= triangle_overlaps_boxes(tri, lo)
    assert hit.all()


@pytest.fixture(scope="module")
def sphere_at_256():
    mesh = trimesh.creation.icosphere(5, radius=1.0)
    fit = fit_grid(mesh.bounds[0], mesh.bounds[1], 256)
    return mesh, fit, morton_decode(voxelize_triangles(mesh.triangles, fit))


def outside_and_inside(positions, dims):
    """6-connected flood fill of empty voxels from outside the (padded) grid."""
    occ = np.zeros(np.asarray(dims) + 2, dtype=bool)
    occ[tuple((positions.astype(np.int64) + 1).T)] = True
    labels, _ = ndimage.label(~occ, structure=ndimage.generate_binary_structure(3, 1))
    outside = labels == labels[0, 0, 0]
    inside = ~occ & ~outside
    return outside[1:-1, 1:-1, 1:-1], inside[1:-1, 1:-1, 1:-1]


def test_closed_sphere_shell_is_six_separating(sphere_at_256):
    mesh, fit, positions = sphere_at_256
    outside, inside = outside_and_inside(positions, fit.dims)
    centres = (np.stack(np.nonzero(outside), -1) + 0.5) * fit.voxel_size + fit.origin
    # No voxel reached from outside lies clearly inside the sphere.
    assert np.linalg.norm(centres, axis=1).min() > 1.0 - 2 * fit.voxel_size
    assert inside.sum() > 0


def test_enclosed_volume_matches_the_mesh_volume(sphere_at_256):
    mesh, fit, positions = sphere_at_256
    _, inside = outside_and_inside(positions, fit.dims)
    # Half of the shell lies inside the surface on average.
    voxels = inside.sum() + 0.5 * len(positions)
    assert voxels * fit.voxel_size**3 == pytest.approx(mesh.volume, rel=0.02)


def test_output_is_unique_and_morton_sorted(sphere_at_256):
    _, _, positions = sphere_at_256
    codes = morton_encode(positions)
    assert np.all(np.diff(codes.astype(np.int64)) > 0)
    assert morton_increasing(positions)


def test_morton_order_check_agrees_with_the_codes():
    rng = np.random.default_rng(2)
    for _ in range(300):
        positions = rng.integers(0, int(rng.choice([2, 16, 65535])) + 1, (int(rng.integers(0, 12)), 3)).astype(np.uint16)
        if rng.random() < 0.5:
            positions = positions[np.argsort(morton_encode(positions), kind="stable")]
        codes = morton_encode(positions).astype(np.float64)
        assert morton_increasing(positions) == bool(np.all(np.diff(codes) > 0))


def test_small_batches_give_the_same_voxels():
    mesh = trimesh.creation.icosphere(3, radius=1.0)
    fit = fit_grid(mesh.bounds[0], mesh.bounds[1], 64)
    whole = voxelize_triangles(mesh.triangles, fit)
    batched = voxelize_triangles(mesh.triangles, fit, batch_codes=100)
    np.testing.assert_array_equal(whole, batched)


def test_grid_keeps_the_aspect_ratio():
    fit = fit_grid([0, 0, 0], [2.0, 1.0, 0.5], 64)
    assert list(fit.dims) == [64, 32, 16]
    assert fit.voxel_size == pytest.approx(2.0 / 64)
    np.testing.assert_allclose(fit.grid_to_world @ [64, 32, 16, 1], [2.0, 1.0, 0.5, 1])


def test_vertices_on_the_far_boundary_stay_in_the_grid():
    tri = np.array([[[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [4.0, 4.0, 4.0]]])
    fit = fit_grid([0, 0, 0], [4.0, 4.0, 4.0], 4)
    positions = morton_decode(voxelize_triangles(tri, fit))
    assert positions.max() == 3


@pytest.mark.parametrize("bad", [0, -3, 65536, 2.5, "64", True])
def test_resolution_outside_16_bits_is_rejected(bad):
    with pytest.raises(InputError, match="resolution"):
        check_resolution(bad)
