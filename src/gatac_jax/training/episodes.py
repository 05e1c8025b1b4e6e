"""Whole batched episodes for training and evaluation: what acts and what is kept, stepped by `rollout.run`
(traceable; jit them).

Training episodes follow GA-DDPG's schedule (`ga_ddpg.md` §4.3); per iteration the whole batch is either
- an **expert iteration**: the expert acts throughout, with DART perturbations at steps 6-12 (rows flagged `dart`);
  every row carries the expert label and the `expert_episode` flag; or
- a **policy iteration**: the expert acts for the first k ~ U{0..expert_init_max} steps of each env
  (`TrainConfig.expert_init_steps`),
  then the learner's exploring policy does and the point-cloud trigger decides when to grasp. At DAgger steps
  (window `dagger_steps`, probability `dagger_prob`) the row gets the expert's label for the visited state;
  `label_expert_init` labels the expert-acted first k steps too (GA-DDPG does not). With `replan_candidates`
  > 0 the labels (and goals) of the learner's steps come from a grasp chosen again at the visited state
  (`Expert.replan`), as GA-DDPG's DAgger replans with OMG; otherwise from the episode's grasp.

With `predict_goal` (the learner's goal head) and an expert whose `follow_margin` > 0, the grasp of every episode,
expert or policy, is chosen at the reset among the near-nearest as the one nearest the learner's predicted goal
(`Expert.choose`), so that the expert's labels pick the mode the learner already leans to instead of an
unobservable near-tie.

Every row stores the expert's action for its state and the goal (the expert's grasp in the hand frame), as in
GA-DDPG. With `nearest_policy_goals` the rows of a policy iteration store instead the grasp nearest the hand at
that state (`Expert.nearest_goal`; GA-DDPG uses the nearest grasp in explore episodes without DAgger, until the
first contact), a target the learner's own states define, on which the goal-aux losses then train on every such
row (`LossConfig.aux_on_policy_rows`), not only on successful episodes. It is recomputed at every step, also on
DAgger rows, whose action label still points at the episode's grasp (the default actor's action head does not
read the goal), and after a contact (the policy phase ends at the trigger, before the hand closes). The reward is sparse: 1 on an episode's last policy step if the lift succeeded, which is also the terminal
step (a fall ends the episode with 0).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from gatac_jax.env import rollout
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.expert.policy import Expert
from gatac_jax.expert.episodes import DartConfig, dart_action
from gatac_jax.jax_setup import shard_batch

# (obs dict with points (B, N, 3), valid (B, N), remaining_steps (B,); key) -> actions (B, 6) in env units.
ActFn = Callable[[dict[str, jax.Array], jax.Array], jax.Array]
# obs dict as above -> the learner's predicted goals (B, 7) [qw, qx, qy, qz, tx, ty, tz] in the hand frame.
GoalFn = Callable[[dict[str, jax.Array]], jax.Array]

GA_DDPG_DART = DartConfig(enabled=True)


def _obs_row(obs: dict[str, jax.Array], prefix: str = "") -> dict[str, jax.Array]:
    return {prefix + "points": obs["points"].astype(jnp.float16), prefix + "valid": obs["valid"],
            prefix + "remaining": obs["remaining_steps"]}


def last_policy_step(policy_step: jax.Array) -> jax.Array:
    """(T, B) bool "this step executed an action" -> (T, B) bool "and it was the episode's last such step"."""
    later = jnp.concatenate([policy_step[1:], jnp.zeros_like(policy_step[:1])])
    return policy_step & ~later


def training_episodes(env: GraspEnv, expert: Expert, act: ActFn, keys: jax.Array, object_ids: jax.Array,
                      expert_iteration: jax.Array, *, expert_init_max: int, dagger_steps: tuple[int, int],
                      dagger_prob: float, label_expert_init: bool = False, replan_candidates: int = 0,
                      dart: DartConfig = GA_DDPG_DART, predict_goal: GoalFn | None = None,
                      nearest_policy_goals: bool = False) -> tuple[dict, jax.Array, dict]:
    """One episode in each of B envs. keys (B, 2), object_ids (B,), expert_iteration () bool (traced).

    Returns (rows, row_mask, stats): rows maps every `replay.transition_spec` field to (T * B, ...) arrays
    (T = env.config.horizon, time-major: only the first `horizon` steps can execute actions; the scripted tail
    after them runs in `rollout.scripted_tail`), row_mask (T * B,) marks the real transitions (steps that executed
    an action), stats holds `rollout.outcome`'s per-env arrays (B,) and the counts of rows.
    """
    cfg = env.config
    batch = keys.shape[0]
    keys, object_ids = shard_batch((keys, object_ids), batch)  # the resets too are spread over the devices
    split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)  # (B, 3, 2): reset, expert-init length, steps
    state = jax.vmap(env.reset)(split[:, 0], object_ids)
    preferred = predict_goal(state.obs) if predict_goal is not None and expert.config.follow_margin > 0 else None
    grasp_ids = expert.ensure_grasps(state, jnp.full((batch,), -1, jnp.int32), preferred)
    init_steps = jax.vmap(lambda k: jax.random.randint(k, (), 0, expert_init_max + 1))(split[:, 1])
    init_steps = jnp.where(expert_iteration, cfg.steps_per_episode, init_steps)

    def decide(state, key) -> rollout.Decision:
        k_act, k_dart, k_dagger = jax.random.split(key, 3)
        expert_action, goal, at_grasp = jax.vmap(expert.act)(state, grasp_ids)
        # The policy's forward pass is skipped outright in expert iterations (a batch-level cond). Both branches
        # say where their rows live: without it XLA may compute the whole batch's pass on every device.
        policy_action = jax.lax.cond(expert_iteration, lambda: shard_batch(jnp.zeros((batch, 6)), batch),
                                     lambda: shard_batch(act(shard_batch(state.obs, batch), k_act), batch))
        expert_acts = state.info["step"] < init_steps
        label_action, label_goal = expert_action, goal
        if replan_candidates:
            # The learner's steps are labelled toward the grasp the expert would choose from the visited state.
            def replanned():
                action, goal_now, _ = jax.vmap(expert.act)(state, expert.replan(state, replan_candidates))
                return action, goal_now

            replan_action, replan_goal = jax.lax.cond(expert_iteration, lambda: (expert_action, goal), replanned)
            label_action = jnp.where(expert_acts[:, None], expert_action, replan_action)
            label_goal = jnp.where(expert_acts[:, None], goal, replan_goal)
        if nearest_policy_goals:
            label_goal = jax.lax.cond(expert_iteration, lambda: label_goal,
                                      lambda: jax.vmap(expert.nearest_goal)(state))
        dart_executed, perturbed = jax.vmap(lambda k, s, a: dart_action(k, s, a, dart))(
            jax.random.split(k_dart, batch), state.info["step"], expert_action)
        perturbed = perturbed & expert_iteration
        action = jnp.where(expert_acts[:, None], jnp.where(perturbed[:, None], dart_executed, expert_action),
                           policy_action)
        extras = {"expert_action": label_action, "goal": label_goal, "perturbed": perturbed,
                  "expert_acts": expert_acts, "k_dagger": k_dagger}
        return rollout.Decision(action, expert_acts & at_grasp & ~perturbed, ~expert_acts, extras)

    def record(state, decision, next_state) -> dict[str, jax.Array]:
        extras = decision.extras
        step = state.info["step"]
        in_window = (step >= dagger_steps[0]) & (step < dagger_steps[1])
        dagger = ~extras["expert_acts"] & in_window & (
            jax.random.uniform(extras["k_dagger"], (batch,)) < dagger_prob)
        if label_expert_init:
            dagger = dagger | extras["expert_acts"]
        return {**_obs_row(state.obs), **_obs_row(next_state.obs, "next_"), "action": decision.action,
                "expert_action": extras["expert_action"], "goal": extras["goal"],
                "object_id": state.info["object_id"], "object_pose": jax.vmap(env.object_in_hand)(state.data),
                "expert": expert_iteration | dagger, "expert_episode": jnp.broadcast_to(expert_iteration, (batch,)),
                "dart": extras["perturbed"] & next_state.info["policy_step"],
                "policy_step": next_state.info["policy_step"]}

    state, rows = rollout.run(env, state, rollout.step_keys(split[0, 2], cfg), decide, record)
    success = state.info["success"]
    mask = rows.pop("policy_step")
    terminal = last_policy_step(mask)
    rows.update(terminal=terminal.astype(jnp.float32), reward=(terminal & success[None]).astype(jnp.float32),
                success=jnp.broadcast_to(success[None], terminal.shape))
    rows = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), rows)
    stats = {**rollout.outcome(state), "rows": jnp.sum(mask), "dart_rows": jnp.sum(rows["dart"]),
             "labelled_rows": jnp.sum(rows["expert"] & mask.reshape(-1))}
    return rows, mask.reshape(-1), stats


def evaluation_step_keys(keys: jax.Array, env: GraspEnv) -> jax.Array:
    """(horizon, 2) step keys of the evaluation episodes whose reset keys are `keys` (B, 2)."""
    return rollout.step_keys(jax.random.fold_in(keys[0], 1), env.config)


def policy_episodes(env: GraspEnv, act: ActFn, keys: jax.Array, object_ids: jax.Array) -> dict[str, jax.Array]:
    """Evaluation: the policy acts from the first step, the point-cloud trigger decides when to grasp.

    Returns `rollout.outcome`: per env success, fell, diverged, steps (policy steps taken) and reset_ok (B,).
    `video.record_episodes` runs these episodes too (the same reset and step keys), recording every state.
    """
    keys, object_ids = shard_batch((keys, object_ids))
    state = jax.vmap(env.reset)(keys, object_ids)
    state, _ = rollout.run(env, state, evaluation_step_keys(keys, env), policy_controller(act))
    return rollout.outcome(state)


def policy_controller(act: ActFn) -> rollout.Controller:
    """The learner acting from the first step: `act` on the observation, the trigger decides when to grasp."""
    return lambda state, key: rollout.policy_decision(act(state.obs, key))
