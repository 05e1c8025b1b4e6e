"""A trained run's policy, or the expert, on the handover benchmark (`env/handover.py`): Handover-Sim's metrics per
evaluation seed, and their mean and std over the seeds (the seed's Table 2), for `python -m gatac_jax.evaluate
--benchmark handover`.

The policy runs as on the tabletop (tanh of the mean, the point-cloud trigger), with the run's own camera and
horizon. The expert (`expert/handover.py`, the reference row) runs with the same camera and horizon. Handover-Sim's
`plan` time is the policy's wall-clock compute per episode; here the episodes run batched on the device, so it is
estimated from measured times of compiled calls on one env: the episode's policy steps times one decision
(`HandoverEvaluator.seconds_per_action`), plus, for the expert, its grasp choice once per episode.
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
from gatac_jax.expert import handover as handover_expert
from gatac_jax.expert.handover import HandoverExpert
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


def handover_config(config: TrainConfig, hold: bool, points: str = "view") -> HandoverConfig:
    """The handover scene for a run trained with `config`: its robot, camera and horizon; "hold" waits 3 s;
    `points` is `HandoverConfig.points` (Handover-Sim's "view", or the tabletop's "accumulate")."""
    return HandoverConfig(env=config.env_config(), wait_time=HOLD_WAIT if hold else 0.0, points=points)


class HandoverEvaluator:
    """Handover episodes on a set of objects, in batches of `config.num_envs`, one compiled program for every batch:
    of the deterministic policy of the actor parameters passed to `run`, or with `expert_grasps` (the library's
    grasp_poses (K, G, 4, 4) and grasp_valid (K, G)) of the handover expert, which ignores the parameters."""

    def __init__(self, config: TrainConfig, objects, hold: bool,
                 expert_grasps: tuple[np.ndarray, np.ndarray] | None = None, points: str = "view"):
        self.config = config
        self.env = HandoverEnv(tuple(objects), handover_config(config, hold, points))
        self.expert = None if expert_grasps is None else HandoverExpert(self.env, *expert_grasps)
        self._run = jax.jit(self._batch)

    def _act(self, actor_params):
        return make_act(self.config, actor_params, deterministic=True)

    def _plan(self, states) -> jax.Array | None:
        """Once per episode batch: the expert's grasps (B,) (None for a policy)."""
        return None if self.expert is None else jax.vmap(self.expert.choose_at_hold)(states)

    def _controller(self, actor_params, plan) -> rollout.Controller:
        if self.expert is None:
            return episodes.policy_controller(self._act(actor_params))
        return handover_expert.controller(self.expert, plan)

    def _batch(self, actor_params, keys: jax.Array, object_ids: jax.Array) -> dict[str, jax.Array]:
        keys, object_ids = shard_batch((keys, object_ids))
        state = jax.vmap(self.env.reset)(keys, object_ids)
        step_keys = handover_rollout.step_keys(jax.random.fold_in(keys[0], 1), self.env)
        decide = self._controller(actor_params, self._plan(state))
        state = handover_rollout.run(self.env, state, step_keys, decide)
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

    def success_per_object(self, actor_params, episodes_per_object: int, seed: int) -> np.ndarray:
        """(K,) success rate per object (`object_success`) of `run`: the periodic evaluation of a run trained in the
        handover scene (`TrainConfig.scene`)."""
        return object_success(self.run(actor_params, episodes_per_object, seed), self.env.num_objects)

    def plan_seconds(self, actor_params, repeats: int = 20) -> tuple[float, float]:
        """Median wall times (s) of compiled calls on one env: (one decision, i.e. the plan time of a policy step;
        the once-per-episode plan: the expert's grasp choice, 0 for a policy)."""
        key = jax.random.PRNGKey(0)
        # The one env's reset jitted: run eagerly, each of its thousands of operations would compile on its own.
        states = jax.jit(jax.vmap(self.env.reset))(key[None], jnp.zeros((1,), jnp.int32))
        plan = jax.jit(self._plan)
        grasps = plan(states)
        decide = jax.jit(lambda s, k: self._controller(actor_params, grasps)(s, k).action)
        per_episode = _median_seconds(lambda: plan(states), repeats) if self.expert is not None else 0.0
        return _median_seconds(lambda: decide(states, key), repeats), per_episode


def _median_seconds(call, repeats: int) -> float:
    """Median wall time (s) of `call()` over `repeats` calls after a first (compiling) one."""
    jax.block_until_ready(call())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def object_success(out: dict[str, np.ndarray], num_objects: int) -> np.ndarray:
    """(K,) float64 success rate per object of `HandoverEvaluator.run`'s output (its success and object, (E,) each),
    K = `num_objects`; every object has an episode there (`run` gives each `episodes_per_object` >= 1)."""
    return np.array([out["success"][out["object"] == i].mean() for i in range(num_objects)])


def summarise(out: dict[str, np.ndarray], seconds_per_action: float, seconds_per_episode: float = 0.0
              ) -> dict[str, float]:
    """Table 2's metrics of one episode set (`HandoverEvaluator.run`'s output, (E,) per field): rates in [0, 1] over
    all episodes, times in s over the successes (NaN without one; the JSON writes null, `evaluate.json_text`); plan =
    policy steps x `seconds_per_action` + `seconds_per_episode`."""
    ok = out["success"].astype(bool)
    exec_time = float(out["exec_time"][ok].mean()) if ok.any() else float("nan")
    plan = float(out["steps"][ok].mean() * seconds_per_action + seconds_per_episode) if ok.any() else float("nan")
    return {"episodes": int(ok.size), "success": float(ok.mean()), "exec": exec_time, "plan": plan,
            "total": exec_time + plan,
            **{k: float(out[k].astype(bool).mean()) for k in handover_rollout.FAILURES}}


@functools.lru_cache(maxsize=4)
def evaluator_for(config: TrainConfig, objects, hold: bool, points: str = "view") -> HandoverEvaluator:
    """One HandoverEvaluator (and its compiled program) per distinct config, object set and variant."""
    return HandoverEvaluator(config, objects, hold, points=points)


def metrics_over_seeds(per_seed: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Each metric's mean and std over the seeds' `summarise` rows ({key: {"mean", "std"}}); a time over the seeds
    that had a success, NaN where none had one."""
    metrics = {}
    for key, _, _ in METRICS:
        values = np.array([row[key] for row in per_seed])
        values = values[np.isfinite(values)]
        metrics[key] = {"mean": float(values.mean()) if values.size else float("nan"),
                        "std": float(values.std()) if values.size else float("nan")}
    return metrics


def _over_seeds(evaluator: HandoverEvaluator, params, episodes_per_object: int, seeds: int) -> dict:
    """Per seed the metrics (`summarise`) and the success per object; then each metric's mean and std over the
    seeds (`metrics`: {key: {"mean", "std"}}), the times over the seeds that had a success."""
    per_action, per_episode = evaluator.plan_seconds(params)
    per_seed, per_object = [], []
    for s in range(seeds):
        out = evaluator.run(params, episodes_per_object, EVAL_SEED_BASE + s)
        per_seed.append(summarise(out, per_action, per_episode))
        per_object.append(object_success(out, evaluator.env.num_objects))
    per_object = np.array(per_object)  # (seeds, K)
    return {"metrics": metrics_over_seeds(per_seed), "seeds": per_seed,
            "objects": {name: {"success": float(per_object[:, i].mean()), "std": float(per_object[:, i].std()),
                               "episodes": episodes_per_object * seeds} for i, name in enumerate(evaluator.names)},
            "variant": "hold" if evaluator.env.wait_steps > 0 else "w/o hold", "points": evaluator.env.handover.points,
            "seconds_per_action": per_action,
            "seconds_per_episode": per_episode}


def evaluate_run(run_dir: Path, step: int | None, objects, episodes_per_object: int, seeds: int,
                 num_envs: int | None, actor: str = "online", hold: bool = True, points: str = "view") -> dict:
    """One run's handover results (`_over_seeds`), with the run's checkpoint, step, algorithm and seed."""
    config, progress, step, carry = load_run(run_dir, step)
    if num_envs is not None:
        config = dataclasses.replace(config, num_envs=num_envs)
    evaluator = evaluator_for(evaluator_key(config), objects, hold, points)
    result = _over_seeds(evaluator, actor_params(run_dir, carry, actor), episodes_per_object, seeds)
    return dict(result, checkpoint=str(run_dir), step=step, updates=progress.get("updates"), algo=config.algo,
                q=config.q, seed=config.seed, actor=actor)


def evaluate_expert(config: TrainConfig, library, episodes_per_object: int, seeds: int, hold: bool = True,
                    points: str = "view") -> dict:
    """The handover expert's results (`_over_seeds`) on an `ObjectLibrary`'s objects, in the scene of `config`'s
    camera and horizon, in batches of `config.num_envs`."""
    evaluator = HandoverEvaluator(evaluator_key(config), library.objects, hold,
                                  (library.grasp_poses, library.grasp_valid), points)
    return dict(_over_seeds(evaluator, None, episodes_per_object, seeds), algo="expert")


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
