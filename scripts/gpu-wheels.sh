#!/usr/bin/env bash
# Make here, where the package index and clang-19 are, what scripts/gpu-check.sh needs on a GPU
# machine that has neither:
#
#   scripts/gpu-wheels.sh [DIR]        (default: gpu-wheels, git-ignored)
#
#   DIR/*.whl    the wheels the check imports that the machine's image lacks, for CPython 3.12,
#                manylinux x86_64 (about 2 MiB): pyopencl and what it needs beyond the image
#                (pytools, platformdirs, siphash24), and trimesh (the built-in scenes)
#   DIR/ptx/     the PTX of the synthetic probe check and of every kernel `validate --backend cuda`
#                runs at 4 AO samples (traversal.cuda's VOXTRACE_PTX_DIR), made by clang and libclc
#
# The machine's image (as last read on 2026-11-17) already holds numpy, numba,
# llvmlite, scipy, scikit-image, pyarrow, matplotlib, psutil, tqdm, typing-extensions,
# cuda-bindings and cuda-pathfinder, and CUDA's own ptxas, so none of them (nor nvidia-cuda-nvcc)
# travels.  PoCL (pocl-binary-distribution, a 55 MiB wheel) does not travel either: validate's
# traced kernel runs on OpenCL's default device, which there is the GPU itself through NVIDIA's
# OpenCL driver (traversal/devices.py picks PoCL's CPU only where PoCL is installed).
#
# Everything that travels to the GPU machine (checkout and DIR) must stay under 64 MiB; this script
# fails if DIR exceeds 56 MiB.  Versions are those the project is developed against.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
dir=${1:-gpu-wheels}
python=${VOXTRACE_PYTHON:-python3}
budget_mib=56
binary=(pyopencl==2026.1.5 siphash24==1.9)                          # cp312 manylinux wheels
pure=(pytools==2026.1.1 platformdirs==4.14.10 trimesh==5.2.5)        # py3-none-any
mkdir -p "$dir/ptx"
rm -f "$dir"/*.whl                                    # no wheel from an earlier list stays to travel
download() {  # download PLATFORM-OPTIONS... -- SPEC...: one `pip download` per wheel, no dependencies
    local opts=() spec
    while [[ $1 != -- ]]; do opts+=("$1"); shift; done
    shift
    for spec in "$@"; do
        "$python" -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 \
            --implementation cp "${opts[@]}" -d "$dir" "$spec"
    done
}
download --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    -- "${binary[@]}"
download --platform any -- "${pure[@]}"
export PYTHONPATH=$here
"$python" -m traversal.probe_check ptx "$dir/ptx/probe_check.ptx"
"$python" -m traversal.cuda ptx "$dir/ptx" --spp 4
kib=$(du -sk "$dir" | cut -f1)
echo "== $(ls "$dir"/*.whl | wc -l) wheels, $(ls "$dir/ptx" | wc -l) PTX files, $((kib / 1024)) MiB in $dir"
ls -s --block-size=K "$dir"/*.whl
if (( kib > budget_mib * 1024 )); then
    echo "$dir is over $budget_mib MiB: with the checkout it would not fit the GPU machine's 64 MiB" >&2
    exit 1
fi
