"""The training iteration as pure functions, its compiled programs, and the policy evaluation, built once per
TrainConfig.

`iteration(trainer, carry, hyper, schedule_key) -> (carry, metrics)` is one pure step of a run, which
`Trainer.iteration` compiles: draw the iteration's kind (`iteration_kind`: expert with probability
`expert_ratio`, forced during warm-up, from the run's schedule key and the iteration count), roll out one episode in each of `num_envs` envs
(`episodes.training_episodes`), write the transitions to the expert or the online buffer, then run
`updates_per_iteration` updates (`lax.scan` over `agent.update` on GA-DDPG's half-and-half batches). Nothing
returns to the host inside an iteration; the host loop (`training/loop.py`) only logs, checkpoints and evaluates.

`population_iteration` is the same step for a population of members (carries and `Hyper` stacked on a leading
axis M, `jax.vmap` over them) that share one schedule key: every member runs the same kind of iteration, so the
expert / policy and warm-up branches stay real conditionals instead of becoming selects of both. Members that
share a schedule key can also take turns through `iteration`, one program for all of them and each exactly its
solo run (`training/loop.py`).

`Carry` holds everything a run needs to continue exactly: agent parameters, optimiser states and targets, both
replay buffers, the PRNG key and the iteration count, and the actor's running average when the run keeps one.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.env import rollout
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.env.handover import HandoverEnv
from gatac_jax.expert.handover import HandoverExpert
from gatac_jax.expert.policy import Expert, ExpertConfig
from gatac_jax.jax_setup import shard_batch
from gatac_jax.learn import agent, losses, replay
from gatac_jax.learn.agent import LENGTH_DEPENDENT_SCHEDULES
from gatac_jax.learn.losses import Hyper
from gatac_jax.learn.pointnet2 import PRESETS
from gatac_jax.training import episodes
from gatac_jax.training.config import HYPER_FIELDS, TrainConfig


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    agent: agent.TrainState
    expert_buffer: replay.Replay | replay.LinkedReplay  # TrainConfig.replay_layout
    online_buffer: replay.Replay | replay.LinkedReplay
    key: jax.Array  # raw uint32 (2,) PRNG key
    iteration: jax.Array  # () int32: iterations completed
    # The uniform average of the actor's parameters over the ends of iterations `actor_average_from`, ... (1-based),
    # the online ones until then; None (no leaves, so checkpoints keep their layout) unless averaging is on.
    actor_average: Any = None


def running_average(average: Any, params: Any, completed: jax.Array, start: int) -> Any:
    """The average of `params` over the ends of iterations start, start + 1, ..., completed (1-based, `completed`
    () int32 the count so far), updated from the one over start..completed-1; `params` itself (up to float
    rounding: a + (p - a) / 1) while completed <= start."""
    n = jnp.maximum(completed - start + 1, 1).astype(jnp.float32)
    return jax.tree.map(lambda a, p: a + (p - a) / n, average, params)


def finite_rows(rows: dict[str, jax.Array]) -> jax.Array:
    """(R,) True where every floating-point field of the row is finite."""
    ok = [jnp.all(jnp.isfinite(v.reshape(v.shape[0], -1)), axis=1) for v in rows.values()
          if jnp.issubdtype(v.dtype, jnp.floating)]
    return jnp.all(jnp.stack(ok), axis=0)


def make_act(config: TrainConfig, actor_params: Any, deterministic: bool,
             explore_noise: jax.Array | float | None = None) -> episodes.ActFn:
    """The acting policy: tanh(mean) when deterministic (evaluation); else a sample from pi (tac), tanh(mean)
    plus clipped Gaussian noise of std `explore_noise` (ddpg; default `config.explore_noise`), or tanh(mean) (bc,
    or any algorithm with `config.explore` off: its
    exploration is then the expert's DART and DAgger). ddpg's noise is a fraction of the action limits of the env
    it acts in (`config.env_config()`; no TrainConfig field changes them, so they equal the `networks.ACTION_SCALE`
    that `losses.squash` spans)."""
    agent_config = config.agent_config()
    limits = config.env_config().action_limits
    noise_std = config.explore_noise if explore_noise is None else explore_noise

    def act(obs, key):
        mean, log_std, goal = agent_config.actor.apply(actor_params, obs["points"], obs["valid"],
                                                       obs["remaining_steps"])
        if deterministic or config.algo == "bc" or not config.explore:
            return losses.squash(mean)
        if config.algo == "tac":
            return losses.sample_action((mean, log_std, goal), key)[1]
        scale = jnp.asarray(limits)
        noise = jnp.clip(jax.random.normal(key, mean.shape) * noise_std, -config.explore_noise_clip,
                         config.explore_noise_clip)
        return losses.squash(mean) + noise * scale

    return act


def make_goal(config: TrainConfig, actor_params: Any) -> episodes.GoalFn:
    """The learner's predicted goal (the actor's goal head): obs -> (B, 7) [qw, qx, qy, qz, tx, ty, tz], the grasp
    in the hand frame (m)."""
    actor = config.agent_config().actor
    return lambda obs: actor.apply(actor_params, obs["points"], obs["valid"], obs["remaining_steps"])[2]


def run_key(config: TrainConfig) -> TrainConfig:
    """`config` with the fields that do not change the compiled programs of this module (the iteration, the policy
    evaluation) set to fixed values: a cache key under which runs that differ only in length (unless the learning
    rate's schedule depends on it), checkpoint schedule, seeds (they enter as PRNG keys: the carry's and the
    schedule's) or the traced hyper-parameters (`HYPER_FIELDS`, `TrainConfig.hyper`) share one `Trainer` or
    `PolicyEvaluator`, and so one trace and one compile."""
    # The cosine and wsd schedules reach 0 at the run's last update (`TrainConfig.updates_in_run`, from `updates`), a
    # constant of the compiled update.
    updates = config.updates if config.lr_schedule in LENGTH_DEPENDENT_SCHEDULES else 1
    placeholders = {name: TrainConfig.__dataclass_fields__[name].default for name in HYPER_FIELDS}
    return dataclasses.replace(config, updates=updates, eval_episodes=1, checkpoint_every=1, seed=0,
                               schedule_seed=None, init_from=None, **placeholders)


def evaluator_key(config: TrainConfig) -> TrainConfig:
    """`run_key` for a `PolicyEvaluator` alone: the policy's program reads neither the learning-rate schedule, nor
    the replay's layout, nor the scene it was trained in."""
    defaults = TrainConfig.__dataclass_fields__
    return dataclasses.replace(run_key(config), updates=1, lr_schedule="ga-ddpg",
                               replay_layout=defaults["replay_layout"].default, scene=defaults["scene"].default)


def init_carry(config: TrainConfig) -> Carry:
    """A fresh carry: initial parameters (targets as copies), empty buffers, the run's PRNG key, iteration 0."""
    key, k_agent = jax.random.split(jax.random.PRNGKey(config.seed))
    n = config.env_config().num_points
    encoder = PRESETS[config.preset] if config.store_groups else None
    buffers = [replay.init(config.replay_capacity, n, encoder, config.store_objects, config.replay_layout)
               for _ in range(2)]
    carry = Carry(agent=agent.init(k_agent, config.agent_config(), n), expert_buffer=buffers[0],
                  online_buffer=buffers[1],
                  key=key, iteration=jnp.zeros((), jnp.int32))
    if config.actor_average_from is not None:
        carry = dataclasses.replace(carry, actor_average=carry.agent.actor_params)
    # Targets start as the very arrays of the online parameters; the iteration donates its carry, and XLA
    # refuses to donate one buffer twice, so every leaf gets its own.
    return jax.tree.map(lambda x: jnp.array(x, copy=True), carry)


def schedule_key(config: TrainConfig) -> jax.Array:
    """(2,) uint32: the key of the run's iteration-kind schedule (`TrainConfig.schedule_key_seed`)."""
    return jax.random.PRNGKey(config.schedule_key_seed)


def stack(trees: list) -> Any:
    """Members' pytrees (carries, `Hyper`s) stacked on a new leading axis M, a population's layout."""
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)


def member(tree: Any, i: int) -> Any:
    """Member i of a stacked population pytree."""
    return jax.tree.map(lambda leaf: leaf[i], tree)


def iteration_kind(config: TrainConfig, key: jax.Array, iteration: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(warmup, expert_iteration), () bool each, of iteration `iteration` (() int32, 0-based) of a run whose
    schedule key is `key`: the first `warmup_iterations` are expert iterations without updates, every later one
    is an expert iteration with probability `expert_ratio`."""
    warmup = iteration < config.warmup_iterations
    draw = jax.random.uniform(jax.random.fold_in(key, iteration))
    return warmup, warmup | (draw < config.expert_ratio)


def iteration(trainer: "Trainer", carry: Carry, hyper: Hyper, key: jax.Array) -> tuple[Carry, dict[str, jax.Array]]:
    """One iteration of a run (see the module docstring): `key` is its schedule key (`schedule_key`)."""
    warmup, expert_iteration = iteration_kind(trainer.config, key, carry.iteration)
    return member_iteration(trainer, carry, hyper, warmup, expert_iteration)


def population_iteration(trainer: "Trainer", carries: Carry, hypers: Hyper,
                         key: jax.Array) -> tuple[Carry, dict[str, jax.Array]]:
    """One iteration of every member of a population as one batch (`jax.vmap`): carries and hypers stacked on axis
    M (`stack`), `key` the schedule key they share. The members advance together, so member 0's count is every
    member's. Returns the stacked carries and metrics (M,) per name.

    vmap batches the reductions and matrix products, so a member's float rounding differs from its solo run's; a
    population that must repeat solo runs exactly runs each member through `iteration` instead
    (`training/loop.py`)."""
    warmup, expert_iteration = iteration_kind(trainer.config, key, carries.iteration[0])
    one = functools.partial(member_iteration, trainer, warmup=warmup, expert_iteration=expert_iteration)
    return jax.vmap(one)(carries, hypers)


def training_episodes(trainer: "Trainer", actor_params: Any, hyper: Hyper, keys: jax.Array, object_ids: jax.Array,
                      expert_iteration: jax.Array) -> tuple[dict, jax.Array, dict]:
    """An iteration's episodes, one per env (`episodes.training_episodes` with the run's settings): keys
    (num_envs, 2), object_ids (num_envs,), expert_iteration () bool. Returns (rows, row mask, stats)."""
    cfg = trainer.config
    act = make_act(cfg, actor_params, deterministic=False, explore_noise=hyper.explore_noise)
    predict_goal = make_goal(cfg, actor_params)
    return episodes.training_episodes(
        trainer.env, trainer.expert, act, keys, object_ids, expert_iteration,
        expert_init_max=cfg.expert_init_steps, dagger_steps=cfg.dagger_steps,
        dagger_prob=hyper.dagger_prob, label_expert_init=cfg.label_expert_init,
        replan_candidates=cfg.replan_candidates, predict_goal=predict_goal,
        nearest_policy_goals=cfg.policy_goals == "nearest")


def learn_iteration(trainer: "Trainer", train_state: agent.TrainState, expert_buffer: Any, online_buffer: Any,
                    hyper: Hyper, key: jax.Array) -> tuple[agent.TrainState, dict[str, jax.Array]]:
    """An iteration's `updates_per_iteration` updates, each on a batch sampled half from each buffer, in one scan.
    Returns (train state, each metric's mean over the updates)."""
    cfg = trainer.config

    def one(train_state, key):
        k_sample, k_update = jax.random.split(key)
        # Data-parallel over the devices: each computes its rows' gradients, XLA sums them.
        batch = shard_batch(replay.sample_mixture(expert_buffer, online_buffer, k_sample, cfg.batch_size),
                            cfg.batch_size)
        if trainer.agent_config.loss.needs_goal_sets:
            batch = losses.with_goal_sets(batch, trainer.grasp_points, trainer.grasp_valid)
        return agent.update(trainer.agent_config, train_state, batch, k_update, hyper)

    train_state, metrics = jax.lax.scan(one, train_state, jax.random.split(key, cfg.updates_per_iteration))
    return train_state, losses.delayed_metric_means(metrics)


def member_iteration(trainer: "Trainer", carry: Carry, hyper: Hyper, warmup: jax.Array,
                     expert_iteration: jax.Array) -> tuple[Carry, dict[str, jax.Array]]:
    """The iteration of one run whose kind is given: `warmup` and `expert_iteration` () bool, shared by a
    population (not batched under its vmap)."""
    cfg = trainer.config
    key, k_objects, k_episodes, k_updates = jax.random.split(carry.key, 4)
    object_ids = jax.random.randint(k_objects, (cfg.num_envs,), 0, trainer.env.num_objects)
    rows, mask, stats = training_episodes(trainer, carry.agent.actor_params, hyper,
                                          jax.random.split(k_episodes, cfg.num_envs), object_ids, expert_iteration)
    if cfg.algo == "bc":  # GA-DDPG's BC keeps only successful expert episodes
        mask = mask & (~expert_iteration | rows["success"])
    # A row with a non-finite number would turn every parameter into NaN at its first update; the env already
    # ends diverged episodes (`GraspEnv.step`), this keeps any other source out of the buffers too.
    mask = mask & finite_rows(rows)
    if cfg.store_groups:  # grouped once here instead of in every update that samples the row
        # (each device groups its share of the rows: sampling the centres is a long sequential loop per cloud)
        rows = shard_batch(rows)
        rows = dict(rows, **agent.grouping_rows(trainer.agent_config, rows))

    expert_buffer, online_buffer = jax.lax.cond(
        expert_iteration,
        lambda: (replay.add(carry.expert_buffer, rows, mask, cfg.num_envs), carry.online_buffer),
        lambda: (carry.expert_buffer, replay.add(carry.online_buffer, rows, mask, cfg.num_envs)))

    def learn(train_state):
        return learn_iteration(trainer, train_state, expert_buffer, online_buffer, hyper, k_updates)

    update_shapes = jax.eval_shape(learn, carry.agent)[1]
    train_state, update_metrics = jax.lax.cond(
        warmup, lambda s: (s, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), update_shapes)), learn,
        carry.agent)

    metrics = {
        "expert_iteration": expert_iteration.astype(jnp.float32),
        "success": jnp.mean(stats["success"].astype(jnp.float32)),
        "fell": jnp.mean(stats["fell"].astype(jnp.float32)),
        "diverged": jnp.sum(stats["diverged"].astype(jnp.float32)),  # episodes, not a rate: rare events
        "episode_steps": jnp.mean(stats["steps"].astype(jnp.float32)),
        "transitions": stats["rows"].astype(jnp.float32),
        "dart_rows": stats["dart_rows"].astype(jnp.float32),
        "labelled_rows": stats["labelled_rows"].astype(jnp.float32),
        "expert_buffer": expert_buffer.size.astype(jnp.float32),
        "online_buffer": online_buffer.size.astype(jnp.float32),
        "updates_done": train_state.step.astype(jnp.float32),
        **{"loss/" + k: v for k, v in update_metrics.items()},
    }
    if cfg.replay_layout == "linked":  # rows whose samples may differ from the copy layout's (`replay.LinkedReplay`)
        metrics["replay_lost"] = (expert_buffer.lost + online_buffer.lost).astype(jnp.float32)
    average = carry.actor_average
    if cfg.actor_average_from is not None:
        average = running_average(average, train_state.actor_params, carry.iteration + 1, cfg.actor_average_from)
    return Carry(train_state, expert_buffer, online_buffer, key, carry.iteration + 1, average), metrics


class PolicyEvaluator:
    """Deterministic-policy episodes (tanh of the mean, the point-cloud trigger) on a set of objects, in batches of
    `config.num_envs`, one compiled program for every batch."""

    def __init__(self, config: TrainConfig, objects):
        self.config = config
        self.env = GraspEnv(tuple(objects), config.env_config())
        self._run = jax.jit(self._batch)

    def _batch(self, actor_params, keys: jax.Array, object_ids: jax.Array) -> dict[str, jax.Array]:
        act = make_act(self.config, actor_params, deterministic=True)
        return episodes.policy_episodes(self.env, act, keys, object_ids)

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.env.objects]

    def run(self, actor_params, episodes_per_object: int, seed: int) -> dict[str, np.ndarray]:
        """Episodes round-robin over the objects (`rollout.round_robin`). Returns success (K,) rate and episodes
        (K,) per object."""
        out = rollout.round_robin(functools.partial(self._run, actor_params), self.env.num_objects,
                                  self.env.num_objects * episodes_per_object, self.config.num_envs, seed)
        return {"success": out["success"], "episodes": out["episodes"]}

    def success_per_object(self, actor_params, episodes_per_object: int, seed: int) -> np.ndarray:
        """(K,) success rate per object of `run`: the training loop's periodic evaluation."""
        return self.run(actor_params, episodes_per_object, seed)["success"]


class Trainer:
    """Holds the env, the expert and the agent configuration of one TrainConfig, and the compiled `iteration` and
    `population_iteration`. Built for `run_key(config)` by `loop.trainer_for`, so its config's seeds and traced
    hyper-parameters are placeholders: the run's own enter through `init_carry(config)`, `schedule_key(config)`
    and `config.hyper()`."""

    def __init__(self, config: TrainConfig, library, eval_objects=None, evaluator=None):
        """library: `objects.library.ObjectLibrary` (objects + grasp sets) to train on; eval_objects: ObjectSpecs
        for `evaluator` (default: the training objects); evaluator: the periodic evaluation's, anything with
        `env` and `success_per_object` (default: a tabletop `PolicyEvaluator` on eval_objects; `loop.trainer_for`
        passes the handover benchmark's for the handover scene)."""
        self.config = config
        self.agent_config = config.agent_config()
        self.without_grasps = library.without_grasps  # the set's objects left out: no collision-free grasp
        expert_config = ExpertConfig(follow_margin=config.expert_follow_margin)
        eval_objects = library.objects if eval_objects is None else eval_objects
        if config.scene == "handover":
            self.env = HandoverEnv(library.objects, config.handover_config())
            self.expert = HandoverExpert(self.env, library.grasp_poses, library.grasp_valid, expert_config)
        else:
            self.env = GraspEnv(library.objects, config.env_config())
            self.expert = Expert(self.env, library.grasp_poses, library.grasp_valid, expert_config)
        self.evaluator = PolicyEvaluator(config, eval_objects) if evaluator is None else evaluator
        # (K, G, 6, 3) control points of every grasp in its object's frame, for a set-valued goal target.
        self.grasp_points = losses.grasp_control_points(jnp.asarray(library.grasp_poses, jnp.float32))
        self.grasp_valid = jnp.asarray(library.grasp_valid)
        # The pure functions above with this Trainer's env, expert and config bound; each carry is donated.
        self.iteration = jax.jit(functools.partial(iteration, self), donate_argnums=0)
        self.population_iteration = jax.jit(functools.partial(population_iteration, self), donate_argnums=0)
