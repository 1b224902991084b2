#!/usr/bin/env bash
# Make here, where the package index and clang-19 are, what scripts/gpu-check.sh needs on a GPU
# machine that has neither:
#
#   scripts/gpu-wheels.sh [DIR]        (default: gpu-wheels, git-ignored)
#
#   DIR/*.whl    cuda-bindings and cuda-pathfinder for CPython 3.12, manylinux x86_64 (about 8 MiB)
#   DIR/ptx/     the PTX of the synthetic probe check and of every kernel `validate --backend cuda`
#                runs at 4 AO samples (traversal.cuda's VOXTRACE_PTX_DIR), made by clang and libclc
#
# Everything that travels to the GPU machine (checkout and DIR) must stay under 64 MiB; this script
# fails if DIR exceeds 32 MiB.  The project's other dependencies do not fit: for CPython 3.12 their
# wheels are about 390 MiB (llvmlite 57, PoCL 55, pyarrow 52, scipy 34, numpy 16 MiB ...), so the
# check assumes they are installed there and otherwise fails its validate steps, saying why.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
dir=${1:-gpu-wheels}
python=${VOXTRACE_PYTHON:-python3}
mkdir -p "$dir/ptx"
"$python" -m pip download --quiet --no-deps --only-binary=:all: --dest "$dir" --implementation cp \
    --python-version 3.12 --platform manylinux_2_28_x86_64 --platform manylinux_2_24_x86_64 \
    --platform manylinux2014_x86_64 "cuda-bindings>=13.0,<14" "cuda-pathfinder>=1.1"
export PYTHONPATH=$here
"$python" -m traversal.probe_check ptx "$dir/ptx/probe_check.ptx"
"$python" -m traversal.cuda ptx "$dir/ptx" --spp 4
kib=$(du -sk "$dir" | cut -f1)
echo "== $(ls "$dir"/*.whl | wc -l) wheels, $(ls "$dir/ptx" | wc -l) PTX files, $((kib / 1024)) MiB in $dir"
if (( kib > 32 * 1024 )); then
    echo "$dir is over 32 MiB: with the checkout it would not fit the GPU machine's 64 MiB" >&2
    exit 1
fi
