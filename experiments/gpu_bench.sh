#!/usr/bin/env bash
# GPU benchmark run for the device machine (no network there): installs the carried wheels (.wheels/, downloaded on
# the workstation with `pip download --no-deps` for cp312 manylinux), then runs the env benchmark at large batches.
# Usage (from the repo root, on the device machine): bash experiments/gpu_bench.sh OUTDIR
set -euo pipefail
out=${1:-${OUT:-/tmp/out}}
mkdir -p "$out"
# Install only what the image lacks: its own packages (numpy, scipy, typing_extensions, ...) stay as they are.
for whl in .wheels/*.whl; do
  name=$(basename "$whl" | cut -d- -f1)
  python3 -m pip show -q "$name" >/dev/null 2>&1 || python3 -m pip install -q --no-deps "$whl" 2>&1 | tail -1
done
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"  # no install needed: the package runs from the tree
python3 -c "import jax, mujoco; from mujoco import mjx; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
# Each row compiles anew (~30-60 s on an H100): keep the list short enough for one 10-minute call.
python3 -m gatac_jax.bench update --preset paper --batch 256 --steps 20 --json "$out/bench_update_gpu_paper.json"
python3 -m gatac_jax.bench update --preset cpu --batch 256 --steps 20 --json "$out/bench_update_gpu_cpu.json"
python3 -m gatac_jax.bench env --batch 16384 --camera none,56x56 --steps 10 --json "$out/bench_env_gpu_box.json"
python3 -m gatac_jax.bench env --batch 16384 --camera none,56x56 --steps 10 --objects train \
  --json "$out/bench_env_gpu_train.json"
python3 -m gatac_jax.bench env --batch 4096 --camera 112x112 --steps 10 --objects train \
  --json "$out/bench_env_gpu_train_112.json"
