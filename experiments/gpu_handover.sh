#!/usr/bin/env bash
# Table 2 on one GPU (issue 18): the handover benchmark, 144 scenes per YCB proxy x 3 evaluation seeds, one column
# per process, so that a call cut short still returns the columns that finished. Each column's JSON, markdown and
# log go to /tmp/hw/, which is tarred into OUTDIR/handover.tgz after every column.
# Columns are "VARIANT:NAME" with VARIANT hold or wo-hold and NAME "expert" or a run folder under RUNS (carry runs
# slimmed by experiments/slim_checkpoint.py: without buffers a checkpoint is ~8 MB). Usage (repo root, device):
#   COLS="hold:expert hold:tac-q1.5-seed0" RUNS=.p16 BUDGET=570 bash experiments/gpu_handover.sh OUTDIR
# BUDGET (s) bounds the whole call; a column that would start with under 60 s left is skipped.
set -u
out_dir=${1:?OUTDIR}
start=$(date +%s); budget=${BUDGET:-570}; runs=${RUNS:-.p16}
[ -d "$runs/devcache" ] && rm -rf .devcache && cp -r "$runs/devcache" .devcache
source experiments/device_setup.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
python3 -c "import jax, flax, optax, mujoco
print(jax.__version__, flax.__version__, optax.__version__, mujoco.__version__, jax.devices())"
mkdir -p /tmp/hw
for vc in ${COLS:?COLS}; do
  v=${vc%%:*}; c=${vc#*:}; left=$(( budget - ($(date +%s) - start) ))
  [ $left -lt 60 ] && { echo "skip $vc: ${left}s left"; continue; }
  if [ "$c" = expert ]; then what="--expert"; else what="--checkpoint $runs/$c"; fi
  echo "== $vc (limit ${left}s) $(date -u +%H:%M:%S)"
  /usr/bin/time -f "wall %e s" timeout $left python3 -m gatac_jax.evaluate --benchmark handover --variant $v $what \
    --seeds 3 --num-envs 1296 --json /tmp/hw/${v}_$c.json --markdown /tmp/hw/${v}_$c.md > /tmp/hw/${v}_$c.log 2>&1
  echo "rc $?"; grep -v "Warn\|\*\*\*\|Very slow\|slow_op" /tmp/hw/${v}_$c.log | tail -14
  tar czf "$out_dir/handover.tgz" -C /tmp hw
done
