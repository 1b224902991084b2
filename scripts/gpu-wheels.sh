#!/usr/bin/env bash
# Fetch every wheel the GPU check needs into one folder, on a machine that reaches the package
# index, so that a GPU machine without network access can install from it:
#
#   scripts/gpu-wheels.sh [WHEEL_DIR]        (default: gpu-wheels)
#   # copy WHEEL_DIR and the checkout to the GPU machine, then there:
#   python3 -m venv .venv && .venv/bin/pip install --no-index --find-links WHEEL_DIR -e ".[test,cuda]"
#
# Wheels are for this machine's Python version and platform (run it with the same python3 minor
# version and on x86_64 Linux, as the GPU machine has); set VOXTRACE_PYTHON to pick another interpreter.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
dir=${1:-gpu-wheels}
python=${VOXTRACE_PYTHON:-python3}
mkdir -p "$dir"
# The project's own dependencies with the test and CUDA extras (cuda-bindings, and nvidia-cuda-nvcc
# for ptxas), plus what building the project from its checkout needs.
"$python" -m pip download --dest "$dir" "setuptools>=68" wheel
"$python" -m pip download --dest "$dir" "$here[test,cuda]"
# pip download also leaves the project's own sdist; it is installed from the checkout instead.
rm -f "$dir"/voxtrace-*
echo "== $(ls "$dir" | wc -l) files in $dir for $("$python" --version)"
