"""Triangle meshes: loading from files and validating generated geometry.

Every mesh in voxtrace, whether read from a file or generated procedurally,
goes through the same validation (:func:`mesh_from_arrays`), so the rest of the
project can rely on a :class:`Mesh` holding finite vertices and only
non-degenerate triangles.

Files are parsed by trimesh; supported formats are OBJ, PLY (ASCII and
binary), STL (ASCII and binary) and glTF 2.0 (``.gltf``/``.glb``).  Files that
hold several meshes or a node hierarchy (OBJ groups, glTF scenes) are
flattened into one mesh with every node transform applied.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from accel.util.atomic import display
from accel.util.errors import InputError

MAX_COORDINATE = 1e30
"""Largest vertex coordinate accepted: squares of distances stay finite in float64."""

#: File suffixes :func:`load_mesh` accepts (lower case, with the dot).
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".gltf", ".glb")


# eq=False: field-wise == on arrays is ambiguous; compare meshes by sha256.
@dataclass(frozen=True, eq=False)
class Mesh:
    """A validated triangle mesh.

    Attributes
    ----------
    vertices : numpy.ndarray, shape (V, 3), float64
        Vertex positions in the mesh's own world units (read-only).
    faces : numpy.ndarray, shape (F, 3), int64
        Vertex indices of each triangle, all in ``[0, V)``; every triangle
        has three distinct indices and non-zero area (read-only).
    name : str
        Short human-readable name (the file stem for loaded meshes).
    source : str
        Where the mesh came from: a file path or ``builtin:NAME``.
    sha256 : str
        Hex SHA-256 identifying the geometry: of the source file's bytes
        for loaded meshes, of ``vertices.tobytes() + faces.tobytes()`` for
        generated ones.
    n_degenerate : int
        Number of degenerate input triangles (repeated vertex index or zero
        area) that were dropped.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str
    source: str
    sha256: str
    n_degenerate: int

    @property
    def triangles(self) -> np.ndarray:
        """Corner positions of every triangle.

        Returns
        -------
        numpy.ndarray, shape (F, 3, 3), float64
            ``triangles[f, k]`` is corner ``k`` of face ``f``, in world units.
        """
        return self.vertices[self.faces]

    @property
    def bounds(self) -> np.ndarray:
        """Axis-aligned bounding box of the triangles.

        Vertices no face refers to are ignored, so stray points in a file do
        not inflate the box.

        Returns
        -------
        numpy.ndarray, shape (2, 3), float64
            ``[min_xyz, max_xyz]`` in world units.
        """
        used = self.vertices[self.faces.ravel()]
        return np.stack([used.min(axis=0), used.max(axis=0)])

    def __repr__(self) -> str:
        return (
            f"Mesh(name={self.name!r}, source={self.source!r}, "
            f"vertices={len(self.vertices)}, faces={len(self.faces)}, "
            f"n_degenerate={self.n_degenerate}, sha256={self.sha256[:16]}...)"
        )


def mesh_from_arrays(
    vertices: np.ndarray, faces: np.ndarray, name: str, source: str
) -> Mesh:
    """Validate generated geometry and wrap it in a :class:`Mesh`.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        Vertex positions in world units; converted to float64.
    faces : array_like, shape (F, 3)
        Integer vertex indices of each triangle; converted to int64.
    name : str
        Name of the mesh.
    source : str
        Origin of the mesh, e.g. ``builtin:blob``; used in error messages.

    Returns
    -------
    Mesh
        The mesh without its degenerate triangles; ``sha256`` is the hash of
        the stored ``vertices.tobytes() + faces.tobytes()``.

    Raises
    ------
    InputError
        If the arrays have the wrong shape or type, an index is out of range,
        a vertex is NaN or infinite, or no non-degenerate triangle remains.
    """
    return _validated(vertices, faces, name, source, sha256=None)


def load_mesh(path: str | Path) -> Mesh:
    """Read a triangle mesh from an OBJ, PLY, STL, glTF or GLB file.

    Parameters
    ----------
    path : str or pathlib.Path
        The mesh file; its suffix selects the format.

    Returns
    -------
    Mesh
        All triangles of the file in one mesh (node transforms applied),
        named after the file stem, with ``sha256`` of the file's bytes.

    Raises
    ------
    InputError
        If the file is missing, has an unsupported suffix, cannot be parsed,
        holds no triangles, holds NaN or infinite vertices, or holds only
        degenerate triangles.
    """
    path = Path(path)
    if not path.is_file():
        what = "is a directory, not a mesh file" if path.is_dir() else "does not exist"
        raise InputError(f"{path}: mesh file {what}")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(
            f"{path}: unknown mesh format {path.suffix or '(no suffix)'!r}; "
            f"valid suffixes: {', '.join(MESH_SUFFIXES)}"
        )
    data = path.read_bytes()
    try:
        os.fspath(path).encode("utf-8")
        source = str(path)
    except UnicodeEncodeError:
        # A name that is not UTF-8: trimesh can not open it, so hand it the bytes.
        source = dict(file_obj=io.BytesIO(data), file_type=suffix[1:])
    if suffix == ".obj":
        text = _obj_text(path, data)
        if text is not None:
            # Text trimesh would guess at (with a library it does not require): handed over as UTF-8.
            source = dict(file_obj=io.BytesIO(text.encode("utf-8")), file_type="obj")
    try:
        if isinstance(source, dict):
            loaded = trimesh.load(**source, force="mesh", process=False)
        else:
            loaded = trimesh.load(source, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many unrelated types on bad input
        raise InputError(
            f"{path}: cannot parse as {suffix[1:].upper()}: {type(exc).__name__}: {exc}"
        ) from exc
    return _validated(
        loaded.vertices,
        loaded.faces,
        path.stem,
        display(path),
        sha256=hashlib.sha256(data).hexdigest(),
    )


OBJ_ENCODINGS = ("utf-8", "cp1252")
"""The text encodings an OBJ file is read in, in order: real exporters write Windows-1252 (Latin-1) comments and
names."""

# A face line ('f', a line continued by a backslash included, a comment not) with an index of 0, -0 or 00: a field
# after a blank, a slash or a continuation.
_OBJ_SEP = rb"(?:[ \t/]|\\\r?\n)"
_OBJ_INDEX_ZERO = re.compile(rb"^f" + _OBJ_SEP + rb"(?:(?:\\\r?\n|[^\n#])*?" + _OBJ_SEP + rb")?[-+]?0+"
                             rb"(?=[/ \t\r\n#]|\\\r?\n|$)", re.M)


def _obj_text(path: Path, data: bytes) -> str | None:
    """Check an OBJ file's bytes: None where they are UTF-8, else their text in the first of
    :data:`OBJ_ENCODINGS` that explains them; :class:`InputError` for a face index of 0 (OBJ counts from 1) or
    bytes that are no such text."""
    bad = _OBJ_INDEX_ZERO.search(data)
    if bad:
        line = data.count(b"\n", 0, bad.start()) + 1
        raise InputError(f"{display(path)}: line {line}: face index 0; OBJ indices count from 1 (negative ones from "
                         "the end)")
    if b"\0" in data:
        raise InputError(f"{display(path)}: holds NUL bytes: not OBJ text")
    for k, encoding in enumerate(OBJ_ENCODINGS):
        try:
            text = data.decode(encoding)
        except UnicodeDecodeError:
            continue
        return None if k == 0 else text
    raise InputError(f"{display(path)}: not text in any of {', '.join(OBJ_ENCODINGS)}")


def _validated(
    vertices: np.ndarray,
    faces: np.ndarray,
    name: str,
    source: str,
    sha256: str | None,
) -> Mesh:
    """Check and clean geometry; the one code path behind every :class:`Mesh`.

    ``sha256=None`` means generated geometry: hash the stored arrays.
    """
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.dtype.kind not in "iuf":
        raise InputError(
            f"{source}: vertices must be a (V, 3) array of numbers, "
            f"got shape {vertices.shape} of {vertices.dtype}"
        )
    if faces.size == 0:
        raise InputError(f"{source}: contains no triangles")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
        raise InputError(
            f"{source}: faces must be an (F, 3) array of integer vertex indices, "
            f"got shape {faces.shape} of {faces.dtype}"
        )
    # Copies: the arrays are frozen below and must not alias the caller's.
    vertices = np.array(vertices, dtype=np.float64, order="C")
    faces = np.array(faces, dtype=np.int64, order="C")
    n_bad_index = int(np.count_nonzero((faces < 0) | (faces >= len(vertices))))
    if n_bad_index:
        raise InputError(
            f"{source}: {n_bad_index} face indices lie outside [0, {len(vertices)}) "
            f"(the mesh has {len(vertices)} vertices)"
        )
    n_nonfinite = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if n_nonfinite:
        raise InputError(
            f"{source}: {n_nonfinite} of {len(vertices)} vertices are NaN or infinite"
        )

    big = float(np.abs(vertices).max())
    if big > MAX_COORDINATE:
        raise InputError(
            f"{source}: coordinates reach {big:.3g}, beyond {MAX_COORDINATE:.0e}: "
            "cameras and lights would not be finite; rescale the mesh"
        )

    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    repeated = (a == b) | (b == c) | (a == c)
    tri = vertices[faces]
    zero_area = ~np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).any(axis=1)
    keep = ~(repeated | zero_area)
    n_degenerate = len(faces) - int(np.count_nonzero(keep))
    if n_degenerate == len(faces):
        raise InputError(
            f"{source}: all {len(faces)} triangles are degenerate "
            "(repeated vertex or zero area)"
        )
    if n_degenerate:
        faces = faces[keep]

    vertices.setflags(write=False)
    faces.setflags(write=False)
    if sha256 is None:
        sha256 = hashlib.sha256(vertices.tobytes() + faces.tobytes()).hexdigest()
    return Mesh(vertices, faces, name, source, sha256, n_degenerate)
