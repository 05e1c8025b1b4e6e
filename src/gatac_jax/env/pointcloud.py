"""GA-DDPG's point-cloud observation with fixed-size buffers (`ga_ddpg.md` §1.2).

Each step keeps a random 0.95^t fraction of the new target points, moves them to the world frame and prepends them
to an accumulation buffer of fixed capacity (the original buffer is unbounded; here the oldest points fall off the
end). The observation re-expresses the buffer in the current hand frame and regularises it to exactly N points:
a random subset without replacement when there are more, random-order repeats when there are fewer. All shapes
are static; validity masks carry the counts. An empty cloud gives zeros, an all-False mask and `empty = True`.
`current_view` is Handover-Sim's variant for a moving object: each view with points replaces the buffer.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def init_buffer(capacity: int) -> dict[str, jax.Array]:
    return {"points": jnp.zeros((capacity, 3)), "valid": jnp.zeros((capacity,), bool)}


def accumulate(buffer: dict[str, jax.Array], new_world: jax.Array, new_valid: jax.Array, step: jax.Array,
               key: jax.Array, keep_ratio: float = 0.95) -> dict[str, jax.Array]:
    """Prepends floor(keep_ratio^step * n) random valid points of new_world (R, 3) (mask (R,)) to the buffer."""
    count = jnp.sum(new_valid)
    keep = jnp.floor(keep_ratio ** step.astype(jnp.float32) * count).astype(jnp.int32)
    return _prepend(buffer, new_world, new_valid, keep, key)


def current_view(buffer: dict[str, jax.Array], new_world: jax.Array, new_valid: jax.Array, step: jax.Array,
                 key: jax.Array, keep_ratio: float = 0.95, cap: int = 1024) -> dict[str, jax.Array]:
    """Handover-Sim's agent wrapper (`ga_ddpg.md` §8.4), which clears its points whenever new ones arrive: a view
    with n > 0 valid points of new_world (R, 3) (mask (R,)) replaces the buffer by min(floor(keep_ratio^step * cap),
    n) random ones of them; a view without any keeps the buffer as it is."""
    count = jnp.sum(new_valid)
    keep = jnp.minimum(jnp.floor(keep_ratio ** step.astype(jnp.float32) * cap).astype(jnp.int32), count)
    fresh = _prepend(jax.tree.map(jnp.zeros_like, buffer), new_world, new_valid, keep, key)
    return jax.tree.map(lambda new, old: jnp.where(count > 0, new, old), fresh, buffer)


def _prepend(buffer: dict[str, jax.Array], new_world: jax.Array, new_valid: jax.Array, keep: jax.Array,
             key: jax.Array) -> dict[str, jax.Array]:
    """The buffer with `keep` () random valid points of new_world (R, 3) (mask (R,)) in front, newest first."""
    priority = jnp.where(new_valid, jax.random.uniform(key, new_valid.shape), 2.0)
    order = jnp.argsort(priority)  # a random order of the valid points, invalid last
    rank = jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0]))  # one sort, not two (hot path)
    kept = new_valid & (rank < keep)
    points = jnp.concatenate([new_world, buffer["points"]])
    valid = jnp.concatenate([kept, buffer["valid"]])
    capacity = buffer["valid"].shape[0]
    slots = jnp.where(valid, jnp.cumsum(valid) - 1, capacity)  # compact, newest first; overflow is dropped
    return {
        "points": jnp.zeros((capacity, 3)).at[slots].set(points, mode="drop"),
        "valid": jnp.zeros((capacity,), bool).at[slots].set(valid, mode="drop"),
    }


def regularise(points: jax.Array, valid: jax.Array, num_points: int, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Exactly `num_points` points drawn from the valid ones (see module doc); returns (points (N, 3), valid (N,))."""
    count = jnp.sum(valid)
    order = jnp.argsort(jnp.where(valid, jax.random.uniform(key, valid.shape), 2.0))  # valid first, shuffled
    idx = order[jnp.arange(num_points) % jnp.maximum(count, 1)]
    out_valid = jnp.broadcast_to(count > 0, (num_points,))
    return jnp.where(out_valid[:, None], points[idx], 0.0), out_valid


def to_frame(points_world: jax.Array, pos: jax.Array, rot: jax.Array) -> jax.Array:
    """World points (..., 3) into the frame with world pose (pos (3,), rot (3, 3))."""
    return (points_world - pos) @ rot


def cage_trigger(points_hand: jax.Array, valid: jax.Array, min_points: int = 50,
                 z_range: tuple[float, float] = (0.06, 0.11)) -> jax.Array:
    """Handover-Sim's grasp trigger: more than `min_points` points inside the box between the fingers,
    z_range[0] < z < z_range[1] (along the approach; default Handover-Sim's), |y| < 0.05 (the finger axis),
    |x| < 0.02 m, in the hand frame."""
    x, y, z = points_hand[:, 0], points_hand[:, 1], points_hand[:, 2]
    inside = valid & (z > z_range[0]) & (z < z_range[1]) & (jnp.abs(y) < 0.05) & (jnp.abs(x) < 0.02)
    return jnp.sum(inside) > min_points
