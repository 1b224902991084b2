"""Study descriptions (TOML in ``experiments/studies/``), checked whole before anything runs.

Keys (all required but ``description``, ``device``, ``stack``, ``seed``,
``repeats``, ``step_datasets``, ``lane_maps``, ``sample``, ``sample_rays``, ``sample_design``,
``samples_per_pixel``, ``loops`` and ``kd_builder``): ``name``, ``scenes`` (scene specs, see
:func:`accel.scenes.description.load_scene`), ``resolutions``, ``structures``, ``rays``,
``samples`` (rays per pixel of soft shadows and AO), ``image`` ([width,
height]), ``simd`` (widths), ``hardware_width`` (the width of the coherency
table; one of ``simd``), ``presets`` (cache presets), ``device`` (OpenCL
device name; default PoCL's CPU), ``stack``, ``seed``, ``repeats``, ``step_datasets`` (true: also write
the per-step ``warp_steps`` dataset, which is as large as the simulation; default false), ``lane_maps``
(which pixels share a warp, :mod:`traversal.lane_maps`: an axis of the study, every job run with each;
default ``["morton8"]``, the first the one of the tables that do not compare lane maps), ``sample``
(the fraction in (0, 1] of each frame's rays that is traced and simulated, :mod:`simt.sampling`;
default 1, the whole frame), ``sample_rays`` (the ray types whose frames are sampled; default all:
frames of the others are simulated whole), ``sample_design`` (``work-groups``, the default, or ``windows``),
``samples_per_pixel`` (with ``work-groups``, the samples each drawn pixel of soft shadows and AO traces;
default: chosen with ``sample``), and ``loops``  (the kernels' loop variants,
:data:`traversal.cfg.LOOPS`: an axis like ``lane_maps``, every job run with each; default ``["if-if"]``,
the first the one of the tables that do not compare loops).  The single ``loop`` key of earlier studies
is refused with a line saying to write ``loops`` instead.  ``kd_builder`` names the KD builder
(:class:`accel.builders.trees.BuildOptions`; default ``sah``); ``light`` (``"scene"``, ``"eye"`` or a world
position ``[x, y, z]``) places the point light of the study's shadow rays and ``soft_light`` (``"area"`` or
``"hemisphere"``) says how its soft shadows sample the light (:class:`traversal.frame.FrameOptions`).
"""

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

from accel.util.errors import InputError, OptionError, with_context
from accel.scenes.description import load_scene
from accel.builders.trees import STRUCTURES, BuildOptions
from accel.voxels.voxelize import check_resolution
from simt.presets import PRESETS
from simt.options import SimulationOptions
from simt.sampling import Sampling
from traversal.cfg import DEFAULT_LOOP, LOOPS
from traversal.frame import FrameOptions, traces_to_point_light
from traversal.lane_maps import DEFAULT_LANE_MAP, LANE_MAPS
from traversal.ray_types import DEFAULT_SPP, RAY_TYPES, samples_for

STUDIES_DIR = Path(__file__).parent / "studies"

STUDY_KEYS = {"widths": "simd", "stack_size": "stack", "spp": "samples", "lane_map": "lane_maps", "loop": "loops",
              "sample": "sample", "seed": "seed", "image": "image", "preset": "presets",
              "step_datasets": "step_datasets", "sample_design": "sample_design",
              "samples_per_pixel": "samples_per_pixel", "light": "light", "soft_light": "soft_light"}
"""The study file's key of each field of the option objects (:class:`traversal.frame.FrameOptions`,
:class:`simt.options.SimulationOptions`) a study makes."""


@dataclass(frozen=True)
class Study:
    """A validated study."""

    name: str
    description: str
    scenes: tuple
    resolutions: tuple
    structures: tuple
    rays: tuple
    samples: int
    image: tuple
    simd: tuple
    hardware_width: int
    presets: tuple
    device: str
    stack: int
    seed: int
    repeats: int
    step_datasets: bool
    sample: float
    source: str
    text: str
    lane_maps: tuple = (DEFAULT_LANE_MAP,)
    loops: tuple = (DEFAULT_LOOP,)
    sample_design: str = "work-groups"
    samples_per_pixel: int = None
    sample_rays: tuple = RAY_TYPES
    build: BuildOptions = BuildOptions()
    light: object = "scene"
    soft_light: str = "area"

    def sampling(self, rays):
        """The :class:`simt.sampling.Sampling` of the study's frames of ray type ``rays``: ``samples_per_pixel``
        applies to those of several samples a pixel (soft shadows and AO) only."""
        return _sampling(self.sample, self.sample_design, self.samples_per_pixel, rays, self.sample_rays)

    def frame(self, job):
        """The :class:`traversal.frame.FrameOptions` of a job (:class:`experiments.cells.Job`)."""
        return FrameOptions(job.rays, samples_for(job.rays, self.samples), self.stack, job.loop, job.lane_map,
                            self.seed, self.image, *_lights(job.rays, self.light, self.soft_light))

    def simulation(self, job, preset):
        """The :class:`simt.options.SimulationOptions` of a job with one of the study's presets; the datasets are
        partitioned by the study's axes (:attr:`experiments.cells.Job.axes`)."""
        return SimulationOptions(self.simd, preset, self.sampling(job.rays), step_datasets=self.step_datasets,
                                 partition_by=job.axes)


_FIELDS = {
    "name": str, "description": str, "scenes": list, "resolutions": list, "structures": list, "rays": list,
    "samples": int, "image": list, "simd": list, "hardware_width": int, "presets": list, "device": str,
    "stack": int, "seed": int, "repeats": int, "step_datasets": bool, "lane_maps": list, "sample": (int, float),
    "loops": list, "sample_design": str, "samples_per_pixel": int, "sample_rays": list, "kd_builder": str,
    "light": (str, list), "soft_light": str,
}
_OPTIONAL = {"description": "", "device": "", "stack": 8, "seed": 0, "repeats": 3, "step_datasets": False,
             "lane_maps": [DEFAULT_LANE_MAP], "sample": 1.0, "loops": [DEFAULT_LOOP], "sample_design": "work-groups",
             "samples_per_pixel": None, "sample_rays": list(RAY_TYPES), "kd_builder": BuildOptions().kd,
             "light": "scene", "soft_light": "area"}


def _lights(rays, light, soft_light):
    """The study's point light and soft-shadow sampling as a frame of ray type ``rays`` takes them: the light
    for the rays traced to it (shadow rays, soft shadows in its hemisphere), the sampling for soft shadows."""
    soft = soft_light if rays == "soft" else "area"
    return (light if traces_to_point_light(rays, soft) else "scene"), soft


def _sampling(fraction, design, samples_per_pixel, rays, sample_rays):
    if rays not in sample_rays:
        return Sampling()
    return Sampling(fraction, design, samples_per_pixel if DEFAULT_SPP[rays] > 1 else None)


def _fail(path, field, message):
    raise InputError(f"{path}: {field}: {message}")


def _ints(path, field, values, low, high):
    if not values or not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        _fail(path, field, f"expected a non-empty list of integers, got {values!r}")
    bad = [v for v in values if not low <= v <= high]
    if bad:
        _fail(path, field, f"{bad[0]} is outside {low}..{high}")
    return tuple(values)


def _choices(path, field, values, valid):
    if not values or not all(isinstance(v, str) for v in values):
        _fail(path, field, f"expected a non-empty list of names, got {values!r}")
    bad = [v for v in values if v not in valid]
    if bad:
        _fail(path, field, f"unknown {bad[0]!r}; choose from {', '.join(valid)}")
    return _once(path, field, values)


def _once(path, field, values):
    """``values`` as a tuple, refused where an entry is repeated: a job would run twice, its rows be reported
    twice."""
    repeated = [v for i, v in enumerate(values) if v in values[:i]]
    if repeated:
        _fail(path, field, f"{list(values)} names {repeated[0]!r} more than once; name each entry once")
    return tuple(values)


def study_path(spec):
    """A shipped study by name (``quick``, ``paper``) or a TOML path."""
    shipped = STUDIES_DIR / f"{spec}.toml"
    if shipped.exists():
        return shipped
    path = Path(spec)
    if not path.exists():
        names = ", ".join(sorted(p.stem for p in STUDIES_DIR.glob("*.toml")))
        raise InputError(f"no study {spec!r}: give a shipped study ({names}) or a .toml file")
    return path


def _source(spec, path):
    """How to name the study in a report: a shipped study by its name, another as the user gave it.

    So a report says how to run it again without holding a path of the machine it was made on.
    """
    if path.resolve().parent == STUDIES_DIR.resolve():
        return path.stem
    return str(spec)


def load_study(spec, scenes=None):
    """Read and check a study; every scene is resolved (its mesh file found) here.

    Raises
    ------
    InputError
        Naming the file and the field: an unknown key, a wrong type, a value
        out of range, a scene that can not be found.
    """
    path = study_path(spec)
    try:
        text = path.read_text()
        data = tomllib.loads(text)
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: can not be read as a study file ({err})") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: not valid TOML ({err})") from None
    if "loop" in data:
        # The key of studies from before the loop axis: one variant per study.
        old = data["loop"] if isinstance(data["loop"], list) else [data["loop"]]
        _fail(path, "loop", f"a study's loop variants are a list now: write loops = {json.dumps(old)} instead")
    unknown = sorted(set(data) - set(_FIELDS))
    if unknown:
        _fail(path, unknown[0], f"unknown key; valid keys are {', '.join(_FIELDS)}")
    for key, kind in _FIELDS.items():
        if key not in data:
            if key in _OPTIONAL:
                data[key] = _OPTIONAL[key]
                continue
            _fail(path, key, "missing")
        if not isinstance(data[key], kind) or (kind is not bool and isinstance(data[key], bool)):
            expected = kind.__name__ if isinstance(kind, type) else "a number" if int in kind else (
                " or ".join(k.__name__ for k in kind))
            _fail(path, key, f"expected {expected}, got {type(data[key]).__name__} {data[key]!r}")
    # The study's name is its folder under reports/ (the default output): one path component there.
    if data["name"] in ("", ".", "..") or any(c in data["name"] for c in "/\\\0"):
        _fail(path, "name", f"{data['name']!r} names the study's folder, reports/NAME: give one name, without / "
                            "or \\, not . or ..")
    for field in ("scenes", "resolutions"):
        if not data[field]:
            _fail(path, field, "expected a non-empty list: a study of none has no cell to run")
    names = {}
    for spec_ in data["scenes"]:
        if not isinstance(spec_, str):
            _fail(path, "scenes", f"expected scene names, got {spec_!r}")
        # Cells and datasets are filed under this name.
        name = spec_.split(":", 1)[1] if spec_.startswith("builtin:") else Path(spec_).stem
        if name in names:
            _fail(path, "scenes", f"{spec_!r} and {names[name]!r} would share the name {name!r}")
        names[name] = spec_
        try:
            load_scene(spec_, scene_dir=scenes)
        except InputError as err:
            # The scene folder is the caller's option: its error keeps its fields, for the front end to name.
            raise with_context(err, f"{path}: scenes: ") from None
    for r in data["resolutions"]:
        if not isinstance(r, int) or isinstance(r, bool):
            _fail(path, "resolutions", f"expected integers, got {r!r}")
        try:
            check_resolution(r)
        except InputError as err:
            _fail(path, "resolutions", str(err))
    _once(path, "resolutions", data["resolutions"])
    simd = _once(path, "simd", _ints(path, "simd", data["simd"], 1, 1024))
    if data["hardware_width"] not in simd:
        _fail(path, "hardware_width", f"{data['hardware_width']} is not one of simd {list(simd)}")
    image = _ints(path, "image", data["image"], 1, 16384)
    if len(image) != 2:
        _fail(path, "image", f"expected [width, height], got {data['image']!r}")
    for key, low, high in (("samples", 1, 1024), ("stack", 1, 64), ("repeats", 1, 100), ("seed", 0, 2**32 - 1)):
        _ints(path, key, [data[key]], low, high)
    lane_maps = _choices(path, "lane_maps", data["lane_maps"], tuple(LANE_MAPS))
    loops = _choices(path, "loops", data["loops"], LOOPS)
    presets = _choices(path, "presets", data["presets"], tuple(PRESETS))
    try:
        build = BuildOptions(kd=data["kd_builder"])
    except InputError as err:
        _fail(path, "kd_builder", str(err))
    light = tuple(data["light"]) if isinstance(data["light"], list) else data["light"]
    try:
        # Checked whatever the ray types: a study's light is an error even where no frame traces to it.
        light = FrameOptions("shadow", light=light).light
        FrameOptions("soft", soft_light=data["soft_light"])
    except OptionError as err:
        _fail(path, err.fields[0], err.render({err.fields[0]: ""}).lstrip(": "))
    # What the frames and their simulations check, as the runner will make them.
    rays = _choices(path, "rays", data["rays"], RAY_TYPES)
    sample_rays = _choices(path, "sample_rays", data["sample_rays"], RAY_TYPES)
    for preset in presets:
        for loop in loops:
            for name, ray_type in ((m, r) for m in lane_maps for r in rays):
                try:
                    sampling = _sampling(data["sample"], data["sample_design"], data["samples_per_pixel"], ray_type,
                                         sample_rays)
                    options = SimulationOptions(simd, preset, sampling, step_datasets=data["step_datasets"])
                    options.check_frame(FrameOptions(ray_type, samples_for(ray_type, data["samples"]),
                                                     data["stack"], loop, name, data["seed"], image,
                                                     *_lights(ray_type, light, data["soft_light"])))
                except OptionError as err:
                    field = err.fields[0] if err.fields else None
                    _fail(path, STUDY_KEYS.get(field, field),
                          err.render({**STUDY_KEYS, field: ""}).lstrip(": "))
    return Study(
        name=data["name"], description=data["description"], scenes=tuple(data["scenes"]),
        resolutions=tuple(sorted(data["resolutions"])), structures=_choices(path, "structures", data["structures"],
                                                                             STRUCTURES),
        rays=rays, samples=data["samples"], image=image,
        simd=tuple(sorted(simd)), hardware_width=data["hardware_width"],
        presets=presets, device=data["device"], stack=data["stack"], seed=data["seed"], repeats=data["repeats"],
        step_datasets=data["step_datasets"], sample=float(data["sample"]),
        source=_source(spec, path), text=text, lane_maps=lane_maps, loops=loops,
        sample_design=data["sample_design"], samples_per_pixel=data["samples_per_pixel"], sample_rays=sample_rays,
        build=build, light=light, soft_light=data["soft_light"],
    )
