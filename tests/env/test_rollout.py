"""The shared episode loop's host side: round-robin episodes over objects, and the loop's contract on its keys.
The loop itself runs in the expert, training and evaluation tests (tests/expert, tests/training)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.config import EnvConfig
from gatac_jax.env import rollout
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.sim import object_spec
from gatac_jax.sim.camera import CameraConfig


def test_round_robin_counts_every_episode_once_and_keys_each_batch_by_its_first_episode():
    calls = []

    def run_batch(keys, ids):
        calls.append((np.asarray(keys), np.asarray(ids)))
        # Success on even objects; the steps tell the episodes apart (object id + 10 x batch number).
        return {"success": ids % 2 == 0, "steps": ids + 10 * (len(calls) - 1)}

    progress = []
    out = rollout.round_robin(run_batch, num_objects=7, episodes=20, batch_size=8, seed=5,
                              on_batch=lambda done, success: progress.append(done))
    assert [len(ids) for _, ids in calls] == [8, 8, 8]  # the last batch keeps its shape
    np.testing.assert_array_equal(np.concatenate([ids for _, ids in calls]), np.arange(24) % 7)
    for start, (keys, _) in zip((0, 8, 16), calls):
        expected = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(5), start), 8)
        np.testing.assert_array_equal(keys, np.asarray(expected))
    # Episodes 20-23 of the last batch are not counted: objects 6, 0, 1, 2 get no extra episode.
    np.testing.assert_array_equal(out["episodes"], [3, 3, 3, 3, 3, 3, 2])
    np.testing.assert_allclose(out["success"], [1, 0, 1, 0, 1, 0, 1])
    assert out["overall"] == pytest.approx(11 / 20)  # objects 0, 2, 4 (3 each) and 6 (2) succeed
    np.testing.assert_array_equal(out["steps"], (np.arange(20) % 7) + 10 * (np.arange(20) // 8))
    assert progress == [8, 16, 20]


def test_the_loop_needs_one_key_per_policy_step():
    env = GraspEnv(object_spec.TEST_BOX, EnvConfig(horizon=4, camera=CameraConfig(8, 8)))
    keys = rollout.step_keys(jax.random.PRNGKey(0), env.config)
    assert keys.shape == (4, 2)
    # The first `horizon` keys of a whole-episode split, as the loop drew them before the scripted tail existed.
    np.testing.assert_array_equal(
        np.asarray(keys), np.asarray(jax.random.split(jax.random.PRNGKey(0), env.config.steps_per_episode)[:4]))
    with pytest.raises(ValueError, match="5 step keys for a horizon of 4"):
        rollout.run(env, None, jnp.zeros((5, 2), jnp.uint32), lambda s, k: None)
