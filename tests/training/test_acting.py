"""The acting policy of training episodes (`trainer.make_act`): which algorithms explore, and `--no-explore`."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.learn import agent
from gatac_jax.learn.networks import ACTION_SCALE
from gatac_jax.training.config import with_preset
from gatac_jax.training.trainer import make_act

NUM_POINTS = 64


@pytest.fixture(scope="module")
def setup():
    """A cpu-preset actor whose log-std head outputs its maximum (std e^2 before the tanh), and an observation."""
    config = with_preset("cpu")
    params = agent.init(jax.random.PRNGKey(0), config.agent_config(), NUM_POINTS).actor_params
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: x + 10.0 if "log_std" in jax.tree_util.keystr(path) and x.ndim == 1 else x, params)
    points = jax.random.uniform(jax.random.PRNGKey(1), (3, NUM_POINTS, 3), minval=-0.05, maxval=0.05)
    obs = {"points": points + jnp.array([0.0, 0.0, 0.3]), "valid": jnp.ones((3, NUM_POINTS), bool),
           "remaining_steps": jnp.full((3,), 20.0)}
    return params, obs


def actions(config, params, obs, deterministic=False):
    act = make_act(config, params, deterministic)
    return [np.asarray(act(obs, jax.random.PRNGKey(k))) for k in (1, 2)]


@pytest.mark.parametrize("algo", ["tac", "ddpg"])
def test_rl_algorithms_explore_unless_told_not_to(setup, algo):
    params, obs = setup
    mean_action = actions(with_preset("cpu", algo=algo), params, obs, deterministic=True)[0]
    a, b = actions(with_preset("cpu", algo=algo), params, obs)
    assert not np.allclose(a, b)  # two keys, two explorations
    a, b = actions(with_preset("cpu", algo=algo, explore=False), params, obs)
    np.testing.assert_array_equal(a, mean_action)
    np.testing.assert_array_equal(b, mean_action)


def test_bc_acts_with_its_mean_and_starts_without_the_expert():
    bc, tac = with_preset("cpu", algo="bc"), with_preset("cpu")
    assert (bc.expert_init_steps, tac.expert_init_steps) == (0, 15)  # GA-DDPG's
    assert with_preset("cpu", expert_init_max=0).expert_init_steps == 0
    assert with_preset("cpu", algo="bc", expert_init_max=15).expert_init_steps == 15
    with pytest.raises(ValueError, match="expert-init-max"):
        with_preset("cpu", expert_init_max=-1)


def test_bc_never_explores(setup):
    params, obs = setup
    mean_action = actions(with_preset("cpu", algo="bc"), params, obs, deterministic=True)[0]
    for a in actions(with_preset("cpu", algo="bc"), params, obs):
        np.testing.assert_array_equal(a, mean_action)


def test_max_std_bounds_the_policy_and_its_exploration(setup):
    params, obs = setup  # the log-std head is saturated: the policy's std sits at its upper bound
    spread = {}
    for max_std in (None, 0.1):
        config = dataclasses.replace(with_preset("cpu"), max_std=max_std)  # None: TAC's e^2
        _, log_std, _ = config.agent_config().actor.apply(params, obs["points"], obs["valid"], obs["remaining_steps"])
        np.testing.assert_allclose(log_std, 2.0 if max_std is None else np.log(max_std), atol=1e-3)
        mean_action = actions(config, params, obs, deterministic=True)[0]
        act = make_act(config, params, deterministic=False)
        samples = np.stack([act(obs, jax.random.PRNGKey(k)) for k in range(32)])
        spread[max_std] = np.max(np.abs(samples - mean_action) / np.asarray(ACTION_SCALE))
    # |tanh(z) - tanh(mean)| <= |z - mean|, which 32 x 18 draws of std 0.1 keep below 5 std
    assert spread[0.1] < 0.5 < spread[None]
