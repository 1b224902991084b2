"""A probe checked on a kernel of known divergence: its histogram must be exactly the expected one.

``kernels/probe_check.cl`` counts active lanes at five points whose lanes
are fixed by the global id (see that file), so :func:`expected_histogram`
knows, for any native width, how many warp executions each point has with
each number of active lanes.  On a GPU the probe build of that kernel
(``VX_PROBE_NV`` through the CUDA driver, from PTX made here by clang) must
give that histogram bin for bin; anything else means the probe, or the
hardware's reconvergence at these simplest branches, is not what
:mod:`traversal.probes` assumes, and no measured efficiency can be trusted.

On a CPU, ``VX_PROBE_EMU`` builds the kernel to count the lanes each
lock-step warp of a chosen width would run (:func:`emulated_histogram`),
which tests the expectation against the kernel's own branches.

This module imports only NumPy at load time (the GPU machine may have
nothing else): ``python -m traversal.probe_check ptx FILE`` writes the PTX
here (clang-19 and libclc), ``python -m traversal.probe_check run FILE``
runs it there (``cuda-bindings``) and exits 1 unless the histogram is exact.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

KERNEL = "vx_probe_check"
BLOCKS = ("entry", "even", "prefix", "odd", "loop")
GROUP = 64
"""Work-group size (the tracer's)."""
GROUPS = 130
"""Work-groups: the prefix point then has every active count 0..64 twice."""
VISITS = 8
"""Most visits of one point by one work-item (the loop's 0..7 iterations)."""
STRIDE = 129
"""Histogram bins per point (``VX_PROBE_STRIDE``)."""

_KERNELS = Path(__file__).with_name("kernels")


def source():
    """The OpenCL C of the check: ``vx_common.h`` (the probes) and ``probe_check.cl``."""
    return "\n".join((_KERNELS / name).read_text() for name in ("vx_common.h", "probe_check.cl"))


def flags(probe=None, emu_width=None):
    """Build options: a probe define (``nv``, ``amd``, ``ballot``), or the lock-step emulation at ``emu_width``."""
    if (probe is None) == (emu_width is None):
        raise ValueError("give a probe or an emulated width, not both or neither")
    if emu_width is not None:
        return ["-cl-std=CL1.2", "-DVX_PROBE_EMU", f"-DVX_EMU_WIDTH={int(emu_width)}u"]
    std = "-cl-std=CL3.0" if probe == "ballot" else "-cl-std=CL1.2"
    return [std, f"-DVX_PROBE_{probe.upper()}"]


def active_lanes(n=GROUP * GROUPS):
    """Which lanes run each point at each visit.

    Returns
    -------
    (len(BLOCKS), VISITS, n) bool
        ``[block, visit, g]``: work-item ``g`` runs point ``block`` for the ``visit``-th time.
    """
    g = np.arange(n, dtype=np.int64)
    out = np.zeros((len(BLOCKS), VISITS, n), dtype=bool)
    out[0, 0] = True
    out[1, 0] = g % 2 == 0
    out[2, 0] = g % 64 < (g // 64) % 65
    out[3, 0] = out[2, 0] & (g % 2 == 1)
    for i in range(VISITS):
        out[4, i] = g % 8 > i
    return out


def histogram_of_counts(counts):
    """Probe histogram from lanes per (point, visit, warp): one warp execution per non-zero count.

    Parameters
    ----------
    counts : (len(BLOCKS), VISITS, warps) int

    Returns
    -------
    (len(BLOCKS), STRIDE) int64
    """
    counts = np.asarray(counts, dtype=np.int64)
    hist = np.zeros((counts.shape[0], STRIDE), dtype=np.int64)
    for b in range(counts.shape[0]):
        c = counts[b].ravel()
        np.add.at(hist[b], c[c > 0], 1)
    return hist


def expected_histogram(width, n=GROUP * GROUPS):
    """The histogram a correct probe gives at native width ``width`` (warps of consecutive global ids)."""
    if width < 1 or GROUP % width or n % GROUP:
        raise ValueError(f"width {width} must divide the work-group ({GROUP}), and n ({n}) be whole groups")
    lanes = active_lanes(n)
    return histogram_of_counts(lanes.reshape(len(BLOCKS), VISITS, n // width, width).sum(axis=3))


def emulated_histogram(context, queue, width, n=GROUP * GROUPS):
    """Run the ``VX_PROBE_EMU`` build on an OpenCL device and form its histogram at ``width``.

    Parameters
    ----------
    context, queue : pyopencl.Context, pyopencl.CommandQueue
    width : int
        Lanes of the emulated lock-step warp.

    Returns
    -------
    (len(BLOCKS), STRIDE) int64
    """
    import pyopencl as cl

    warps = n // width
    program = cl.Program(context, source()).build(options=flags(emu_width=width))
    counts = np.zeros(len(BLOCKS) * VISITS * warps, dtype=np.uint32)
    buf = cl.Buffer(context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=counts)
    getattr(program, KERNEL)(queue, (n,), (GROUP,), buf, np.uint32(warps))
    cl.enqueue_copy(queue, counts, buf)
    queue.finish()
    return histogram_of_counts(counts.reshape(len(BLOCKS), VISITS, warps))


def compare(hist, width):
    """Lines describing ``hist`` against :func:`expected_histogram` at ``width``, and whether it is exact.

    Returns
    -------
    lines : list of str
    exact : bool
    """
    want = expected_histogram(width)
    hist = np.asarray(hist, dtype=np.int64)[:len(BLOCKS)]
    lines = [f"probe check: {KERNEL}, {GROUPS} work-groups of {GROUP}, native width {width}",
             "point | warp executions (measured / expected) | bins that differ (lanes: measured/expected)"]
    exact = True
    for b, name in enumerate(BLOCKS):
        diff = np.flatnonzero(hist[b] != want[b])
        exact &= not len(diff)
        shown = ", ".join(f"{k}: {hist[b, k]}/{want[b, k]}" for k in diff[:8]) + (" ..." if len(diff) > 8 else "")
        lines.append(f"{name} | {hist[b].sum()} / {want[b].sum()} | {shown or 'none'}")
    lines.append("EXACT: the histogram is the expected one" if exact else "MISMATCH: the probe does not count right")
    return lines, bool(exact)


def run_cuda(ptx, device=0, driver=None):
    """Run the ``VX_PROBE_NV`` PTX of the check through the CUDA driver; its histogram.

    Parameters
    ----------
    ptx : str
        The output of :func:`compile_ptx`.
    device : int
        CUDA device ordinal.
    driver : module, optional
        ``cuda.bindings.driver`` (default), or a stand-in with the same functions.

    Returns
    -------
    (len(BLOCKS), STRIDE) uint32
    """
    if driver is None:
        from cuda.bindings import driver

    def call(name, *args):
        out = getattr(driver, name)(*args)
        err, rest = (out[0], out[1:]) if isinstance(out, tuple) else (out, ())
        if err != driver.CUresult.CUDA_SUCCESS:
            raise RuntimeError(f"{name} failed: {getattr(err, 'name', err)}")
        return rest[0] if len(rest) == 1 else (rest or None)

    call("cuInit", 0)
    dev = call("cuDeviceGet", int(device))
    ctx = call("cuDevicePrimaryCtxRetain", dev)
    call("cuCtxSetCurrent", ctx)
    function = call("cuModuleGetFunction", call("cuModuleLoadData", ptx.encode() + b"\0"), KERNEL.encode())
    hist = np.zeros(len(BLOCKS) * STRIDE, dtype=np.uint32)
    ptr = call("cuMemAlloc", hist.nbytes)
    call("cuMemsetD8", ptr, 0, hist.nbytes)
    arg = np.array([int(ptr)], dtype=np.uint64)
    params = np.array([arg.ctypes.data], dtype=np.uint64)
    call("cuLaunchKernel", function, GROUPS, 1, 1, GROUP, 1, 1, 0, 0, int(params.ctypes.data), 0)
    call("cuCtxSynchronize")
    call("cuMemcpyDtoH", hist.ctypes.data, ptr, hist.nbytes)
    return hist.reshape(len(BLOCKS), STRIDE)


def compile_ptx(arch="sm_90"):
    """The ``VX_PROBE_NV`` build of the check as PTX, by clang and libclc (:func:`traversal.compiled.compile_source`)."""
    from .compiled import compile_source

    return compile_source(source(), arch, flags("nv"), what=KERNEL)


def main(argv=None):
    """``ptx FILE``: write the PTX (here, with clang); ``run FILE``: run it, print the comparison, exit 1 unless exact."""
    p = argparse.ArgumentParser(prog="python -m traversal.probe_check", description=main.__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("ptx").add_argument("file")
    r = sub.add_parser("run")
    r.add_argument("file")
    r.add_argument("--device", type=int, default=0)
    args = p.parse_args(argv)
    if args.cmd == "ptx":
        Path(args.file).write_text(compile_ptx())
        return 0
    lines, exact = compare(run_cuda(Path(args.file).read_text(), args.device), 32)
    print("\n".join(lines))
    return 0 if exact else 1


if __name__ == "__main__":
    sys.exit(main())
