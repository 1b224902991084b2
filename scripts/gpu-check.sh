#!/usr/bin/env bash
# One-command GPU check.  On a Linux machine with an NVIDIA or AMD GPU and its driver:
#
#   scripts/gpu-check.sh [OUT_DIR]          (default: gpu-check-YYYYmmdd-HHMMSS)
#
# Installs nothing from the network: run it from a checkout where `pip install -e ".[test,cuda]"`
# has been done, or from wheels fetched by scripts/gpu-wheels.sh (set VOXTRACE_PYTHON to that
# venv's python).  Every step logs to OUT_DIR and a failing step does not stop the others; the
# summary at the end lists what passed, failed or was skipped, and the exit status is 1 if any
# step failed.  Steps:
#
#   env       nvidia-smi / rocm-smi, clang, ptxas, Python packages, OpenCL devices
#   icd       the NVIDIA OpenCL ICD registered for this run (OCL_ICD_VENDORS) when the system has not
#   tests     the CPU test files that concern the GPU path (probes, compiled kernels, CUDA launch)
#   probe     one probed frame per structure on the GPU: entry-block width against the probe's
#   validate  `voxtrace validate` on builtin:room (BVH, KD, octree; primary and AO rays) over OpenCL
#   cuda      the same through the CUDA driver (--backend cuda), where cuda-bindings imports
#   profile   an Nsight Compute (ncu) or rocprofv3 capture of the BVH's AO run, compared in validate
#
# Nothing here has run on GPU hardware yet: read the summary and the logs, not just the status.
set -uo pipefail

here=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-gpu-check-$(date +%Y%m%d-%H%M%S)}
mkdir -p "$out"
out=$(cd "$out" && pwd)
exec > >(tee -a "$out/gpu-check.log") 2>&1
python=${VOXTRACE_PYTHON:-python3}
voxtrace=("$python" -m experiments.cli)
cd "$here"
export NUMBA_CACHE_DIR="$out/cache/numba" POCL_CACHE_DIR="$out/cache/pocl"
scene=(builtin:room --res 256 --width 640 --height 360 --spp 8)
declare -a summary=()
failed=0

step() {  # step NAME TIMEOUT CMD...: run one step, log it, record its outcome
    local name=$1 limit=$2
    shift 2
    echo "== $name: $*"
    if timeout "$limit" "$@" > "$out/$name.log" 2>&1; then
        summary+=("PASS  $name")
    else
        local rc=$?
        summary+=("FAIL  $name (exit $rc; see $name.log)")
        failed=1
    fi
    tail -n 15 "$out/$name.log"
}

skip() { summary+=("SKIP  $1 ($2)"); echo "== $1 skipped: $2"; }

echo "== voxtrace GPU check, $(date -u +%FT%TZ), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"

# env: what is there.
{
    command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
    command -v rocm-smi >/dev/null && rocm-smi --showproductname
    command -v clang-19 >/dev/null && clang-19 --version | head -1 || echo "clang-19 missing (PTX for --backend cuda needs it)"
    "$python" -c "import traversal.cuda as c; print('ptxas', c.ptxas())" 2>&1
    "$python" -m pip list 2>/dev/null | grep -Ei "pyopencl|cuda|nvidia|numpy" || true
} > "$out/env.txt" 2>&1
cat "$out/env.txt"

# icd: NVIDIA's OpenCL ICD, where the system did not register it.
if command -v nvidia-smi >/dev/null && ! ls /etc/OpenCL/vendors/*nvidia*.icd >/dev/null 2>&1; then
    lib=$(ldconfig -p 2>/dev/null | awk '/libnvidia-opencl\.so\.1/ {print $NF; exit}')
    for d in /usr/lib/x86_64-linux-gnu /usr/lib64 /usr/lib /usr/local/nvidia/lib64; do
        [[ -z $lib && -e $d/libnvidia-opencl.so.1 ]] && lib=$d/libnvidia-opencl.so.1
    done
    if [[ -n $lib ]]; then
        mkdir -p "$out/icd"
        # Keep the ICDs the system has (PoCL among them: traces run there) beside NVIDIA's.
        cp /etc/OpenCL/vendors/*.icd "$out/icd/" 2>/dev/null || true
        echo "$lib" > "$out/icd/nvidia.icd"
        export OCL_ICD_VENDORS="$out/icd"
        summary+=("NOTE  icd: registered $lib for this run")
    else
        summary+=("NOTE  icd: no NVIDIA OpenCL ICD found; OpenCL steps use what is registered")
    fi
fi

step devices 60 "${voxtrace[@]}" devices
if [[ -n ${VOXTRACE_DEVICE:-} ]]; then
    device=$VOXTRACE_DEVICE
elif grep -qi "nvidia cuda" "$out/devices.log"; then
    device="NVIDIA CUDA"
elif grep -qi "amd accelerated parallel processing" "$out/devices.log"; then
    device="AMD Accelerated Parallel Processing"
else
    device=""
fi

step tests 900 "$python" -m pytest -q -p no:cacheprovider tests/test_validate.py tests/test_cuda.py \
    tests/test_compiled.py -k "probe or cuda or ptx or profiler or rocprof or omniperf or nsight"

if [[ -n $device ]]; then
    # probe: the probe's width is what the GPU runs at (the entry block's fullest warp).
    step probe 300 "$python" - "$device" <<'PY'
import sys
from accel.builders.trees import build_tree
from experiments.scene_input import resolve_scene
from traversal.camera import make_view
from traversal.cfg import kernel_cfg
from traversal.probes import histogram_width, measured_efficiency
from traversal.tracer import Tracer

src = resolve_scene("builtin:room", 128)
cfg = kernel_cfg()
bad = 0
for structure in ("bvh", "kd", "octree"):
    t = Tracer(build_tree(src.grid, structure), sys.argv[1])
    s = t.probe_support()
    print(t.device_info.label, "|", s)
    if not s.kind:
        sys.exit(f"no probe on {t.device_info.label}: {s.reason}")
    view = make_view(src.scene, src.grid.grid_to_world, src.grid.dims, 256, 144)
    hist = t.probe(view, "primary", s.kind)
    w = histogram_width(hist, cfg.block("entry"))
    _, eff = measured_efficiency(hist, s.width)
    print(f"{structure}: entry width {w} (probe width {s.width}), measured efficiency {eff:.3f}")
    bad += w != s.width
sys.exit(1 if bad else 0)
PY
    step validate 900 "${voxtrace[@]}" validate "${scene[@]}" --structure bvh --structure kd \
        --structure octree --rays primary --rays ao --device "$device" -o "$out/validate"
else
    skip probe "no NVIDIA or AMD OpenCL platform listed (set VOXTRACE_DEVICE to choose one)"
    skip validate "no GPU OpenCL device"
fi

if command -v nvidia-smi >/dev/null && "$python" -c "import cuda.bindings.driver" 2>/dev/null; then
    step cuda 900 "${voxtrace[@]}" validate "${scene[@]}" --structure bvh --structure kd --structure octree \
        --rays primary --rays ao --backend cuda --device 0 -o "$out/validate-cuda"
else
    skip cuda "no nvidia-smi or no cuda-bindings (pip install -e '.[cuda]')"
fi

# profile: one profiler capture of the BVH's AO run (both passes), then validate against it.
if command -v ncu >/dev/null && [[ -n $device ]]; then
    step ncu 600 ncu --csv --page details --target-processes all \
        --metrics smsp__thread_inst_executed_per_inst_executed.ratio,l1tex__t_sector_hit_rate.pct,lts__t_sector_hit_rate.pct \
        --log-file "$out/ncu.csv" "${voxtrace[@]}" render "${scene[@]}" --structure bvh --rays ao \
        --repeats 0 --device "$device" -o "$out/ncu-render"
    [[ -s $out/ncu.csv ]] && step validate-ncu 600 "${voxtrace[@]}" validate "${scene[@]}" --structure bvh \
        --rays ao --device "$device" --profile "$out/ncu.csv" --profile-format ncu -o "$out/validate-ncu"
elif command -v rocprofv3 >/dev/null && [[ -n $device ]]; then
    step rocprofv3 600 rocprofv3 --pmc SQ_THREAD_CYCLES_VALU SQ_ACTIVE_INST_VALU --output-format csv \
        -d "$out/rocprofv3" -o run -- "${voxtrace[@]}" render "${scene[@]}" --structure bvh --rays ao \
        --repeats 0 --device "$device" -o "$out/rocprof-render"
    csv=$(find "$out/rocprofv3" -name "*counter_collection.csv" | head -1)
    [[ -n $csv ]] && step validate-rocprof 600 "${voxtrace[@]}" validate "${scene[@]}" --structure bvh \
        --rays ao --device "$device" --profile "$csv" --profile-format rocprof -o "$out/validate-rocprof"
else
    skip profile "neither ncu nor rocprofv3 on PATH"
fi

echo "== summary ($out)"
printf '%s\n' "${summary[@]}" | tee "$out/summary.txt"
exit $failed
