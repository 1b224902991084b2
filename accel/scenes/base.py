"""The scene types: a pinhole camera, a point and an area light, and a scene with its mesh and resolutions.

Defaults for a scene without a description (:func:`default_camera`, :func:`default_lights`) are here too,
so the built-in scenes (:mod:`accel.scenes.builtin`) and the description loader
(:mod:`accel.scenes.description`) both build on this module without importing each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from accel.scenes.mesh import Mesh

Vec3 = tuple[float, float, float]

DEFAULT_RESOLUTIONS = (256, 512)
MAX_RESOLUTION = 65535


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes
    ----------
    eye : tuple of 3 float
        Camera position, world units.
    target : tuple of 3 float
        A point on the optical axis, world units.
    up : tuple of 3 float
        Up direction (any length, not parallel to ``target - eye``).
    fov_deg : float
        Vertical field of view, degrees, in (0, 180).
    width, height : int
        Image size, pixels.
    """

    eye: Vec3
    target: Vec3
    up: Vec3
    fov_deg: float
    width: int
    height: int


@dataclass(frozen=True)
class PointLight:
    """A point light at ``position`` (world units)."""

    position: Vec3


@dataclass(frozen=True)
class AreaLight:
    """A parallelogram light ``corner + s*edge_u + t*edge_v``, ``s, t`` in [0, 1].

    Attributes
    ----------
    corner : tuple of 3 float
        One corner, world units.
    edge_u, edge_v : tuple of 3 float
        The two edges leaving ``corner``, world units; ``edge_u x edge_v`` is
        the light's normal (the shipped and default lights point it down or
        along the view direction).
    """

    corner: Vec3
    edge_u: Vec3
    edge_v: Vec3


@dataclass(frozen=True)
class Scene:
    """A mesh (loaded on first use) with its view, lights and resolutions.

    Attributes
    ----------
    name : str
        Scene name.
    mesh_loader : callable
        Returns the scene's :class:`~accel.scenes.mesh.Mesh`; called once, by
        :meth:`mesh`, so describing a scene never reads its mesh.
    camera : Camera
    point_light : PointLight
    area_light : AreaLight
    resolutions : tuple of int
        Voxel resolutions (voxels along the longest axis) to study.
    source : str
        The description file, mesh file or ``builtin:NAME`` it came from.
    files : tuple of str
        The files it reads (a description and its mesh; none for a built-in):
        what no command may write over.
    """

    name: str
    mesh_loader: Callable[[], Mesh] = field(repr=False, compare=False)
    camera: Camera
    point_light: PointLight
    area_light: AreaLight
    resolutions: tuple[int, ...]
    source: str
    files: tuple[str, ...] = ()

    def mesh(self) -> Mesh:
        """The scene's mesh, loaded on the first call and cached."""
        return self._mesh

    @cached_property
    def _mesh(self) -> Mesh:
        return self.mesh_loader()


def default_camera(bounds: np.ndarray, width: int = 1280, height: int = 720) -> Camera:
    """A camera outside a bounding box that keeps the whole box in view.

    Parameters
    ----------
    bounds : array_like, shape (2, 3)
        ``[min_xyz, max_xyz]``, world units (y is up).
    width, height : int
        Image size, pixels.

    Returns
    -------
    Camera
        Looking at the box centre from the front (+z), a little to the right
        and above, far enough that the bounding sphere fits the 40 degree
        vertical field of view.
    """
    lo, hi = np.asarray(bounds, dtype=np.float64)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-12)
    fov = 40.0
    direction = np.array([0.35, 0.3, 1.0]) / np.linalg.norm([0.35, 0.3, 1.0])
    eye = centre + direction * radius / math.sin(math.radians(fov / 2))
    return Camera(as_vec3(eye), as_vec3(centre), (0.0, 1.0, 0.0), fov, width, height)


def default_lights(bounds: np.ndarray) -> tuple[PointLight, AreaLight]:
    """Lights above a bounding box.

    Parameters
    ----------
    bounds : array_like, shape (2, 3)
        ``[min_xyz, max_xyz]``, world units (y is up).

    Returns
    -------
    point_light : PointLight
        One bounding radius above the top, shifted towards the default
        camera so lit faces are visible.
    area_light : AreaLight
        A downward-facing square of side half the radius, centred one radius
        above the top of the box.
    """
    lo, hi = np.asarray(bounds, dtype=np.float64)
    cx, cz = (lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-12)
    top = hi[1] + radius
    point = PointLight(as_vec3((cx + 0.3 * radius, top, cz + 0.5 * radius)))
    side = 0.5 * radius
    area = AreaLight(
        as_vec3((cx - side / 2, top, cz - side / 2)), (side, 0.0, 0.0), (0.0, 0.0, side)
    )
    return point, area


def as_vec3(v: Any) -> Vec3:
    """Three floats from any sequence of three numbers."""
    x, y, z = (float(c) for c in v)
    return (x, y, z)
