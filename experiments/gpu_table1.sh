#!/usr/bin/env bash
# Table 1 of the cpu preset on the device machine (issue 17 item 7), in the background so that it outlives the
# device tool's 10-minute calls: GA-TAC's 15 members (q 1.0-2.0 x seeds 0-2) in one vmapped program, GA-DDPG's and
# BC's 3 members in two more, the three side by side, each member evaluated at its end (30 episodes x 3 evaluation
# seeds per YCB proxy); then a resumed sweep of all three, which trains nothing more, writes the whole table. Each step's log and the results so far land in LOGDIR; `poll` copies them, packed
# as one archive (the tool returns only a few files), to OUTDIR. (A population's profile: experiments/gpu_profile.sh.)
# Usage (repo root, device machine):
#   bash experiments/gpu_table1.sh start LOGDIR          # returns at once; the sweep runs on under setsid
#   bash experiments/gpu_table1.sh poll LOGDIR OUTDIR S   # waits up to S seconds for the end, then copies
set -uo pipefail
cmd=${1:?start or poll}
logs=${2:?LOGDIR}
# No evaluation during training (--eval-every 0): each member is evaluated once, at its end, on 270 envs per batch,
# i.e. one batch per evaluation seed (9 objects x 30 episodes).
sweep=(--q 1.0,1.2,1.5,1.8,2.0 --seeds 0,1,2 --no-progress --vectorise yes --eval-every 0 --table-num-envs 270
       --out runs/table1)
source experiments/device_job.sh
case $cmd in
start)
  prepare_job "$logs"
  # The three populations run side by side: their compiles (minutes of host CPU each) overlap on the machine's
  # cores, and their small kernels share the card. Each process takes a fixed share of the GPU memory instead of
  # JAX's default 75 %, which would leave the others none (the shares fit an H100's 80 GB as well as an H200).
  setsid nohup bash -c "
    for algo in tac ddpg bc; do
      case \$algo in tac) fraction=0.55;; *) fraction=0.18;; esac
      XLA_PYTHON_CLIENT_MEM_FRACTION=\$fraction /usr/bin/time -v python3 -m gatac_jax.sweep --algo \$algo ${sweep[*]} \
        > $logs/\$algo.log 2>&1 && echo \$algo exit 0 >> $logs/status || echo \$algo exit \$? >> $logs/status &
    done
    wait
    python3 -m gatac_jax.sweep --algo tac,ddpg,bc --resume ${sweep[*]} > $logs/all.log 2>&1; echo all exit \$? >> $logs/status
    nvidia-smi --query-gpu=memory.used --format=csv >> $logs/gpu.txt" > /dev/null 2>&1 &
  echo started
  ;;
poll)
  out=${3:?OUTDIR}
  wait_for_status "$logs" "all exit" "${4:?seconds}"
  # the members' small files: metrics, timings, configs, evaluations, and the table
  tar czf "$out/table1_results.tgz" "$logs" $(ls runs/table1/table1.* runs/table1/success_vs_q.png \
    runs/table1/*/{metrics.csv,timing.csv,config.json,table_eval.json} 2>/dev/null)
  ls -la "$out"
  ;;
esac
