#!/usr/bin/env bash
# One-command GPU check: on a Linux machine with an NVIDIA GPU and its driver, run
# `voxtrace validate` on one built-in scene for BVH, KD tree and octree with primary and AO
# rays, and leave the table and every log in one folder.  Installs nothing from the network:
# run it from a checkout where `pip install -e ".[test]"` has been done (or set VOXTRACE_PYTHON).
#
#   scripts/gpu-check.sh [OUT_DIR]          (default: gpu-check-YYYYmmdd-HHMMSS)
#
# The NVIDIA OpenCL ICD is used where the system registered it (/etc/OpenCL/vendors); otherwise
# the script looks for libnvidia-opencl.so.1 and registers it for this run only, through
# OCL_ICD_VENDORS.  If Nsight Compute (ncu) is on PATH, the BVH's AO run (both passes) is also
# profiled and its counters compared with the simulation in validate-bvh-ncu/.  Whether ncu
# profiles OpenCL kernels has not been checked on hardware.
set -euo pipefail

here=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-gpu-check-$(date +%Y%m%d-%H%M%S)}
mkdir -p "$out"
out=$(cd "$out" && pwd)
log="$out/gpu-check.log"
exec > >(tee -a "$log") 2>&1
python=${VOXTRACE_PYTHON:-python3}
voxtrace=("$python" -m experiments.cli)
cd "$here"

echo "== voxtrace GPU check, $(date -u +%FT%TZ), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv \
    | tee "$out/nvidia-smi.csv" || echo "nvidia-smi not found: is the NVIDIA driver installed?"

if ! ls /etc/OpenCL/vendors/*nvidia*.icd >/dev/null 2>&1; then
    lib=$(ldconfig -p 2>/dev/null | awk '/libnvidia-opencl\.so\.1/ {print $NF; exit}')
    for d in /usr/lib/x86_64-linux-gnu /usr/lib64 /usr/lib /usr/local/nvidia/lib64; do
        [[ -z $lib && -e $d/libnvidia-opencl.so.1 ]] && lib=$d/libnvidia-opencl.so.1
    done
    if [[ -n $lib ]]; then
        mkdir -p "$out/icd"
        echo "$lib" > "$out/icd/nvidia.icd"
        export OCL_ICD_VENDORS="$out/icd"
        echo "registered the NVIDIA OpenCL ICD for this run: $lib"
    else
        echo "no NVIDIA OpenCL ICD found (no /etc/OpenCL/vendors/*nvidia*.icd, no libnvidia-opencl.so.1)"
    fi
fi

"${voxtrace[@]}" devices | tee "$out/devices.txt"
device=${VOXTRACE_DEVICE:-NVIDIA}

profile=()
if command -v ncu >/dev/null; then
    echo "== Nsight Compute capture"
    timeout 180 ncu --csv --page details --target-processes all \
        --metrics smsp__thread_inst_executed_per_inst_executed.ratio,l1tex__t_sector_hit_rate.pct,lts__t_sector_hit_rate.pct \
        "${voxtrace[@]}" render builtin:room --res 256 --structure bvh --rays ao --spp 8 --width 640 --height 360 \
        --repeats 0 --device "$device" -o "$out/ncu-render" > "$out/ncu.csv" || echo "ncu capture failed (see $log)"
    [[ -s $out/ncu.csv ]] && profile=(--profile "$out/ncu.csv" --profile-format ncu)
fi

echo "== validate"
timeout 360 "${voxtrace[@]}" validate builtin:room --res 256 --width 640 --height 360 --spp 8 \
    --structure bvh --structure kd --structure octree --rays primary --rays ao \
    --device "$device" -o "$out/validate"
if ((${#profile[@]})); then
    # The capture profiled the BVH's kernels: compare it with the BVH only.
    timeout 120 "${voxtrace[@]}" validate builtin:room --res 256 --width 640 --height 360 --spp 8 \
        --structure bvh --rays ao --device "$device" "${profile[@]}" -o "$out/validate-bvh-ncu"
fi
echo "== done: $out/validate/validate.md"
