"""A batch spread over several CPU devices (`jax_setup.shard_batch`) computes what one device computes, to float
rounding: the env episodes' outcomes exactly, a data-parallel update to float32 rounding. The suite runs with 2 CPU devices (conftest.py)."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
from learn.synthetic import NUM_POINTS, synthetic_batch

from gatac_jax import jax_setup
from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.learn import agent
from gatac_jax.learn.losses import Hyper
from gatac_jax.sim import object_spec, scene
from gatac_jax.sim.camera import CameraConfig
from gatac_jax.training import episodes


def test_the_suite_has_two_cpu_devices_and_a_batch_is_spread_over_them():
    assert len(jax.devices()) == 2
    assert jax_setup.batch_sharding(6).mesh.size == 2
    assert jax_setup.batch_sharding(5) is None  # no divisor: one device
    spread = jax.jit(lambda x: jax_setup.shard_batch(x * 2.0))(jnp.arange(8.0))
    assert len(spread.sharding.device_set) == 2
    np.testing.assert_array_equal(np.asarray(spread), np.arange(8.0) * 2)


def _episodes(obj=object_spec.TEST_BOX):
    env = GraspEnv(obj, EnvConfig(horizon=5, camera=CameraConfig(8, 8)))

    def act(obs, key):
        # Depends on the observation and on a batch-wide draw, as the learner's sampled actions do.
        centre = jnp.sum(obs["points"] * obs["valid"][..., None], axis=1) / jnp.maximum(
            jnp.sum(obs["valid"], axis=1, keepdims=True), 1)
        noise = jax.random.uniform(key, centre.shape, minval=-0.01, maxval=0.01)
        return jnp.concatenate([jnp.clip(centre, -0.05, 0.05) + noise, jnp.zeros_like(centre)], axis=1)

    run = jax.jit(lambda keys, ids: episodes.policy_episodes(env, act, keys, ids))
    return run(jax.random.split(jax.random.PRNGKey(3), 4), jnp.zeros(4, jnp.int32))


def test_env_episodes_spread_over_devices_end_as_those_of_one_device(monkeypatch):
    spread = jax.device_get(_episodes())
    monkeypatch.setattr(jax_setup, "batch_sharding", lambda batch: None)
    single = jax.device_get(_episodes())
    # The outcomes agree; the states only to float rounding, which the contacts amplify (final joint positions up
    # to 0.018 rad apart after 5 steps, seen 2026-12-19), so they are not compared.
    for name in ("success", "fell", "diverged", "steps", "reset_ok"):
        np.testing.assert_array_equal(spread[name], single[name], err_msg=name)
    assert np.all(spread["steps"] > 0)


def test_a_jitted_batch_over_two_devices_may_close_over_the_mjx_model():
    # An env whose object is compiled into the scene closes over the object's hull (`_impl.mesh_convex`). JAX
    # hoists the larger of such constants (here the 12-gon prism's (14, 12, 3) faces) out of the program, and
    # one committed to a device was refused beside a batch over two (`scene.put_model`).
    can = object_spec.cylinder("can", radius=0.03, half_height=0.05, mass=0.3)
    faces = scene.put_model(scene.build_model(can)[0])._impl.mesh_convex[0].face
    spread = jax.jit(lambda x: jax_setup.shard_batch(x) * jnp.max(faces[..., 2]))(jnp.ones(4))
    assert len(spread.sharding.device_set) == 2
    np.testing.assert_allclose(np.asarray(spread), np.max(np.asarray(faces)[..., 2]))


def _update(batch):
    config = agent.AgentConfig(preset="cpu")
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    hyper = Hyper(jnp.float32(1.5), jnp.float32(0.01), jnp.float32(0.9))
    run = jax.jit(lambda s, b, k: agent.update(config, s, jax_setup.shard_batch(b), k, hyper))
    new_state, metrics = run(state, batch, jax.random.PRNGKey(1))
    return jax.device_get((new_state.actor_params, metrics))


def test_a_data_parallel_update_matches_one_device_to_float32_rounding(monkeypatch):
    batch = synthetic_batch(jax.random.PRNGKey(0))
    (actor_spread, metrics_spread) = _update(batch)
    monkeypatch.setattr(jax_setup, "batch_sharding", lambda b: None)
    (actor_single, metrics_single) = _update(batch)
    for name in metrics_single:  # the gradient sums differ only in their order of addition
        np.testing.assert_allclose(metrics_spread[name], metrics_single[name], rtol=1e-4, atol=1e-6, err_msg=name)
    moved = jax.tree.map(lambda a, b: float(np.max(np.abs(a - b))), actor_spread, actor_single)
    assert max(jax.tree.leaves(moved)) < 1e-5


def _device_count_in_a_new_process(value: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, GATAC_JAX_CPU_DEVICES=value, JAX_PLATFORMS="cpu")
    code = "import jax; from gatac_jax import jax_setup; print(jax.device_count())"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


def test_the_cpu_device_count_comes_from_the_environment_or_is_refused_in_one_line():
    assert _device_count_in_a_new_process("3").stdout.strip() == "3"
    bad = _device_count_in_a_new_process("two")
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == ["error: $GATAC_JAX_CPU_DEVICES must be a positive integer, got 'two'"]
    assert _device_count_in_a_new_process("0").returncode == 2
