"""`--init-from RUN` without training (no env, no compile of the iteration): `loop.with_networks_of` puts the
checkpoint's networks into a fresh carry with a buffer of its own for every leaf, so that the iteration, which
donates its carry, can take the whole carry (XLA refuses to donate one buffer twice)."""

import dataclasses

import jax
import numpy as np

from gatac_jax.training import checkpoint, loop
from gatac_jax.training.config import TrainConfig
from gatac_jax.training.trainer import init_carry


def test_the_networks_of_a_run_come_in_with_a_buffer_per_leaf_and_the_carry_can_be_donated(tmp_path):
    # actor_average_from: the uniform average starts as the actor's parameters, the one tree that must be copied.
    config = TrainConfig(replay_capacity=64, actor_average_from=1, num_envs=4, batch_size=16)
    source = init_carry(dataclasses.replace(config, seed=1))  # networks unlike the fresh carry's (seed 0)
    checkpoint.save(tmp_path / "source", 1, source, config, {})
    carry = loop.with_networks_of(init_carry(config), tmp_path / "source")
    for name in ("actor_params", "critic_params", "actor_target", "critic_target"):
        jax.tree.map(np.testing.assert_array_equal, getattr(carry.agent, name), getattr(source.agent, name))
    jax.tree.map(np.testing.assert_array_equal, carry.actor_average, source.agent.actor_params)
    pointers = [x.unsafe_buffer_pointer() for x in jax.tree.leaves(carry) if x.size]
    assert len(set(pointers)) == len(pointers)
    jax.block_until_ready(jax.jit(lambda c: c, donate_argnums=0)(carry))  # what the iteration does with it
