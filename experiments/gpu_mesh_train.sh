#!/usr/bin/env bash
# Issue 23 item 6 on the device machine, in the background so that it outlives the device tool's 10-minute calls:
# two default-size (cpu preset) GA-TAC runs side by side, one on the procedural training shapes plus random_urdfs
# 500-899 in one batch (`--objects train,DIR`), one on the procedural shapes alone (the default), then both
# evaluated on the YCB proxies (30 episodes x 3 seeds) and on the held-out random_urdfs 900-999 (EPISODES per
# mesh x 3 seeds). The split is by file number: 500-899 train, 900-999 held out (000-499 stay untouched).
# Carry .wheels and .devcache (the grasp-set cache in .devcache/objects, the 500 OBJs in .devcache/meshes).
# Usage (repo root, device machine):
#   bash experiments/gpu_mesh_train.sh start LOGDIR [SEED]   # returns at once
#   bash experiments/gpu_mesh_train.sh poll LOGDIR OUTDIR S   # waits up to S seconds for the end, then copies
set -uo pipefail
cmd=${1:?start or poll}
logs=${2:?LOGDIR}
meshes=$PWD/.devcache/meshes/random_urdfs_500-999
source experiments/device_job.sh
case $cmd in
start)
  seed=${3:-0}
  prepare_job "$logs"
  split=/tmp/random_urdfs_split
  mkdir -p $split/train_500-899 $split/heldout_900-999
  for f in "$meshes"/*.obj; do
    n=$(basename "$f" .obj)
    [ $((10#$n)) -lt 900 ] && ln -sf "$f" $split/train_500-899/ || ln -sf "$f" $split/heldout_900-999/
  done
  ls $split/train_500-899 | wc -l > "$logs/split.txt"; ls $split/heldout_900-999 | wc -l >> "$logs/split.txt"
  common=(--seed "$seed" --eval-every 0 --no-progress)
  evaluate=(--num-envs 270)
  # Each run is evaluated as soon as it ends, so that one run's failure does not cost the other's results.
  chain() {  # chain NAME TRAIN_ARGS...: train, then evaluate on the YCB proxies and on the held-out meshes
    local name=$1; shift
    echo "/usr/bin/time -v python3 -m gatac_jax.train ${common[*]} $* --out runs/$name > $logs/train_$name.log 2>&1
      echo $name train exit \$? >> $logs/status
      python3 -m gatac_jax.evaluate --checkpoint runs/$name ${evaluate[*]} --json $logs/eval_ycb_$name.json \
        > $logs/eval_ycb_$name.log 2>&1; echo $name eval ycb exit \$? >> $logs/status
      python3 -m gatac_jax.evaluate --checkpoint runs/$name ${evaluate[*]} --episodes ${EPISODES:-10} \
        --objects $split/heldout_900-999 --scale 0.015 --json $logs/eval_heldout_$name.json \
        > $logs/eval_heldout_$name.log 2>&1; echo $name eval heldout exit \$? >> $logs/status"
  }
  setsid nohup bash -c "
    ( export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45; $(chain mesh --objects train,$split/train_500-899 --scale 0.015) ) &
    ( export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3; $(chain default) ) &
    wait
    echo all done >> $logs/status" > /dev/null 2>&1 &
  echo started
  ;;
poll)
  out=${3:?OUTDIR}
  wait_for_status "$logs" "all done" "${4:?seconds}"
  tar czf "$out/mesh_train_results.tgz" "$logs" \
    $(ls runs/{mesh,default}/{metrics.csv,timing.csv,config.json} 2>/dev/null)
  cat "$logs"/eval_*.log 2>/dev/null | grep -E "overall|^object" 
  ls -la "$out"
  ;;
esac
