"""Procedural test scenes, so voxtrace runs with no mesh files at all.

Each scene is generated deterministically from a seed (the same seed gives
bit-identical vertices and faces) in well under a second, has 30k to 90k
triangles, and stands in for one kind of real scene (see ``accel/scenes``):

``blob``
    A smooth closed object: smooth-unioned random ellipsoids polygonised by
    marching cubes; watertight.  Units: the object fits in [-1.15, 1.15]^3.
``scan``
    A rough scan-like surface: a noisy displaced implicit surface with holes
    cut out, outlier specks and a second, slightly misregistered partial
    layer (like merged range scans).  Not watertight on purpose.  Units as
    ``blob``.
``room``
    An 8 x 3 x 6 m room (metres, y up, floor at y = 0): floor, ceiling, four
    walls with a window and a door, a table with chairs, a bookshelf and a
    pendant lamp.  The camera stands inside.
``courtyard``
    A 40 x 30 m courtyard (metres, y up, ground at y = 0) enclosed by 9 m
    walls, with an arcade of columns and round arches on all four sides
    under a roof, a fountain in the middle and a few benches.  The camera
    stands inside.

Every scene has a 1280 x 720 camera, both lights and resolutions (128, 256).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from scipy.ndimage import gaussian_filter
from skimage.measure import marching_cubes

from accel.util.errors import InputError
from accel.scenes.mesh import Mesh, mesh_from_arrays
from accel.scenes.base import AreaLight, Camera, PointLight, Scene, default_camera, default_lights

BUILTIN_NAMES = ("blob", "scan", "room", "courtyard")
BUILTIN_RESOLUTIONS = (128, 256)

# Vertices (V, 3) float64 and faces (F, 3) int64 of one piece of geometry.
_Part = tuple[np.ndarray, np.ndarray]

# Half-size of the cube blob and scan are sampled in.
_OBJECT_LIMIT = 1.15


def builtin_scene(name: str, seed: int = 0) -> Scene:
    """A procedural scene; its mesh is generated on the first ``mesh()`` call.

    Parameters
    ----------
    name : str
        One of :data:`BUILTIN_NAMES`.
    seed : int, optional
        Non-negative seed of the geometry's random layout (default 0); the
        camera and lights do not depend on it.

    Returns
    -------
    Scene
        With ``source`` ``builtin:NAME``.

    Raises
    ------
    InputError
        If ``name`` is not a builtin scene or ``seed`` is not a non-negative
        integer.
    """
    if name not in BUILTIN_NAMES:
        raise InputError(
            f"unknown builtin scene {name!r}; valid names: "
            + ", ".join(f"builtin:{n}" for n in BUILTIN_NAMES)
        )
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"builtin:{name}: seed must be a non-negative integer, got {seed!r}")
    source = f"builtin:{name}"
    generate, camera, point, area = _SCENES[name]()

    def load() -> Mesh:
        vertices, faces = generate(np.random.default_rng(int(seed)))
        return mesh_from_arrays(vertices, faces, name, source)

    return Scene(
        name=name,
        mesh_loader=load,
        camera=camera,
        point_light=point,
        area_light=area,
        resolutions=BUILTIN_RESOLUTIONS,
        source=source,
    )


# ---------------------------------------------------------------------------
# Scene set-ups: generator, camera and lights of each builtin


def _object_setup(generate: Callable[[np.random.Generator], _Part]):
    # Every blob and scan lies within 1.2 of the origin, the bounding sphere of
    # this box, so the default camera keeps the whole object in view.
    box = np.array([[-0.7] * 3, [0.7] * 3])
    return (generate, default_camera(box), *default_lights(box))


def _room_setup():
    camera = Camera((0.6, 1.6, 5.4), (5.5, 0.9, 1.5), (0.0, 1.0, 0.0), 60.0, 1280, 720)
    # Off the lamp, 0.3 m below the ceiling; a 1 x 0.6 m ceiling panel facing down.
    point = PointLight((2.5, 2.7, 2.0))
    area = AreaLight((3.5, 2.95, 1.2), (1.0, 0.0, 0.0), (0.0, 0.0, 0.6))
    return _room, camera, point, area


def _courtyard_setup():
    camera = Camera((-13.0, 1.7, 8.5), (6.0, 2.5, -4.0), (0.0, 1.0, 0.0), 60.0, 1280, 720)
    # Above the fountain below the wall tops; a 4 x 4 m sky patch facing down.
    point = PointLight((4.0, 8.5, 3.0))
    area = AreaLight((-2.0, 12.0, -2.0), (4.0, 0.0, 0.0), (0.0, 0.0, 4.0))
    return _courtyard, camera, point, area


# ---------------------------------------------------------------------------
# Closed and scanned objects


def _blob(rng: np.random.Generator) -> _Part:
    """Five ellipsoids in a random-walk chain (so the union is connected)."""
    n_balls = 5
    centres = np.zeros((n_balls, 3))
    for i in range(1, n_balls):
        step = rng.normal(size=3)
        centres[i] = centres[i - 1] + 0.45 * step / np.linalg.norm(step)
        # Keep the chain near the middle: centre + radius + blend stays inside the cube.
        norm = np.linalg.norm(centres[i])
        if norm > 0.5:
            centres[i] *= 0.5 / norm
    radii = rng.uniform(0.3, 0.5, size=(n_balls, 3))
    rotations = [_random_rotation(rng) for _ in range(n_balls)]
    axis, spacing = _sample_axis(112)
    distances = [_ellipsoid_distance(axis, c, r, q) for c, r, q in zip(centres, radii, rotations)]
    return _polygonise(_smooth_min(distances, 0.08), spacing)


def _scan(rng: np.random.Generator) -> _Part:
    """A bumpy two-lobed object, scanned badly."""
    axis, spacing = _sample_axis(100)
    head = np.array([0.1, 0.5, 0.1]) + rng.uniform(-0.1, 0.1, size=3)
    body_centre, body_radii = np.array([0.0, -0.15, 0.0]), np.array([0.55, 0.62, 0.45])
    body = _ellipsoid_distance(axis, body_centre, body_radii, np.eye(3))
    skull = _ellipsoid_distance(axis, head, np.full(3, 0.33), np.eye(3))
    bumps = gaussian_filter(rng.standard_normal(body.shape), sigma=2.5)
    field = _smooth_min([body, skull], 0.1) + 0.05 * bumps / bumps.std()
    vertices, faces = _polygonise(field, spacing)
    # Range noise: a fraction of the grid spacing.
    vertices = vertices + rng.normal(scale=0.2 * spacing, size=vertices.shape)

    centroids = vertices[faces].mean(axis=1)
    hole_centres = vertices[rng.choice(len(vertices), size=8, replace=False)]
    hole_radii = rng.uniform(0.06, 0.16, size=8)
    in_hole = (
        np.linalg.norm(centroids[:, None, :] - hole_centres[None], axis=2) < hole_radii
    ).any(axis=1)
    scan = (vertices, faces[~in_hole])

    # A second scan of one side, misregistered by a small rigid motion.
    side = rng.normal(size=3)
    side /= np.linalg.norm(side)
    layer_faces = faces[(centroids @ side > 0.15) & ~in_hole]
    angle = np.radians(rng.uniform(1.0, 2.5))
    motion = trimesh.transformations.rotation_matrix(angle, _random_rotation(rng)[0])
    layer_vertices = trimesh.transform_points(vertices, motion) + rng.normal(
        scale=0.5 * spacing, size=3
    )
    layer_vertices += rng.normal(scale=0.2 * spacing, size=layer_vertices.shape)
    layer = (layer_vertices, layer_faces)

    # Outlier specks: tiny triangles floating near the surface.
    n_specks = 300
    anchors = vertices[rng.choice(len(vertices), size=n_specks)]
    offsets = rng.normal(size=(n_specks, 3))
    offsets /= np.linalg.norm(offsets, axis=1, keepdims=True)
    offsets *= rng.uniform(0.03, 0.2, size=(n_specks, 1))
    corners = (anchors + offsets)[:, None, :] + rng.normal(scale=spacing, size=(n_specks, 3, 3))
    specks = (corners.reshape(-1, 3), np.arange(3 * n_specks).reshape(-1, 3))
    return _concat([scan, layer, specks])


def _sample_axis(n: int) -> tuple[np.ndarray, float]:
    """Sample positions along each axis of an n^3 grid over the object cube, and their spacing."""
    axis = np.linspace(-_OBJECT_LIMIT, _OBJECT_LIMIT, n)
    return axis, float(axis[1] - axis[0])


def _ellipsoid_distance(
    axis: np.ndarray, centre: np.ndarray, radii: np.ndarray, rotation: np.ndarray
) -> np.ndarray:
    """Approximate signed distance (negative inside) to an ellipsoid, on the (n, n, n) grid.

    ``rotation`` columns are the ellipsoid's axes.  The grid is evaluated by
    broadcasting the three coordinate axes, which is far cheaper than a
    matrix product over n^3 points.
    """
    x = (axis - centre[0])[:, None, None]
    y = (axis - centre[1])[None, :, None]
    z = (axis - centre[2])[None, None, :]
    q = sum(
        ((x * rotation[0, k] + y * rotation[1, k] + z * rotation[2, k]) / radii[k]) ** 2
        for k in range(3)
    )
    return (np.sqrt(q) - 1.0) * radii.min()


def _smooth_min(distances: list[np.ndarray], blend: float) -> np.ndarray:
    """Smooth union (log-sum-exp) of signed distances; ``blend`` is the rounding radius."""
    nearest = np.minimum.reduce(distances)
    total = sum(np.exp((nearest - d) / blend) for d in distances)
    return nearest - blend * np.log(total)


def _polygonise(field: np.ndarray, spacing: float) -> _Part:
    """Zero level set of a field sampled over the object cube, outward-facing."""
    # An outside border guarantees the surface closes inside the grid.
    padded = np.pad(field, 1, constant_values=1.0)
    vertices, faces, _, _ = marching_cubes(padded, level=0.0, spacing=(spacing,) * 3)
    vertices = vertices.astype(np.float64) - (_OBJECT_LIMIT + spacing)
    faces = faces.astype(np.int64)
    tri = vertices[faces]
    signed_volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return vertices, (faces if signed_volume > 0 else faces[:, ::-1].copy())


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A random 3 x 3 rotation matrix."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# ---------------------------------------------------------------------------
# Architecture


def _room(rng: np.random.Generator) -> _Part:
    width, height, depth = 8.0, 3.0, 6.0
    cells = 10  # per metre: walls are tessellated like radiosity-era models
    parts = [
        _grid((0, 0, 0), (0, 0, depth), (width, 0, 0), cells),  # floor, facing up
        _grid((0, height, 0), (width, 0, 0), (0, 0, depth), cells),  # ceiling, facing down
        # Far wall (z = 0) with a window 1.5..3.5 m along, 1.0..2.2 m high.
        _grid((0, 0, 0), (width, 0, 0), (0, height, 0), cells, holes=[(1.5, 3.5, 1.0, 2.2)]),
        _grid((0, 0, depth), (0, height, 0), (width, 0, 0), cells),  # near wall
        _grid((0, 0, 0), (0, height, 0), (0, 0, depth), cells),  # left wall
        # Right wall (x = 8) with a door 4.0..5.0 m along, up to 2.1 m.
        _grid((width, 0, 0), (0, 0, depth), (0, height, 0), cells, holes=[(4.0, 5.0, 0.0, 2.1)]),
        _box((1.4, 0.95, 0.0), (3.6, 1.0, 0.25)),  # window sill
    ]

    table = np.array([4.5, 0.0, 3.0]) + rng.uniform(-0.2, 0.2, size=3) * [1, 0, 1]
    top_x, top_z = 1.1, 0.6  # half-sizes of the table top
    parts.append(_box(table + (-top_x, 0.72, -top_z), table + (top_x, 0.76, top_z)))
    for sx in (-1, 1):
        for sz in (-1, 1):
            foot = table + (sx * (top_x - 0.1), 0.0, sz * (top_z - 0.1))
            parts.append(_cylinder(foot, foot + (0, 0.72, 0), 0.04, 24))

    n_side = int(rng.integers(2, 4))  # chairs along each long side
    for side in (-1, 1):
        for x in np.linspace(-0.7, 0.7, n_side):
            seat = table + (x, 0.0, side * (top_z + 0.35 + rng.uniform(0.0, 0.15)))
            parts += _chair(seat, facing=np.pi * (side > 0) + rng.uniform(-0.25, 0.25))
    for side in (-1, 1):
        parts += _chair(table + (side * (top_x + 0.4), 0.0, 0.0), facing=-side * np.pi / 2)

    parts += _shelf(rng, x_back=width, z0=0.6, z1=2.6)

    # Pendant lamp over the table: cord, conical shade, bulb.
    lamp = table + (0.0, 2.2, 0.0)
    parts.append(_cylinder(lamp, (lamp[0], height, lamp[2]), 0.01, 8))
    shade = trimesh.creation.cone(0.25, 0.25, sections=48, transform=_place(lamp + (0, -0.2, 0)))
    parts.append(_tm(shade))
    parts.append(_sphere(lamp + (0, -0.27, 0), 0.06, 3))
    return _concat(parts)


def _chair(seat_foot: np.ndarray, facing: float) -> list[_Part]:
    """A chair standing at ``seat_foot``; ``facing`` is its rotation about y, radians."""
    rot = trimesh.transformations.rotation_matrix(facing, (0, 1, 0))[:3, :3]

    def at(local):
        return seat_foot + rot @ np.asarray(local, dtype=float)

    parts = [
        _box_at(at((0, 0.45, 0)), (0.45, 0.04, 0.45), facing),  # seat
        _box_at(at((0, 0.75, -0.21)), (0.45, 0.5, 0.03), facing),  # back rest
    ]
    for lx in (-0.19, 0.19):
        for lz in (-0.19, 0.19):
            foot = at((lx, 0.0, lz))
            parts.append(_cylinder(foot, foot + (0, 0.43, 0), 0.02, 16))
    return parts


def _shelf(rng: np.random.Generator, x_back: float, z0: float, z1: float) -> list[_Part]:
    """A bookshelf against the wall ``x = x_back`` spanning z0..z1, filled with books."""
    deep, tall = 0.35, 2.0
    x0 = x_back - deep
    parts = [
        _box((x0, 0.0, z0), (x_back, tall, z0 + 0.03)),
        _box((x0, 0.0, z1 - 0.03), (x_back, tall, z1)),
        _box((x_back - 0.02, 0.0, z0), (x_back, tall, z1)),
    ]
    for y in np.linspace(0.05, tall, 5):
        parts.append(_box((x0, y - 0.03, z0), (x_back, y, z1)))
    for y in np.linspace(0.05, tall, 5)[:-1]:
        z = z0 + 0.05
        while True:
            thick = rng.uniform(0.02, 0.06)
            if z + thick > z1 - 0.05:
                break
            tall_book = rng.uniform(0.2, 0.38)
            lean = rng.uniform(0.0, 0.03)
            parts.append(_box((x0 + 0.03 + lean, y, z), (x_back - 0.05, y + tall_book, z + thick)))
            z += thick + rng.uniform(0.0, 0.01)
    return parts


def _courtyard(rng: np.random.Generator) -> _Part:
    half_x, half_z, wall_height = 20.0, 15.0, 9.0
    inner_x, inner_z = 16.0, 11.0  # the colonnade line
    col_height, capital, arch_tube = 4.0, 0.4, 0.25
    parts = [
        _grid((-half_x, 0, -half_z), (0, 0, 2 * half_z), (2 * half_x, 0, 0), 2),  # ground
        _grid((-half_x, 0, -half_z), (2 * half_x, 0, 0), (0, wall_height, 0), 1),
        _grid((-half_x, 0, half_z), (0, wall_height, 0), (2 * half_x, 0, 0), 1),
        _grid((-half_x, 0, -half_z), (0, wall_height, 0), (0, 0, 2 * half_z), 1),
        _grid((half_x, 0, -half_z), (0, 0, 2 * half_z), (0, wall_height, 0), 1),
    ]
    # The arcade roof: a ring between the walls and the colonnade, facing down.
    roof_y = col_height + capital + 2.4
    parts.append(
        _grid(
            (-half_x, roof_y, -half_z),
            (2 * half_x, 0, 0),
            (0, 0, 2 * half_z),
            2,
            holes=[(half_x - inner_x, half_x + inner_x, half_z - inner_z, half_z + inner_z)],
        )
    )

    # Columns around the colonnade rectangle, corner columns shared.
    n_x = 2 * int(rng.integers(4, 6)) + 1
    n_z = 2 * int(rng.integers(3, 5)) + 1
    xs, zs = np.linspace(-inner_x, inner_x, n_x), np.linspace(-inner_z, inner_z, n_z)
    ring = np.concatenate(
        [
            np.stack([xs, np.full(n_x, -inner_z)], 1),
            np.stack([np.full(n_z - 1, inner_x), zs[1:]], 1),
            np.stack([xs[-2::-1], np.full(n_x - 1, inner_z)], 1),
            np.stack([np.full(n_z - 2, -inner_x), zs[-2:0:-1]], 1),
        ]
    )
    radius = 0.35
    for x, z in ring:
        base = np.array([x, 0.0, z])
        parts.append(_box(base + (-0.5, 0.0, -0.5), base + (0.5, 0.3, 0.5)))
        parts.append(_cylinder(base + (0, 0.3, 0), base + (0, col_height, 0), radius, 32))
        parts.append(_box(base + (-0.5, col_height, -0.5), base + (0.5, col_height + capital, 0.5)))
    springing = col_height + capital
    for a, b in zip(ring, np.roll(ring, -1, axis=0)):
        start, end = np.array([a[0], springing, a[1]]), np.array([b[0], springing, b[1]])
        parts.append(_arch(start, end, arch_tube))
    # Beams on the arches carrying the roof.
    beam = (springing + 2.0, roof_y)
    parts += [
        _box((-inner_x - 0.5, beam[0], -inner_z - 0.5), (inner_x + 0.5, beam[1], -inner_z + 0.5)),
        _box((-inner_x - 0.5, beam[0], inner_z - 0.5), (inner_x + 0.5, beam[1], inner_z + 0.5)),
        _box((-inner_x - 0.5, beam[0], -inner_z + 0.5), (-inner_x + 0.5, beam[1], inner_z - 0.5)),
        _box((inner_x - 0.5, beam[0], -inner_z + 0.5), (inner_x + 0.5, beam[1], inner_z - 0.5)),
    ]

    # Fountain: a basin, a stem and a few stacked bowls.
    basin = rng.uniform(2.2, 3.0)
    parts.append(_annulus(basin - 0.3, basin, 0.6, (0, 0.3, 0), 96))
    parts.append(_cylinder((0, 0, 0), (0, 0.35, 0), basin - 0.3, 96))
    parts.append(_cylinder((0, 0, 0), (0, 2.8, 0), 0.2, 32))
    for level in range(int(rng.integers(2, 4))):
        y, r = 1.2 + 0.7 * level, basin * (0.5 - 0.12 * level)
        parts.append(_annulus(r - 0.08, r, 0.25, (0, y, 0), 64))
        parts.append(_cylinder((0, y - 0.12, 0), (0, y - 0.04, 0), r - 0.08, 64))
    parts.append(_sphere((0, 3.0, 0), 0.3, 4))

    # Benches scattered in the open court, clear of the fountain and the camera.
    placed = 0
    while placed < 6:
        x, z = rng.uniform(-inner_x + 2, inner_x - 2), rng.uniform(-inner_z + 2, inner_z - 2)
        if np.hypot(x, z) < basin + 1.5 or np.hypot(x + 13.0, z - 8.5) < 3.0:
            continue
        angle = rng.uniform(0, np.pi)
        parts.append(_box_at(np.array([x, 0.45, z]), (1.8, 0.08, 0.5), angle))
        for end in (-0.75, 0.75):
            leg = np.array([x + end * np.cos(angle), 0.2, z - end * np.sin(angle)])
            parts.append(_box_at(leg, (0.08, 0.4, 0.45), angle))
        placed += 1
    return _concat(parts)


def _arch(a: np.ndarray, b: np.ndarray, tube: float, n_arc: int = 48, n_ring: int = 16) -> _Part:
    """A semicircular tube springing from ``a`` to ``b`` (same height), open ends."""
    along = b - a
    span = np.linalg.norm(along)
    e1 = along / span
    up = np.array([0.0, 1.0, 0.0])
    e3 = np.cross(e1, up)
    theta = np.linspace(np.pi, 0.0, n_arc + 1)[:, None, None]
    phi = np.linspace(0.0, 2 * np.pi, n_ring, endpoint=False)[None, :, None]
    radial = np.cos(theta) * e1 + np.sin(theta) * up
    vertices = (a + b) / 2 + (span / 2 + tube * np.cos(phi)) * radial + tube * np.sin(phi) * e3
    idx = np.arange((n_arc + 1) * n_ring).reshape(n_arc + 1, n_ring)
    p, q = idx[:-1], idx[1:]
    p1, q1 = np.roll(p, -1, axis=1), np.roll(q, -1, axis=1)
    faces = np.concatenate([np.stack([p, p1, q1], -1), np.stack([p, q1, q], -1)]).reshape(-1, 3)
    return vertices.reshape(-1, 3), faces


# ---------------------------------------------------------------------------
# Primitive helpers


def _grid(origin, u, v, per_metre: int, holes=()) -> _Part:
    """A planar grid of quads ``origin + s*u + t*v`` facing ``u x v``.

    ``holes`` are ``(s0, s1, t0, t1)`` rectangles in metres along ``u`` and
    ``v``; cells whose centre falls inside one are left out.
    """
    origin, u, v = (np.asarray(x, dtype=float) for x in (origin, u, v))
    len_u, len_v = np.linalg.norm(u), np.linalg.norm(v)
    nu, nv = max(1, round(len_u * per_metre)), max(1, round(len_v * per_metre))
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    vertices = origin + s[:, None, None] * u + t[None, :, None] * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    sc = (s[:-1] + s[1:])[:, None] / 2 * len_u
    tc = (t[:-1] + t[1:])[None, :] / 2 * len_v
    keep = np.ones((nu, nv), dtype=bool)
    for s0, s1, t0, t1 in holes:
        keep &= ~((sc > s0) & (sc < s1) & (tc > t0) & (tc < t1))
    faces = np.concatenate([np.stack([a, b, c], -1)[keep], np.stack([a, c, d], -1)[keep]])
    return vertices.reshape(-1, 3), faces


def _tm(mesh: trimesh.Trimesh) -> _Part:
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)


def _place(position) -> np.ndarray:
    """4 x 4 transform turning a z-up trimesh primitive y-up and moving it to ``position``."""
    z_to_y = trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0))
    return trimesh.transformations.translation_matrix(position) @ z_to_y


def _annulus(r_min: float, r_max: float, height: float, centre, sections: int) -> _Part:
    """A ring (tube of rectangular section) around the vertical axis through ``centre``."""
    ring = trimesh.creation.annulus(r_min, r_max, height, sections=sections, transform=_place(centre))
    return _tm(ring)


def _box(lo, hi) -> _Part:
    return _tm(trimesh.creation.box(bounds=np.array([lo, hi], dtype=float)))


def _box_at(centre, extents, angle: float) -> _Part:
    """A box of ``extents`` centred at ``centre``, rotated ``angle`` radians about y."""
    transform = trimesh.transformations.rotation_matrix(angle, (0, 1, 0))
    transform[:3, 3] = centre
    return _tm(trimesh.creation.box(extents=extents, transform=transform))


def _cylinder(p0, p1, radius: float, sections: int) -> _Part:
    segment = np.array([p0, p1], dtype=float)
    return _tm(trimesh.creation.cylinder(radius, sections=sections, segment=segment))


def _sphere(centre, radius: float, subdivisions: int) -> _Part:
    vertices, faces = _tm(trimesh.creation.icosphere(subdivisions, radius))
    return vertices + np.asarray(centre, dtype=float), faces


def _concat(parts: list[_Part]) -> _Part:
    """Join parts into one vertex/face array pair, dropping unused vertices."""
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    vertices = np.concatenate([v for v, _ in parts])
    faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets)])
    used, inverse = np.unique(faces, return_inverse=True)
    return vertices[used], inverse.reshape(faces.shape).astype(np.int64)


_SCENES = {
    "blob": lambda: _object_setup(_blob),
    "scan": lambda: _object_setup(_scan),
    "room": _room_setup,
    "courtyard": _courtyard_setup,
}
