#!/usr/bin/env bash
# Population throughput on the device machine (issue 17): the cpu preset's first ITERATIONS iterations (the warm-up
# and ITERATIONS - 1 with updates) for one member alone, then for the 15 members of Table 1's GA-TAC columns
# (q 1.0, 1.2, 1.5, 1.8, 2.0 x seeds 0, 1, 2) in one vmapped program, the second with a jax.profiler trace of two
# of its iterations. Per-iteration wall times land in each member's timing.csv; this copies them (one file per run),
# the logs and the trace to OUTDIR.
# Usage (repo root, device machine): bash experiments/gpu_sweep.sh OUTDIR [ITERATIONS (default 4)] [SWEEP_ARGS...]
set -uo pipefail
out=${1:?OUTDIR}
iterations=${2:-4}
shift $(( $# < 2 ? $# : 2 ))
mkdir -p "$out"
source experiments/device_setup.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
python3 -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())"
updates=$(python3 -c "from gatac_jax.training.config import TrainConfig; print(($iterations - 1) * TrainConfig().updates_per_iteration)")
common=(--algo tac --updates "$updates" --eval-every 0 --no-table --no-progress --vectorise yes "$@")
copy_timings() {  # NAME: every member's timing.csv so far, in one file (a call cut short keeps what was measured;
  # the device tool returns only a few files per call, so one per member would be cut)
  for m in runs/"$1"/*/; do echo "== $(basename "$m")"; cat "$m/timing.csv" 2>/dev/null; done > "$out/$1.timings.txt"
}
run() {  # NAME SWEEP_ARGS...
  local name=$1; shift
  ( while sleep 10; do copy_timings "$name"; done ) &
  local copier=$!
  /usr/bin/time -v python3 -m gatac_jax.sweep "${common[@]}" --out "runs/$name" "$@" > "$out/$name.log" 2>&1
  echo "$name: exit $?"
  kill "$copier"; copy_timings "$name"
  grep -h "compiled\|Maximum resident\|Elapsed" "$out/$name.log"
}
run solo --q 1.5 --seeds 0
run pop15 --q 1.0,1.2,1.5,1.8,2.0 --seeds 0,1,2 --profile "$out/trace_pop15"
nvidia-smi --query-gpu=memory.used --format=csv
