"""Closed-form Panda kinematics from Franka's modified (Craig) DH table (`panda_params.md` §1.1).

Two uses: the reference against which the hand-authored MJCF is tested, and a cheap FK + Jacobian for the many
IK solves of the initial-pose sampler (it runs at every auto-reset, so it must cost a small fraction of a physics
step; the MJX route would re-run the whole model's kinematics per iteration). Works on numpy or jax arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# (a_{i-1}, d_i, alpha_{i-1}) for joints 1..7, then the flange (fixed, theta = 0).
DH_TABLE = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_D = 0.107
HAND_YAW = -np.pi / 4  # hand = flange rotated -45 deg about its z


def _craig(a, d, alpha, theta):
    """Transform of link i in link i-1: RotX(alpha) TransX(a) RotZ(theta) TransZ(d), (4, 4)."""
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    return jnp.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -sa * d],
            [st * sa, ct * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def joint_frames(q: jax.Array, base_pos=(0.0, 0.0, 0.0)) -> tuple[jax.Array, jax.Array]:
    """World frames of joints 1..7 and of the hand.

    Args:
      q: (7,) joint angles, rad. base_pos: (3,) robot base position in the world, m.
    Returns:
      (joints (7, 4, 4), hand (4, 4)); each joint frame's z axis is that joint's rotation axis.
    """
    t = jnp.eye(4).at[:3, 3].set(jnp.asarray(base_pos, dtype=jnp.float32))
    frames = []
    for i, (a, d, alpha) in enumerate(DH_TABLE):
        t = t @ _craig(a, d, alpha, q[i])
        frames.append(t)
    flange = t @ _craig(0.0, FLANGE_D, 0.0, 0.0)
    hand = flange @ _craig(0.0, 0.0, 0.0, HAND_YAW)
    return jnp.stack(frames), hand


def hand_pose_and_jacobian(q: jax.Array, base_pos=(0.0, 0.0, 0.0)) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Hand position (3,), rotation (3, 3) and geometric Jacobian (6, 7) [linear; angular] in the world frame."""
    frames, hand = joint_frames(q, base_pos)
    axes = frames[:, :3, 2]
    origins = frames[:, :3, 3]
    pos = hand[:3, 3]
    jac_lin = jnp.cross(axes, pos[None, :] - origins)  # (7, 3)
    return pos, hand[:3, :3], jnp.concatenate([jac_lin.T, axes.T], axis=0)
