#!/usr/bin/env bash
# Two device-machine measurements in one background job, so that they outlive the device tool's 10-minute calls:
# 1. issue 17 item 5: a jax.profiler trace of a 2-member GA-TAC population's iterations 3-4 (cpu preset), with
#    XLA's optimised HLO of the population iteration, summarised by experiments/trace_summary.py by kernel kind
#    and by model op;
# 2. issue 23 item 3: `bench env` at batch 16 384 with the random_urdfs meshes in 8 mesh slots, and the
#    procedural training shapes in their primitive slots on the same card, without a camera and with 56 x 56.
# Carry .wheels and .devcache (the grasp-set cache in .devcache/objects, the 500 OBJs in .devcache/meshes).
# Usage (repo root, device machine):
#   bash experiments/gpu_profile.sh start LOGDIR [STEPS]  # returns at once
#   bash experiments/gpu_profile.sh poll LOGDIR OUTDIR S   # waits up to S seconds for the end, then copies
# STEPS: all (the default), profile (step 1 alone) or bench (step 2 alone; CAMERAS='none,56x56' by default, the
# mesh rows' cameras; the primitive rows always take both).
set -uo pipefail
cmd=${1:?start or poll}
logs=${2:?LOGDIR}
meshes=.devcache/meshes/random_urdfs_500-999
source experiments/device_job.sh
case $cmd in
start)
  steps=${3:-all}
  case $steps in all|profile|bench) ;; *) echo "error: STEPS must be all, profile or bench, not $steps"; exit 2;; esac
  prepare_job "$logs"
  setsid nohup bash -c "
    [ $steps = bench ] || {
    XLA_FLAGS='--xla_dump_to=$logs/hlo --xla_dump_hlo_as_text --xla_dump_hlo_module_re=.*population_iteration.*' \
      timeout 600 /usr/bin/time -v python3 -m gatac_jax.sweep --algo tac --q 1.5,2.0 --seeds 0 --updates 411 \
      --eval-every 0 --no-table --no-progress --vectorise yes --profile $logs/trace --out runs/profile \
      > $logs/profile.log 2>&1
    echo profile exit \$? >> $logs/status
    hlo=\$(ls -S $logs/hlo/*after_optimizations.txt 2>/dev/null | head -1)
    python3 experiments/trace_summary.py $logs/trace --top 40 --by-kind > $logs/trace_kinds.txt 2>&1
    python3 experiments/trace_summary.py $logs/trace --top 40 > $logs/trace_names.txt 2>&1
    [ -n \"\$hlo\" ] && python3 experiments/trace_summary.py $logs/trace --top 40 --hlo \$hlo > $logs/trace_ops.txt 2>&1
    }
    [ $steps = profile ] || for row in 'train none,56x56' 'mesh ${CAMERAS:-none,56x56}'; do
      set -- \$row
      case \$1 in mesh) objects=\"--objects $meshes --scale 0.015\";; *) objects='--objects train';; esac
      timeout 600 /usr/bin/time -v python3 -m gatac_jax.bench env --batch 16384 --steps 10 --camera \$2 \$objects \
        --json $logs/bench_env_\$1.json > $logs/bench_\$1.log 2>&1
      echo bench \$1 exit \$? >> $logs/status
    done
    echo all done >> $logs/status" > /dev/null 2>&1 &
  echo started
  ;;
poll)
  out=${3:?OUTDIR}
  wait_for_status "$logs" "all done" "${4:?seconds}"
  # the logs, summaries and benchmark rows in one archive; the HLO and the trace apart (the larger files)
  tar czf "$out/profile_results.tgz" --exclude=trace --exclude=hlo "$logs"
  hlo=$(ls -S "$logs"/hlo/*after_optimizations.txt 2>/dev/null | head -1)
  [ -n "$hlo" ] && gzip -c "$hlo" > "$out/population_iteration_after_optimizations.txt.gz"
  trace=$(find "$logs/trace" -name "*.trace.json.gz" 2>/dev/null | head -1)
  [ -n "$trace" ] && cp "$trace" "$out/population_trace.json.gz"
  ls -la "$out"
  ;;
esac
