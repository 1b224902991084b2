"""Measured counters: profiler importers on documented-format fixtures, probes, ``voxtrace validate`` on PoCL."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from accel.util.errors import InputError
from experiments.cli import main
from simt.importers import import_profile
from traversal.probes import STRIDE, histogram_width, measured_efficiency, probe_support
from traversal.program import KernelOptions

FIXTURES = Path(__file__).parent / "data" / "profilers"


def test_nsight_compute_details_and_raw_pages_give_the_same_counters():
    details = import_profile(FIXTURES / "ncu_details.csv", "ncu")
    raw = import_profile(FIXTURES / "ncu_raw.csv", "ncu")
    assert [c.kernel for c in details] == ["vx_primary", "vx_secondary"]
    # 19.84 active threads of 32 per warp instruction.
    assert details[0].efficiency == pytest.approx(19.84 / 32)
    assert details[0].l1_hit_rate == pytest.approx(0.8752) and details[0].l2_hit_rate == pytest.approx(0.931)
    assert raw[0] == details[0]


def test_rocprof_and_omniperf_counters():
    (rocprof,) = import_profile(FIXTURES / "rocprof_results.csv", "rocprof")
    assert rocprof.kernel.startswith("vx_primary") and rocprof.efficiency == pytest.approx(0.4125)
    assert rocprof.l1_hit_rate is None and rocprof.l2_hit_rate == pytest.approx(0.8875)
    (omniperf,) = import_profile(FIXTURES / "omniperf_metrics.csv", "rocprof")
    assert omniperf.efficiency == pytest.approx(24 / 64) and omniperf.l1_hit_rate == pytest.approx(0.725)


def test_gpuperfapi_valu_utilisation():
    (gpa,) = import_profile(FIXTURES / "gpa_counters.csv", "gpa")
    assert gpa.kernel == "vx_primary" and gpa.efficiency == pytest.approx(0.386)


def test_a_wrong_profiler_file_is_named():
    with pytest.raises(InputError, match="gpa_counters.csv: no header row with a 'Kernel Name' column"):
        import_profile(FIXTURES / "gpa_counters.csv", "ncu")
    with pytest.raises(InputError, match="no such profiler file"):
        import_profile(FIXTURES / "missing.csv", "ncu")


def fake_device(platform, vendor, gpu, extensions="", **attrs):
    import pyopencl as cl

    kind = cl.device_type.GPU if gpu else cl.device_type.CPU
    return SimpleNamespace(platform=SimpleNamespace(name=platform), vendor=vendor, name=f"{vendor} device",
                           type=kind, extensions=extensions, **attrs)


class FakeKernel:
    """Answers CL_KERNEL_MAX_SUB_GROUP_SIZE_FOR_NDRANGE, or raises what a runtime without it raises."""

    def __init__(self, size=None, error=None):
        self.size, self.error, self.asked = size, error, []

    def get_sub_group_info(self, device, param, local_size):
        import pyopencl as cl

        self.asked.append((param, local_size))
        assert param == cl.kernel_sub_group_info.MAX_SUB_GROUP_SIZE_FOR_NDRANGE
        if self.error:
            raise self.error
        return self.size


def test_probe_kind_follows_the_platform_not_the_vendor_string():
    nv = probe_support(fake_device("NVIDIA CUDA", "NVIDIA Corporation", True))
    assert (nv.kind, nv.width) == ("nv", 32)
    amd = probe_support(fake_device("AMD Accelerated Parallel Processing", "Advanced Micro Devices, Inc.", True,
                                    wavefront_width_amd=32))
    assert (amd.kind, amd.width) == ("amd", 32)
    assert probe_support(fake_device("AMD Accelerated Parallel Processing", "Advanced Micro Devices, Inc.",
                                     True)).width == 64
    # PoCL's CUDA back-end and Mesa's rusticl report the GPU vendor but compile on their own:
    # no inline PTX, no AMD built-ins, only a ballot where they offer one.
    pocl_cuda = fake_device("Portable Computing Language", "NVIDIA Corporation", True)
    assert probe_support(pocl_cuda).kind is None
    rusticl = fake_device("rusticl", "AMD", True, "cl_khr_subgroups cl_khr_subgroup_ballot")
    kernel = FakeKernel(32)
    ballot = probe_support(rusticl, lambda: kernel, 64)
    assert (ballot.kind, ballot.width) == ("ballot", 32) and kernel.asked[0][1] == (64,)


def test_the_ballot_probe_is_for_gpus_only_and_its_width_is_asked_never_guessed():
    import pyopencl as cl

    # A CPU with cl_khr_subgroup_ballot (PoCL) gets no probe, and the kernel is not even built.
    def never():
        raise AssertionError("no probe kernel for a CPU")

    cpu = probe_support(fake_device("Portable Computing Language", "GenuineIntel", False,
                                    "cl_khr_subgroups cl_khr_subgroup_ballot"), never)
    assert cpu.kind is None and "lock-step" in cpu.reason
    intel = fake_device("Intel(R) OpenCL Graphics", "Intel(R) Corporation", True, "cl_khr_subgroup_ballot")
    assert probe_support(intel, lambda: FakeKernel(16)).width == 16
    assert probe_support(intel).kind is None  # no kernel to ask: no width, no probe
    # A runtime that can not answer the query raises LogicError (CL_INVALID_OPERATION): reported, not raised.
    err = cl.LogicError(cl._cl._ErrorRecord("clGetKernelSubGroupInfo failed: INVALID_OPERATION", -59, "x"))
    refused = probe_support(intel, lambda: FakeKernel(error=err))
    assert refused.kind is None and "could not be read" in refused.reason and "INVALID_OPERATION" in refused.reason
    broken = probe_support(intel, lambda: FakeKernel(error=RuntimeError("OpenCL build failed for ...")))
    assert broken.kind is None and "build failed" in broken.reason
    assert probe_support(intel, lambda: FakeKernel(0)).kind is None
    none = probe_support(fake_device("Some GPU platform", "Vendor", True))
    assert none.kind is None and "cl_khr_subgroup_ballot" in none.reason


def test_probe_build_options():
    assert "-DVX_PROBE_NV" in KernelOptions("bvh", probe="nv").defines()
    assert KernelOptions("bvh", probe="ballot").flags()[0] == "-cl-std=CL3.0"


def test_histogram_width_is_the_entry_blocks_fullest_warp():
    hist = np.zeros((2, STRIDE), dtype=np.uint32)
    hist[0, [17, 32]] = [1, 5]
    assert histogram_width(hist, 0) == 32 and histogram_width(hist, 1) == 0


def test_pocl_has_no_probe():
    from traversal.devices import choose_device

    device, _ = choose_device()
    assert probe_support(device).kind is None


def test_measured_efficiency_of_histograms():
    hist = np.zeros((2, STRIDE), dtype=np.uint32)
    hist[0, 32] = 3     # three full warps
    hist[1, 8] = 1      # one quarter-full warp
    per_block, overall = measured_efficiency(hist, 32)
    assert per_block.tolist() == [1.0, 0.25]
    assert overall == pytest.approx((3 * 32 + 8) / (4 * 32))
    _, weighted = measured_efficiency(hist, 32, weights=[1.0, 3.0])
    assert weighted == pytest.approx((3 * 32 + 3 * 8) / ((3 + 3) * 32))


def test_validate_on_pocl_runs_through_and_says_what_is_not_measured(tmp_path, capsys):
    out = tmp_path / "validate"
    argv = ["validate", "builtin:blob", "--res", "32", "--width", "32", "--height", "16", "--spp", "2",
            "--structure", "bvh", "--rays", "primary", "--rays", "ao", "--repeats", "1",
            "--profile", str(FIXTURES / "ncu_details.csv"), "--profile-format", "ncu", "-o", str(out)]
    assert main(argv) == 0
    report = json.loads((out / "validate.json").read_text())
    assert report["probe"] is None and "lock-step" in report["probe_note"]
    assert [r["rays"] for r in report["runs"]] == ["primary", "ao"]
    for run in report["runs"]:
        assert "unavailable" in run["probe"]
        assert 0 < run["simulated"]["efficiency"] <= 1
        assert run["profiler"]["tool"] == "Nsight Compute"
    table = (out / "validate.md").read_text()
    assert "Measured active masks not available" in table
    assert "| Nsight Compute (vx_primary) | threads per warp instruction / 32, all instructions |" in table
    assert "| simulator | ISA-weighted efficiency" in table and "| simulator | unweighted efficiency" in table
    # A different quantity: never in the simulated-against-measured table, never subtracted.
    assert "Nsight Compute" not in table.split("Profiler figure")[0].split("## bvh primary")[1]
    assert report["runs"][0]["profiler"]["quantity"].startswith("threads per warp instruction")


def test_rocprofv3_long_format_valu_utilisation_from_raw_counters():
    primary, secondary = import_profile(FIXTURES / "rocprofv3_counter_collection.csv", "rocprof")
    assert (primary.tool, primary.kernel, secondary.kernel) == ("rocprofv3", "vx_primary", "vx_secondary")
    # SQ_THREAD_CYCLES_VALU / (SQ_ACTIVE_INST_VALU * wave size)
    assert primary.efficiency == pytest.approx(2_640_000 / (100_000 * 64))
    assert primary.l2_hit_rate == pytest.approx(0.8875) and primary.l1_hit_rate is None
    assert secondary.efficiency == pytest.approx(0.48)
    (_, wave32) = import_profile(FIXTURES / "rocprofv3_counter_collection.csv", "rocprof", wave_size=32)
    assert wave32.efficiency == pytest.approx(0.96)
    assert "VALU instructions only" in primary.quantity


def test_omniperf_metric_table_rows():
    from simt.importers import ANY_KERNEL

    (sol,) = import_profile(FIXTURES / "omniperf_sol.csv", "rocprof")
    assert (sol.tool, sol.kernel) == ("Omniperf", ANY_KERNEL)
    assert sol.efficiency == pytest.approx(40 / 64)
    assert sol.l1_hit_rate == pytest.approx(0.615) and sol.l2_hit_rate == pytest.approx(0.9025)


@pytest.mark.parametrize("name", ["ncu_details.csv", "ncu_raw.csv"])
def test_a_profile_cut_short_is_one_line_naming_it(tmp_path, name):
    # A copy cut in the middle of its last row (a transfer or a profiler stopped early) had raised IndexError.
    whole = (FIXTURES / name).read_bytes().rstrip(b"\n")
    last = whole.rfind(b"\n") + 1
    cut = tmp_path / name
    cut.write_bytes(whole[:last + (len(whole) - last) // 2])
    with pytest.raises(InputError, match=f"^{cut}: row [0-9]+ after the header has [0-9]+ of its [0-9]+ columns: "
                                         "the file is cut short or damaged$"):
        import_profile(cut, "ncu")


def test_every_profiler_figure_says_what_it_measures():
    for name, fmt in (("ncu_details.csv", "ncu"), ("rocprof_results.csv", "rocprof"), ("gpa_counters.csv", "gpa"),
                      ("omniperf_metrics.csv", "rocprof")):
        for c in import_profile(FIXTURES / name, fmt):
            assert c.quantity, name


def test_probe_checks_width_and_block_executions_against_the_simulation(tmp_path):
    from experiments.measured_vs_simulated import _checks, _write
    from traversal.cfg import kernel_cfg

    cfg = kernel_cfg()
    n = len(cfg.names)
    hist = np.zeros((n, STRIDE), dtype=np.uint32)
    entry, hit = cfg.block("entry"), cfg.block("hit")
    hist[entry, 32] = 4                 # 4 full warps of 32 ran the entry block
    hist[hit, [5, 27]] = [2, 1]         # 37 lanes hit, in 3 warp executions
    sim = {"block_lanes": [0] * n, "block_steps": [0] * n}
    sim["block_lanes"][entry], sim["block_steps"][entry] = 128, 4
    sim["block_lanes"][hit], sim["block_steps"][hit] = 37, 2
    c = _checks(hist, 32, sim, cfg)
    assert c["entry_width"] == 32 and c["width_ok"] and c["lanes_ok"]
    assert c["warps"]["hit"] == 3 and c["simulated_warps"]["hit"] == 2
    assert not _checks(hist, 64, sim, cfg)["width_ok"]
    sim["block_lanes"][hit] = 36
    assert _checks(hist, 32, sim, cfg)["lanes_ok"] is False
    per_block, overall = measured_efficiency(hist, 32)
    blocks = dict(zip(cfg.names, [0.5] * n))
    report = {"scene": "s", "resolution": 8, "lane_map": "morton8", "device": "d", "width": 64, "preset": "p", "probe": "amd",
              "probe_note": "n", "runs": [{
                  "structure": "bvh", "rays": "primary", "milliseconds": 1.0,
                  "simulated": {"efficiency": 0.5, "unweighted": 0.5, "blocks": blocks, "l1_hit_rate": 0.9,
                                "l2_hit_rate": 0.8},
                  "probe": {"efficiency": overall, "unweighted": overall, "blocks": blocks,
                            **_checks(hist, 64, sim, cfg)},
                  "profiler": {"tool": "rocprofv3", "kernel": "vx_primary", "efficiency": 0.4, "quantity": "VALU utilisation, VALU "
                               "instructions only", "l1_hit_rate": None, "l2_hit_rate": 0.88}}]}
    _write(report, tmp_path, cfg)
    table = (tmp_path / "validate.md").read_text()
    assert "fullest warp had 32 active lanes, which does NOT match the probe's width 64" in table
    assert "lane counts DIFFERENT" in table
    assert "| rocprofv3 (vx_primary) | VALU utilisation, VALU instructions only | 0.400 |" in table
    assert "| simulator | ISA-weighted efficiency (block instructions of the target) | 0.500 |" in table


def test_the_summary_table_has_measured_against_simulated_per_block():
    from experiments.measured_vs_simulated import summary_table

    report = {"device": "d", "width": 32, "preset": "h100-sxm", "probe": "nv", "runs": [
        {"structure": "kd", "rays": "ao",
         "simulated": {"efficiency": 0.5, "unweighted": 0.6, "blocks": {"entry": 1.0, "hit": 0.25, "miss": float("nan")}},
         "probe": {"efficiency": 0.45, "unweighted": 0.55, "blocks": {"entry": 1.0, "hit": 0.5, "miss": float("nan")},
                   "warps": {"entry": 4, "hit": 3, "miss": 0}, "simulated_warps": {"entry": 4, "hit": 2, "miss": 0}}},
        {"structure": "bvh", "rays": "primary", "simulated": {"efficiency": 0.7, "unweighted": 0.8,
                                                              "blocks": {"entry": 1.0}},
         "probe": {"unavailable": "no probe"}}]}
    table = summary_table(report)
    assert "| kd | ao | hit | 0.250 | 0.500 | -0.250 | 2/3 |" in table
    assert "| miss |" not in table                      # ran nowhere
    assert "| kd | ao | overall (ISA-weighted) | 0.500 | 0.450 | 0.050 |  |" in table
    assert "| bvh | primary | entry | 1.000 | n/a | n/a | n/a |" in table
