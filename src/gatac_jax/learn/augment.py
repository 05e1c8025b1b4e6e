"""Symmetry augmentation of replay batches: the parallel-jaw gripper's mirror symmetries, applied in the hand frame.

The gripper (fingers along hand +-y, approach along +z) is unchanged by the reflections x -> -x and y -> -y of its
own frame and by their product, the half turn about the approach axis. Reflecting a whole transition by one of
them (both clouds, the executed and the expert action, the goal) gives the transition of the reflected scene, so
the learner sees each row in one of its mirror images. A change beyond GA-DDPG; the modes:

- `mirror`: y -> -y with probability 1/2, the left-right mirror image of the wrist camera's view. The initial hand
  pose keeps the fingers roughly horizontal (`geometry.look_at_rotation`), so this reflection keeps gravity where
  it was: the mirrored scene is a mirrored object on the same table.
- `all`: one of the four (identity, y -> -y, x -> -x, half turn) uniformly. The two that flip hand x also flip
  gravity in the hand frame (hand x points down), i.e. scenes the camera never sees at test time.

A reflection S = diag(s) (s in {+-1}^3) acts on a point p as S p, on a hand-frame pose (R, t) as (S R S, S t).
For 'sxyz' Euler angles (R = Rz(c) Ry(b) Rx(a)), S Rx(a) S = Rx(s_y s_z a) and likewise for y and z; a wxyz
quaternion (w, v) becomes (w, det(S) S v) (a reflection turns the rotation axis, a pseudovector, the other way).
The point-matching losses are invariant under S (S permutes the control points and keeps L1 distances), and the
stored PointNet++ grouping stays valid (S is an isometry).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

MODES = ("none", "mirror", "all")

# Sign vectors (s_x, s_y, s_z): identity, y -> -y, x -> -x, half turn about z.
SIGNS = jnp.array([[1.0, 1.0, 1.0], [1.0, -1.0, 1.0], [-1.0, 1.0, 1.0], [-1.0, -1.0, 1.0]])


def draw_signs(key: jax.Array, batch: int, mode: str) -> jax.Array:
    """(batch, 3) reflection signs for `mode` (see the module docstring)."""
    if mode not in MODES:
        raise ValueError(f"augment must be one of {', '.join(MODES)}; got {mode!r}")
    choices = {"none": 1, "mirror": 2, "all": 4}[mode]
    return SIGNS[jax.random.randint(key, (batch,), 0, choices)]


def reflect_action(action: jax.Array, s: jax.Array) -> jax.Array:
    """(B, 6) [t, euler sxyz] -> the reflected delta pose (S R S, S t); s (B, 3)."""
    euler_signs = jnp.stack([s[:, 1] * s[:, 2], s[:, 0] * s[:, 2], s[:, 0] * s[:, 1]], axis=-1)
    return jnp.concatenate([action[:, :3] * s, action[:, 3:] * euler_signs], axis=-1)


def reflect_goal(goal: jax.Array, s: jax.Array) -> jax.Array:
    """(B, 7) [quat wxyz, t] -> the reflected pose; s (B, 3)."""
    det = jnp.prod(s, axis=-1, keepdims=True)
    return jnp.concatenate([goal[:, :1], goal[:, 1:4] * det * s, goal[:, 4:] * s], axis=-1)


def reflect_batch(batch: dict[str, jax.Array], s: jax.Array) -> dict[str, jax.Array]:
    """A replay batch (`losses.py` layout) with every row reflected by its signs s (B, 3)."""
    out = dict(batch)
    for name in ("points", "next_points"):
        out[name] = batch[name] * s[:, None, :]
    for name in ("action", "expert_action"):
        out[name] = reflect_action(batch[name], s)
    out["goal"] = reflect_goal(batch["goal"], s)
    return out


def augment_batch(batch: dict[str, jax.Array], key: jax.Array, mode: str) -> dict[str, jax.Array]:
    """`batch` with each row reflected by a draw of `mode`; unchanged for "none"."""
    if mode == "none":
        return batch
    return reflect_batch(batch, draw_signs(key, batch["action"].shape[0], mode))
