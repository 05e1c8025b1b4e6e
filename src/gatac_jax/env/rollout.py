"""Whole batched episodes: the one episode loop of the expert gate, training and evaluation, and the round-robin
spread of episodes over objects that the expert gate and the policy evaluator share.

An episode batch starts together from reset states and runs `horizon` steps in one `lax.scan`, in which a
*controller* chooses every step's action and the two expert-only inputs of `GraspEnv.step` (close now; heed the
point-cloud trigger), and an optional *recorder* turns each step into a row of outputs. After `horizon` steps no
env is in its policy phase any more, so the close-and-lift steps left are scripted and run without the camera
(`scripted_tail`). Whoever calls `run` decides what acts (the expert, the learner, a mix) and what is kept.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import GraspEnv, State
from gatac_jax.jax_setup import shard_batch


class Decision(NamedTuple):
    """One step's inputs to `GraspEnv.step` for a batch of B envs."""

    action: jax.Array  # (B, 6) hand-frame delta pose, m and rad
    close: jax.Array  # (B,) bool: a scripted expert is at its grasp, the policy phase ends after this action
    use_trigger: jax.Array  # (B,) bool: the point-cloud trigger may end the policy phase (False: an expert acts)
    extras: Any = None  # whatever the recorder needs from the decision (labels, flags, keys)


# (states of B envs, the step's key) -> the decision for every env.
Controller = Callable[[State, jax.Array], Decision]
# (states before the step, its decision, states after it) -> a pytree of (B, ...) outputs of the step.
Recorder = Callable[[State, Decision, State], Any]


def policy_decision(action: jax.Array, extras: Any = None) -> Decision:
    """The learner's step: `action` (B, 6) executed, the trigger decides when to grasp."""
    batch = action.shape[0]
    return Decision(action, jnp.zeros((batch,), bool), jnp.ones((batch,), bool), extras)


def step_keys(key: jax.Array, config: EnvConfig) -> jax.Array:
    """(horizon, 2) keys of an episode's steps: the first `horizon` of a `steps_per_episode` split, so that each
    step's draws stay those of a scan over the whole episode (the loop before the scripted tail existed)."""
    return jax.random.split(key, config.steps_per_episode)[:config.horizon]


def scripted_decision(batch: int) -> Decision:
    """The decision of a scripted close-and-lift step, which `GraspEnv.step` ignores: zero actions, no close, no
    trigger."""
    return Decision(jnp.zeros((batch, 6)), jnp.zeros((batch,), bool), jnp.zeros((batch,), bool))


def _scripted_steps(env: GraspEnv, states: State, record: Recorder | None) -> tuple[State, Any]:
    """`scripted_tail`, and the recorder's outputs of its steps (L, B, ...) (None without a recorder)."""
    step = jax.vmap(functools.partial(env.step, observe=False))
    decision = scripted_decision(states.done.shape[0])

    def body(state, _):
        next_state = step(state, decision.action)
        return next_state, None if record is None else record(state, decision, next_state)

    return jax.lax.scan(body, states, None, length=env.tail_steps)


def scripted_tail(env: GraspEnv, states: State) -> State:
    """Steps a batch (leading axis B) through the close-and-lift steps that follow its first `horizon` steps.

    After `horizon` steps of a batch that started together, no env is in its policy phase any more (each took at
    most one policy action per step), so what is left is scripted: the actions are ignored and the camera is
    skipped (`step(observe=False)`). The result equals stepping on with the camera, except for the observations,
    which keep their last values.
    """
    return _scripted_steps(env, states, None)[0]


def run(env: GraspEnv, states: State, keys: jax.Array, decide: Controller,
        record: Recorder | None = None, record_tail: bool = False) -> tuple[State, Any]:
    """Runs B episodes from their reset `states` to the end (traceable; jit the caller).

    keys (horizon, 2): one per step (`step_keys`). Returns (final states, records): the recorder's outputs stacked
    time-major, (horizon, B, ...), or None without a recorder. Step t's decision and record see the state before
    it; finished envs stay frozen (`GraspEnv.step`), so their later rows repeat and callers mask them with
    `info["policy_step"]` of the state after the step.

    `record_tail` (videos, which show every state): the recorder also sees the L = `env.tail_steps` (close and
    lift) scripted steps after the horizon (their decision is `scripted_decision`) and, last, the final states as a
    step from themselves to themselves, so the records hold every state of the episodes in order:
    (horizon + L + 1, B, ...).
    """
    if keys.shape[0] != env.config.horizon:
        raise ValueError(f"{keys.shape[0]} step keys for a horizon of {env.config.horizon}")

    batch = states.done.shape[0]
    states, records = controlled_steps(env, states, keys, decide, record)
    if record is None or not record_tail:
        return scripted_tail(env, states), records
    states, tail = _scripted_steps(env, states, record)
    last = jax.tree.map(lambda x: x[None], record(states, scripted_decision(batch), states))
    return states, jax.tree.map(lambda *parts: jnp.concatenate(parts), records, tail, last)


def controlled_steps(env: GraspEnv, states: State, keys: jax.Array, decide: Controller,
                     record: Recorder | None = None) -> tuple[State, Any]:
    """One `env.step` per key (leading axis T) of a batch of B envs, each step's inputs from `decide`, in one
    `lax.scan` (traceable). Returns (states after the last step, the recorder's outputs (T, B, ...) or None)."""
    batch = states.done.shape[0]

    def body(state: State, key: jax.Array):
        decision = decide(state, key)
        next_state = jax.vmap(env.step)(state, decision.action, decision.close, decision.use_trigger)
        # The envs are independent: each device steps its share of the batch (`shard_batch`).
        next_state = shard_batch(next_state, batch)
        return next_state, None if record is None else record(state, decision, next_state)

    return jax.lax.scan(body, shard_batch(states, batch), keys)


def outcome(states: State) -> dict[str, jax.Array]:
    """Per env (B,): success, fell, diverged, steps (policy steps taken) and reset_ok of finished episodes."""
    info = states.info
    return {"success": info["success"], "fell": info["fell"], "diverged": info["diverged"], "steps": info["step"],
            "reset_ok": info["reset_ok"]}


# (keys (B, 2), object ids (B,) int32) -> outputs with "success" (B,) and "steps" (B,) among them.
BatchRunner = Callable[[jax.Array, jax.Array], dict[str, jax.Array]]


def batch_episodes(num_objects: int, batch_size: int, seed: int, start: int = 0) -> tuple[np.ndarray, jax.Array]:
    """The batch of `round_robin` that starts at episode `start`: object ids (B,) int, round-robin from
    `start`, and reset keys (B, 2)."""
    ids = np.arange(start, start + batch_size) % num_objects
    return ids, jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), start), batch_size)


def round_robin(run_batch: BatchRunner, num_objects: int, episodes: int, batch_size: int, seed: int,
                on_batch: Callable[[int, float], None] | None = None) -> dict[str, np.ndarray]:
    """`episodes` episodes spread round-robin over `num_objects` objects, in batches of `batch_size` through one
    compiled `run_batch`; the last batch keeps its shape and its extra envs are not counted. Batch b (starting
    at episode s) uses the keys `split(fold_in(PRNGKey(seed), s), batch_size)`.

    `on_batch(done, success_so_far)` is called after every batch (progress lines). Returns success (K,) rate per
    object, episodes (K,) per object, overall () the success rate of all counted episodes, and steps (episodes,):
    the policy steps of every counted episode in order.
    """
    successes, counts, steps = np.zeros(num_objects), np.zeros(num_objects, int), []
    for start in range(0, episodes, batch_size):
        ids, keys = batch_episodes(num_objects, batch_size, seed, start)
        n = min(batch_size, episodes - start)
        out = run_batch(keys, jnp.asarray(ids, jnp.int32))
        np.add.at(successes, ids[:n], np.asarray(out["success"])[:n])
        np.add.at(counts, ids[:n], 1)
        steps.extend(np.asarray(out["steps"])[:n].tolist())
        if on_batch is not None:
            on_batch(start + n, float(successes.sum() / counts.sum()))
    return {"success": successes / np.maximum(counts, 1), "episodes": counts,
            "overall": successes.sum() / max(counts.sum(), 1), "steps": np.asarray(steps)}
