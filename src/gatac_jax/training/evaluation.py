"""Evaluation of a trained run's checkpoint: per-object success of its deterministic policy over several
evaluation seeds (`evaluate_run`), shared by `python -m gatac_jax.evaluate` and `python -m gatac_jax.sweep`."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

EVAL_SEED_BASE = 123_456  # GA-DDPG's test-script seed; seed s of --seeds uses EVAL_SEED_BASE + s
ACTORS = ("online", "target", "average")  # --actor: which of the checkpoint's actor parameters act


@functools.lru_cache(maxsize=4)
def evaluator_for(config, objects):
    """One PolicyEvaluator (and its compiled program) per distinct config and object set."""
    from gatac_jax.training.trainer import PolicyEvaluator

    return PolicyEvaluator(config, objects)


def evaluate_run(run_dir: Path, step: int | None, objects, episodes: int, seeds: int,
                 num_envs: int | None, actor: str = "online") -> dict:
    """Gate-shaped results of one run: {objects: {name: {success, std, episodes}}, overall, overall_std, ...}.
    `actor`: "online" evaluates the trained actor, "target" its Polyak-averaged target copy, "average" the uniform
    average of its parameters over the run's last iterations (`TrainConfig.actor_average_from`)."""
    from gatac_jax.training import checkpoint
    from gatac_jax.training.trainer import evaluator_key, init_carry

    if step is None:  # the latest readable checkpoint (an unreadable latest gives way to the one before, warned)
        config, progress, step, carry = checkpoint.restore_latest(run_dir, init_carry)
    else:
        config, progress, step = checkpoint.load_config(run_dir, step)
        carry = checkpoint.restore_carry(run_dir, init_carry(config), step)
    if num_envs is not None:
        config = dataclasses.replace(config, num_envs=num_envs)
    # Runs that differ only in what cannot change the policy's program (seed, q, length...) share one.
    evaluator = evaluator_for(evaluator_key(config), objects)
    if actor == "average" and carry.actor_average is None:
        raise checkpoint.CheckpointError(f"{run_dir} keeps no average of its actor (train with "
                                         "--actor-average-from)")
    params = {"online": carry.agent.actor_params, "target": carry.agent.actor_target,
              "average": carry.actor_average}[actor]
    per_seed = np.stack([evaluator.run(params, episodes, EVAL_SEED_BASE + s)["success"]
                         for s in range(seeds)])  # (seeds, K)
    overall = per_seed.mean(axis=1)
    return {"objects": {name: {"success": float(per_seed[:, i].mean()), "std": float(per_seed[:, i].std()),
                               "episodes": episodes * seeds} for i, name in enumerate(evaluator.names)},
            "overall": float(overall.mean()), "overall_std": float(overall.std()),
            "checkpoint": str(run_dir), "step": step, "updates": progress.get("updates"), "algo": config.algo,
            "q": config.q, "seed": config.seed, "actor": actor}
