#!/usr/bin/env bash
# The paper's Table 1 sweep: GA-TAC at q in {1.0, 1.2, 1.5, 1.8, 2.0} plus GA-DDPG, 3 seeds each, then one
# evaluation table (30 episodes x 3 eval seeds per YCB proxy and run). Runs one after another; every run after
# the first of each algorithm reuses the compiled iteration (q enters as a traced value). Every algorithm trains
# the default learner (docs/learner.md: GA-DDPG's network plus the dense grasp head), so the table compares the
# losses alone; GA-DDPG's own network is --no-normalise --no-goal-conditioned --dense-radius 0.
# Usage: bash experiments/q_sweep.sh [OUTDIR] [extra train args, e.g. --preset paper]
# The first run of each algorithm also writes a jax.profiler trace of two iterations to OUTDIR/profile-*.
set -euo pipefail
out=${1:-runs/sweep}
shift || true
python=${PYTHON:-.venv/bin/python}
runs=()
for seed in 0 1 2; do
  for algo_q in ddpg tac:1.0 tac:1.2 tac:1.5 tac:1.8 tac:2.0; do
    algo=${algo_q%%:*}
    q=${algo_q#*:}; [ "$q" = "$algo" ] && q=1.5
    name=$algo$([ "$algo" = tac ] && echo "-q$q")-seed$seed
    profile=()
    [ "$seed" = 0 ] && { [ "$algo" = ddpg ] || [ "$q" = 1.0 ]; } && profile=(--profile "$out/profile-$name")
    resume=()
    [ -d "$out/$name/checkpoints" ] && resume=(--resume)
    "$python" -m gatac_jax.train --algo "$algo" --q "$q" --seed "$seed" --out "$out/$name" --no-progress \
      "${profile[@]}" "${resume[@]}" "$@"
    runs+=("$out/$name")
  done
done
"$python" -m gatac_jax.evaluate --checkpoint "${runs[@]}" --json "$out/table.json" --csv "$out/table.csv" \
  --markdown "$out/table.md"
