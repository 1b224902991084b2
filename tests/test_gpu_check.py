"""The first-GPU check on CPUs: the synthetic probe kernel, PTX made ahead, and scripts/gpu-check.sh."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from traversal import probe_check as pc

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "gpu-check.sh"
RESULTS = {"device.txt", "probe-check.txt", "ncu.csv", "validate.md", "validate.json", "summary.md", "gpu-check.log"}


def test_the_expected_histogram_by_hand_at_width_32():
    h = pc.expected_histogram(32)
    warps = pc.GROUPS * pc.GROUP // 32
    entry, even, prefix, odd, loop = h
    assert entry[32] == warps and entry.sum() == warps
    assert even[16] == warps and even.sum() == warps
    # Work-group j runs its first a = j % 65 items: 32 + (a - 32) lanes in two warps from a = 33 on.
    want, want_odd = np.zeros((2, pc.STRIDE), dtype=np.int64)
    for j in range(pc.GROUPS):
        a = j % 65
        for lanes in (min(32, a), max(0, a - 32)):
            want[lanes] += lanes > 0
            want_odd[lanes // 2] += lanes // 2 > 0      # the odd half of a prefix from an even lane
    assert (prefix == want).all() and (odd == want_odd).all()
    assert odd[16] == 2 * (33 + 1)                       # warp 0 full for a = 32..64, warp 1 for a = 64
    # Iteration i of the loop: the items with g % 8 > i, (7 - i) of every 8.
    assert [loop[4 * (7 - i)] for i in range(7)] == [warps] * 7 and loop.sum() == 7 * warps
    with pytest.raises(ValueError):
        pc.expected_histogram(48)


def test_the_kernels_branches_give_the_expected_histogram_on_lock_step_warps():
    """PoCL runs the emulated build: each warp's lanes at each visit, as lock-step warps would run them."""
    cl = pytest.importorskip("pyopencl")
    ctx = cl.Context(devices=[cl.get_platforms()[0].get_devices()[0]])
    queue = cl.CommandQueue(ctx)
    for width in (16, 32, 64):
        assert (pc.emulated_histogram(ctx, queue, width) == pc.expected_histogram(width)).all(), width


def test_compare_says_exact_only_for_the_expected_histogram():
    good = pc.expected_histogram(32)
    lines, exact = pc.compare(good, 32)
    assert exact and lines[-1].startswith("EXACT")
    bad = good.copy()
    bad[4, 28] -= 1
    bad[4, 32] += 1                                  # one loop iteration ran with every lane active
    lines, exact = pc.compare(bad, 32)
    assert not exact and lines[-1].startswith("MISMATCH")
    assert "loop | 1820 / 1820 | 28: 259/260, 32: 1/0" in lines


def _clang_or_skip():
    from traversal.compiled import CompilerMissing, clang

    try:
        clang()
    except CompilerMissing as err:
        pytest.skip(str(err))


def test_the_check_kernel_compiles_with_each_probe_for_its_target():
    _clang_or_skip()
    from traversal.compiled import compile_source

    ptx = pc.compile_ptx()
    assert ptx.count("activemask.b32") == len(pc.BLOCKS) and ptx.count("%laneid") == len(pc.BLOCKS)
    assert ".entry vx_probe_check" in ptx
    from traversal.compiled import Target

    gfx1100 = Target("gfx1100", "amdgcn--", "gfx1100", "gfx1100-amdgcn--.bc", "gcn", 32, "RDNA 3, wave32")
    for target in ("gfx90a", gfx1100):
        asm = compile_source(pc.source(), target, pc.flags("amd"))
        # The EXEC mask read and counted, once per point at least.
        assert len(re.findall(r"s_bcnt1_i32_b(?:32|64) s\d+, (?:s\[\d+:\d+\]|s\d+|exec\w*)", asm)) >= len(pc.BLOCKS)
        assert "exec" in asm


def test_the_check_ptx_assembles_for_sm_90():
    _clang_or_skip()
    from traversal.cuda import PtxasMissing, assemble

    try:
        assert assemble(pc.compile_ptx())
    except PtxasMissing as err:
        pytest.skip(str(err))


class _Driver:
    """Stand-in for cuda.bindings.driver: records the launch, and hands back a given histogram."""

    class CUresult:
        CUDA_SUCCESS = 0

    def __init__(self, hist):
        self.hist, self.calls = hist, []

    def __getattr__(self, name):
        def call(*args):
            self.calls.append((name, args))
            if name == "cuMemcpyDtoH":
                import ctypes

                raw = np.ascontiguousarray(self.hist, dtype=np.uint32).tobytes()
                assert args[2] == len(raw)
                ctypes.memmove(args[0], raw, len(raw))
            value = {"cuDeviceGet": 0, "cuDevicePrimaryCtxRetain": "ctx", "cuModuleLoadData": "mod",
                     "cuModuleGetFunction": "fn", "cuMemAlloc": 4096}.get(name)
            return (0,) if value is None else (0, value)

        return call


def test_run_cuda_launches_whole_work_groups_and_reads_the_histogram_back():
    driver = _Driver(pc.expected_histogram(32))
    hist = pc.run_cuda(".version 8.0", driver=driver)
    assert pc.compare(hist, 32)[1]
    launch = dict(driver.calls)["cuLaunchKernel"]
    assert launch[:7] == ("fn", pc.GROUPS, 1, 1, pc.GROUP, 1, 1)
    assert dict(driver.calls)["cuModuleGetFunction"] == ("mod", b"vx_probe_check")


def test_made_ahead_ptx_is_found_without_clang(tmp_path, monkeypatch):
    _clang_or_skip()
    import traversal.cuda as cuda
    from traversal.program import KernelOptions

    options = KernelOptions("kd", "ao", spp=4, probe="nv")
    ptx = cuda.kernel_ptx(options, folder=tmp_path)
    assert len(list(tmp_path.glob("kd-*.ptx"))) == 1

    def no_clang(*args):
        raise AssertionError("clang called")

    monkeypatch.setattr(cuda, "compile_kernel", no_clang)
    monkeypatch.setenv(cuda.PTX_DIR, str(tmp_path))
    assert cuda.kernel_ptx(options) == ptx
    with pytest.raises(AssertionError, match="clang called"):
        cuda.kernel_ptx(KernelOptions("kd", "ao", spp=5, probe="nv"))


def test_the_check_script_has_none_of_the_old_faults():
    text = SCRIPT.read_text()
    assert "--repeats 0" not in text and "|| echo" not in text and "|| true" not in text
    assert re.search(r"exec timeout --kill-after=\d+ (\d+) bash", text)
    assert int(re.search(r"exec timeout --kill-after=\d+ (\d+)", text).group(1)) < 8 * 60
    # ncu's CSV comes from its report, never from its log lines.
    assert "--log-file" not in text and "ncu --import" in text and "--csv --page raw" in text
    assert "--width 320 --height 176 --spp 4" in text
    assert all(f"--structure {s}" in text for s in ("bvh", "kd", "octree"))
    assert "--rays primary --rays ao" in text and "--backend cuda" in text


def test_the_check_script_leaves_at_most_8_known_files(tmp_path):
    """Run here, with a stand-in nvidia-smi and ncu: the GPU steps run and fail, files stay few and named."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ("nvidia-smi", "ncu"):
        (bin_dir / tool).write_text("#!/bin/sh\necho stand-in $0 \"$@\"\nexit 3\n")
        (bin_dir / tool).chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", VOXTRACE_PYTHON=sys.executable,
               VOXTRACE_WHEELS=str(tmp_path / "no-wheels"), TMPDIR=str(tmp_path))
    env.pop("VOXTRACE_CHECK_INNER", None)
    for mode in ("gpu", "cpu"):
        out = tmp_path / f"out-{mode}"
        if mode == "cpu":
            env["PATH"] = os.environ["PATH"]
        run = subprocess.run(["bash", str(SCRIPT), str(out)], env=env, capture_output=True, text=True, timeout=400)
        assert run.returncode == 1, run.stdout[-3000:] + run.stderr[-3000:]
        files = {p.name for p in out.iterdir()}
        assert len(files) <= 8 and files <= RESULTS, files
        assert {"device.txt", "gpu-check.log"} <= files
        log = (out / "gpu-check.log").read_text()
        assert "SKIP  wheels" in log
        if mode == "cpu":
            assert "SKIP  probe-check (no nvidia-smi" in log and "SKIP  validate (no GPU)" in log
        else:                                        # the GPU branch, unless cuda-bindings is missing here
            assert "FAIL  validate" in log or "cuda-bindings does not import" in log
    assert not list(tmp_path.glob("vx-gpu-check.*")), "the scratch folder is removed"



def test_the_wheels_script_carries_only_what_the_image_lacks():
    """The image holds numpy, numba, scipy, pyarrow, cuda-bindings ...; PoCL would not fit, nor is it needed."""
    text = (ROOT / "scripts" / "gpu-wheels.sh").read_text()
    specs = set(re.findall(r"([a-z0-9_-]+)==[0-9][\w.]*", text))
    assert specs == {"pyopencl", "siphash24", "pytools", "platformdirs", "trimesh"}, specs
    assert int(re.search(r"budget_mib=(\d+)", text).group(1)) <= 62
    check = SCRIPT.read_text()
    assert "pip install -q --no-index --no-deps --no-compile --target" in check and "OCL_ICD_VENDORS" in check
