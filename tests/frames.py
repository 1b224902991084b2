"""The tests' shorthand for one simulated frame: keyword arguments split into the two option objects.

``simulate(src, structure, rays, widths, spp=2, image=(24, 16), ...)`` is
:func:`simt.run.simulate_frame` with a :class:`traversal.frame.FrameOptions`
of the frame's keywords and a :class:`simt.options.SimulationOptions` of the
rest (``sample``, ``sample_design``, ``samples_per_pixel`` and ``sample_seed`` make its
:class:`simt.sampling.Sampling`); a ``lane_map`` or ``loop`` that is named
partitions the datasets, as on the command line.
"""

from simt.options import Repacking, SimulationOptions
from simt.sampling import Sampling
from simt.run import simulate_frame
from traversal.frame import FrameOptions
from traversal.ray_types import samples_for

FRAME_FIELDS = ("spp", "stack_size", "loop", "lane_map", "seed", "image")
RUN_FIELDS = ("out", "tracer", "device", "progress")


def frame_and_options(rays, widths, repack=None, repack_policy="dwf", **kw):
    """The (FrameOptions, SimulationOptions) of a :func:`simulate` call's keywords."""
    named = tuple(k for k in ("lane_map", "loop") if kw.get(k) is not None)
    if "spp" in kw:
        # As a study gives its samples to every ray type: primary and shadow rays take one.
        kw["spp"] = samples_for(rays, kw["spp"])
    frame = FrameOptions(rays, **{k: kw.pop(k) for k in FRAME_FIELDS if k in kw})
    sampling = Sampling(kw.pop("sample", 1.0), kw.pop("sample_design", "work-groups"),
                        kw.pop("samples_per_pixel", None), kw.pop("sample_seed", None))
    options = SimulationOptions(widths, sampling=sampling,
                                repack=None if repack is None else Repacking(repack, repack_policy),
                                partition_by=named, **kw)
    return frame, options


def simulate(src, structure, rays, widths, **kw):
    """:func:`simt.run.simulate_frame` of ``src`` with the options of keywords ``kw``."""
    run = {k: kw.pop(k) for k in RUN_FIELDS if k in kw}
    frame, options = frame_and_options(rays, widths, **kw)
    return simulate_frame(src, structure, frame, options, **run)
