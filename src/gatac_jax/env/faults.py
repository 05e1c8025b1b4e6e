"""Random-action stress episodes: what the env does with flailing and malformed actions (docs/reliability.md, R3).

Each episode acts uniformly at random within the action limits (±0.06 m, ±pi/6 per component: the hand sweeps
into the table and knocks objects over), and a fraction of the action components is replaced by NaN or ±inf, as a
diverged learner would send them. The episodes run through the same loop as training and evaluation
(`rollout.run`, then the scripted close and lift), so the trigger fires, hands close and objects fall. What is
counted per env: the episode's outcome (`rollout.outcome`: success, fell, diverged), the non-finite values that
reached its observations, and whether its final physics state is non-finite. The env's guarantees are that the
last two stay zero, and that every divergence is flagged in `diverged` and ends the episode.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from gatac_jax.env import rollout
from gatac_jax.env.grasp import GraspEnv, State

BAD_VALUES = (jnp.nan, jnp.inf, -jnp.inf)


def random_actions(key: jax.Array, batch: int, limits: jax.Array, bad_rate: float) -> jax.Array:
    """(batch, 6) uniform actions in [-limits, limits], each component replaced with probability `bad_rate` by
    one of NaN, +inf, -inf."""
    k_act, k_bad, k_which = jax.random.split(key, 3)
    action = jax.random.uniform(k_act, (batch, 6), minval=-1.0, maxval=1.0) * limits
    bad = jax.random.uniform(k_bad, (batch, 6)) < bad_rate
    which = jax.random.randint(k_which, (batch, 6), 0, len(BAD_VALUES))
    return jnp.where(bad, jnp.asarray(BAD_VALUES)[which], action)


def fault_episodes(env: GraspEnv, keys: jax.Array, object_ids: jax.Array, bad_rate: float = 0.01,
                   start: Callable[[State], State] | None = None) -> dict[str, jax.Array]:
    """B random-action episodes (traceable; jit the caller). keys (B, 2), object_ids (B,) int32.

    `start` may alter the reset states before the first step (the tests inject a diverging velocity with it).
    Returns `rollout.outcome`'s per-env arrays (B,) and nonfinite_obs (B,) int32: the non-finite values in the
    env's observations over the episode, and nonfinite_state (B,) bool: its final qpos or qvel is non-finite.
    """
    batch = keys.shape[0]
    limits = jnp.asarray(env.config.action_limits)
    states = jax.vmap(env.reset)(keys, object_ids)
    if start is not None:
        states = start(states)

    def decide(state: State, key: jax.Array) -> rollout.Decision:
        return rollout.policy_decision(random_actions(key, batch, limits, bad_rate))

    def record(state: State, decision: rollout.Decision, next_state: State) -> jax.Array:
        obs = next_state.obs
        return (jnp.sum(~jnp.isfinite(obs["points"]), axis=(1, 2))
                + (~jnp.isfinite(obs["remaining_steps"])).astype(jnp.int32))

    states, bad_obs = rollout.run(env, states, rollout.step_keys(jax.random.fold_in(keys[0], 1), env.config),
                                  decide, record)
    data = states.data
    finite = jnp.all(jnp.isfinite(data.qpos), axis=-1) & jnp.all(jnp.isfinite(data.qvel), axis=-1)
    return {**rollout.outcome(states), "nonfinite_obs": jnp.sum(bad_obs, axis=0).astype(jnp.int32),
            "nonfinite_state": ~finite}
