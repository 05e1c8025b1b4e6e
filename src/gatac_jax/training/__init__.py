"""Training: configuration, the compiled rollout + update iteration, checkpoints and logs."""
