"""Synthetic batches for the learner tests: point clouds of boxes in the hand frame, random labels."""

import jax
import jax.numpy as jnp

from gatac_jax.learn import replay

NUM_POINTS = 128


def synthetic_batch(key, batch_size=16, num_points=NUM_POINTS):
    """A batch with every field of `replay.transition_spec`, points on the faces of random boxes ~30 cm ahead."""
    ks = jax.random.split(key, 12)
    spec = replay.transition_spec(num_points, objects=True)

    def cloud(k):
        k1, k2, k3 = jax.random.split(k, 3)
        half = jax.random.uniform(k1, (batch_size, 1, 3), minval=0.02, maxval=0.06)
        u = jax.random.uniform(k2, (batch_size, num_points, 3), minval=-1.0, maxval=1.0)
        axis = jax.random.randint(k3, (batch_size, num_points), 0, 3)
        u = jnp.where(jax.nn.one_hot(axis, 3, dtype=bool), jnp.sign(u), u)  # snap one coordinate to a face
        return u * half + jnp.array([0.0, 0.0, 0.3])

    valid = jax.random.uniform(ks[0], (batch_size, num_points)) > 0.2
    goal_quat = jax.random.normal(ks[1], (batch_size, 4))
    goal_quat = goal_quat / jnp.linalg.norm(goal_quat, axis=-1, keepdims=True)
    scale = jnp.array([0.06] * 3 + [0.5] * 3)
    batch = {
        "points": cloud(ks[2]), "valid": valid, "remaining": jax.random.randint(ks[3], (batch_size,), 1, 30) * 1.0,
        "next_points": cloud(ks[4]), "next_valid": valid, "next_remaining": jnp.ones(batch_size),
        "action": jax.random.uniform(ks[5], (batch_size, 6), minval=-1, maxval=1) * scale,
        "expert_action": jax.random.uniform(ks[6], (batch_size, 6), minval=-1, maxval=1) * scale,
        "goal": jnp.concatenate([goal_quat, jax.random.normal(ks[7], (batch_size, 3)) * 0.1], axis=-1),
        "reward": (jax.random.uniform(ks[8], (batch_size,)) > 0.5) * 1.0,
        "terminal": (jax.random.uniform(ks[9], (batch_size,)) > 0.7) * 1.0,
        "expert": jax.random.uniform(ks[10], (batch_size,)) > 0.3,
        "expert_episode": jax.random.uniform(ks[11], (batch_size,)) > 0.5,
        "dart": jnp.zeros(batch_size, bool).at[0].set(True),
        "success": jnp.arange(batch_size) % 2 == 0,
        "object_id": jnp.zeros(batch_size, jnp.int32),
        "object_pose": jnp.concatenate([jnp.ones((batch_size, 1)), jnp.zeros((batch_size, 3)),
                                        jnp.full((batch_size, 3), 0.3) * jnp.array([0.0, 0.0, 1.0])], axis=-1),
    }
    assert set(batch) == set(spec)
    return batch
