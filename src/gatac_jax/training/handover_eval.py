"""A trained run's policy on the handover benchmark (`env/handover.py`): Handover-Sim's metrics per evaluation seed,
and their mean and std over the seeds (the seed's Table 2), for `python -m gatac_jax.evaluate --benchmark handover`.

The policy runs as on the tabletop (tanh of the mean, the point-cloud trigger), with the run's own camera and
horizon. Handover-Sim's `plan` time is the policy's wall-clock compute per episode; here the episodes run batched
on the device, so it is estimated as the episode's policy steps times the measured time of one compiled policy
call on one observation (`HandoverEvaluator.seconds_per_action`).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.config import HandoverConfig
from gatac_jax.env import handover_rollout, rollout
from gatac_jax.env.handover import HandoverEnv
from gatac_jax.jax_setup import shard_batch
from gatac_jax.training import episodes
from gatac_jax.training.config import TrainConfig
from gatac_jax.training.evaluation import EVAL_SEED_BASE, actor_params, load_run
from gatac_jax.training.trainer import evaluator_key, make_act

HOLD_WAIT = 3.0  # s: the "hold" variant's wait at the initial joints (`ga_ddpg.md` §8.4)
# Table 2's rows: (key, label, unit). Times are means over an episode set's successes; rates over all of its
# episodes.
METRICS = (("success", "success rate", "%"), ("exec", "mean accumulated time: exec", "s"),
           ("plan", "mean accumulated time: plan", "s"), ("total", "mean accumulated time: total", "s"),
           ("hand_contact", "failure: hand contact", "%"), ("drop", "failure: drop", "%"),
           ("timeout", "failure: timeout", "%"))


def handover_config(config: TrainConfig, hold: bool) -> HandoverConfig:
    """The handover scene for a run trained with `config`: its robot, camera and horizon; "hold" waits 3 s."""
    return HandoverConfig(env=config.env_config(), wait_time=HOLD_WAIT if hold else 0.0)


class HandoverEvaluator:
    """Deterministic-policy handover episodes on a set of objects, in batches of `config.num_envs`, one compiled
    program for every batch."""

    def __init__(self, config: TrainConfig, objects, hold: bool):
        self.config = config
        self.env = HandoverEnv(tuple(objects), handover_config(config, hold))
        self._run = jax.jit(self._batch)

    def _act(self, actor_params):
        return make_act(self.config, actor_params, deterministic=True)

    def _batch(self, actor_params, keys: jax.Array, object_ids: jax.Array) -> dict[str, jax.Array]:
        keys, object_ids = shard_batch((keys, object_ids))
        state = jax.vmap(self.env.reset)(keys, object_ids)
        step_keys = handover_rollout.step_keys(jax.random.fold_in(keys[0], 1), self.env)
        state = handover_rollout.run(self.env, state, step_keys, episodes.policy_controller(self._act(actor_params)))
        return handover_rollout.outcome(self.env, state)

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.env.objects]

    def run(self, actor_params, episodes_per_object: int, seed: int) -> dict[str, np.ndarray]:
        """`episodes_per_object` episodes of every object, round-robin in batches (`rollout.batch_episodes`: the
        scenes are fixed by `seed`). Returns `handover_rollout.outcome`'s fields per episode (E,), and object (E,)
        the episode's object index."""
        total, batch = self.env.num_objects * episodes_per_object, self.config.num_envs
        parts = []
        for start in range(0, total, batch):
            ids, keys = rollout.batch_episodes(self.env.num_objects, batch, seed, start)
            out = jax.device_get(self._run(actor_params, keys, jnp.asarray(ids, jnp.int32)))
            n = min(batch, total - start)
            parts.append(dict({k: np.asarray(v)[:n] for k, v in out.items()}, object=ids[:n]))
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def seconds_per_action(self, actor_params, repeats: int = 20) -> float:
        """Median wall time (s) of one compiled policy call on one observation: the plan time of a policy step."""
        key = jax.random.PRNGKey(0)
        obs = jax.tree.map(lambda x: x[None], self.env.reset(key, jnp.zeros((), jnp.int32)).obs)
        act = jax.jit(self._act(actor_params))
        jax.block_until_ready(act(obs, key))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(act(obs, key))
            times.append(time.perf_counter() - t0)
        return float(np.median(times))


def summarise(out: dict[str, np.ndarray], seconds_per_action: float) -> dict[str, float]:
    """Table 2's metrics of one episode set (`HandoverEvaluator.run`'s output): rates in [0, 1] over all episodes,
    times in s over the successes (NaN without one)."""
    ok = out["success"].astype(bool)
    exec_time = float(out["exec_time"][ok].mean()) if ok.any() else float("nan")
    plan = float(out["steps"][ok].mean() * seconds_per_action) if ok.any() else float("nan")
    return {"episodes": int(ok.size), "success": float(ok.mean()), "exec": exec_time, "plan": plan, "total": exec_time + plan,
            **{k: float(out[k].astype(bool).mean()) for k in handover_rollout.FAILURES}}


@functools.lru_cache(maxsize=4)
def evaluator_for(config: TrainConfig, objects, hold: bool) -> HandoverEvaluator:
    """One HandoverEvaluator (and its compiled program) per distinct config, object set and variant."""
    return HandoverEvaluator(config, objects, hold)


def evaluate_run(run_dir: Path, step: int | None, objects, episodes_per_object: int, seeds: int,
                 num_envs: int | None, actor: str = "online", hold: bool = True) -> dict:
    """One run's handover results: per seed the metrics (`summarise`) and the success per object; then each
    metric's mean and std over the seeds (`metrics`: {key: {"mean", "std"}}), the times over the seeds that had
    a success."""
    config, progress, step, carry = load_run(run_dir, step)
    if num_envs is not None:
        config = dataclasses.replace(config, num_envs=num_envs)
    evaluator = evaluator_for(evaluator_key(config), objects, hold)
    params = actor_params(run_dir, carry, actor)
    per_action = evaluator.seconds_per_action(params)
    per_seed, per_object = [], []
    for s in range(seeds):
        out = evaluator.run(params, episodes_per_object, EVAL_SEED_BASE + s)
        per_seed.append(summarise(out, per_action))
        per_object.append([float(out["success"][out["object"] == i].mean()) for i in range(len(evaluator.names))])
    metrics = {}
    for key, _, _ in METRICS:
        values = np.array([row[key] for row in per_seed])
        values = values[np.isfinite(values)]
        metrics[key] = {"mean": float(values.mean()) if values.size else float("nan"),
                        "std": float(values.std()) if values.size else float("nan")}
    per_object = np.array(per_object)  # (seeds, K)
    return {"metrics": metrics, "seeds": per_seed,
            "objects": {name: {"success": float(per_object[:, i].mean()), "std": float(per_object[:, i].std()),
                               "episodes": episodes_per_object * seeds} for i, name in enumerate(evaluator.names)},
            "variant": "hold" if hold else "w/o hold", "seconds_per_action": per_action,
            "checkpoint": str(run_dir), "step": step, "updates": progress.get("updates"), "algo": config.algo,
            "q": config.q, "seed": config.seed, "actor": actor}


def table_rows(results: dict[str, dict]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of Table 2's layout: one row per metric, 'mean ± std' over seeds per checkpoint."""
    header = ["metric"] + list(results)
    rows = []
    for key, label, unit in METRICS:
        cells = []
        for r in results.values():
            m = r["metrics"][key]
            if not np.isfinite(m["mean"]):  # a time with no success to average over
                cells.append("-")
            elif unit == "%":
                cells.append(f"{100 * m['mean']:.1f} ± {100 * m['std']:.1f}")
            else:
                cells.append(f"{m['mean']:.2f} ± {m['std']:.2f}")
        rows.append([f"{label} ({unit})"] + cells)
    return header, rows
