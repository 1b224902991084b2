"""The same kernels through CUDA: clang and libclc compile the OpenCL C to PTX, the CUDA driver runs it.

NVIDIA's OpenCL runtime is one way onto an NVIDIA GPU; this is the other,
for machines whose driver has no OpenCL ICD registered, and for comparing
the two.  The source text and build options are those of the OpenCL build
(:func:`~traversal.program.kernel_source`, :meth:`KernelOptions.flags`),
compiled for ``sm_90`` by :func:`traversal.compiled.compile_kernel` (clang's
NVPTX back-end, libclc's ``nvptx64--nvidiacl`` built-ins: ``get_global_id``
is ``%ctaid.x * %ntid.x + %tid.x``, no global offset).  The driver
(``cuda-bindings``: ``cuda.bindings.driver``) loads the PTX
(``cuModuleLoadData``, which JIT-compiles it for the GPU at hand) and
launches it with ``cuLaunchKernel``; :class:`CudaTracer` is a
:class:`~traversal.tracer.Tracer` on that path, with the same buffers, the
same passes and the same outputs, so :meth:`~Tracer.trace` and
:meth:`~Tracer.probe` (the NVIDIA probe, ``VX_PROBE_NV``) work unchanged.
Traced passes (``VX_TRACE``) stay on OpenCL: their pass 1 launches over
work-item ranges with a global offset, which the PTX has no notion of (PoCL
on the CPU gives the same events, the kernel being deterministic).

Kernel arguments are packed for the driver from the kernel's own PTX
``.param`` list (:func:`entry_params`, :func:`pack_args`): a pointer
parameter (``.u64``) takes a device buffer, a scalar one a NumPy scalar of
the same size and kind, a ``.b8`` array (a ``float4`` passed by value) a
16-byte ``cl_float4``; anything else is refused before the driver is called.

Without a GPU the launch path runs up to the driver: tests hand
:class:`CudaTracer` a stand-in for the driver module that records the calls,
and :func:`assemble` runs ptxas (the ``nvidia-cuda-nvcc`` wheel, or a CUDA
toolkit) on the PTX to check it assembles for sm_90.
"""

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .compiled import compile_kernel
from .probes import ProbeSupport
from .program import kernel_source
from .tracer import Tracer


class PtxasMissing(RuntimeError):
    """No ptxas: neither on PATH, nor in the nvidia-cuda-nvcc wheel, nor in /usr/local/cuda."""


class CudaError(RuntimeError):
    """A CUDA driver call failed (or cuda-bindings is not installed)."""


def ptxas():
    """Path of ptxas: ``$PATH``, the ``nvidia-cuda-nvcc`` wheel's ``nvidia/*/bin``, ``/usr/local/cuda/bin``."""
    found = shutil.which("ptxas")
    if found:
        return found
    candidates = []
    try:
        import nvidia

        for root in nvidia.__path__:
            candidates += sorted(Path(root).glob("*/bin/ptxas"))
    except ImportError:
        pass
    candidates.append(Path("/usr/local/cuda/bin/ptxas"))
    for c in candidates:
        if c.is_file():
            return str(c)
    raise PtxasMissing("ptxas not found (pip install nvidia-cuda-nvcc, or a CUDA toolkit on PATH)")


def assemble(ptx, arch="sm_90"):
    """Assemble PTX to a cubin with ptxas for ``arch``; the cubin's bytes."""
    with tempfile.TemporaryDirectory(prefix="vx-ptxas-") as tmp:
        src, out = Path(tmp, "kernel.ptx"), Path(tmp, "kernel.cubin")
        src.write_text(ptx)
        run = subprocess.run([ptxas(), f"-arch={arch}", str(src), "-o", str(out)], capture_output=True, text=True)
        if run.returncode:
            raise RuntimeError(f"ptxas failed for {arch}:\n{run.stderr}")
        return out.read_bytes()


@dataclass(frozen=True)
class PtxParam:
    """One ``.param`` of a PTX ``.entry``: its name, type (``u64``, ``u32``, ``f32``, ``b8`` ...), bytes, alignment."""

    name: str
    type: str
    size: int
    align: int

    @property
    def pointer(self):
        # clang's NVPTX back-end gives every __global pointer a .u64 parameter
        # (with ".ptr .global .align N" in some versions); OpenCL C has no 64-bit
        # scalar argument in these kernels.
        return self.type in ("u64", "b64", "s64")


_ENTRY = re.compile(r"\.entry\s+(\w+)\s*\((.*?)\)", re.S)
_PARAM = re.compile(r"\.param\s+(?:\.align\s+(\d+)\s+)?\.([usbf])(\d+)\s+(?:\.ptr\s+(?:\.\w+\s+)*)?(\w+)(?:\[(\d+)\])?")


def entry_params(ptx, kernel):
    """The ``.param`` list of the ``.entry`` named ``kernel`` in PTX text, as :class:`PtxParam`."""
    for m in _ENTRY.finditer(ptx):
        if m.group(1) != kernel:
            continue
        out = []
        for p in _PARAM.finditer(m.group(2)):
            align, kind, bits, name, count = p.groups()
            size = int(bits) // 8 * (int(count) if count else 1)
            out.append(PtxParam(name, f"{kind}{bits}", size, int(align) if align else int(bits) // 8))
        return out
    raise ValueError(f"no .entry {kernel} in the PTX")


PTX_DIR = "VOXTRACE_PTX_DIR"
"""Environment variable naming a folder of PTX made ahead (a GPU machine may have no clang)."""


def kernel_ptx(options, arch="sm_90", folder=None):
    """The PTX of ``options`` for ``arch``: read from ``folder`` where made ahead, else compiled by clang.

    Parameters
    ----------
    options : traversal.program.KernelOptions
    arch : str
    folder : str or Path, optional
        Default ``$VOXTRACE_PTX_DIR``.  Files are named by a hash of the
        source, the build options and ``arch``, so a stale file is never
        found; a PTX compiled here is written there for the next machine.

    Returns
    -------
    str
    """
    folder = folder or os.environ.get(PTX_DIR)
    key = hashlib.sha256("\0".join([kernel_source(options.structure, options.loop), *options.flags(), arch]).encode())
    path = Path(folder, f"{options.structure}-{key.hexdigest()[:20]}.ptx") if folder else None
    if path is not None and path.is_file():
        return path.read_text()
    ptx = compile_kernel(options, arch)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(ptx)
    return ptx


class DeviceBuffer:
    """Device memory of the CUDA path: its address, bytes, and the driver that owns it."""

    def __init__(self, ptr, nbytes):
        self.ptr = int(ptr)
        self.nbytes = int(nbytes)


def pack_args(params, args):
    """Kernel arguments as the driver takes them: one host copy per argument, and the array of their addresses.

    Parameters
    ----------
    params : list of PtxParam
    args : list
        :class:`DeviceBuffer` for pointers, NumPy scalars for the rest (a
        ``cl_float4`` for a ``float4``).

    Returns
    -------
    values : list of numpy.ndarray
        Each argument's bytes (keep them alive until the launch returns).
    pointers : (len(args),) uint64
        Their addresses, in order: ``kernelParams`` is ``pointers.ctypes.data``.
    """
    if len(params) != len(args):
        raise TypeError(f"the kernel takes {len(params)} arguments, {len(args)} given")
    values = []
    for i, (p, a) in enumerate(zip(params, args)):
        where = f"argument {i} ({p.name}, .{p.type}, {p.size} bytes)"
        if p.pointer:
            if not isinstance(a, DeviceBuffer):
                raise TypeError(f"{where} is a pointer: a device buffer is needed, not {type(a).__name__}")
            raw = np.array([a.ptr], dtype=np.uint64)
        else:
            if not isinstance(a, (np.generic, np.ndarray)) or np.ndim(a) != 0:
                raise TypeError(f"{where} takes a NumPy scalar, not {type(a).__name__}")
            if a.dtype.itemsize != p.size:
                raise TypeError(f"{where} given {a.dtype} of {a.dtype.itemsize} bytes")
            kind = p.type[0]
            ok = {"u": "ui", "s": "ui", "f": "f", "b": "uifV"}[kind]
            if a.dtype.kind not in ok:
                raise TypeError(f"{where} given {a.dtype}")
            raw = np.frombuffer(a.tobytes(), dtype=np.uint8).copy()
        # 16-byte aligned storage for every argument (a float4 needs it).
        buf = np.zeros(-(-max(raw.nbytes, 1) // 16) * 16 + 16, dtype=np.uint8)
        off = (-buf.ctypes.data) % 16
        view = buf[off:off + raw.nbytes]
        view[:] = np.frombuffer(raw.tobytes(), dtype=np.uint8)
        values.append((buf, view))
    pointers = np.array([v.ctypes.data for _, v in values], dtype=np.uint64)
    return [v for _, v in values], pointers


def bindings_missing():
    """Why cuda-bindings, an optional dependency, cannot be imported (a sentence), or None where it can."""
    try:
        from cuda.bindings import driver  # noqa: F401
    except ImportError as err:
        return f"cuda-bindings is not importable ({err}): pip install 'voxtrace[cuda]'"
    return None


def _driver():
    missing = bindings_missing()
    if missing:
        raise CudaError(missing)
    from cuda.bindings import driver

    return driver


class CudaKernel:
    """One kernel of a loaded PTX module and its parameter list."""

    def __init__(self, function, params, name):
        self.function, self.params, self.name = function, params, name


class CudaTracer(Tracer):
    """A :class:`~traversal.tracer.Tracer` whose kernels run through the CUDA driver API.

    Parameters
    ----------
    tree : accel.builders.trees.Tree
    device : int, optional
        CUDA device ordinal (default 0).
    driver : module, optional
        ``cuda.bindings.driver`` (default), or a stand-in with the same
        functions for tests.
    arch : str
        clang's PTX target (``sm_90``; the driver JIT-compiles it for newer GPUs too).
    """

    def __init__(self, tree, device=0, driver=None, arch="sm_90"):
        self._drv = driver or _driver()
        self.arch = arch
        self.launches = 0
        super().__init__(tree, device)

    def _call(self, name, *args):
        out = getattr(self._drv, name)(*args)
        err, rest = (out[0], out[1:]) if isinstance(out, tuple) else (out, ())
        if err != self._drv.CUresult.CUDA_SUCCESS:
            raise CudaError(f"{name} failed: {getattr(err, 'name', err)}")
        return rest[0] if len(rest) == 1 else (rest or None)

    def _open(self, device):
        from .devices import DeviceInfo

        ordinal = int(device or 0)
        self._call("cuInit", 0)
        self._dev = self._call("cuDeviceGet", ordinal)
        self.context = self._call("cuDevicePrimaryCtxRetain", self._dev)
        self._call("cuCtxSetCurrent", self.context)
        name = self._call("cuDeviceGetName", 256, self._dev)
        name = name.split(b"\0", 1)[0].decode() if isinstance(name, bytes) else str(name)
        self.device = None
        self.device_info = DeviceInfo("CUDA driver", name.strip(), "GPU", 0, f"PTX {self.arch} via clang")
        self.queue = None

    def probe_support(self, lane_map=None):
        return ProbeSupport("nv", 32, f"{self.device_info.name} through the CUDA driver: inline PTX activemask "
                                      "and %laneid")

    def traced_pass(self, *args, **kwargs):
        raise NotImplementedError("a traced pass's pass 1 launches with a global offset: run it on OpenCL (PoCL)")

    def _kernel(self, options, name):
        key = (options, name)
        if key not in self._kernels:
            ptx = kernel_ptx(options, self.arch)
            module = self._call("cuModuleLoadData", ptx.encode() + b"\0")
            function = self._call("cuModuleGetFunction", module, name.encode())
            self._kernels[key] = CudaKernel(function, entry_params(ptx, name), name)
        return self._kernels[key]

    def _alloc(self, nbytes):
        return DeviceBuffer(self._call("cuMemAlloc", max(int(nbytes), 4)), max(int(nbytes), 4))

    def _buffer(self, shape, dtype, fill=0):
        host = np.full(shape, fill, dtype=dtype)
        buf = self._alloc(host.nbytes)
        if host.nbytes:
            self._call("cuMemcpyHtoD", buf.ptr, host.ctypes.data, host.nbytes)
        return host, buf

    def _upload(self, host):
        host = np.ascontiguousarray(host)
        buf = self._alloc(host.nbytes)
        if host.nbytes:
            self._call("cuMemcpyHtoD", buf.ptr, host.ctypes.data, host.nbytes)
        return buf

    def _copy_back(self, host, buf):
        if host.nbytes:
            if not host.flags.c_contiguous:
                raise ValueError("host arrays must be contiguous")
            self._call("cuMemcpyDtoH", host.ctypes.data, buf.ptr, host.nbytes)

    def _finish(self):
        self._call("cuCtxSynchronize")

    def _launch(self, kernel, args, n, group, first=0):
        self._run(kernel, args, n, 0, group, first)

    def _run(self, kernel, args, n, repeats, group, first=0):
        if first:
            raise NotImplementedError("CUDA launches start at work-item 0: run partial frames on OpenCL (PoCL)")
        if n % group:
            raise ValueError(f"{n} work-items is not a whole number of work-groups of {group}")
        values, pointers = pack_args(kernel.params, args)
        start, end = self._call("cuEventCreate", 0), self._call("cuEventCreate", 0)
        times = []
        for i in range(repeats + 1):
            self._call("cuEventRecord", start, 0)
            self._call("cuLaunchKernel", kernel.function, n // group, 1, 1, group, 1, 1, 0, 0,
                       int(pointers.ctypes.data), 0)
            self._call("cuEventRecord", end, 0)
            self._call("cuEventSynchronize", end)
            self.launches += 1
            if i:
                times.append(float(self._call("cuEventElapsedTime", start, end)) * 1e-3)
        del values
        return times


def main(argv=None):
    """``ptx FOLDER``: make here the PTX ``validate --backend cuda`` needs (every structure, primary and AO, plain and probed)."""
    import argparse

    from accel.builders.trees import TRAVERSAL_KERNELS
    from .program import KernelOptions
    from .ray_types import samples_for

    p = argparse.ArgumentParser(prog="python -m traversal.cuda", description=main.__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    ptx = sub.add_parser("ptx")
    ptx.add_argument("folder")
    ptx.add_argument("--spp", type=int, default=4, help="AO rays per pixel of the validate run")
    ptx.add_argument("--stack", type=int, default=8)
    args = p.parse_args(argv)
    for structure in TRAVERSAL_KERNELS:
        for rays in ("primary", "ao"):
            for probe in (None, "nv"):
                kernel_ptx(KernelOptions(structure, rays, args.stack, samples_for(rays, args.spp), probe=probe),
                           folder=args.folder)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
