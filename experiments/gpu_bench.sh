#!/usr/bin/env bash
# GPU benchmark run for the device machine (no network there): installs the carried wheels (.wheels/, downloaded on
# the workstation with `pip download --no-deps` for cp312 manylinux), then runs the env benchmark at large batches.
# Usage (from the repo root, on the device machine): bash experiments/gpu_bench.sh OUTDIR
set -euo pipefail
out=${1:-${OUT:-/tmp/out}}
mkdir -p "$out"
python3 -m pip install -q --no-deps .wheels/*.whl 2>&1 | tail -2 || true
python3 -m pip install -q --no-deps --no-build-isolation -e . 2>&1 | tail -2 || true
python3 -c "import jax, mujoco; from mujoco import mjx; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
python3 -m gatac_jax.bench env --batch "${BATCHES:-1024,4096,16384}" --steps "${STEPS:-10}" --json "$out/bench_env_gpu.json"
