#!/usr/bin/env bash
# GPU training run for the device machine (no network there): installs the carried wheels (.wheels/), then trains
# GA-TAC (q = 1.5) for SECONDS of wall time, evaluating on YCB every 2 iterations, and benchmarks the mixed-object
# env if time is left. TRAIN_ARGS are passed to `python -m gatac_jax.train` (default: --preset paper).
# Usage (from the repo root, on the device machine): bash experiments/gpu_train.sh OUTDIR [SECONDS [TRAIN_ARGS...]]
# (BENCH_ENV=0 skips the env benchmark; the run folder is $GPU_RUN, default runs/gpu, which a later call on the
# same warm machine can continue with --resume.)
set -uo pipefail
out=${1:-${OUT:-/tmp/out}}
seconds=${2:-400}
shift $(( $# < 2 ? $# : 2 ))
train_args=("$@")
[ ${#train_args[@]} -eq 0 ] && train_args=(--preset paper)
run=${GPU_RUN:-runs/gpu}
mkdir -p "$out"
source experiments/device_setup.sh
python3 -c "import matplotlib" 2>/dev/null || echo "matplotlib missing: no learning-curve PNG"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
# SIGINT ends the run cleanly between or inside iterations; metrics.csv is flushed after every iteration.
timeout -s INT "$seconds" python3 -m gatac_jax.train --no-progress --eval-every 2 --checkpoint-every 100000 \
  --out "$run" "${train_args[@]}" >> "$out/train_gpu.log" 2>&1
cp "$run/metrics.csv" "$out/metrics_gpu.csv" 2>/dev/null
cp "$run/timing.csv" "$out/timing_gpu.csv" 2>/dev/null
[ "${BENCH_ENV:-1}" = 1 ] && timeout 150 python3 -m gatac_jax.bench env --batch 16384 --camera none --steps 10 --objects train \
  --json "$out/bench_env_gpu_train.json" > "$out/bench_env_train.log" 2>&1
nvidia-smi --query-gpu=memory.used --format=csv
