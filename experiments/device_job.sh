# Sourced by the device scripts that run one job in the background (gpu_table1.sh, gpu_profile.sh), so that it
# outlives the device tool's 10-minute calls: `start` prepares the machine, `poll` waits and reports.

# prepare_job LOGDIR: the carried wheels and grasp sets (device_setup.sh), the card and versions in LOGDIR/gpu.txt,
# and unbuffered Python output, so that the logs in LOGDIR show each step as it happens.
prepare_job() {
  mkdir -p "$1"
  source experiments/device_setup.sh
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$1/gpu.txt"
  python3 -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())" >> "$1/gpu.txt"
  export PYTHONUNBUFFERED=1
}

# wait_for_status LOGDIR MARKER SECONDS: waits until LOGDIR/status holds a line with MARKER (the job's last step)
# or SECONDS have passed, then prints the status lines and the end of each log, so that each device call shows how
# far the job got.
wait_for_status() {
  local logs=$1 marker=$2 end=$((SECONDS + $3))
  while [ $SECONDS -lt $end ] && ! grep -q "$marker" "$logs/status" 2>/dev/null; do sleep 5; done
  cat "$logs/status" 2>/dev/null
  tail -n 4 "$logs"/*.log
}
