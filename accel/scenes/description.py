"""Scenes: a mesh with a camera, two lights and the voxel resolutions to study.

A scene is named by a *spec* string, resolved by :func:`load_scene`:

``builtin:NAME``
    A procedural scene from :mod:`accel.scenes.builtin` (needs no files).
``NAME``
    A description shipped in ``accel/scenes/NAME.toml`` (see
    :func:`shipped_scenes`).
``path/to/scene.toml``
    A scene description (format below).
``path/to/mesh.obj`` (or ``.ply``, ``.stl``, ``.gltf``, ``.glb``)
    A bare mesh; the camera and lights are placed from its bounding box
    (:func:`default_camera`, :func:`default_lights`) and the resolutions
    are ``(256, 512)``.

Scene description format
------------------------
A UTF-8 TOML file; all coordinates are in the mesh's own world units::

    name = "conference"                  # optional, default: the file stem
    mesh = "conference/conference.obj"   # required: absolute, or relative (see below)
    resolutions = [1024, 2048, 4096, 8192]   # optional, default [256, 512]; each 1..65535

    [camera]                             # required
    eye = [1550.0, 330.0, -140.0]        # required: camera position
    target = [450.0, 150.0, -140.0]      # required: a point the camera looks at
    up = [0, 1, 0]                       # optional, default [0, 1, 0]
    fov = 60.0                           # required: vertical field of view, degrees, in (0, 180)
    width = 1280                         # required: image width, pixels, > 0
    height = 720                         # required: image height, pixels, > 0

    [point_light]                        # optional, default: at the camera eye
    position = [330.0, 600.0, -140.0]

    [area_light]                         # optional, default: a small patch at the eye
    corner = [230.0, 630.0, -240.0]      # the parallelogram corner + s*edge_u + t*edge_v,
    edge_u = [200.0, 0.0, 0.0]           # s, t in [0, 1]; its normal is edge_u x edge_v
    edge_v = [0.0, 0.0, 200.0]

Unknown keys, wrong types, vectors that are not 3 finite numbers, a camera
whose ``up`` is parallel to its view direction, and an area light with parallel
edges are rejected with an :class:`~accel.util.errors.InputError` naming the file and
the field.  Default lights sit at the camera because the camera is the one
place known to be in free space without reading the mesh (a light above the
bounding box would be outside a closed room), so a description never needs its
mesh loaded to be described.

A relative ``mesh`` path is looked up, first hit wins, in: the ``scene_dir``
argument (the CLI's ``--scenes DIR``), the folder in the environment variable
``VOXTRACE_SCENES``, the folder ``../shared/scenes`` next to the project root
(:data:`SHARED_SCENES`, when it exists), and the description file's own folder.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from accel.util.errors import InputError, OptionError, with_context
from accel.scenes.base import (DEFAULT_RESOLUTIONS, MAX_RESOLUTION, AreaLight, Camera, PointLight, Scene,
                               Vec3, as_vec3, default_camera, default_lights)
from accel.scenes.mesh import MESH_SUFFIXES, load_mesh

#: Folder of the scene descriptions shipped with voxtrace.
SCENES_DIR = Path(__file__).parent
#: ``../shared/scenes`` relative to the project root (the folder holding ``accel/``).
SHARED_SCENES = Path(__file__).resolve().parents[3] / "shared" / "scenes"
#: Environment variable naming a folder of scene meshes.
SCENES_ENV = "VOXTRACE_SCENES"


def shipped_scenes() -> dict[str, Path]:
    """The scene descriptions shipped in ``accel/scenes``.

    Returns
    -------
    dict of str to pathlib.Path
        Scene name (file stem) to description file, sorted by name.
    """
    return {p.stem: p for p in sorted(SCENES_DIR.glob("*.toml"))}


def load_scene(spec: str | Path, scene_dir: str | Path | None = None, seed: int = 0) -> Scene:
    """Resolve a scene spec into a :class:`Scene` (its mesh is loaded lazily).

    Parameters
    ----------
    spec : str or pathlib.Path
        ``builtin:NAME``, the name of a shipped description, a path to a
        ``.toml`` description or a path to a mesh file (see the module
        docstring).
    scene_dir : str or pathlib.Path, optional
        First folder to search for meshes given by relative paths (the CLI's
        ``--scenes DIR``).
    seed : int
        Seed of a built-in scene's random choices; ignored for files.

    Returns
    -------
    Scene

    Raises
    ------
    InputError
        If the spec names nothing known, the description is invalid or its
        mesh cannot be found.  A bare mesh file is loaded at once (its
        bounding box places the camera), so its errors surface here too.
    """
    spec = str(spec)
    if spec.startswith("builtin:"):
        from accel.scenes.builtin import builtin_scene

        return builtin_scene(spec.removeprefix("builtin:"), seed=seed)
    path = Path(spec).expanduser()
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return _scene_from_description(path, scene_dir)
    if suffix in MESH_SUFFIXES:
        return _scene_from_mesh_file(path, scene_dir)
    shipped = shipped_scenes()
    if spec in shipped:
        return _scene_from_description(shipped[spec], scene_dir)
    from accel.scenes.builtin import BUILTIN_NAMES

    hint = f" (did you mean builtin:{spec}?)" if spec in BUILTIN_NAMES else ""
    raise InputError(
        f"unknown scene {spec!r}{hint}: expected builtin:NAME "
        f"({', '.join(BUILTIN_NAMES)}), a shipped scene "
        f"({', '.join(shipped) or 'none installed'}), a .toml description "
        f"or a mesh file ({', '.join(MESH_SUFFIXES)})"
    )


def resolve_mesh_path(
    relpath: str | Path,
    scene_dir: str | Path | None,
    description_path: str | Path | None,
) -> Path:
    """Find a scene mesh on disk.

    Parameters
    ----------
    relpath : str or pathlib.Path
        The mesh path; an absolute path is only checked for existence.
    scene_dir : str or pathlib.Path, optional
        Searched first (the CLI's ``--scenes DIR``).
    description_path : str or pathlib.Path, optional
        The description naming the mesh: its folder is searched last, and
        it prefixes error messages.

    Returns
    -------
    pathlib.Path
        The first existing ``folder / relpath`` among ``scene_dir``,
        ``$VOXTRACE_SCENES``, :data:`SHARED_SCENES` (if it exists) and the
        description's folder.

    Raises
    ------
    InputError
        If ``scene_dir`` or ``$VOXTRACE_SCENES`` is not a folder, or no
        folder holds the file; the message lists the folders tried.
    """
    where = f"{description_path}: mesh" if description_path is not None else "mesh"
    relpath = Path(relpath).expanduser()
    if relpath.is_absolute():
        if relpath.is_file():
            return relpath
        raise InputError(f"{where}: file {str(relpath)!r} does not exist")

    tried: list[tuple[Path, str]] = []
    if scene_dir is not None:
        folder = Path(scene_dir).expanduser()
        if not folder.is_dir():
            raise OptionError("{scenes} {folder}: not a folder", folder=scene_dir)
        tried.append((folder, "{scenes}"))
    env = os.environ.get(SCENES_ENV)
    if env:
        folder = Path(env).expanduser()
        if not folder.is_dir():
            raise InputError(f"{SCENES_ENV}={env}: not a folder")
        tried.append((folder, SCENES_ENV))
    if SHARED_SCENES.is_dir():
        tried.append((SHARED_SCENES, "shared scenes"))
    if description_path is not None:
        tried.append((Path(description_path).absolute().parent, "description folder"))

    for folder, _ in tried:
        candidate = folder / relpath
        if candidate.is_file():
            return candidate
    # Each folder is a value of the template (a path may hold braces); a label may be the field scenes.
    listed = "; ".join(f"{{folder{i}}} ({label})" for i, (_, label) in enumerate(tried)) or "none"
    raise OptionError(
        "{where}: {relpath!r} not found in any of the folders tried: " + listed + ". "
        "Pass {scenes} DIR or set " + SCENES_ENV + "=DIR to the folder that holds it",
        where=where, relpath=str(relpath), **{f"folder{i}": folder for i, (folder, _) in enumerate(tried)},
    )


def _camera_lights(camera: Camera) -> tuple[PointLight, AreaLight]:
    """Lights at the camera: the one spot known to be free space."""
    eye = np.array(camera.eye)
    forward = np.array(camera.target) - eye
    distance = float(np.linalg.norm(forward))
    forward /= distance
    right = np.cross(forward, camera.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    side = 0.02 * distance
    # edge_u = up, edge_v = right makes edge_u x edge_v point along the view.
    corner = eye - (up + right) * side / 2
    return PointLight(camera.eye), AreaLight(as_vec3(corner), as_vec3(up * side), as_vec3(right * side))


def _scene_from_mesh_file(path: Path, scene_dir: str | Path | None) -> Scene:
    if not path.is_absolute() and not path.exists():
        try:
            path = resolve_mesh_path(path, scene_dir, None)
        except InputError as exc:
            raise with_context(exc, f"{path}: mesh file not in the current folder; ") from exc
    mesh = load_mesh(path)
    point, area = default_lights(mesh.bounds)
    return Scene(
        name=path.stem,
        mesh_loader=lambda: mesh,
        camera=default_camera(mesh.bounds),
        point_light=point,
        area_light=area,
        resolutions=DEFAULT_RESOLUTIONS,
        source=str(path),
        files=(str(path),),
    )


# ---------------------------------------------------------------------------
# Scene descriptions


def _scene_from_description(path: Path, scene_dir: str | Path | None) -> Scene:
    if not path.is_file():
        raise InputError(f"{path}: scene description does not exist")
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML file: {exc}") from exc

    top = _Table(data, path, "")
    top.allow("name", "mesh", "resolutions", "camera", "point_light", "area_light")
    name = top.string("name", default=path.stem)
    mesh_rel = top.string("mesh")
    resolutions = top.resolutions("resolutions")

    cam = top.table("camera")
    cam.allow("eye", "target", "up", "fov", "width", "height")
    eye = cam.vec3("eye")
    target = cam.vec3("target")
    up = cam.vec3("up", default=(0.0, 1.0, 0.0))
    view = np.subtract(target, eye)
    if not view.any():
        cam.fail("target", "a point different from camera.eye", target)
    if not np.cross(view, up).any():
        cam.fail("up", "a direction not parallel to target - eye", up)
    camera = Camera(
        eye,
        target,
        up,
        cam.number("fov", low=0.0, high=180.0),
        cam.positive_int("width"),
        cam.positive_int("height"),
    )

    point, area = _camera_lights(camera)
    if "point_light" in data:
        pl = top.table("point_light")
        pl.allow("position")
        point = PointLight(pl.vec3("position"))
    if "area_light" in data:
        al = top.table("area_light")
        al.allow("corner", "edge_u", "edge_v")
        corner, edge_u, edge_v = al.vec3("corner"), al.vec3("edge_u"), al.vec3("edge_v")
        if not np.cross(edge_u, edge_v).any():
            al.fail("edge_v", "an edge not parallel to area_light.edge_u", edge_v)
        area = AreaLight(corner, edge_u, edge_v)

    mesh_path = resolve_mesh_path(mesh_rel, scene_dir, path)
    return Scene(
        name=name,
        mesh_loader=lambda: load_mesh(mesh_path),
        camera=camera,
        point_light=point,
        area_light=area,
        resolutions=resolutions,
        source=str(path),
        files=(str(path), str(mesh_path)),
    )


def _show(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    text = json.dumps(value, default=str)
    return text if len(text) <= 60 else text[:57] + "..."


class _Table:
    """Typed access to one TOML table, with errors naming file and field."""

    def __init__(self, data: dict[str, Any], path: Path, prefix: str):
        self.data = data
        self.path = path
        self.prefix = prefix

    def fail(self, key: str, expected: str, got: Any) -> NoReturn:
        raise InputError(f"{self.path}: {self.prefix}{key}: expected {expected}, got {_show(got)}")

    def allow(self, *keys: str) -> None:
        for key in self.data:
            if key not in keys:
                valid = ", ".join(self.prefix + k for k in keys)
                raise InputError(
                    f"{self.path}: {self.prefix}{key}: unknown key (valid keys: {valid})"
                )

    def _get(self, key: str, expected: str) -> Any:
        if key not in self.data:
            raise InputError(f"{self.path}: {self.prefix}{key}: missing (expected {expected})")
        return self.data[key]

    def table(self, key: str) -> _Table:
        value = self._get(key, f"a [{self.prefix}{key}] table")
        if not isinstance(value, dict):
            self.fail(key, "a table", value)
        return _Table(value, self.path, f"{self.prefix}{key}.")

    def string(self, key: str, default: str | None = None) -> str:
        if default is not None and key not in self.data:
            return default
        value = self._get(key, "a string")
        if not isinstance(value, str) or not value.strip():
            self.fail(key, "a non-empty string", value)
        return value

    def number(self, key: str, low: float, high: float) -> float:
        expected = f"a number in ({low:g}, {high:g})"
        value = self._get(key, expected)
        if not _is_number(value) or not low < value < high:
            self.fail(key, expected, value)
        return float(value)

    def positive_int(self, key: str) -> int:
        value = self._get(key, "a positive integer")
        if not _is_int(value) or value <= 0:
            self.fail(key, "a positive integer", value)
        return int(value)

    def vec3(self, key: str, default: Vec3 | None = None) -> Vec3:
        if default is not None and key not in self.data:
            return default
        expected = "a list of 3 finite numbers"
        value = self._get(key, expected)
        if not (
            isinstance(value, list)
            and len(value) == 3
            and all(_is_number(c) and math.isfinite(c) for c in value)
        ):
            self.fail(key, expected, value)
        return as_vec3(value)

    def resolutions(self, key: str) -> tuple[int, ...]:
        if key not in self.data:
            return DEFAULT_RESOLUTIONS
        value = self.data[key]
        if not isinstance(value, list) or not value:
            self.fail(key, f"a non-empty list of integers in 1..{MAX_RESOLUTION}", value)
        for i, r in enumerate(value):
            if not _is_int(r) or not 1 <= r <= MAX_RESOLUTION:
                self.fail(f"{key}[{i}]", f"an integer in 1..{MAX_RESOLUTION}", r)
        if len(set(value)) != len(value):
            self.fail(key, "distinct resolutions", value)
        return tuple(int(r) for r in value)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
