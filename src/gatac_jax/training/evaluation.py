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


def load_run(run_dir: Path, step: int | None):
    """(config, progress, step, carry) of a run's checkpoint `step`, or of its latest readable one (an unreadable
    latest gives way to the one before, warned). Raises `checkpoint.CheckpointError`."""
    from gatac_jax.training import checkpoint
    from gatac_jax.training.trainer import init_carry

    if step is None:
        return checkpoint.restore_latest(run_dir, init_carry)
    config, progress, step = checkpoint.load_config(run_dir, step)
    return config, progress, step, checkpoint.restore_carry(run_dir, init_carry(config), step)


def actor_params(run_dir: Path, carry, actor: str):
    """The actor parameters of a loaded run's carry that `actor` (one of `ACTORS`) names. Raises
    `checkpoint.CheckpointError` for "average" of a run that keeps none."""
    from gatac_jax.training import checkpoint

    if actor == "average" and carry.actor_average is None:
        raise checkpoint.CheckpointError(f"{run_dir} keeps no average of its actor (train with "
                                         "--actor-average-from)")
    return {"online": carry.agent.actor_params, "target": carry.agent.actor_target,
            "average": carry.actor_average}[actor]


def evaluate_run(run_dir: Path, step: int | None, objects, episodes: int, seeds: int,
                 num_envs: int | None, actor: str = "online") -> dict:
    """Gate-shaped results of one run: {objects: {name: {success, std, episodes}}, overall, overall_std, ...}.
    `actor`: "online" evaluates the trained actor, "target" its Polyak-averaged target copy, "average" the uniform
    average of its parameters over the run's last iterations (`TrainConfig.actor_average_from`)."""
    from gatac_jax.training.trainer import evaluator_key

    config, progress, step, carry = load_run(run_dir, step)
    if num_envs is not None:
        config = dataclasses.replace(config, num_envs=num_envs)
    # Runs that differ only in what cannot change the policy's program (seed, q, length...) share one.
    evaluator = evaluator_for(evaluator_key(config), objects)
    params = actor_params(run_dir, carry, actor)
    per_seed = np.stack([evaluator.run(params, episodes, EVAL_SEED_BASE + s)["success"]
                         for s in range(seeds)])  # (seeds, K)
    overall = per_seed.mean(axis=1)
    return {"objects": {name: {"success": float(per_seed[:, i].mean()), "std": float(per_seed[:, i].std()),
                               "episodes": episodes * seeds} for i, name in enumerate(evaluator.names)},
            "overall": float(overall.mean()), "overall_std": float(overall.std()),
            "checkpoint": str(run_dir), "step": step, "updates": progress.get("updates"), "algo": config.algo,
            "q": config.q, "seed": config.seed, "actor": actor}


def wilson_interval(success: np.ndarray, n: np.ndarray, z: float = 1.96) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval (95 % for z = 1.96) of success rates `success` over `n` episodes each (arrays of one
    shape): (low, high). Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 % or 100 %,
    the rates a grasp on one object often has."""
    success, n = np.asarray(success, float), np.maximum(np.asarray(n, float), 1.0)
    centre = (success + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(success * (1 - success) / n + z * z / (4 * n * n))
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def success_figure(results: dict[str, dict], title: str):
    """A bar chart of `evaluate`'s results ({label: evaluate_run's dict}) as a matplotlib figure (the caller
    saves and closes it): per object and for the mean, one bar per checkpoint, with 95 % Wilson intervals over
    the object's pooled episodes (all seeds; the mean's over all objects' episodes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(results)
    names = list(next(iter(results.values()))["objects"])
    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * (len(names) + 1) * len(labels) ** 0.5 + 2), 4.2))
    width = 0.8 / len(labels)
    x = np.arange(len(names) + 1)
    for j, label in enumerate(labels):
        objects = results[label]["objects"]
        rate = np.array([objects[n]["success"] for n in names] + [results[label]["overall"]])
        n = np.array([objects[n]["episodes"] for n in names] + [sum(objects[n]["episodes"] for n in names)])
        low, high = wilson_interval(rate, n)
        # At 0 % and 100 % the interval's end equals the rate only up to rounding; matplotlib refuses below 0.
        yerr = np.maximum([rate - low, high - rate], 0.0)
        ax.bar(x + (j - (len(labels) - 1) / 2) * width, rate, width, yerr=yerr, capsize=2,
               label=label, color=f"C{j}", error_kw={"lw": 0.8})
    ax.set_xticks(x, names + ["mean"], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("success rate (95 % CI)")
    ax.set_ylim(0, 1.05)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_success(results: dict[str, dict], path: Path, title: str) -> None:
    """Writes `success_figure` as a PNG."""
    fig = success_figure(results, title)
    fig.savefig(path, dpi=120)
    import matplotlib.pyplot as plt  # after the figure's module chose the Agg back end

    plt.close(fig)
