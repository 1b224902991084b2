"""The CUDA launch path up to the driver: PTX parameters, argument packing, and a stand-in driver.

No GPU here.  :class:`FakeDriver` has the functions of ``cuda.bindings.driver``
that :class:`traversal.cuda.CudaTracer` calls; its memory is host memory, and
its ``cuLaunchKernel`` reads the kernel parameters back from the
``kernelParams`` array exactly as the driver would (one pointer per
``.param`` of the loaded PTX, each pointing at that many bytes), then runs
the OpenCL build of the same options on PoCL with them.  So a wrong order,
size or kind of argument, a buffer passed in the wrong place or a missing
copy shows up as a refused launch or as outputs that differ from
:class:`~traversal.tracer.Tracer` on PoCL.
"""

import ctypes
import enum

import numpy as np
import pytest

import traversal.cuda as cuda
from accel.builders.trees import build_tree
from experiments.scene_input import resolve_scene
from traversal.camera import make_view
from traversal.compiled import compile_kernel
from traversal.cuda import CudaTracer, DeviceBuffer, entry_params, pack_args
from traversal.program import KernelOptions
from traversal.tracer import Tracer
from traversal.frame import FrameOptions

pytest.importorskip("pyopencl")


class CUresult(enum.IntEnum):
    CUDA_SUCCESS = 0
    CUDA_ERROR_INVALID_VALUE = 1


class FakeDriver:
    """``cuda.bindings.driver`` as far as CudaTracer uses it; kernels run on PoCL."""

    CUresult = CUresult

    def __init__(self, pocl):
        self.pocl = pocl          # a Tracer on PoCL, for its context, queue and kernel builds
        self.memory = {}          # address -> bytearray
        self.next = 0x10000
        self.modules = {}         # module handle -> PTX
        self.options = {}         # PTX -> KernelOptions (recorded by the compile wrapper)
        self.calls = []

    def _ok(self, *values):
        return (CUresult.CUDA_SUCCESS, *values)

    def cuInit(self, flags):
        return self._ok()

    def cuDeviceGet(self, ordinal):
        return self._ok(ordinal)

    def cuDevicePrimaryCtxRetain(self, dev):
        return self._ok("ctx")

    def cuCtxSetCurrent(self, ctx):
        return self._ok()

    def cuDeviceGetName(self, length, dev):
        return self._ok(b"Fake H100\0\0")

    def cuModuleLoadData(self, image):
        assert image.endswith(b"\0"), "the driver reads PTX as a NUL-terminated string"
        handle = f"module{len(self.modules)}"
        self.modules[handle] = image[:-1].decode()
        return self._ok(handle)

    def cuModuleGetFunction(self, module, name):
        ptx = self.modules[module]
        assert f".entry {name.decode()}(" in ptx
        return self._ok((module, name.decode()))

    def cuMemAlloc(self, nbytes):
        addr = self.next
        self.next += -(-nbytes // 256) * 256 + 256
        self.memory[addr] = bytearray(nbytes)
        return self._ok(addr)

    def cuMemsetD8(self, ptr, value, n):
        self.memory[ptr][:n] = bytes([value]) * n
        return self._ok()

    def cuMemcpyHtoD(self, dst, src, n):
        self.memory[dst][:n] = ctypes.string_at(src, n)
        return self._ok()

    def cuMemcpyDtoH(self, dst, src, n):
        ctypes.memmove(dst, bytes(self.memory[src][:n]), n)
        return self._ok()

    def cuCtxSynchronize(self):
        return self._ok()

    def cuEventCreate(self, flags):
        return self._ok(object())

    def cuEventRecord(self, event, stream):
        return self._ok()

    def cuEventSynchronize(self, event):
        return self._ok()

    def cuEventElapsedTime(self, start, end):
        return self._ok(1.5)

    def cuLaunchKernel(self, function, gx, gy, gz, bx, by, bz, shared, stream, params, extra):
        import pyopencl as cl

        module, name = function
        ptx = self.modules[module]
        self.calls.append((name, gx, bx))
        assert (gy, gz, by, bz, shared, stream, extra) == (1, 1, 1, 1, 0, 0, 0)
        # Read the parameters back as the driver does: only the PTX tells how many and how large.
        entry = ptx[ptx.index(f".entry {name}("):]
        entry = entry[:entry.index(")")]
        declared = [line.strip().rstrip(",") for line in entry.splitlines() if ".param" in line]
        addresses = np.frombuffer(ctypes.string_at(params, 8 * len(declared)), dtype=np.uint64)
        args, buffers = [], []
        for decl, addr in zip(declared, addresses):
            if ".u64" in decl:
                ptr = int(np.frombuffer(ctypes.string_at(int(addr), 8), dtype=np.uint64)[0])
                assert ptr in self.memory, f"{decl}: {ptr:#x} is no allocation"
                host = np.frombuffer(self.memory[ptr], dtype=np.uint8).copy()
                buf = cl.Buffer(self.pocl.context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=host)
                args.append(buf)
                buffers.append((ptr, host, buf))
            elif ".b8" in decl:
                assert decl.endswith("[16]") and ".align 16" in decl
                args.append(np.frombuffer(ctypes.string_at(int(addr), 16), dtype=cl.cltypes.float4)[0])
            elif ".u32" in decl:
                args.append(np.frombuffer(ctypes.string_at(int(addr), 4), dtype=np.uint32)[0])
            elif ".f32" in decl:
                args.append(np.frombuffer(ctypes.string_at(int(addr), 4), dtype=np.float32)[0])
            else:
                raise AssertionError(f"unexpected parameter {decl}")
        kernel = self.pocl._kernel(self.options[ptx], name)
        kernel(self.pocl.queue, (gx * bx,), (bx,), *args).wait()
        for ptr, host, buf in buffers:
            cl.enqueue_copy(self.pocl.queue, host, buf)
            self.pocl.queue.finish()
            self.memory[ptr][:] = host.tobytes()
        return self._ok()


@pytest.fixture(scope="module")
def scene():
    return resolve_scene("builtin:blob", 32)


@pytest.fixture()
def tracers(scene, monkeypatch):
    tree = build_tree(scene.grid, "bvh")
    pocl = Tracer(tree)
    driver = FakeDriver(pocl)
    real = cuda.compile_kernel

    def recording(options, target):
        ptx = real(options, target)
        driver.options[ptx] = options
        return ptx

    monkeypatch.setattr(cuda, "compile_kernel", recording)
    return pocl, CudaTracer(tree, driver=driver), driver


def test_ptx_params_of_the_primary_pass():
    ptx = compile_kernel(KernelOptions("bvh"), "sm_90")
    params = entry_params(ptx, "vx_primary")
    # nodes, leaves, root, root_lo, root_hi, width, height, eye, cam_u, cam_v, cam_w, out_voxel, out_t
    assert [p.type for p in params] == ["u64", "u64", "u32", "b8", "b8", "u32", "u32", "b8", "b8", "b8", "b8",
                                        "u64", "u64"]
    assert [p.size for p in params if p.type == "b8"] == [16] * 6
    assert all(p.align == 16 for p in params if p.type == "b8")
    probed = entry_params(compile_kernel(KernelOptions("bvh", probe="nv"), "sm_90"), "vx_primary")
    assert len(probed) == len(params) + 1 and probed[-1].pointer  # the histogram
    with pytest.raises(ValueError, match="no .entry vx_nothing"):
        entry_params(ptx, "vx_nothing")


def test_pack_args_checks_each_argument_against_the_ptx():
    import pyopencl as cl

    ptx = compile_kernel(KernelOptions("bvh"), "sm_90")
    params = entry_params(ptx, "vx_trace_rays")
    f4 = cl.cltypes.make_float4(1, 2, 3, 4)
    good = [DeviceBuffer(0x1000, 64), DeviceBuffer(0x2000, 64), np.uint32(7), f4, f4, DeviceBuffer(0x3000, 16),
            DeviceBuffer(0x4000, 16), np.uint32(5), DeviceBuffer(0x5000, 16), DeviceBuffer(0x6000, 16)]
    values, pointers = pack_args(params, good)
    assert len(pointers) == len(params) == len(good)
    for v, addr in zip(values, pointers):
        assert v.ctypes.data == addr and addr % 16 == 0
    assert np.frombuffer(values[0].tobytes(), np.uint64)[0] == 0x1000
    assert np.frombuffer(values[3].tobytes(), np.float32).tolist() == [1, 2, 3, 4]
    assert np.frombuffer(values[7].tobytes(), np.uint32)[0] == 5
    with pytest.raises(TypeError, match="takes 10 arguments, 9 given"):
        pack_args(params, good[:-1])
    with pytest.raises(TypeError, match="argument 2 .* takes a NumPy scalar"):
        pack_args(params, good[:2] + [DeviceBuffer(1, 4)] + good[3:])
    with pytest.raises(TypeError, match="argument 0 .* is a pointer"):
        pack_args(params, [np.uint64(1)] + good[1:])
    with pytest.raises(TypeError, match="argument 2 .* given float64 of 8 bytes"):
        pack_args(params, good[:2] + [np.float64(7)] + good[3:])
    with pytest.raises(TypeError, match="argument 2 .* given float32"):
        pack_args(params, good[:2] + [np.float32(7)] + good[3:])


@pytest.mark.parametrize("rays, spp", [("primary", 1), ("ao", 2)])
def test_the_cuda_tracer_gives_the_opencl_tracers_outputs(scene, tracers, rays, spp):
    pocl, gpu, driver = tracers
    view = make_view(scene.scene, scene.grid.grid_to_world, scene.grid.dims, 24, 16)
    want = pocl.trace(view, FrameOptions(rays, spp=spp), repeats=0, counters=True)
    got = gpu.trace(view, FrameOptions(rays, spp=spp), repeats=2, counters=True)
    np.testing.assert_array_equal(got.primary_voxel, want.primary_voxel)
    np.testing.assert_array_equal(got.primary_t, want.primary_t)
    if rays != "primary":
        np.testing.assert_array_equal(got.voxel, want.voxel)
        np.testing.assert_array_equal(got.t, want.t)
    np.testing.assert_array_equal(got.counters, want.counters)
    assert got.seconds == [1.5e-3, 1.5e-3]
    # 24 x 16 pixels: 3 x 2 tiles of 64 work-items, one 64-lane block each.
    assert all(call[1:] == (6, 64) for call in driver.calls)
    assert "vx_primary" in {c[0] for c in driver.calls}


def test_the_cuda_tracer_traces_given_rays_and_refuses_traced_passes(scene, tracers):
    pocl, gpu, _ = tracers
    rng = np.random.default_rng(1)
    origins = rng.uniform(-4, 36, (100, 3)).astype(np.float32)
    dirs = (16 - origins + rng.normal(0, 4, (100, 3))).astype(np.float32)
    want, got = pocl.trace_rays(origins, dirs), gpu.trace_rays(origins, dirs)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    with pytest.raises(NotImplementedError, match="global offset"):
        gpu.traced_pass(None, FrameOptions("primary"))
    assert gpu.probe_support().kind == "nv"


def test_a_failed_driver_call_is_named(scene, monkeypatch):
    driver = FakeDriver(None)
    monkeypatch.setattr(driver, "cuDeviceGet", lambda ordinal: (CUresult.CUDA_ERROR_INVALID_VALUE, None))
    with pytest.raises(cuda.CudaError, match="cuDeviceGet failed: CUDA_ERROR_INVALID_VALUE"):
        CudaTracer(build_tree(scene.grid, "bvh"), device=3, driver=driver)


def test_the_ptx_the_driver_gets_assembles_for_sm_90():
    try:
        cuda.ptxas()
    except cuda.PtxasMissing as err:
        pytest.skip(str(err))
    for options in (KernelOptions("bvh"), KernelOptions("kd", rays="ao", spp=2, probe="nv")):
        assert cuda.assemble(compile_kernel(options, "sm_90"), "sm_90")[:4] == b"\x7fELF"
