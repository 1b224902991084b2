"""What one traced frame is: its ray type and the kernel's settings, checked once when made.

A :class:`FrameOptions` crosses from every front end (the command line, a
study, ``validate``, ``beyond``) into :class:`traversal.tracer.Tracer` and
:func:`simt.run.simulate_frame`.  Its errors are
:class:`accel.util.errors.OptionError` naming its fields; the front end says
them in its own words.
"""

import math
from dataclasses import dataclass

from accel.util.errors import OptionError

from .cfg import DEFAULT_LOOP
from .lane_maps import DEFAULT_LANE_MAP, get_lane_map
from .program import SOFT_LIGHTS, KernelOptions, check_kernel_settings
from .ray_types import DEFAULT_SPP, samples_for

MAX_SEED = 2**32 - 1
MAX_PIXELS = 16384

RESULT_BYTES = 20
"""Bytes a traced slot (a pixel of pass 1, a sample of pass 2) holds on the host and the device: voxel and face
(``int4``) and distance (``float``)."""


@dataclass(frozen=True)
class FrameWork:
    """What a frame costs before it is traced (:func:`frame_work`).

    Attributes
    ----------
    rays : int
        Rays traced: a ray a pixel in pass 1 and, for secondary rays, a ray a pixel and sample in pass 2.
    measured_rays : int
        Rays of the measured pass (pass 2 of secondary rays): those ``render`` writes.
    memory : int
        Bytes of the result buffers on the host and the device (:data:`RESULT_BYTES` a slot).  A floor: the
        optional ray, counter and trace buffers come on top.
    """

    rays: int
    measured_rays: int
    memory: int


def frame_work(width, height, spp, rays):
    """The :class:`FrameWork` of a ``width`` x ``height`` frame of ``rays`` at ``spp`` samples a pixel."""
    pixels = width * height
    measured = pixels * (spp if rays != "primary" else 1)
    slots = pixels + (measured if rays != "primary" else 0)
    return FrameWork(rays=slots, measured_rays=measured, memory=2 * RESULT_BYTES * slots)


def frame_label(width, height, spp):
    """A frame's size as the user named it: ``16384 x 16384 at 1024 samples a pixel``."""
    return f"{width} x {height}" + (f" at {spp} samples a pixel" if spp > 1 else "")


def traces_to_point_light(rays, soft_light):
    """Whether rays of type ``rays`` (soft shadows sampled as ``soft_light``) are traced toward the point light:
    shadow rays, and soft shadows in its hemisphere."""
    return rays == "shadow" or rays == "soft" and soft_light == "hemisphere"


def light_label(light):
    """A point light as reports and summary rows name it: its place, or its position ``x,y,z``."""
    return light if isinstance(light, str) else ",".join(f"{v:g}" for v in light)


LIGHT_PLACES = ("scene", "eye")
"""Named places of the point light (:attr:`FrameOptions.light`); the first is the default."""


@dataclass(frozen=True)
class FrameOptions:
    """One frame's settings.

    Attributes
    ----------
    rays : {"primary", "shadow", "soft", "ao"}
    spp : int
        Rays per pixel of the secondary pass, 1..1024: 1 for primary and
        shadow rays (the only value they take); given None, the ray type's
        default (:data:`traversal.ray_types.DEFAULT_SPP`).
    stack_size : int
        Short-stack entries, 1..64.
    loop : str
        Loop variant (:data:`traversal.cfg.LOOPS`); given None, the default.
    lane_map : str
        Which pixel each work-item traces (:data:`traversal.lane_maps.LANE_MAPS`);
        given None, the default.
    seed : int
        Seed of the random rays of soft shadows and AO, 0..2**32-1.
    image : (int or None, int or None) or None
        Width and height in pixels, 1..16384 each; None (either or both): the
        scene camera's.
    light : str or (float, float, float)
        Where the point light of shadow rays (and of soft shadows sampled in
        its hemisphere) is: ``"scene"`` (default: the scene's point light),
        ``"eye"`` (at the camera, so every pixel's hit is lit), or a position
        in world coordinates.  The reference study gives none.
    soft_light : {"area", "hemisphere"}
        How soft shadows sample the light: ``"area"`` (default), random points
        of the scene's area light; ``"hemisphere"``, the study's words: a
        cosine-weighted hemisphere about the direction to the point light,
        each ray as long as the way to it.
    """

    rays: str
    spp: int = None
    stack_size: int = 8
    loop: str = DEFAULT_LOOP
    lane_map: str = DEFAULT_LANE_MAP
    seed: int = 0
    image: tuple = None
    light: object = LIGHT_PLACES[0]
    soft_light: str = SOFT_LIGHTS[0]

    def __post_init__(self):
        object.__setattr__(self, "loop", self.loop or DEFAULT_LOOP)
        object.__setattr__(self, "lane_map", self.lane_map or DEFAULT_LANE_MAP)
        # An unknown ray type has no default samples: the check names it.
        spp = samples_for(self.rays, self.spp) if self.rays in DEFAULT_SPP else 1
        check_kernel_settings(self.rays, self.stack_size, spp, self.loop, self.lane_map)
        if self.spp is not None and DEFAULT_SPP[self.rays] == 1 and self.spp != 1:
            raise OptionError("{spp} {value}: {kind} rays trace one ray per pixel; {spp} applies to soft and ao",
                              value=self.spp, kind=self.rays)
        object.__setattr__(self, "spp", spp)
        if not 0 <= self.seed <= MAX_SEED:
            raise OptionError("{seed} {value} is outside 0..{top}", value=self.seed, top=MAX_SEED)
        if self.image is not None:
            image = tuple(None if v is None else int(v) for v in self.image)
            if len(image) != 2 or not all(v is None or 1 <= v <= MAX_PIXELS for v in image):
                raise OptionError("{image} {value}: expected a width and a height, each in 1..{top}",
                                  value=list(self.image), top=MAX_PIXELS)
            object.__setattr__(self, "image", image)
        self._check_lights()

    def _check_lights(self):
        light = self.light
        if not isinstance(light, str):
            try:
                light = tuple(float(v) for v in light)
            except (TypeError, ValueError):
                light = ()
            if len(light) != 3 or not all(math.isfinite(v) for v in light):
                raise OptionError("{light} {value!r}: expected scene, eye or a world position x, y, z",
                                  value=self.light)
            object.__setattr__(self, "light", light)
        elif light not in LIGHT_PLACES:
            raise OptionError("{light} {value!r}: expected scene, eye or a world position x, y, z", value=light)
        if self.soft_light not in SOFT_LIGHTS:
            raise OptionError("{soft_light} {value!r}: use {valid}", value=self.soft_light,
                              valid=", ".join(SOFT_LIGHTS))
        if self.soft_light != SOFT_LIGHTS[0] and self.rays != "soft":
            raise OptionError("{soft_light} applies to soft rays, not {kind}", kind=self.rays)
        if light != LIGHT_PLACES[0] and not traces_to_point_light(self.rays, self.soft_light):
            raise OptionError("{light} places the point light, which only shadow rays and soft shadows of "
                              "{soft_light} hemisphere trace to, not {kind} rays", kind=self.rays)

    @property
    def lanes(self):
        """The :class:`traversal.lane_maps.LaneMap` of the frame."""
        return get_lane_map(self.lane_map)

    def kernel(self, structure, **build):
        """The :class:`traversal.program.KernelOptions` of this frame's measured pass over ``structure``;
        ``build`` adds the build-only switches (``trace``, ``counters``, ``store_rays``, ``probe``)."""
        return KernelOptions(structure, self.rays, self.stack_size, self.spp, loop=self.loop,
                             lane_map=self.lane_map, soft_light=self.soft_light, **build)

