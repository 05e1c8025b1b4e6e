"""Whole batched handover episodes (`HandoverEnv`), and their outcome in Handover-Sim's terms.

A handover episode has no fixed policy length: it waits (the "hold" variant), the policy acts until the trigger
fires or the env's horizon is spent, the gripper closes, and the hand retreats to the goal until a success or a
failure ends it, at the latest at the timeout. So a batch runs `HandoverConfig.timeout_steps` steps in one
`lax.scan`, after which every episode has ended (the timeout is a failure), with the camera on throughout: the
policy's phase can start at any step. The controller is `rollout`'s: it is asked every step, and `HandoverEnv.step`
ignores its action outside the policy phase.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gatac_jax.env import rollout
from gatac_jax.env.grasp import State
from gatac_jax.env.handover import HandoverEnv

# The outcome's failure flags, in Handover-Sim's order (one episode can set several).
FAILURES = ("hand_contact", "drop", "timeout")


def step_keys(key: jax.Array, env: HandoverEnv) -> jax.Array:
    """(timeout_steps, 2) keys of an episode batch's steps."""
    return jax.random.split(key, env.handover.timeout_steps)


def run(env: HandoverEnv, states: State, keys: jax.Array, decide: rollout.Controller) -> State:
    """Runs B handover episodes from their reset `states` (leading axis B) to their end (traceable; jit the
    caller). keys (timeout_steps, 2), one per step (`step_keys`). Returns the final states."""
    if keys.shape[0] != env.handover.timeout_steps:
        raise ValueError(f"{keys.shape[0]} step keys for a handover of {env.handover.timeout_steps} steps")
    return rollout.controlled_steps(env, states, keys, decide)[0]


def outcome(env: HandoverEnv, states: State) -> dict[str, jax.Array]:
    """Per env (B,) of finished episodes: success, hand_contact, drop, timeout, diverged (bool); exec_time (s,
    float32), the simulated time from the start to the episode's end (Handover-Sim's `exec`, which its table
    averages over the successes); steps, the policy steps taken; reset_ok."""
    info = states.info
    return {"success": info["success"], "hand_contact": info["hand_contact"], "drop": info["drop"],
            "timeout": info["timeout"], "diverged": info["diverged"],
            "exec_time": info["time_step"].astype(jnp.float32) * env.config.control_dt,
            "steps": info["step"], "reset_ok": info["reset_ok"]}
