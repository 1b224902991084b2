"""Scene descriptions, scene specs and mesh path resolution (accel.scenes.description)."""

import tomllib

import numpy as np
import pytest

from accel.scenes import description as scene_module
from accel.util.errors import InputError
from accel.scenes.description import SCENES_ENV, load_scene, resolve_mesh_path, shipped_scenes
from accel.scenes.base import AreaLight, Camera, PointLight

TINY_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"

VALID = """\
name = "tiny room"
mesh = "tiny.obj"
resolutions = [64, 128]

[camera]
eye = [0.5, 0.5, 3]
target = [0.25, 0.25, 0.25]
up = [0, 1, 0]
fov = 45.0
width = 320
height = 200

[point_light]
position = [0, 2, 0]

[area_light]
corner = [-0.5, 2, -0.5]
edge_u = [1, 0, 0]
edge_v = [0, 0, 1]
"""


@pytest.fixture(autouse=True)
def isolated_search(monkeypatch, tmp_path):
    """No VOXTRACE_SCENES and no shared scenes folder unless a test sets them."""
    monkeypatch.delenv(SCENES_ENV, raising=False)
    monkeypatch.setattr(scene_module, "SHARED_SCENES", tmp_path / "no_shared_scenes")


def write_description(folder, text=VALID, mesh_text=TINY_OBJ):
    (folder / "tiny.obj").write_text(mesh_text)
    path = folder / "scene.toml"
    path.write_text(text)
    return path


def test_a_valid_description_round_trips_into_the_dataclasses(tmp_path):
    path = write_description(tmp_path)

    scene = load_scene(str(path))

    assert scene.name == "tiny room"
    assert scene.source == str(path)
    assert scene.resolutions == (64, 128)
    assert scene.camera == Camera((0.5, 0.5, 3.0), (0.25, 0.25, 0.25), (0.0, 1.0, 0.0), 45.0, 320, 200)
    assert scene.point_light == PointLight((0.0, 2.0, 0.0))
    assert scene.area_light == AreaLight((-0.5, 2.0, -0.5), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    assert all(isinstance(c, float) for c in scene.camera.eye)
    mesh = scene.mesh()
    assert len(mesh.faces) == 4 and mesh.name == "tiny"
    assert scene.mesh() is mesh, "the mesh is loaded once and cached"


def test_the_mesh_is_only_read_when_asked_for(tmp_path):
    # A corrupt mesh does not stop the scene from being described...
    path = write_description(tmp_path, mesh_text="not a mesh")
    scene = load_scene(str(path))
    assert scene.camera.width == 320
    # ...its error surfaces on first use.
    with pytest.raises(InputError, match="tiny.obj: contains no triangles"):
        scene.mesh()


def test_optional_fields_get_defaults(tmp_path):
    text = """\
mesh = "tiny.obj"
[camera]
eye = [0, 0, 5]
target = [0, 0, 0]
fov = 60
width = 640
height = 480
"""
    scene = load_scene(str(write_description(tmp_path, text)))

    assert scene.name == "scene", "the name defaults to the file stem"
    assert scene.resolutions == (256, 512)
    assert scene.camera.up == (0.0, 1.0, 0.0)
    # Lights default to the camera, the one place known to be free space.
    assert scene.point_light.position == scene.camera.eye
    area = scene.area_light
    centre = np.add(area.corner, np.add(area.edge_u, area.edge_v) / 2)
    np.testing.assert_allclose(centre, scene.camera.eye, atol=1e-12)
    normal = np.cross(area.edge_u, area.edge_v)
    np.testing.assert_allclose(normal / np.linalg.norm(normal), [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize(
    "old, new, field, detail",
    [
        ('name = "tiny room"', 'name = "tiny room"\ncolour = "red"', "colour", "unknown key"),
        ("fov = 45.0", "fov = 45.0\nzoom = 2", "camera.zoom", "unknown key"),
        ("position = [0, 2, 0]", "position = [0, 2, 0]\nradius = 1", "point_light.radius", "unknown key"),
        ("fov = 45.0", 'fov = "wide"', "camera.fov", 'expected a number in (0, 180), got "wide"'),
        ("fov = 45.0", "fov = 0.0", "camera.fov", "in (0, 180), got 0.0"),
        ("fov = 45.0", "fov = 180", "camera.fov", "in (0, 180), got 180"),
        ("fov = 45.0", "fov = true", "camera.fov", "got true"),
        ("width = 320", "width = 320.5", "camera.width", "expected a positive integer"),
        ("width = 320", "width = 0", "camera.width", "expected a positive integer, got 0"),
        ("height = 200", "height = -2", "camera.height", "expected a positive integer, got -2"),
        ("eye = [0.5, 0.5, 3]", "eye = [0.5, 0.5]", "camera.eye", "expected a list of 3 finite numbers"),
        ("eye = [0.5, 0.5, 3]", 'eye = [0.5, "up", 3]', "camera.eye", "3 finite numbers"),
        ("eye = [0.5, 0.5, 3]", "eye = [0.5, nan, 3]", "camera.eye", "3 finite numbers"),
        ("eye = [0.5, 0.5, 3]", "eye = 3", "camera.eye", "got 3"),
        ("up = [0, 1, 0]", "up = [0.5, 0.5, 5.5]", "camera.up", "not parallel"),
        ("target = [0.25, 0.25, 0.25]", "target = [0.5, 0.5, 3]", "camera.target", "different from camera.eye"),
        ("edge_v = [0, 0, 1]", "edge_v = [2, 0, 0]", "area_light.edge_v", "not parallel"),
        ("corner = [-0.5, 2, -0.5]", "corner = [-0.5, 2]", "area_light.corner", "3 finite numbers"),
        ("resolutions = [64, 128]", "resolutions = [64, 0]", "resolutions[1]", "integer in 1..65535, got 0"),
        ("resolutions = [64, 128]", "resolutions = [70000]", "resolutions[0]", "got 70000"),
        ("resolutions = [64, 128]", "resolutions = [64, 64]", "resolutions", "distinct"),
        ("resolutions = [64, 128]", "resolutions = []", "resolutions", "non-empty list"),
        ("resolutions = [64, 128]", "resolutions = 64", "resolutions", "got 64"),
        ('mesh = "tiny.obj"', "mesh = 3", "mesh", "expected a non-empty string"),
        ('mesh = "tiny.obj"', "", "mesh", "missing"),
        ("[camera]", "[view]", "view", "unknown key"),
    ],
)
def test_invalid_fields_are_named_with_the_file(tmp_path, old, new, field, detail):
    assert old in VALID
    path = write_description(tmp_path, VALID.replace(old, new, 1))
    with pytest.raises(InputError) as err:
        load_scene(str(path))
    message = str(err.value)
    assert message.startswith(f"{path}: {field}: "), message
    assert detail in message


def test_a_section_given_as_a_value_is_named(tmp_path):
    text = "point_light = 1\n" + VALID.replace("[point_light]\nposition = [0, 2, 0]\n", "")
    with pytest.raises(InputError, match="scene.toml: point_light: expected a table, got 1"):
        load_scene(str(write_description(tmp_path, text)))


def test_missing_camera_is_named(tmp_path):
    text = VALID[: VALID.index("[camera]")] + VALID[VALID.index("[point_light]") :]
    with pytest.raises(InputError, match=r"scene.toml: camera: missing \(expected a \[camera\] table\)"):
        load_scene(str(write_description(tmp_path, text)))


def test_broken_toml_is_named(tmp_path):
    path = write_description(tmp_path, "mesh = [unclosed\n")
    with pytest.raises(InputError, match="scene.toml: not a valid TOML file"):
        load_scene(str(path))


def test_missing_description_is_named(tmp_path):
    with pytest.raises(InputError, match="absent.toml: scene description does not exist"):
        load_scene(str(tmp_path / "absent.toml"))


def make_candidates(tmp_path, *names):
    """Folders each holding meshes/m.obj; returns them in the order given."""
    folders = []
    for name in names:
        folder = tmp_path / name
        (folder / "meshes").mkdir(parents=True)
        (folder / "meshes" / "m.obj").write_text(TINY_OBJ)
        folders.append(folder)
    return folders


def test_mesh_search_order_is_scene_dir_env_shared_then_description_folder(tmp_path, monkeypatch):
    scene_dir, env_dir, shared, described = make_candidates(tmp_path, "cli", "env", "shared", "described")
    description = described / "scene.toml"
    monkeypatch.setenv(SCENES_ENV, str(env_dir))
    monkeypatch.setattr(scene_module, "SHARED_SCENES", shared)

    assert resolve_mesh_path("meshes/m.obj", scene_dir, description) == scene_dir / "meshes" / "m.obj"
    assert resolve_mesh_path("meshes/m.obj", None, description) == env_dir / "meshes" / "m.obj"
    monkeypatch.delenv(SCENES_ENV)
    assert resolve_mesh_path("meshes/m.obj", None, description) == shared / "meshes" / "m.obj"
    monkeypatch.setattr(scene_module, "SHARED_SCENES", tmp_path / "absent")
    assert resolve_mesh_path("meshes/m.obj", None, description) == described / "meshes" / "m.obj"


def test_a_folder_without_the_file_is_skipped(tmp_path, monkeypatch):
    (empty,) = make_candidates(tmp_path, "empty")
    (empty / "meshes" / "m.obj").unlink()
    (env_dir,) = make_candidates(tmp_path, "env")
    monkeypatch.setenv(SCENES_ENV, str(env_dir))

    assert resolve_mesh_path("meshes/m.obj", empty, None) == env_dir / "meshes" / "m.obj"


def test_not_found_lists_the_folders_tried_and_how_to_fix_it(tmp_path, monkeypatch):
    scene_dir, env_dir, shared, described = (tmp_path / n for n in ("cli", "env", "shared", "described"))
    for folder in (scene_dir, env_dir, shared, described):
        folder.mkdir()
    monkeypatch.setenv(SCENES_ENV, str(env_dir))
    monkeypatch.setattr(scene_module, "SHARED_SCENES", shared)

    with pytest.raises(InputError) as err:
        resolve_mesh_path("meshes/m.obj", scene_dir, described / "scene.toml")
    message = str(err.value)
    assert message.startswith(f"{described / 'scene.toml'}: mesh: 'meshes/m.obj' not found")
    for folder in (scene_dir, env_dir, shared, described):
        assert str(folder) in message
    assert "Pass scenes DIR" in message and SCENES_ENV in message


def test_a_scene_dir_or_env_folder_that_does_not_exist_is_an_error(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="^scenes .*absent: not a folder"):
        resolve_mesh_path("m.obj", tmp_path / "absent", None)
    monkeypatch.setenv(SCENES_ENV, str(tmp_path / "gone"))
    with pytest.raises(InputError, match=f"{SCENES_ENV}=.*gone: not a folder"):
        resolve_mesh_path("m.obj", None, None)


def test_absolute_mesh_paths_are_used_as_they_are(tmp_path):
    mesh = tmp_path / "abs.obj"
    mesh.write_text(TINY_OBJ)
    assert resolve_mesh_path(mesh, None, None) == mesh
    with pytest.raises(InputError, match="does not exist"):
        resolve_mesh_path(tmp_path / "nope.obj", None, None)


def test_a_mesh_file_spec_gets_a_view_from_its_bounding_box(tmp_path):
    path = tmp_path / "tiny.obj"
    path.write_text(TINY_OBJ)

    scene = load_scene(str(path))

    lo, hi = scene.mesh().bounds
    eye, target = np.array(scene.camera.eye), np.array(scene.camera.target)
    assert scene.name == "tiny" and scene.source == str(path)
    assert scene.resolutions == (256, 512)
    np.testing.assert_allclose(target, (lo + hi) / 2)
    assert not ((eye >= lo) & (eye <= hi)).all(), "the camera stands outside the mesh"
    # The bounding sphere fits the vertical field of view.
    radius = np.linalg.norm(hi - lo) / 2
    assert np.linalg.norm(eye - target) * np.sin(np.radians(scene.camera.fov_deg / 2)) >= radius - 1e-12
    assert scene.point_light.position[1] > hi[1]
    assert scene.area_light.corner[1] > hi[1]
    assert np.cross(scene.area_light.edge_u, scene.area_light.edge_v)[1] < 0, "the area light faces down"


def test_a_relative_mesh_file_spec_is_also_searched_in_scene_dir(tmp_path):
    (tmp_path / "tiny.obj").write_text(TINY_OBJ)
    scene = load_scene("tiny.obj", scene_dir=tmp_path)
    assert scene.source == str(tmp_path / "tiny.obj")


def test_unknown_specs_say_what_is_accepted():
    with pytest.raises(InputError) as err:
        load_scene("room")
    message = str(err.value)
    assert "did you mean builtin:room?" in message
    assert "builtin:NAME" in message and "conference" in message and ".obj" in message


def test_builtin_specs_give_builtin_scenes():
    scene = load_scene("builtin:room")
    assert scene.name == "room" and scene.source == "builtin:room"


# ---------------------------------------------------------------------------
# Shipped descriptions

SHIPPED = ("bunny_closed", "bunny_scans", "conference", "sponza")
REAL_SCENES = scene_module.SHARED_SCENES  # captured before the autouse fixture hides it
needs_real_scenes = pytest.mark.skipif(
    not REAL_SCENES.is_dir(), reason=f"real scene meshes not present at {REAL_SCENES}"
)


def test_four_descriptions_are_shipped():
    assert tuple(shipped_scenes()) == SHIPPED
    assert all(path.suffix == ".toml" and path.is_file() for path in shipped_scenes().values())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_descriptions_parse_by_bare_name(tmp_path, name):
    relpath = tomllib.loads(shipped_scenes()[name].read_text())["mesh"]
    placeholder = tmp_path / relpath
    placeholder.parent.mkdir(parents=True)
    placeholder.write_text("")

    scene = load_scene(name, scene_dir=tmp_path)

    assert scene.name == name
    assert scene.camera.width == 1280 and scene.camera.height == 720
    expected = (1024, 2048, 4096, 8192) if name in ("conference", "sponza") else (512, 1024, 2048)
    assert scene.resolutions == expected
    # The placeholder found in scene_dir is what would be loaded.
    with pytest.raises(InputError, match=str(placeholder)):
        scene.mesh()


# Bounding boxes from shared/scenes/README.md, so no test has to load the big meshes.
README_BOUNDS = {
    "bunny_closed": ([-0.9559, 0.021, -0.543], [0.6579, 1.6418, 0.6895]),
    "bunny_scans": ([-0.0951, 0.033, -0.0628], [0.0614, 0.1879, 0.0591]),
    "conference": ([-1020.1307, -2.7924, -1055.6562], [1685.8113, 650.2925, 668.4894]),
    "sponza": ([-1920.9459, -126.4425, -1182.8071], [1799.9081, 1429.4332, 1105.426]),
}


@needs_real_scenes
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_meshes_resolve_in_the_shared_folder(monkeypatch, name):
    monkeypatch.setattr(scene_module, "SHARED_SCENES", REAL_SCENES)
    description = shipped_scenes()[name]
    relpath = tomllib.loads(description.read_text())["mesh"]
    assert resolve_mesh_path(relpath, None, description) == REAL_SCENES / relpath


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_views_stand_inside_rooms_and_outside_objects(name):
    camera = tomllib.loads(shipped_scenes()[name].read_text())["camera"]
    lo, hi = (np.array(b) for b in README_BOUNDS[name])
    eye, target = np.array(camera["eye"]), np.array(camera["target"])
    inside = bool(((eye > lo) & (eye < hi)).all())
    assert inside == (name in ("conference", "sponza"))
    assert ((target > lo) & (target < hi)).all(), "the camera looks into the model"


@needs_real_scenes
def test_the_closed_bunny_loads_with_its_documented_hash(monkeypatch):
    monkeypatch.setattr(scene_module, "SHARED_SCENES", REAL_SCENES)
    mesh = load_scene("bunny_closed").mesh()
    assert mesh.sha256.startswith("e68f5054fa98262c")
    assert len(mesh.faces) == 144046 and mesh.n_degenerate == 0
    np.testing.assert_allclose(mesh.bounds, README_BOUNDS["bunny_closed"], atol=1e-4)
