"""Loading and validating triangle meshes (accel.scenes.mesh)."""

import hashlib

import numpy as np
import pytest
import trimesh

from accel.util.errors import InputError
from accel.scenes.mesh import MESH_SUFFIXES, Mesh, load_mesh, mesh_from_arrays


def two_boxes() -> trimesh.Trimesh:
    """24 triangles whose coordinates are exact in float32 (PLY, STL, glTF store float32)."""
    a = trimesh.creation.box(bounds=[[0.0, 0.0, 0.0], [1.0, 2.0, 0.5]])
    b = trimesh.creation.box(bounds=[[2.0, 0.25, -1.0], [3.5, 1.0, 0.0]])
    return trimesh.util.concatenate([a, b])


def canonical(triangles: np.ndarray) -> np.ndarray:
    """Triangles as sorted rows, each rotated to start at its smallest corner.

    Rotation keeps the winding, so equal results mean the same oriented
    triangles regardless of vertex and face order in the file.
    """
    tris = np.asarray(triangles, dtype=np.float64)
    keys = tris[:, :, 0] * 1e6 + tris[:, :, 1] * 1e3 + tris[:, :, 2]
    first = keys.argmin(axis=1)
    rolled = np.stack([np.roll(t, -k, axis=0) for t, k in zip(tris, first)])
    flat = rolled.reshape(len(rolled), 9)
    return flat[np.lexsort(flat.T[::-1])]


def write_obj(path, text: str):
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "filename, export_kwargs",
    [
        ("m.obj", {}),
        ("m.ply", {"encoding": "ascii"}),
        ("m.ply", {"encoding": "binary"}),
        ("m.stl", {}),
        ("m.stl", {"file_type": "stl_ascii"}),
        ("m.glb", {}),
        ("m.gltf", {}),
    ],
    ids=["obj", "ply-ascii", "ply-binary", "stl-binary", "stl-ascii", "glb", "gltf"],
)
def test_every_format_loads_the_exported_triangles(tmp_path, filename, export_kwargs):
    source = two_boxes()
    path = tmp_path / filename
    source.export(path, **export_kwargs)

    mesh = load_mesh(path)

    assert isinstance(mesh, Mesh)
    assert mesh.vertices.dtype == np.float64 and mesh.vertices.shape[1] == 3
    assert mesh.faces.dtype == np.int64 and mesh.faces.shape == (24, 3)
    assert mesh.triangles.shape == (24, 3, 3)
    np.testing.assert_array_equal(canonical(mesh.triangles), canonical(source.triangles))
    assert mesh.name == "m"
    assert mesh.source == str(path)
    assert mesh.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert mesh.n_degenerate == 0
    np.testing.assert_array_equal(mesh.bounds, [[0.0, 0.0, -1.0], [3.5, 2.0, 0.5]])


def test_gltf_scene_nodes_are_concatenated_with_their_transforms(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    scene = trimesh.Scene()
    scene.add_geometry(box, node_name="here")
    scene.add_geometry(box, node_name="moved", transform=trimesh.transformations.translation_matrix([5, 0, 0]))
    path = tmp_path / "two_nodes.glb"
    scene.export(path)

    mesh = load_mesh(path)

    assert len(mesh.faces) == 2 * len(box.faces)
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -0.5, -0.5], [5.5, 0.5, 0.5]])


def test_degenerate_triangles_are_dropped_and_counted(tmp_path):
    path = write_obj(
        tmp_path / "some_degenerate.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 2 2 0\n"
        "f 1 2 3\n"  # fine
        "f 2 4 3\n"  # fine
        "f 1 1 2\n"  # repeated vertex
        "f 1 4 5\n",  # collinear corners: zero area
    )

    mesh = load_mesh(path)

    assert mesh.n_degenerate == 2
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [1, 3, 2]])


def test_missing_file_is_named(tmp_path):
    with pytest.raises(InputError, match="nothing_here.obj.*does not exist"):
        load_mesh(tmp_path / "nothing_here.obj")


def test_unknown_suffix_lists_the_valid_ones(tmp_path):
    path = tmp_path / "model.fbx"
    path.write_bytes(b"\x00" * 16)
    with pytest.raises(InputError) as err:
        load_mesh(path)
    message = str(err.value)
    assert "model.fbx" in message and "'.fbx'" in message
    assert all(suffix in message for suffix in MESH_SUFFIXES)


@pytest.mark.parametrize("filename", ["garbage.ply", "garbage.glb"])
def test_unparseable_file_is_named(tmp_path, filename):
    path = tmp_path / filename
    path.write_bytes(b"this is not a mesh \x00\x01\x02\x03")
    with pytest.raises(InputError, match=f"{filename}: cannot parse"):
        load_mesh(path)


def test_garbage_text_that_parses_to_nothing_has_no_triangles(tmp_path):
    # trimesh reads unknown OBJ lines as nothing rather than failing.
    path = write_obj(tmp_path / "garbage.obj", "this is not a mesh\n")
    with pytest.raises(InputError, match="garbage.obj: contains no triangles"):
        load_mesh(path)


def test_points_only_file_has_no_triangles(tmp_path):
    path = write_obj(tmp_path / "points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(InputError, match="points.obj: contains no triangles"):
        load_mesh(path)


def test_nan_vertices_are_counted(tmp_path):
    path = write_obj(tmp_path / "nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 inf 0\nf 1 2 3\nf 1 2 4\n")
    with pytest.raises(InputError, match="nan.obj: 2 of 4 vertices are NaN or infinite"):
        load_mesh(path)


def test_only_degenerate_triangles_is_an_error(tmp_path):
    path = write_obj(tmp_path / "flat.obj", "v 0 0 0\nv 1 1 1\nv 2 2 2\nf 1 2 3\nf 1 1 2\n")
    with pytest.raises(InputError, match="flat.obj: all 2 triangles are degenerate"):
        load_mesh(path)


def test_face_index_out_of_range_is_a_parse_error(tmp_path):
    path = write_obj(tmp_path / "bad_index.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(InputError, match="bad_index.obj"):
        load_mesh(path)


def test_generated_mesh_is_validated_and_hashed_like_a_file():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 2]], dtype=np.float32)
    faces = np.array([[0, 1, 2], [0, 0, 3]], dtype=np.int32)

    mesh = mesh_from_arrays(vertices, faces, "tri", "builtin:tri")

    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2]])
    assert mesh.n_degenerate == 1
    assert mesh.sha256 == hashlib.sha256(mesh.vertices.tobytes() + mesh.faces.tobytes()).hexdigest()
    assert (mesh.name, mesh.source) == ("tri", "builtin:tri")


def test_mesh_arrays_are_read_only_copies():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    faces = np.array([[0, 1, 2]])

    mesh = mesh_from_arrays(vertices, faces, "tri", "builtin:tri")

    assert not mesh.vertices.flags.writeable and not mesh.faces.flags.writeable
    assert vertices.flags.writeable and faces.flags.writeable
    vertices[0, 0] = 9.0
    assert mesh.vertices[0, 0] == 0.0


@pytest.mark.parametrize(
    "vertices, faces, message",
    [
        (np.zeros((3, 2)), [[0, 1, 2]], r"vertices must be a \(V, 3\) array"),
        (np.eye(3), [[0, 1]], r"faces must be an \(F, 3\) array"),
        (np.eye(3), [[0.0, 1.0, 2.0]], r"faces must be an \(F, 3\) array of integer"),
        (np.eye(3), [[0, 1, 3]], r"1 face indices lie outside \[0, 3\)"),
        (np.eye(3), np.zeros((0, 3), dtype=int), "contains no triangles"),
    ],
    ids=["2d-vertices", "two-corner-faces", "float-faces", "index-out-of-range", "no-faces"],
)
def test_generated_mesh_errors_name_the_source(vertices, faces, message):
    with pytest.raises(InputError, match=f"builtin:bad: {message}"):
        mesh_from_arrays(vertices, np.asarray(faces), "bad", "builtin:bad")
