#!/usr/bin/env bash
# The paper preset's learner update on the device machine: timed rows, a jax.profiler trace with its summary by
# kind of kernel, and XLA's optimised HLO of the profiled program, so that each fusion in the trace can be read
# back to the ops it holds (grep its name in the .txt). Carry .wheels (and .devcache, unused here).
# Usage (repo root, on the device machine): bash experiments/gpu_update_profile.sh OUTDIR [bench update flags...]
# e.g. bash experiments/gpu_update_profile.sh "$OUT" --precision bf16
set -uo pipefail
out=${1:?usage: gpu_update_profile.sh OUTDIR [flags]}
shift
source experiments/device_setup.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
dump=/tmp/xla_dump trace=/tmp/update_trace
rm -rf "$dump" "$trace"
XLA_FLAGS="--xla_dump_to=$dump --xla_dump_hlo_as_text --xla_dump_hlo_module_re=.*jit_run.*" \
  python3 -m gatac_jax.bench update --preset paper --batch 256 --steps 20 --profile "$trace" --json "$out/update.json" "$@"
python3 experiments/trace_summary.py "$trace" --top 40 --by-kind > "$out/trace_kinds.txt"
python3 experiments/trace_summary.py "$trace" --top 60 > "$out/trace_names.txt"
cp "$(ls "$trace"/*/plugins/profile/*/*.trace.json.gz | head -1)" "$out/trace.json.gz"
# The optimised module of the timed program (the largest "after optimizations" dump), compressed.
hlo=$(ls -S "$dump"/*jit_run*after_optimizations.txt 2>/dev/null | head -1)
[ -n "$hlo" ] && gzip -c "$hlo" > "$out/jit_run_after_optimizations.txt.gz" \
  && python3 experiments/trace_summary.py "$trace" --top 40 --hlo "$hlo" > "$out/trace_ops.txt"
ls -la "$out"
