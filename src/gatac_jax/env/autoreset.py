"""Batched auto-reset over `GraspEnv`: a finished episode is replaced by a fresh one within the same step (the env
benchmark's loop; the training and evaluation episodes start together and run to the end instead, `rollout`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gatac_jax.env.grasp import GraspEnv, State


class AutoReset:
    """Batched auto-reset: `reset(keys (B, 2))` and `step(states, actions (B, 6))` over a leading batch axis.

    Finished episodes are replaced by fresh ones within the same `step`. The returned state keeps `done`, `reward`,
    `metrics` and `info["success"]` / `info["fell"]` / `info["diverged"]` of the finished episode (so a learner
    sees the terminal transition), while its `data`, `obs` and the rest of `info` already belong to the new
    episode. The new episode's randomness comes from the key carried in `info`.

    It works on the whole batch rather than under `vmap` so that the resets (IK sampling and a camera capture) are
    computed only on steps where some episode ended: a batch-level `lax.cond` on `any(done)` stays a real branch,
    whereas inside `vmap` every env would pay for a reset at every step.
    """

    def __init__(self, env: GraspEnv):
        self.env = env
        self.config = env.config
        self._reset = jax.vmap(env.reset)
        self._step = jax.vmap(env.step)

    def reset(self, keys: jax.Array) -> State:
        return self._reset(keys)

    def step(self, state: State, action: jax.Array, close: jax.Array | None = None,
             use_trigger: jax.Array | None = None) -> State:
        """Steps the batch (actions (B, 6); optional close, use_trigger (B,) bool as in `GraspEnv.step`)."""
        state = state.replace(done=jnp.zeros_like(state.done))
        close = jnp.zeros(state.done.shape, bool) if close is None else close
        use_trigger = jnp.ones(state.done.shape, bool) if use_trigger is None else use_trigger
        stepped = self._step(state, action, close, use_trigger)
        keys = jax.vmap(jax.random.split)(stepped.info["key"])  # (B, 2, 2)
        carry_key, reset_key = keys[:, 0], keys[:, 1]

        def with_resets(stepped):
            fresh = self._reset(reset_key)
            fresh_info = dict(fresh.info, **{k: stepped.info[k] for k in ("success", "fell", "diverged")})
            fresh = fresh.replace(info=fresh_info, reward=stepped.reward, done=stepped.done, metrics=stepped.metrics)

            def pick(f, s):
                mask = stepped.done.reshape(stepped.done.shape + (1,) * (s.ndim - 1))
                return jnp.where(mask, f, s)

            merged = jax.tree.map(pick, fresh, stepped)
            key = jnp.where(stepped.done[:, None], fresh.info["key"], carry_key)
            return merged.replace(info=dict(merged.info, key=key))

        def without(stepped):
            return stepped.replace(info=dict(stepped.info, key=carry_key))

        return jax.lax.cond(jnp.any(stepped.done), with_resets, without, stepped)
