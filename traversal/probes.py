"""Measured active masks: which in-kernel probe a device supports, and its histograms.

A probe build (``VX_PROBE_*``, see ``kernels/vx_common.h``) has the lowest
active lane of each warp count, at every instrumented block, how many lanes
are active — read from the hardware, never inferred.  NVIDIA devices are read
through inline PTX (``activemask``, ``%laneid``; PTX ISA 6.2 or newer), AMD
devices through ``__builtin_amdgcn_read_exec``, other devices through
``cl_khr_subgroup_ballot``.  A device with none of them (PoCL's CPU device,
which runs work-items in loops rather than in lock-step) has no probe: its
measured columns are reported as not available, with the reason.
"""

from dataclasses import dataclass

import numpy as np

STRIDE = 129
"""Histogram bins per block (``VX_PROBE_STRIDE``): 0..128 active lanes."""


@dataclass(frozen=True)
class ProbeSupport:
    """The probe a device supports: ``kind`` ("nv", "amd", "ballot") or None, its width, and why."""

    kind: str
    width: int
    reason: str


def probe_support(device):
    """How (and whether) ``device`` can report its active masks.

    Parameters
    ----------
    device : pyopencl.Device or an object with ``vendor``, ``name``,
        ``extensions`` and ``type`` attributes

    Returns
    -------
    ProbeSupport
    """
    import pyopencl as cl

    vendor = device.vendor.lower()
    gpu = bool(device.type & cl.device_type.GPU)
    if "nvidia" in vendor and gpu:
        return ProbeSupport("nv", 32, "NVIDIA: inline PTX activemask and %laneid")
    if ("advanced micro devices" in vendor or vendor.startswith("amd")) and gpu:
        width = int(getattr(device, "wavefront_width_amd", 64) or 64)
        return ProbeSupport("amd", width, "AMD: EXEC mask through __builtin_amdgcn_read_exec")
    if "cl_khr_subgroup_ballot" in device.extensions:
        return ProbeSupport("ballot", 0, "cl_khr_subgroup_ballot (width: the kernel's sub-group size)")
    return ProbeSupport(None, 0, f"{device.name.strip()} offers no NVIDIA PTX, AMD EXEC mask or "
                                 "cl_khr_subgroup_ballot; a CPU runtime such as PoCL runs work-items in loops, "
                                 "not in lock-step, so it has no active mask to read")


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
