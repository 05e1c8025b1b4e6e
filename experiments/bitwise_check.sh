#!/usr/bin/env bash
# Does a change leave the default run's numbers as they were? Trains the first ITERATIONS iterations of the default
# run (seed 0, no evaluation) with the code of two commits, one after the other, and compares their metrics.csv
# byte for byte (timing.csv, the wall-clock columns, is left out). Exit 0: identical; 1: they differ (the diff is
# printed). Run from the repo root with the project's virtual environment in .venv.
# Usage: bash experiments/bitwise_check.sh REF_A REF_B [ITERATIONS (default 3)]
set -euo pipefail
ref_a=${1:?REF_A}
ref_b=${2:?REF_B}
iterations=${3:-3}
root=$(pwd)
work=$(mktemp -d)
trap 'git -C "$root" worktree remove --force "$work/a" 2>/dev/null; git -C "$root" worktree remove --force "$work/b" 2>/dev/null; rm -rf "$work"' EXIT
for side in a b; do
  ref=$ref_a; [ "$side" = b ] && ref=$ref_b
  git -C "$root" worktree add -q --detach "$work/$side" "$ref"
  # The first iteration is a warm-up without updates; each later one runs the run's updates per iteration.
  updates=$(PYTHONPATH="$work/$side/src" "$root/.venv/bin/python" -c \
    "from gatac_jax.training.config import TrainConfig; print(($iterations - 1) * TrainConfig().updates_per_iteration)")
  PYTHONPATH="$work/$side/src" "$root/.venv/bin/python" -m gatac_jax.train --updates "$updates" --eval-every 0 \
    --no-progress --out "$work/run_$side" > "$work/$side.log" 2>&1 || { cat "$work/$side.log"; exit 2; }
done
if cmp -s "$work/run_a/metrics.csv" "$work/run_b/metrics.csv"; then
  echo "identical: $iterations iterations of metrics.csv, $ref_a and $ref_b"
else
  diff "$work/run_a/metrics.csv" "$work/run_b/metrics.csv" || true
  exit 1
fi
