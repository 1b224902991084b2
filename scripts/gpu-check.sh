#!/usr/bin/env bash
# The first-GPU check: measured against simulated figures in one run of under 8 minutes.
#
#   scripts/gpu-check.sh [OUT_DIR]          (default: gpu-check)
#
# Written for the machine it will meet: one NVIDIA H100, Python 3.12, no network, the NVIDIA
# driver (with its OpenCL ICD) and CUDA (ptxas, ncu) present.  Its image already holds numpy,
# numba, llvmlite, scipy, scikit-image, pyarrow, matplotlib, psutil, tqdm, cuda-bindings and
# cuda-pathfinder (as last read on 2026-11-17; README: "Checking on a GPU").  What travels with
# the checkout is made here first by scripts/gpu-wheels.sh, in gpu-wheels/ (git-ignored): the
# wheels the image lacks (pyopencl, pytools, platformdirs, siphash24, trimesh), installed into a
# folder of the scratch directory put on PYTHONPATH, and the PTX of every kernel the check runs,
# since the GPU machine has no clang.  No PoCL travels: validate's traced kernel (the simulator's
# input) runs on OpenCL's default device, there NVIDIA's OpenCL on the GPU; where the driver's
# ICD is not registered in /etc/OpenCL/vendors, the check registers libnvidia-opencl.so.1 itself
# (OCL_ICD_VENDORS).  Where an import still fails, the validate steps fail and say so, and the
# first two still stand.
#
# The whole run is under a hard `timeout` (470 s), each step under its own.  OUT_DIR ends up
# with at most 8 files (README: "Checking on a GPU"):
#
#   device.txt       GPU, driver, CUDA, ptxas and ncu versions, Python and its packages, OpenCL devices
#   probe-check.txt  the synthetic kernel of known divergence: its probe histogram against the
#                    exact expectation (traversal/probe_check.py); the step fails unless exact
#   ncu.csv          Nsight Compute's raw page (CSV only, from its report) of the CUDA path's
#                    BVH AO run: the vx_secondary launches
#   validate.md      `validate --backend cuda`: BVH, KD tree, octree; primary and AO rays;
#   validate.json    320 x 176, 4 AO samples, ncu.csv imported
#   summary.md       measured against simulated efficiency per block, every run
#   gpu-check.log    every step's output, and the step table: PASS / FAIL / SKIP
#
# The exit status is 0 only if every step passed.
set -uo pipefail

if [[ -z ${VOXTRACE_CHECK_INNER:-} ]]; then
    export VOXTRACE_CHECK_INNER=1
    exec timeout --kill-after=10 470 bash "$0" "$@"
fi

here=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-gpu-check}
mkdir -p "$out"
out=$(cd "$out" && pwd)
scratch=$(mktemp -d "${TMPDIR:-/tmp}/vx-gpu-check.XXXXXX")
trap 'rm -rf "$scratch"' EXIT
exec > >(tee "$out/gpu-check.log") 2>&1
cd "$here"
wheels=${VOXTRACE_WHEELS:-$here/gpu-wheels}
export PYTHONPATH=$here NUMBA_CACHE_DIR=$scratch/numba POCL_CACHE_DIR=$scratch/pocl VOXTRACE_PTX_DIR=$wheels/ptx
python=${VOXTRACE_PYTHON:-python3}
frame=(builtin:room --res 128 --width 320 --height 176 --spp 4 --repeats 1)
declare -a table=()
failed=0

step() {  # step NAME LIMIT CMD...: run one step under its own timeout, record the outcome, return its status
    local name=$1 limit=$2
    shift 2
    echo "== $name ($(date -u +%T)): $*"
    if timeout "$limit" "$@"; then
        table+=("PASS  $name")
    else
        local rc=$?
        table+=("FAIL  $name (exit $rc)")
        failed=1
        return $rc
    fi
}

skip() { table+=("SKIP  $1 ($2)"); failed=1; echo "== $1 skipped: $2"; }

echo "== voxtrace GPU check, $(date -u +%FT%TZ), commit $(git rev-parse --short HEAD 2>/dev/null)"

# The wheels the image lacks, into a folder of the scratch directory, ahead of the system's packages.
if compgen -G "$wheels/*.whl" >/dev/null; then
    if step wheels 60 "$python" -m pip install -q --no-index --no-deps --no-compile --target "$scratch/site" \
        "$wheels"/*.whl
    then
        export PYTHONPATH=$PYTHONPATH:$scratch/site
    fi
else
    skip wheels "no $wheels/*.whl: run scripts/gpu-wheels.sh where the package index is reachable"
fi

# NVIDIA's OpenCL for the traced kernel: pyopencl's ICD loader reads /etc/OpenCL/vendors, which a
# container's driver mount may leave out; then the driver's library is registered here.
if [[ -z ${OCL_ICD_VENDORS:-} ]] && ! compgen -G "/etc/OpenCL/vendors/*.icd" >/dev/null; then
    nvcl=$( { ldconfig -p 2>/dev/null | awk '/libnvidia-opencl\.so\.1 /{print $NF}'
              ls /usr/lib/x86_64-linux-gnu/libnvidia-opencl.so.1 /usr/lib64/libnvidia-opencl.so.1 \
                 /usr/local/nvidia/lib64/libnvidia-opencl.so.1 2>/dev/null; } | head -1)
    if [[ -n $nvcl ]]; then
        mkdir -p "$scratch/icd" && echo "$nvcl" > "$scratch/icd/nvidia.icd"
        export OCL_ICD_VENDORS=$scratch/icd
        echo "== no /etc/OpenCL/vendors/*.icd: NVIDIA's OpenCL registered from $nvcl"
    fi
fi

{
    command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm \
        --format=csv && nvidia-smi | head -4
    command -v ptxas >/dev/null && ptxas --version | tail -1
    command -v ncu >/dev/null && ncu --version | tail -1
    "$python" --version
    "$python" -m pip list 2>/dev/null |
        grep -Ei "^(numpy|numba|llvmlite|pyarrow|pyopencl|pocl|pytools|platformdirs|siphash24|trimesh|scipy|scikit-image|cuda)"
    timeout 30 "$python" -c "from traversal.devices import choose_device, list_devices
try:
    print('OpenCL devices:', '; '.join(f'{d.label} ({d.kind}, {d.version})' for d in list_devices()))
    print('traced kernel on:', choose_device()[1].label)
except Exception as err:
    print('OpenCL:', err)"
    ls "$wheels"/ptx 2>/dev/null | wc -l | sed 's/$/ PTX files made ahead/'
} > "$out/device.txt" 2>&1
cat "$out/device.txt"

if command -v nvidia-smi >/dev/null && "$python" -c "import cuda.bindings.driver" 2>/dev/null; then
    if [[ -f $wheels/ptx/probe_check.ptx ]]; then
        step probe-check 45 bash -c '"$1" -m traversal.probe_check run "$2" > "$3"; rc=$?; cat "$3"; exit $rc' \
            _ "$python" "$wheels/ptx/probe_check.ptx" "$out/probe-check.txt"
    else
        skip probe-check "no $wheels/ptx/probe_check.ptx (scripts/gpu-wheels.sh makes it)"
    fi
    if command -v ncu >/dev/null; then
        # Only the plain kernels of one AO frame; the report's raw page as CSV, nothing else.
        cat > "$scratch/capture.py" <<'PY'
from accel.builders.trees import build_tree
from experiments.scene_input import resolve_scene
from traversal.camera import make_view
from traversal.cuda import CudaTracer

src = resolve_scene("builtin:room", 128)
view = make_view(src.scene, src.grid.grid_to_world, src.grid.dims, 320, 176)
CudaTracer(build_tree(src.grid, "bvh")).trace(view, "ao", spp=4, repeats=1)
PY
        step ncu 120 bash -c 'ncu --target-processes all -k "regex:^vx_secondary$" --force-overwrite \
            --metrics smsp__thread_inst_executed_per_inst_executed.ratio,l1tex__t_sector_hit_rate.pct,lts__t_sector_hit_rate.pct \
            --export "$2/capture" "$1" "$2/capture.py" &&
            ncu --import "$2/capture.ncu-rep" --csv --page raw > "$3"' _ "$python" "$scratch" "$out/ncu.csv"
    else
        skip ncu "ncu is not on PATH"
    fi
    profile=()
    [[ -s $out/ncu.csv ]] && profile=(--profile "$out/ncu.csv" --profile-format ncu)
    step validate 220 "$python" -m experiments.cli validate "${frame[@]}" --structure bvh --structure kd \
        --structure octree --rays primary --rays ao --backend cuda --device 0 "${profile[@]}" -o "$scratch/validate"
    for f in validate.md validate.json; do
        [[ -f $scratch/validate/$f ]] && cp "$scratch/validate/$f" "$out/"
    done
    if [[ -f $out/validate.json ]]; then
        step summary 20 bash -c '"$1" -c "import json, sys
from experiments.measured_vs_simulated import summary_table
sys.stdout.write(summary_table(json.load(open(sys.argv[1]))))" "$2" > "$3" && cat "$3"' \
            _ "$python" "$out/validate.json" "$out/summary.md"
    else
        skip summary "validate wrote no validate.json"
    fi
else
    skip probe-check "no nvidia-smi, or cuda-bindings does not import"
    skip ncu "no GPU"
    skip validate "no GPU"
    skip summary "no GPU"
fi

echo "== steps ($out)"
printf '%s\n' "${table[@]}"
exit $failed
