"""Procedural scenes that need no files (accel.scenes.builtin)."""

import numpy as np
import pytest
import trimesh

from accel.scenes.builtin import BUILTIN_NAMES, builtin_scene
from accel.util.errors import InputError
from accel.scenes.mesh import Mesh
from accel.scenes.description import load_scene


@pytest.fixture(scope="module")
def meshes():
    """Seed-0 mesh of every builtin, generated once for the whole module."""
    return {name: builtin_scene(name).mesh() for name in BUILTIN_NAMES}


def inside(point, bounds) -> bool:
    lo, hi = bounds
    return bool(((np.asarray(point) > lo) & (np.asarray(point) < hi)).all())


def test_the_four_builtins():
    assert BUILTIN_NAMES == ("blob", "scan", "room", "courtyard")


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_every_builtin_is_a_full_scene(meshes, name):
    scene = builtin_scene(name)
    mesh = meshes[name]

    assert isinstance(mesh, Mesh)
    assert (scene.name, scene.source) == (name, f"builtin:{name}")
    assert (mesh.name, mesh.source) == (name, f"builtin:{name}")
    assert 20_000 <= len(mesh.faces) <= 300_000
    assert (scene.camera.width, scene.camera.height) == (1280, 720)
    assert scene.resolutions == (128, 256)
    assert inside(scene.camera.target, mesh.bounds), "the camera looks into the scene"
    assert np.cross(scene.area_light.edge_u, scene.area_light.edge_v).any()


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_the_same_seed_gives_identical_geometry_and_another_seed_differs(meshes, name):
    again = builtin_scene(name, seed=0).mesh()
    other = builtin_scene(name, seed=1).mesh()

    np.testing.assert_array_equal(again.vertices, meshes[name].vertices)
    np.testing.assert_array_equal(again.faces, meshes[name].faces)
    assert again.sha256 == meshes[name].sha256
    assert other.sha256 != again.sha256
    assert other.vertices.shape != again.vertices.shape or not np.array_equal(other.vertices, again.vertices)


def test_blob_is_a_closed_solid(meshes):
    blob = meshes["blob"]
    # Marching cubes shares vertices already; merging makes the check independent of that.
    solid = trimesh.Trimesh(blob.vertices, blob.faces, process=True)
    assert solid.is_watertight
    assert solid.is_winding_consistent
    assert solid.volume > 0, "faces wind outwards"
    assert len(solid.split(only_watertight=False)) == 1


def test_scan_is_open_like_a_real_scan(meshes):
    scan = trimesh.Trimesh(meshes["scan"].vertices, meshes["scan"].faces, process=True)
    assert not scan.is_watertight
    # Holes, the second layer and the outlier specks make many pieces.
    assert len(scan.split(only_watertight=False)) > 10


@pytest.mark.parametrize("name", ["room", "courtyard"])
def test_architectural_cameras_and_point_lights_stand_inside(meshes, name):
    scene = builtin_scene(name)
    bounds = meshes[name].bounds
    assert inside(scene.camera.eye, bounds)
    assert inside(scene.point_light.position, bounds)


@pytest.mark.parametrize("name", ["blob", "scan"])
def test_object_cameras_stand_outside_with_lights_above(meshes, name):
    scene = builtin_scene(name)
    lo, hi = meshes[name].bounds
    assert not inside(scene.camera.eye, (lo, hi))
    assert scene.point_light.position[1] > hi[1]
    assert scene.area_light.corner[1] > hi[1]


def test_the_room_is_8_by_3_by_6_metres(meshes):
    lo, hi = meshes["room"].bounds
    np.testing.assert_allclose([lo, hi], [[0, 0, 0], [8, 3, 6]])


def test_the_mesh_is_generated_once_per_scene():
    scene = builtin_scene("room")
    assert scene.mesh() is scene.mesh()


def test_builtin_spec_goes_through_load_scene():
    assert load_scene("builtin:courtyard") == builtin_scene("courtyard")


def test_unknown_name_lists_the_builtins():
    with pytest.raises(InputError) as err:
        builtin_scene("cube")
    message = str(err.value)
    assert "'cube'" in message
    assert all(f"builtin:{name}" in message for name in BUILTIN_NAMES)


@pytest.mark.parametrize("seed", [-1, 1.5, "0", True])
def test_seed_must_be_a_non_negative_integer(seed):
    with pytest.raises(InputError, match="seed must be a non-negative integer"):
        builtin_scene("blob", seed=seed)
