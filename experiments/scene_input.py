"""The SCENE argument of the tracing commands: a scene, a mesh, or a voxel file, made into a voxel grid."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from accel.util.errors import InputError
from accel.scenes.base import Scene, default_camera, default_lights
from accel.scenes.description import load_scene
from accel.files.voxels import load_voxels
from accel.voxels.voxelize import voxelize


@dataclass(frozen=True)
class SceneInput:
    """A scene (camera, lights) and its voxel grid."""

    name: str
    scene: Scene
    grid: object


def resolve_scene(spec, res=None, scenes=None, seed=0):
    """Turn SCENE into a :class:`SceneInput`.

    Parameters
    ----------
    spec : str
        ``builtin:NAME``, a shipped scene, a ``.toml`` description, a mesh
        file, or a voxel ``.parquet`` file (camera and lights then come from
        the grid's bounding box).
    res : int, optional
        Voxelisation resolution; default the scene's first resolution.
        Not allowed with a voxel file.
    scenes : str, optional
        Scene folder for relative mesh paths.
    seed : int
        Seed of a built-in scene.
    """
    if str(spec).endswith(".parquet"):
        if res is not None:
            raise InputError(f"{spec} is already voxelised: --res does not apply")
        grid = load_voxels(spec)
        if len(grid) == 0:
            raise InputError(f"{spec}: the voxel file holds no voxels: there is nothing to trace")
        lo = grid.grid_to_world @ np.r_[grid.positions.min(axis=0), 1.0]
        hi = grid.grid_to_world @ np.r_[grid.positions.max(axis=0) + 1.0, 1.0]
        bounds = np.stack([lo[:3], hi[:3]])
        point, area = default_lights(bounds)
        scene = Scene(Path(spec).stem, lambda: None, default_camera(bounds), point, area,
                      (grid.resolution,), str(spec))
        return SceneInput(scene.name, scene, grid)
    scene = load_scene(spec, scene_dir=scenes, seed=seed)
    grid = voxelize(scene.mesh(), res if res is not None else scene.resolutions[0])
    return SceneInput(scene.name, scene, grid)
