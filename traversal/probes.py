"""Measured active masks: which in-kernel probe a device supports, and its histograms.

A probe build (``VX_PROBE_*``, see ``kernels/vx_common.h``) has the lowest
active lane of each warp count, at every instrumented block, how many lanes
are active — read from the hardware, never inferred.

Which probe a device gets is decided by the OpenCL *platform* (the runtime
that compiles the kernel), not the device's vendor string: inline PTX only
reaches ptxas through NVIDIA's own runtime, and ``__builtin_amdgcn_read_exec``
is a built-in of AMD's compiler only.  A runtime such as PoCL (CUDA or ROCm
back-end) or Mesa's rusticl reports the GPU's vendor too, but compiles
through its own pipeline.

* platform ``NVIDIA CUDA``, a GPU device: ``nv`` (``activemask``,
  ``%laneid``; PTX ISA 6.2 or newer), 32 lanes;
* platform ``AMD Accelerated Parallel Processing`` (AMD APP SDK and ROCm),
  a GPU device: ``amd`` (EXEC mask), ``CL_DEVICE_WAVEFRONT_WIDTH_AMD``
  lanes (64 where the query is missing);
* any other GPU device with ``cl_khr_subgroup_ballot``: ``ballot``, its
  width the sub-group size the runtime gives the probe kernel at the
  tracer's work-group size (``CL_KERNEL_MAX_SUB_GROUP_SIZE_FOR_NDRANGE``).
  A runtime that can not answer that query (``CL_INVALID_OPERATION``, a
  :class:`pyopencl.LogicError`) gets no probe, with the reason;
* anything else, CPU devices above all, has no probe: PoCL's CPU device runs
  the work-items of a sub-group in loops, not in lock-step, so even its
  ballot has no hardware mask behind it.  Its measured columns are reported
  as not available, with the reason.
"""

from dataclasses import dataclass

import numpy as np

STRIDE = 129
"""Histogram bins per block (``VX_PROBE_STRIDE``): 0..128 active lanes."""

NVIDIA_PLATFORM = "nvidia cuda"
"""NVIDIA's OpenCL platform name (lower case)."""
AMD_PLATFORM = "amd accelerated parallel processing"
"""AMD's OpenCL platform name (lower case), the APP SDK's and ROCm's alike."""


@dataclass(frozen=True)
class ProbeSupport:
    """The probe a device supports: ``kind`` ("nv", "amd", "ballot") or None, its width, and why."""

    kind: str
    width: int
    reason: str


def _platform_name(device):
    platform = getattr(device, "platform", None)
    return (getattr(platform, "name", "") or "").strip()


def probe_support(device, ballot_kernel=None, local_size=64):
    """How (and whether) ``device`` can report its active masks.

    Parameters
    ----------
    device : pyopencl.Device or an object with ``platform.name``, ``name``,
        ``type``, ``extensions`` (and, for AMD, ``wavefront_width_amd``)
    ballot_kernel : callable, optional
        Returns the ``VX_PROBE_BALLOT`` build of the kernel (a
        :class:`pyopencl.Kernel`, or anything with ``get_sub_group_info``)
        whose sub-group size is the ballot probe's width; only called for a
        GPU with ``cl_khr_subgroup_ballot`` on neither vendor's platform.
        Without it such a device gets no probe.
    local_size : int
        Work-group size the kernels are launched with.

    Returns
    -------
    ProbeSupport
    """
    import pyopencl as cl

    platform = _platform_name(device)
    name = device.name.strip()
    where = f"{name} on {platform or 'an unnamed platform'}"
    if not device.type & cl.device_type.GPU:
        return ProbeSupport(None, 0, f"{where} is not a GPU: a CPU runtime such as PoCL runs work-items in "
                                     "loops, not in lock-step, so it has no active mask to read")
    p = platform.lower()
    if p.startswith(NVIDIA_PLATFORM):
        return ProbeSupport("nv", 32, f"{where}: inline PTX activemask and %laneid")
    if p.startswith(AMD_PLATFORM):
        try:
            width = int(getattr(device, "wavefront_width_amd", 0) or 0)
        except cl.Error:
            width = 0
        note = "" if width else " (CL_DEVICE_WAVEFRONT_WIDTH_AMD not answered: 64 assumed)"
        return ProbeSupport("amd", width or 64, f"{where}: EXEC mask through __builtin_amdgcn_read_exec{note}")
    if "cl_khr_subgroup_ballot" not in device.extensions:
        return ProbeSupport(None, 0, f"{where} is on neither NVIDIA's CUDA platform (inline PTX) nor AMD's "
                                     "(EXEC mask) and offers no cl_khr_subgroup_ballot")
    if ballot_kernel is None:
        return ProbeSupport(None, 0, f"{where}: cl_khr_subgroup_ballot, but no probe kernel was given to ask "
                                     "its sub-group size")
    try:
        kernel = ballot_kernel()
        width = int(kernel.get_sub_group_info(device, cl.kernel_sub_group_info.MAX_SUB_GROUP_SIZE_FOR_NDRANGE,
                                              (int(local_size),)))
    except (cl.Error, RuntimeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return ProbeSupport(None, 0, f"{where}: cl_khr_subgroup_ballot, but the probe kernel's sub-group size "
                                     f"could not be read ({first})")
    if not 1 <= width <= STRIDE - 1:
        return ProbeSupport(None, 0, f"{where}: cl_khr_subgroup_ballot, but a sub-group size of {width} "
                                     f"is outside 1..{STRIDE - 1}")
    return ProbeSupport("ballot", width, f"{where}: cl_khr_subgroup_ballot, sub-groups of {width} "
                                         f"(CL_KERNEL_MAX_SUB_GROUP_SIZE_FOR_NDRANGE at {local_size})")


def measured_efficiency(hist, width, weights=None):
    """Per-block and overall efficiency of probe histograms.

    Parameters
    ----------
    hist : (B, STRIDE) int
        Warp executions of each block with k active lanes.
    width : int
        The device's native SIMD width.
    weights : (B,) array, optional
        Instruction weights; the overall figure is weighted by them when given.

    Returns
    -------
    per_block : (B,) float64 (nan where a block never ran)
    overall : float
    """
    hist = np.asarray(hist, dtype=np.float64)
    k = np.arange(hist.shape[1])
    runs = hist.sum(axis=1)
    lanes = hist @ k
    with np.errstate(invalid="ignore", divide="ignore"):
        per_block = lanes / (runs * width)
    w = np.ones(len(runs)) if weights is None else np.asarray(weights, dtype=np.float64)
    overall = float((w * lanes).sum() / ((w * runs).sum() * width)) if runs.any() else float("nan")
    return per_block, overall


def histogram_width(hist, block):
    """The most lanes ever active at once in ``block``: the native width, read from the entry block.

    Every lane of a full warp or wavefront runs the kernel's entry block, so
    with work-groups a multiple of the width its largest count is the width
    the hardware ran at.  0 where the block never ran.
    """
    row = np.asarray(hist)[block]
    nonzero = np.flatnonzero(row)
    return int(nonzero[-1]) if len(nonzero) else 0
