"""Whole expert episodes in the batched environment (one compiled program, `rollout.run`), with optional DART
noise.

DART (GA-DDPG's expert iterations): at policy steps `dart_steps`, with probability `dart_prob` per step, a random
action (uniform within +-`dart_translation` m and +-`dart_rotation` rad) is executed instead of the expert's;
the expert replans from wherever that leaves the hand. Those steps are flagged in the trajectory.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from gatac_jax.env import rollout
from gatac_jax.env.grasp import POLICY, GraspEnv
from gatac_jax.expert.policy import Expert
from gatac_jax.sim import control


@dataclasses.dataclass(frozen=True)
class DartConfig:
    enabled: bool = False
    steps: tuple[int, int] = (6, 12)  # inclusive range of policy steps that may be perturbed
    prob: float = 0.5
    translation: float = 0.04  # m
    rotation: float = 0.2  # rad


def dart_action(key: jax.Array, step: jax.Array, expert_action: jax.Array, cfg: DartConfig,
                prob: jax.Array | float | None = None) -> tuple[jax.Array, jax.Array]:
    """(action (6,), perturbed ()): the executed action of one env at policy step `step`. `prob` (traced, may
    vary without recompiling) overrides `cfg.prob`."""
    k_coin, k_noise = jax.random.split(key)
    window = (step >= cfg.steps[0]) & (step <= cfg.steps[1])
    prob = cfg.prob if prob is None else prob
    perturbed = cfg.enabled & window & (jax.random.uniform(k_coin) < prob)
    limits = jnp.array([cfg.translation] * 3 + [cfg.rotation] * 3)
    noise = jax.random.uniform(k_noise, (6,), minval=-1.0, maxval=1.0) * limits
    return jnp.where(perturbed, noise, expert_action), perturbed


def controller(expert: Expert, grasp_ids: jax.Array, dart: DartConfig = DartConfig(),
               dart_prob: jax.Array | None = None, use_trigger: bool = False) -> rollout.Controller:
    """The expert acting toward grasps `grasp_ids` (B,) (`Expert.ensure_grasps`), with DART as `dart` says; it
    closes at its grasp, and the point-cloud trigger may close too only with `use_trigger`. The decision's extras:
    goal (B, 7), at_grasp (B,), expert_action (B, 6) (before DART), perturbed (B,)."""
    batch = grasp_ids.shape[0]

    def decide(state, key) -> rollout.Decision:
        expert_action, goal, at_grasp = jax.vmap(expert.act)(state, grasp_ids)
        action, perturbed = jax.vmap(lambda k, s, a: dart_action(k, s, a, dart, dart_prob))(
            jax.random.split(key, batch), state.info["step"], expert_action)
        return rollout.Decision(action, at_grasp & ~perturbed, jnp.full(batch, use_trigger),
                                {"goal": goal, "at_grasp": at_grasp, "expert_action": expert_action,
                                 "perturbed": perturbed})

    return decide


def step_keys(keys: jax.Array, env: GraspEnv) -> jax.Array:
    """(horizon, 2) step keys of the expert episodes whose reset keys are `keys` (B, 2)."""
    return rollout.step_keys(jax.random.fold_in(keys[0], 7), env.config)


def expert_episodes(env: GraspEnv, expert: Expert, keys: jax.Array, object_ids: jax.Array,
                    dart: DartConfig = DartConfig(), dart_prob: jax.Array | None = None,
                    use_trigger: bool = False) -> dict[str, jax.Array]:
    """Runs one full expert episode in each of B envs (traceable; jit it). keys (B, 2), object_ids (B,);
    `dart_prob` optionally overrides `dart.prob` as a traced value. `use_trigger`: the env's point-cloud grasp
    trigger may also end the approach (as in the learner's episodes), not only the expert arriving at its grasp.

    Returns per env: success (B,) bool, fell (B,), steps (B,) policy steps taken, reset_ok (B,); perturbed (B, T)
    DART flags, policy_step (B, T), at_grasp (B, T), goals (B, T, 7), actions (B, T, 6) executed, expert_actions
    (B, T, 6), hand_pos (B, T, 3), hand_rot (B, T, 3, 3) and object_pose (B, T, 7: xyz, wxyz) of the state the
    step started from, where T = env.config.horizon (the close and lift after it are scripted,
    `rollout.scripted_tail`) and step t's goal and expert action are computed from the state before it.
    """
    batch = keys.shape[0]
    state = jax.vmap(env.reset)(keys, object_ids)
    grasp_ids = expert.ensure_grasps(state, jnp.full((batch,), -1, jnp.int32))
    decide = controller(expert, grasp_ids, dart, dart_prob, use_trigger)

    def record(state, decision, next_state):
        extras = decision.extras
        hand_pos, hand_rot = jax.vmap(lambda d: control.hand_pose(d, env.index))(state.data)
        return {"perturbed": extras["perturbed"] & next_state.info["policy_step"],
                "policy_step": next_state.info["policy_step"], "hand_pos": hand_pos, "hand_rot": hand_rot,
                "object_pose": jax.vmap(lambda d: jnp.concatenate(env.object_pose(d)))(state.data),
                "at_grasp": extras["at_grasp"] & (state.info["phase"] == POLICY) & ~state.done,
                "goals": extras["goal"], "actions": decision.action, "expert_actions": extras["expert_action"]}

    state, traj = rollout.run(env, state, step_keys(keys, env), decide, record)
    traj = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), traj)
    return dict(traj, **rollout.outcome(state))
