#!/usr/bin/env bash
# Screens training variants on one GPU: every line "NAME TRAIN_ARGS..." of VARIANTS_FILE trains in its own process,
# all at once (the cpu preset is small enough that several share the GPU), then each run is evaluated on the YCB
# proxies (EPISODES per proxy, one seed). A screen, not the CPU result: GPU runs are not bit-reproducible, and a
# variant that wins here is then run on the CPU. A run folder left by an earlier call on the same warm machine is
# resumed. Logs, JSON and metrics come back as OUTDIR/screen.tar.gz, also when the call is cut short.
# Variant files written before 2026-12-17 begin every line with the flags of the defaults of then (GA-DDPG's
# network: --no-normalise --no-goal-conditioned --dense-radius 0), so that they still mean what they measured.
# Those written before 2026-12-18 assumed GA-DDPG's critic and TAC's target and bound, the defaults of then; a line of
# theirs without critic flags now runs the new default critic (`--tau 1e-4 --hard-update-interval 3000
# --critic-init-scale none --entropy-in-target --max-std none` gives the old one back).
# Usage (repo root, device machine):
#   bash experiments/gpu_variants.sh OUTDIR VARIANTS_FILE [TRAIN_SECONDS [EPISODES [EVAL_SECONDS]]]
set -uo pipefail
out_dir=${1:?OUTDIR}
variants=${2:?VARIANTS_FILE}
train_seconds=${3:-420}
episodes=${4:-10}
eval_seconds=${5:-120}
out=$(mktemp -d)
mkdir -p "$out_dir"
pack() {
  while read -r name args; do
    [ -n "$name" ] && cp "runs/screen/$name/metrics.csv" "$out/$name.metrics.csv" 2>/dev/null
    [ -n "$name" ] && cp "runs/screen/$name/timing.csv" "$out/$name.timing.csv" 2>/dev/null
  done < "$variants"
  tar -czf "$out_dir/screen.tar.gz" -C "$out" .
}
trap pack EXIT
source experiments/device_setup.sh
export PYTHONUNBUFFERED=1
n=$(grep -c . "$variants")
export XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / $n, 3))")
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
while read -r name args; do
  [ -z "$name" ] && continue
  resume=(); [ -d "runs/screen/$name/checkpoints" ] && resume=(--resume)
  # shellcheck disable=SC2086
  ( timeout -s INT "$train_seconds" python3 -m gatac_jax.train --no-progress --eval-every 0 --checkpoint-every 5 \
      --out "runs/screen/$name" "${resume[@]}" $args > "$out/$name.log" 2>&1
    timeout "$eval_seconds" python3 -m gatac_jax.evaluate --checkpoint "runs/screen/$name" --episodes "$episodes" \
      --seeds 1 --json "$out/$name.json" >> "$out/$name.log" 2>&1 ) < /dev/null &
done < "$variants"
wait
while read -r name args; do
  [ -n "$name" ] && { echo "== $name: $args"; grep -h "compiled\|done:\|overall\|Error" "$out/$name.log"; }
done < "$variants"
