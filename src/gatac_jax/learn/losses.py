"""The one loss module: BC, goal-auxiliary, TD3-style critic and the three algorithms behind one switch.

- `bc`:   actor = BC + w*goal-aux; critic = w*goal-aux only (no TD learning).
- `ddpg`: GA-DDPG. actor = lam*BC + (1-lam)*(-min Q(s, mean)) + w*aux; critic target
          y = r + gamma (1-d) min Q'(s', pi'(s') + eps), eps zero-mean, clipped (GA-DDPG's is biased negative: not copied).
- `tac`:  GA-TAC. The RL term becomes alpha*LNQ(s, a~) - min Q(s, a~) on a reparameterised sample a~, and the target
          y = r + gamma (1-d) [min Q'(s', a~') - alpha*LNQ(s', a~')] with a~' ~ pi(.|s') (`tac.md` §6.3), or without
          the entropy term (`LossConfig.entropy_in_target`, the paper's Eq. (7) as printed).
q, alpha, lam and the goal-aux weight w (GA-DDPG: 1) are traced arrays (`Hyper`), so the update vmaps over a
population; the algorithm is static. The RL term of the actor is applied every `policy_delay`-th update (TD3); BC
and aux every update.

Batch layout (leading axis B): points (B, N, 3) hand-frame m, valid (B, N), remaining (B,), action (B, 6),
expert_action (B, 6), goal (B, 7), reward (B,), terminal (B,), expert (B,) bool (the row has an expert label),
expert_episode (B,) bool (the expert acted), dart (B,) bool (a DART-perturbed step), success (B,) bool (the episode
succeeded), next_points, next_valid, next_remaining; for a set-valued goal target (`LossConfig.goal_set_margin`) also
goal_set_points (B, G, 6, 3) and goal_set_valid (B, G), the grasps of the row's object in its hand frame
(`with_goal_sets`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, NamedTuple, get_args

import jax
import jax.numpy as jnp
import optax

from gatac_jax.learn import tsallis
from gatac_jax.learn.networks import ACTION_SCALE, hand_distance, pose_control_points, squash
from gatac_jax.sim.geometry import euler_sxyz_to_matrix, quat_wxyz_to_matrix
from gatac_jax.sim.gripper import CONTROL_POINTS, CONTROL_POINTS_ROTZ

Algorithm = Literal["bc", "ddpg", "tac"]
ALGOS: tuple[str, ...] = get_args(Algorithm)  # BC, GA-DDPG, GA-TAC: the one list of them



class Hyper(NamedTuple):
    """Hyper-parameters that may differ across a vmapped population: arrays of shape () (a population's: (M,)).

    They enter the compiled programs as arguments, not constants, so a population over any of them shares one
    program (`training.trainer.population_iteration`). A run's values come from `TrainConfig.hyper()`; the defaults
    here are GA-DDPG's, for the learn layer's own callers (tests, benchmarks)."""

    q: jax.Array  # entropic index (tac)
    alpha: jax.Array  # entropy weight (tac)
    lam: jax.Array  # BC weight; the RL term gets 1 - lam
    aux_weight: jax.Array | float = 1.0  # weight of the goal-auxiliary losses (actor and critic)
    tau: jax.Array | float = 1e-4  # Polyak rate of the targets (`agent.update_targets`)
    encoder_lr: jax.Array | float = 1e-3  # the encoders' Adam rate before its schedule (`agent.learning_rates`)
    head_lr: jax.Array | float = 3e-4  # the MLP heads' AdamW rate before its schedule
    explore_noise: jax.Array | float = 0.1  # ddpg's exploration std, a fraction of each action limit
    dagger_prob: jax.Array | float = 0.5  # probability that a policy step in the DAgger window is labelled


@dataclasses.dataclass(frozen=True)
class LossConfig:
    algo: Algorithm = "tac"
    gamma: float = 0.95
    target_noise: float = 0.1  # ddpg target smoothing std, as a fraction of each action limit
    target_noise_clip: float = 0.25  # ... clipped at this fraction
    policy_delay: int = 2
    # Compute the actor's delayed RL term inside a `lax.cond`, only on the updates that apply it, instead of every
    # update times 0 (the same function: update for update equal to float rounding). Its critic pass, forward and
    # backward to the action, is one of the update's five encoder passes. Off by default: on the 2-core CPU the cpu
    # preset's update showed no clear gain (docs/benchmarks.md), and it changes the rounding of the recorded CPU
    # runs; its GPU gain is not measured yet (`bench update --skip-unapplied-rl`).
    skip_unapplied_rl: bool = False
    # Goal-aux losses blind to the grasp's half turn about its approach axis (the same grip with the fingers
    # swapped, which the grasp sets hold both of): the lower of the two point-matching distances. A change beyond
    # GA-DDPG, whose regression averages the two when the expert's choice between them is not visible.
    aux_symmetric: bool = False
    # Goal-aux losses on every row of a policy iteration too, not only on the steps of successful episodes
    # (GA-DDPG's mask). For rows whose goal is a target of the visited state itself: the grasp nearest the hand
    # (`TrainConfig.policy_goals`). A change beyond GA-DDPG: its policy episodes succeed often enough to train
    # the goal heads on the learner's own states; a learner whose policy episodes succeed 0-16 % of the time
    # (the cpu default's) gets few such rows.
    aux_on_policy_rows: bool = False
    # > 0 (m of hand-point distance): a set-valued goal target. A row's goal-aux loss is the point matching to the
    # grasp nearest the prediction among the object's grasps that are at most this much further from the hand
    # than the row's own goal (the expert's choice): a near-tie the cloud cannot resolve stops being a target
    # the head can only average. Needs the batch's `goal_set_points` (`goal_set_points`). Beyond GA-DDPG.
    goal_set_margin: float = 0.0
    # The goal-conditioned action head reads the row's goal (the expert's grasp) in the BC loss instead of its
    # own prediction (needs `Actor.goal_conditioned`); acting, it reads the prediction. Beyond GA-DDPG.
    teacher_forcing: bool = False
    # > 0 (m): train the actor's dense grasp head (`Actor.dense_goals`, beyond GA-DDPG): each SA1 centre's target
    # is, of the object's grasps whose contact point lies within this distance of the centre, the one nearest the
    # hand, and its score says whether there is one (`dense_grasp_loss`). The target needs no expert, so it
    # trains on every row. Needs the batch's `goal_set_points`.
    dense_radius: float = 0.0
    dense_weight: float = 1.0  # weight of the dense loss in the actor's loss
    # tac: the critic target carries the entropy term, -alpha*LNQ(s', a~') (TAC's soft target, `tac.md` §6.3);
    # False: y = r + gamma (1-d) min Q'(s', a~'), the paper's Eq. (7) as printed, so Q estimates the reward alone
    # and the entropy acts in the actor's loss only.
    entropy_in_target: bool = True

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {', '.join(ALGOS)}; got {self.algo!r}")
        if self.goal_set_margin < 0:
            raise ValueError(f"goal_set_margin must be >= 0, got {self.goal_set_margin}")
        if self.dense_radius < 0 or self.dense_weight < 0:
            raise ValueError("dense_radius and dense_weight must be >= 0")

    @property
    def needs_goal_sets(self) -> bool:
        """Whether the batches must carry the grasps of each row's object (`with_goal_sets`)."""
        return self.goal_set_margin > 0 or self.dense_radius > 0


# Actor metrics that `LossConfig.skip_unapplied_rl` computes only on the updates that apply the delayed RL term (0
# on the others): averaged over those, as its metric `rl_applied` marks them (`delayed_metric_means`).
DELAYED_METRICS = ("rl", "lnq")


def delayed_metric_means(metrics: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Each metric's mean over a scan's updates (leading axis); with an `rl_applied` metric (which it drops),
    `DELAYED_METRICS` over the updates that applied the RL term only (0 if none did)."""
    metrics = dict(metrics)
    applied = metrics.pop("rl_applied", None)
    out = {}
    for name, value in metrics.items():
        if applied is not None and name in DELAYED_METRICS:
            out[name] = jnp.sum(value * applied) / jnp.maximum(jnp.sum(applied), 1.0)
        else:
            out[name] = jnp.mean(value)
    return out


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    mask = mask.astype(x.dtype)
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def action_control_points(action: jax.Array) -> jax.Array:
    """(B, 6) [t, euler sxyz] -> (B, 6, 3) control points moved by that pose."""
    rot = euler_sxyz_to_matrix(action[:, 3:])
    return jnp.einsum("bij,pj->bpi", rot, CONTROL_POINTS) + action[:, None, :3]


def goal_control_points(goal: jax.Array) -> jax.Array:
    """(B, 7) [quat wxyz, t] -> (B, 6, 3) rotz control points moved by that pose."""
    return pose_control_points(goal)


def point_matching(points_a: jax.Array, points_b: jax.Array, mask: jax.Array) -> jax.Array:
    """GA-DDPG's PM loss: L1 over xyz, mean over the 6 points and the masked batch."""
    return masked_mean(pm_rows(points_a, points_b), mask)


# The rotz control points of a grasp turned by pi about its approach axis: the two fingers' points swap.
FLIPPED_POINTS = jnp.array([0, 1, 3, 2, 5, 4])


def goal_loss(goal_pred: jax.Array, goal: jax.Array, mask: jax.Array, symmetric: bool) -> jax.Array:
    """Goal-aux point matching of predicted and stored goals (B, 7) over the masked rows; `symmetric` takes the
    nearer of the stored grasp and its half-turned twin for each row."""
    pred, target = goal_control_points(goal_pred), goal_control_points(goal)
    per_row = pm_rows(pred, target)
    if symmetric:
        flipped = pm_rows(pred, target[:, FLIPPED_POINTS])
        per_row = jnp.minimum(per_row, flipped)
    return masked_mean(per_row, mask)


def grasp_control_points(grasp_poses: jax.Array) -> jax.Array:
    """Hand poses (..., 4, 4) -> their rotz control points (..., 6, 3) in the poses' frame."""
    return jnp.einsum("...ij,pj->...pi", grasp_poses[..., :3, :3], CONTROL_POINTS_ROTZ) + grasp_poses[..., None, :3, 3]


def goal_set_points(grasp_points: jax.Array, object_id: jax.Array, object_pose: jax.Array) -> jax.Array:
    """The grasps of each row's object in that row's hand frame: grasp_points (K, G, 6, 3) object frame
    (`grasp_control_points`), object_id (B,) int, object_pose (B, 7) [quat wxyz, t] the object in the hand frame
    -> (B, G, 6, 3) m."""
    rot = quat_wxyz_to_matrix(object_pose[:, :4])
    return jnp.einsum("bij,bgpj->bgpi", rot, grasp_points[object_id]) + object_pose[:, None, None, 4:]


def with_goal_sets(batch: dict[str, jax.Array], grasp_points: jax.Array, grasp_valid: jax.Array
                   ) -> dict[str, jax.Array]:
    """The batch plus the grasps of each row's object in its hand frame, for `goal_set_loss`: goal_set_points
    (B, G, 6, 3) and goal_set_valid (B, G), from grasp_points (K, G, 6, 3) and grasp_valid (K, G)."""
    ids = batch["object_id"]
    return dict(batch, goal_set_points=goal_set_points(grasp_points, ids, batch["object_pose"]),
                goal_set_valid=grasp_valid[ids])


def pm_rows(points_a: jax.Array, points_b: jax.Array) -> jax.Array:
    """Point matching per row (no batch mean): (..., 6, 3) x (..., 6, 3) -> (...)."""
    return jnp.mean(jnp.sum(jnp.abs(points_a - points_b), axis=-1), axis=-1)


def goal_set_loss(goal_pred: jax.Array, goal: jax.Array, set_points: jax.Array, set_valid: jax.Array,
                  mask: jax.Array, margin: float) -> jax.Array:
    """Set-valued goal-aux loss (`LossConfig.goal_set_margin`): per row, the point matching of the prediction
    (B, 7) to the nearest of the stored goal (B, 7) and the valid grasps of `set_points` (B, G, 6, 3)
    (`set_valid` (B, G)) whose hand-point distance from the hand (the frame's origin) is at most `margin` more
    than the stored goal's; mean over the masked rows."""
    pred, target = goal_control_points(goal_pred), goal_control_points(goal)
    near = set_valid & (hand_distance(set_points) <= hand_distance(target)[:, None] + margin)
    to_set = jnp.where(near, pm_rows(pred[:, None], set_points), jnp.inf)
    per_row = jnp.minimum(pm_rows(pred, target), jnp.min(to_set, axis=1))
    return masked_mean(per_row, mask)


def goal_aux_loss(goal_pred: jax.Array, batch: dict[str, jax.Array], config: "LossConfig") -> jax.Array:
    """The goal-aux loss of a goal head's prediction (B, 7) on the batch, as `config` asks for."""
    mask = goal_mask(batch, config)
    if config.goal_set_margin > 0:
        return goal_set_loss(goal_pred, batch["goal"], batch["goal_set_points"], batch["goal_set_valid"], mask,
                             config.goal_set_margin)
    return goal_loss(goal_pred, batch["goal"], mask, config.aux_symmetric)


# The dense score's binary cross-entropy (~0.1-0.7) enters the dense loss at this weight, so that the point
# matching (~0.01-0.05 m) still leads it.
DENSE_SCORE_WEIGHT = 0.05


def dense_targets(centre_xyz: jax.Array, centre_valid: jax.Array, set_points: jax.Array, set_valid: jax.Array,
                  radius: float) -> tuple[jax.Array, jax.Array]:
    """The dense head's per-centre targets (`dense_grasp_loss`): for centres (B, M, 3) with valid (B, M), the grasp
    nearest the hand (hand-point distance) among the valid grasps (set_points (B, G, 6, 3), set_valid (B, G))
    whose contact point, the mean of the 4 finger points, is within `radius` m of the centre. Returns (its rotz
    control points (B, M, 6, 3), arbitrary where there is none; has (B, M) bool, a valid centre with one)."""
    contact = jnp.mean(set_points[:, :, 2:, :], axis=2)  # (B, G, 3)
    gap = jnp.linalg.norm(centre_xyz[:, :, None, :] - contact[:, None, :, :], axis=-1)  # (B, M, G)
    near = set_valid[:, None, :] & (gap < radius)
    cost = jnp.where(near, hand_distance(set_points)[:, None, :], jnp.inf)
    target = jnp.take_along_axis(set_points, jnp.argmin(cost, axis=-1)[:, :, None, None], axis=1)
    return target, centre_valid & jnp.any(near, axis=-1)


def dense_grasp_loss(grasps: jax.Array, logits: jax.Array, centre_xyz: jax.Array, centre_valid: jax.Array,
                     set_points: jax.Array, set_valid: jax.Array, radius: float) -> tuple[jax.Array, jax.Array]:
    """The dense grasp head's losses (`LossConfig.dense_radius`): per valid centre (centre_xyz (B, M, 3), valid
    (B, M)), the target is the grasp nearest the hand among the object's valid grasps (set_points (B, G, 6, 3),
    set_valid (B, G)) whose contact point (the mean of the 4 finger points) is within `radius` m of the centre.
    Returns (the point matching of the predicted grasps (B, M, 7) to their targets (`dense_targets`), mean over
    the centres that have one; the score logits' (B, M) binary cross-entropy for "has one", mean over the valid
    centres)."""
    target, has = dense_targets(centre_xyz, centre_valid, set_points, set_valid, radius)
    match = masked_mean(pm_rows(pose_control_points(grasps), target), has)
    score = masked_mean(optax.sigmoid_binary_cross_entropy(logits, has.astype(logits.dtype)), centre_valid)
    return match, score


def goal_mask(batch: dict[str, jax.Array], config: LossConfig) -> jax.Array:
    """(B,) bool: the rows the goal-aux losses train on (see `LossConfig.aux_on_policy_rows`)."""
    if config.aux_on_policy_rows:
        return batch["success"] | ~batch["expert_episode"]
    return batch["success"]


def _obs(batch, prefix=""):
    return batch[prefix + "points"], batch[prefix + "valid"], batch[prefix + "remaining"]


def _groups(batch, prefix=""):
    """The clouds' precomputed PointNet++ grouping if the update supplied it (`agent.update` does), else None."""
    return batch.get(prefix + "groups")


def with_online_encoder(target_params: Any, online_params: Any) -> Any:
    """Target heads on the online encoder: GA-DDPG keeps no target copies of the PointNets (`ga_ddpg.md` §5.3)."""
    params = dict(target_params["params"])
    params["encoder"] = online_params["params"]["encoder"]
    return {"params": params}


def sample_action(actor_out, key):
    """Reparameterised sample: returns (pre-tanh z (B, 6), action (B, 6))."""
    mean, log_std, _ = actor_out
    z = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return z, squash(z)


def target_smoothing_noise(key: jax.Array, shape: tuple[int, ...], config: LossConfig) -> jax.Array:
    """GA-DDPG's (TD3's) target policy smoothing, in env units (m, rad): Gaussian with std `target_noise` of each
    action limit, clipped at `target_noise_clip` of it. shape: (B, 6). Zero-mean, unlike GA-DDPG's draw from
    [-6 sigma, -3 sigma] (`ga_ddpg.md`)."""
    noise = jnp.clip(jax.random.normal(key, shape) * config.target_noise, -config.target_noise_clip,
                     config.target_noise_clip)
    return noise * jnp.asarray(ACTION_SCALE)


def critic_loss(critic_params, critic_target, actor_params, actor_target, batch, key, hyper: Hyper,
                config: LossConfig, actor_apply, critic_apply):
    """Returns (loss, metrics). Gradients flow into `critic_params` only."""
    groups, next_groups = _groups(batch), _groups(batch, "next_")
    q1, q2, goal_pred = critic_apply(critic_params, *_obs(batch), batch["action"], groups=groups)
    aux = goal_aux_loss(goal_pred, batch, config)
    metrics = {"critic_aux": aux, "q1": jnp.mean(q1)}
    aux = hyper.aux_weight * aux
    if config.algo == "bc":
        return aux, metrics

    next_obs = _obs(batch, "next_")
    target = with_online_encoder(critic_target, critic_params)
    if config.algo == "ddpg":
        mean, _, _ = actor_apply(with_online_encoder(actor_target, actor_params), *next_obs, groups=next_groups)
        next_action = squash(mean) + target_smoothing_noise(key, mean.shape, config)
        tq1, tq2, _ = critic_apply(target, *next_obs, next_action, groups=next_groups)
        next_value = jnp.minimum(tq1, tq2)
    else:
        out = actor_apply(actor_params, *next_obs, groups=next_groups)
        z, next_action = sample_action(out, key)
        tq1, tq2, _ = critic_apply(target, *next_obs, next_action, groups=next_groups)
        lnq = tsallis.lnq_per_dimension(z, out[0], out[1], hyper.q)
        next_value = jnp.minimum(tq1, tq2)
        if config.entropy_in_target:
            next_value = next_value - hyper.alpha * lnq
        metrics["next_lnq"] = jnp.mean(lnq)
    y = jax.lax.stop_gradient(batch["reward"] + config.gamma * (1.0 - batch["terminal"]) * next_value)
    td_mask = ~batch["dart"]
    td = masked_mean(optax.huber_loss(q1, y) + optax.huber_loss(q2, y), td_mask)
    metrics.update(td=td, target=jnp.mean(y))
    return td + aux, metrics


def actor_loss(actor_params, critic_params, batch, key, hyper: Hyper, apply_rl: jax.Array, config: LossConfig,
               actor_apply, critic_apply):
    """Returns (loss, metrics). Gradients flow into `actor_params` only; `apply_rl` () 1 or 0 gates the delayed RL
    term. With `config.skip_unapplied_rl` the term is computed only where it is 1: the metrics `rl` and `lnq`
    (tac) are 0 elsewhere, and `rl_applied` says which (`DELAYED_METRICS`)."""
    obs = _obs(batch)
    groups = _groups(batch)
    # Teacher forcing: the action head reads the expert's goal for BC; the RL term (not bc's) needs the mean of the
    # acting policy, which reads the prediction, so it costs a second forward pass there.
    forced = batch["goal"] if config.teacher_forcing else None
    goal_in = forced if config.algo == "bc" else None
    if config.dense_radius > 0:
        out, sown = actor_apply(actor_params, *obs, groups=groups, goal_in=goal_in, mutable=["intermediates"])
        dense_match, dense_score = dense_grasp_loss(*sown["intermediates"]["dense_grasps"][0],
                                                    batch["goal_set_points"], batch["goal_set_valid"],
                                                    config.dense_radius)
    else:
        out = actor_apply(actor_params, *obs, groups=groups, goal_in=goal_in)
    mean, log_std, goal_pred = out
    bc_mean = mean
    if forced is not None and config.algo != "bc":
        bc_mean = actor_apply(actor_params, *obs, groups=groups, goal_in=forced)[0]
    bc = point_matching(action_control_points(squash(bc_mean)), action_control_points(batch["expert_action"]),
                        batch["expert"])
    aux = goal_aux_loss(goal_pred, batch, config)
    metrics = {"bc": bc, "actor_aux": aux, "log_std": jnp.mean(log_std)}
    aux = hyper.aux_weight * aux
    if config.dense_radius > 0:
        metrics.update(dense_match=dense_match, dense_score=dense_score)
        aux = aux + config.dense_weight * (dense_match + DENSE_SCORE_WEIGHT * dense_score)
    if config.algo == "bc":
        return bc + aux, metrics

    rl_mask = ~(batch["expert_episode"] & batch["success"])

    def rl_term(out):  # -> (rl, mean LNQ; 0 for ddpg)
        mean, log_std, _ = out
        if config.algo == "ddpg":
            q1, q2, _ = critic_apply(critic_params, *obs, squash(mean), groups=groups)
            return masked_mean(-jnp.minimum(q1, q2), rl_mask), jnp.zeros(())
        z, action = sample_action(out, key)
        q1, q2, _ = critic_apply(critic_params, *obs, action, groups=groups)
        lnq = tsallis.lnq_per_dimension(z, mean, log_std, hyper.q)
        return masked_mean(hyper.alpha * lnq - jnp.minimum(q1, q2), rl_mask), jnp.mean(lnq)

    if config.skip_unapplied_rl:  # under a population's vmap the predicate is batched: the cond runs both branches
        rl, lnq = jax.lax.cond(apply_rl > 0, rl_term, lambda out: (jnp.zeros(()), jnp.zeros(())), out)
        metrics["rl_applied"] = (apply_rl > 0).astype(jnp.float32)
    else:
        rl, lnq = rl_term(out)
    metrics["rl"] = rl
    if config.algo == "tac":
        metrics["lnq"] = lnq
    return hyper.lam * bc + (1.0 - hyper.lam) * apply_rl * rl + aux, metrics
