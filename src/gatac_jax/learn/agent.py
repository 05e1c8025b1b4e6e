"""Train state, optimisers and the compiled update step `(train_state, batch, key, hyper) -> (train_state, metrics)`.

Optimisers follow GA-DDPG (`ga_ddpg.md` §5.5): the PointNet encoders use Adam at 1e-3 decayed x0.3 at
8k/16k/30k/50k/70k/90k updates; the MLP heads use Adam(W) at 3e-4 (eps 1e-5, weight decay 1e-5) decayed x0.5 at
20k/40k/60k/80k, the critic heads with gradient-norm clipping at 0.5 (the rates are `Hyper`'s defaults and the
paper preset's; the cpu preset starts at 3x both, see `TrainConfig.aux_weight`); `AgentConfig.lr_schedule`
"cosine" replaces the step decays with a cosine decay to 0 over the run, "wsd" with a constant rate and a linear
decay to 0 over the run's last `WSD_DECAY_FRACTION`. The rates and tau are traced
(`losses.Hyper`): the schedules' shapes are static, their scale is an argument of the update. GA-DDPG never steps the critic
encoder's schedule, a bug; here both encoders decay. Targets: the actor heads and the critic's Q1 and goal heads are
Polyak-averaged with tau every update; the Q2 head is copied every `hard_update_interval` updates (GA-DDPG's
half-soft / half-hard scheme, with 1e-4 and 3000: `Hyper`'s and `AgentConfig`'s defaults; the cpu preset's run is
12x shorter and uses 5e-3 and 200). Encoders have no targets.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax

from gatac_jax.learn import augment, losses, pointnet2
from gatac_jax.learn.losses import Hyper, LossConfig
from gatac_jax.learn.networks import Actor, Critic, log_std_upper
from gatac_jax.learn.pointnet2 import PRESETS


# Learning-rate schedules (`optimizer`): GA-DDPG's step decays at fixed update counts, a cosine decay to 0 over
# the run's `total_updates`, or "wsd" (warm-up-stable-decay without the warm-up): the rate held, then decayed
# linearly to 0 over the run's last WSD_DECAY_FRACTION, so that the early updates keep the full rate (the cosine
# halves the mean rate of a run) while the last ones settle the policy. The two that end at the run's last update
# make its length part of the compiled update (`trainer.run_key`).
LR_SCHEDULES = ("ga-ddpg", "cosine", "wsd")
LENGTH_DEPENDENT_SCHEDULES = ("cosine", "wsd")
WSD_DECAY_FRACTION = 0.2


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    preset: str = "cpu"
    loss: LossConfig = LossConfig()
    hard_update_interval: int = 3000
    critic_grad_clip: float = 0.5
    normalise: bool = False  # scale-free encoder inputs (`PointNetConfig.normalise`)
    precision: str = "fp32"  # the encoders' compute precision (`PointNetConfig.precision`)
    point_norm: bool | None = None  # LayerNorm in the point-wise MLPs (`PointNetConfig.point_norm`; None: the preset's)
    sa2_layout: str | None = None  # how SA2's MLP meets its balls, the same function either way (`PointNetConfig`)
    augment: str = "none"  # mirror augmentation of every batch (`augment.MODES`)
    goal_conditioned: bool = False  # the actor's mean reads its predicted goal (`Actor.goal_conditioned`)
    dense_context: bool = False  # the dense head reads SA2's features at its centre (`Actor.dense_context`)
    dense_moments: bool = False  # the dense head reads its ball's moments (`Actor.dense_moments`)
    max_std: float | None = None  # upper bound of the policy's std before the tanh (None: TAC's, e^2)
    critic_init_scale: float | None = None  # the Q output layers' initial scale (`Critic`; None: Xavier, GA-DDPG's)
    lr_schedule: str = "ga-ddpg"  # one of LR_SCHEDULES (`optimizer`)
    total_updates: int = 80_000  # the run's length in updates, where "cosine" and "wsd" reach 0

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.augment not in augment.MODES:
            raise ValueError(f"augment must be one of {', '.join(augment.MODES)}; got {self.augment!r}")
        if self.loss.teacher_forcing and not self.goal_conditioned:
            raise ValueError("teacher forcing needs the goal-conditioned actor")
        if self.loss.needs_goal_sets and self.augment != "none":
            raise ValueError("the set-valued and dense goal targets do not mirror their grasp sets: use augment none")
        if self.loss.dense_radius > 0 and not self.goal_conditioned:
            raise ValueError("the dense grasp head feeds the goal-conditioned action head: it needs goal_conditioned")
        if (self.dense_context or self.dense_moments) and self.loss.dense_radius <= 0:
            raise ValueError("dense_context and dense_moments are inputs of the dense grasp head: set dense_radius")
        log_std_upper(self.max_std)  # raises for a bound outside TAC's range
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}; got {self.lr_schedule!r}")
        if self.total_updates < 1:
            raise ValueError(f"total_updates must be >= 1, got {self.total_updates}")

    @property
    def encoder(self) -> pointnet2.PointNetConfig:
        preset = PRESETS[self.preset]
        point_norm = preset.point_norm if self.point_norm is None else self.point_norm
        return dataclasses.replace(preset, normalise=self.normalise, precision=self.precision,
                                   sa2_layout=self.sa2_layout, point_norm=point_norm)

    @property
    def actor(self) -> Actor:
        return Actor(self.encoder, goal_conditioned=self.goal_conditioned, dense_goals=self.loss.dense_radius > 0,
                     dense_context=self.dense_context, dense_moments=self.dense_moments,
                     log_std_max=log_std_upper(self.max_std))

    @property
    def critic(self) -> Critic:
        return Critic(self.encoder, critic_init_scale=self.critic_init_scale)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrainState:
    actor_params: Any
    critic_params: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    step: jax.Array


def learning_rates(config: AgentConfig, encoder_lr: jax.Array | float = 1.0,
                   head_lr: jax.Array | float = 1.0) -> tuple[optax.Schedule, optax.Schedule]:
    """The learning-rate schedules (update count -> rate) of the encoders and of the MLP heads, starting at
    `encoder_lr` and `head_lr` (traced values are fine: the schedule's shape is static, its scale is not).

    `config.lr_schedule` "ga-ddpg": GA-DDPG's step decays, the encoders' rate x0.3 at 8k, 16k, 30k, 50k, 70k and 90k
    updates, the heads' x0.5 at 20k, 40k, 60k and 80k; "cosine": both from their rate to 0 over
    `config.total_updates`; "wsd": both at their rate, then linearly to 0 over the last `WSD_DECAY_FRACTION` of
    `config.total_updates`.
    """
    if config.lr_schedule == "cosine":
        encoder_shape = head_shape = optax.cosine_decay_schedule(1.0, config.total_updates)
    elif config.lr_schedule == "wsd":
        decay = max(1, round(WSD_DECAY_FRACTION * config.total_updates))
        encoder_shape = head_shape = optax.join_schedules(
            [optax.constant_schedule(1.0), optax.linear_schedule(1.0, 0.0, decay)], [config.total_updates - decay])
    else:
        encoder_shape = optax.piecewise_constant_schedule(1.0, {b: 0.3 for b in (8_000, 16_000, 30_000, 50_000,
                                                                                   70_000, 90_000)})
        head_shape = optax.piecewise_constant_schedule(1.0, {b: 0.5 for b in (20_000, 40_000, 60_000, 80_000)})
    return (lambda count: encoder_lr * encoder_shape(count)), (lambda count: head_lr * head_shape(count))


def optimizer(config: AgentConfig, hyper: Hyper | None = None, clip: float | None = None) -> optax.GradientTransformation:
    """The optimiser of one network (see the module docstring and `learning_rates`) at `hyper`'s rates; `clip`:
    global gradient-norm clip of its heads. Without `hyper` (to `init` a state, which does not depend on the
    rates) the rates are 1."""
    rates = (hyper.encoder_lr, hyper.head_lr) if hyper is not None else ()
    encoder_lr, head_lr = learning_rates(config, *rates)
    head = optax.adamw(head_lr, eps=1e-5, weight_decay=1e-5)
    if clip is not None:
        head = optax.chain(optax.clip_by_global_norm(clip), head)

    def labels(params):
        return {"params": {k: jax.tree.map(lambda _: "encoder" if k == "encoder" else "head", v)
                           for k, v in params["params"].items()}}

    return optax.multi_transform({"encoder": optax.adam(encoder_lr), "head": head}, labels)


def init(key: jax.Array, config: AgentConfig, num_points: int) -> TrainState:
    """Initialises parameters (targets start as copies) and optimiser states."""
    k_a, k_c = jax.random.split(key)
    xyz = jnp.zeros((1, num_points, 3))
    valid = jnp.ones((1, num_points), bool)
    remaining = jnp.zeros((1,))
    actor_params = config.actor.init(k_a, xyz, valid, remaining)
    critic_params = config.critic.init(k_c, xyz, valid, remaining, jnp.zeros((1, 6)))
    return TrainState(
        actor_params=actor_params,
        critic_params=critic_params,
        actor_target=actor_params,
        critic_target=critic_params,
        actor_opt=optimizer(config).init(actor_params),
        critic_opt=optimizer(config, clip=config.critic_grad_clip).init(critic_params),
        step=jnp.zeros((), jnp.int32),
    )


def update_targets(config: AgentConfig, state: TrainState, actor_params, critic_params, step, tau):
    """The targets after update `step`: the actor's and the critic's Polyak-averaged toward the new parameters at
    rate `tau` (() traced or a float), and the critic's Q2 head copied outright every `config.hard_update_interval` updates. Returns
    (actor_target, critic_target)."""
    def soft(target, online):
        return jax.tree.map(lambda t, o: t + tau * (o - t), target, online)

    actor_target = soft(state.actor_target, actor_params)
    critic_target = soft(state.critic_target, critic_params)
    hard = (step % config.hard_update_interval) == 0
    params = dict(critic_target["params"])
    for name in params:
        if name.startswith("q2_"):
            params[name] = jax.tree.map(lambda t, o: jnp.where(hard, o, t), state.critic_target["params"][name],
                                        critic_params["params"][name])
    return actor_target, {"params": params}


def grouping_rows(config: AgentConfig, rows: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """The `groups_*` and `next_groups_*` replay fields (`replay.group_spec`) of rows with points / next_points."""
    encoder = PRESETS[config.preset]
    out = {}
    for prefix in ("", "next_"):
        groups = pointnet2.group_indices(encoder, rows[prefix + "points"].astype(jnp.float32), rows[prefix + "valid"])
        out.update({f"{prefix}groups_{name}": value for name, value in groups._asdict().items()})
    return out


def batch_groups(config: AgentConfig, batch: dict[str, jax.Array]) -> tuple[pointnet2.Groups, pointnet2.Groups]:
    """The grouping of the batch's clouds s and s': as stored with the rows, else computed here.

    Computed, both sets go through one `group_indices` call over 2B clouds: FPS is a loop of one small step per
    centre, so on a GPU its cost is the number of steps, which one call over both sets halves."""
    if "groups_centres1" in batch:
        return tuple(pointnet2.Groups(*(batch[f"{prefix}groups_{name}"].astype(jnp.int32) if "ok" not in name
                                        else batch[f"{prefix}groups_{name}"] for name in pointnet2.Groups._fields))
                     for prefix in ("", "next_"))
    both = pointnet2.group_indices(PRESETS[config.preset],
                                   jnp.concatenate([batch["points"], batch["next_points"]]),
                                   jnp.concatenate([batch["valid"], batch["next_valid"]]))
    size = batch["points"].shape[0]
    return (jax.tree.map(lambda a: a[:size], both), jax.tree.map(lambda a: a[size:], both))


def update(config: AgentConfig, state: TrainState, batch: dict[str, jax.Array], key: jax.Array,
           hyper: Hyper) -> tuple[TrainState, dict[str, jax.Array]]:
    """One gradient update of actor and critic from the same parameter values and the same random draws.

    The five encoder passes see two sets of clouds (s and s'); their grouping (FPS and ball queries, most of a CPU
    encoder pass) comes from the batch's `groups_*` fields when the replay stores them, else is computed once per
    set here. With `config.augment` every row is first reflected by a random mirror symmetry (`augment.py`)."""
    k_critic, k_actor, k_augment = jax.random.split(key, 3)
    actor_apply, critic_apply = config.actor.apply, config.critic.apply
    batch = augment.augment_batch(batch, k_augment, config.augment)
    groups, next_groups = batch_groups(config, batch)
    batch = dict(batch, groups=groups, next_groups=next_groups)
    step = state.step + 1
    apply_rl = ((step % config.loss.policy_delay) == 0).astype(jnp.float32)

    (c_loss, c_metrics), c_grads = jax.value_and_grad(losses.critic_loss, has_aux=True)(
        state.critic_params, state.critic_target, state.actor_params, state.actor_target, batch, k_critic, hyper,
        config.loss, actor_apply, critic_apply)
    (a_loss, a_metrics), a_grads = jax.value_and_grad(losses.actor_loss, has_aux=True)(
        state.actor_params, state.critic_params, batch, k_actor, hyper, apply_rl, config.loss, actor_apply,
        critic_apply)

    c_updates, critic_opt = optimizer(config, hyper, config.critic_grad_clip).update(
        c_grads, state.critic_opt, state.critic_params)
    a_updates, actor_opt = optimizer(config, hyper).update(a_grads, state.actor_opt, state.actor_params)
    critic_params = optax.apply_updates(state.critic_params, c_updates)
    actor_params = optax.apply_updates(state.actor_params, a_updates)
    actor_target, critic_target = update_targets(config, state, actor_params, critic_params, step, hyper.tau)
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, **c_metrics, **a_metrics,
               "critic_grad_norm": optax.tree.norm(c_grads), "actor_grad_norm": optax.tree.norm(a_grads)}
    return TrainState(actor_params, critic_params, actor_target, critic_target, actor_opt, critic_opt, step), metrics
