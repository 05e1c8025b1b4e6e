"""Rigid-body geometry on top of jaxlie: poses, the 6-D delta action, rotation errors.

Conventions used across the package:
- quaternions are wxyz (MuJoCo's and GA-DDPG's goal layout);
- rotation matrices act on column vectors, world_from_frame;
- the 6-D action [dx, dy, dz, rx, ry, rz] is a translation in metres and Euler angles 'sxyz' in radians, i.e.
  R = Rz(rz) @ Ry(ry) @ Rx(rx) (transforms3d's static-axes xyz, which is jaxlie's roll-pitch-yaw);
- a delta pose is right-multiplied: T_new = T_hand @ T_delta (expressed in the current hand frame).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie


def euler_sxyz_to_matrix(euler: jax.Array) -> jax.Array:
    """(..., 3) Euler 'sxyz' angles in rad -> (..., 3, 3) rotation matrices."""
    return _so3_from_euler(euler).as_matrix()


def matrix_to_euler_sxyz(rot: jax.Array) -> jax.Array:
    """(..., 3, 3) rotation matrices -> (..., 3) Euler 'sxyz' angles in rad (roll, pitch, yaw)."""
    so3 = jaxlie.SO3.from_matrix(rot)
    return jnp.stack([so3.compute_roll_radians(), so3.compute_pitch_radians(), so3.compute_yaw_radians()], axis=-1)


def _so3_from_euler(euler: jax.Array) -> jaxlie.SO3:
    return jaxlie.SO3.from_rpy_radians(euler[..., 0], euler[..., 1], euler[..., 2])


def rotation_error(target_rot: jax.Array, rot: jax.Array) -> jax.Array:
    """World-frame rotation vector (axis * angle, rad) that turns `rot` into `target_rot`; (3, 3) x2 -> (3,)."""
    return jaxlie.SO3.from_matrix(target_rot @ rot.T).log()


def rotation_angle(rot_a: jax.Array, rot_b: jax.Array) -> jax.Array:
    """Geodesic angle in rad between two (..., 3, 3) rotations, computed stably from the trace."""
    rel = jnp.swapaxes(rot_a, -1, -2) @ rot_b
    cos = (jnp.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def apply_delta_pose(pos: jax.Array, rot: jax.Array, delta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """T_hand @ T_delta for a 6-D delta [dx, dy, dz, rx, ry, rz] in the hand frame.

    Args:
      pos: (3,) hand position in the world, m. rot: (3, 3) world_from_hand. delta: (6,) action.
    Returns:
      (target position (3,), target rotation (3, 3)) in the world frame.
    """
    return pos + rot @ delta[:3], rot @ euler_sxyz_to_matrix(delta[3:])


def relative_delta_pose(pos: jax.Array, rot: jax.Array, target_pos: jax.Array, target_rot: jax.Array) -> jax.Array:
    """The 6-D delta d with T_hand @ T(d) = T_target (inverse of `apply_delta_pose`); returns (6,)."""
    rel_rot = rot.T @ target_rot
    return jnp.concatenate([rot.T @ (target_pos - pos), matrix_to_euler_sxyz(rel_rot)])


def quat_wxyz_to_matrix(quat: jax.Array) -> jax.Array:
    """(..., 4) wxyz quaternion (need not be unit) -> (..., 3, 3) rotation matrix."""
    return jaxlie.SO3(quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)).as_matrix()


def matrix_to_quat_wxyz(rot: jax.Array) -> jax.Array:
    """(..., 3, 3) rotation matrix -> (..., 4) unit wxyz quaternion with w >= 0."""
    quat = jaxlie.SO3.from_matrix(rot).wxyz
    return jnp.where(quat[..., :1] < 0, -quat, quat)


def yaw_quat_wxyz(yaw: jax.Array) -> jax.Array:
    """Rotation about world z by `yaw` rad as a wxyz quaternion, (...,) -> (..., 4)."""
    zeros = jnp.zeros_like(yaw)
    return jnp.stack([jnp.cos(yaw / 2), zeros, zeros, jnp.sin(yaw / 2)], axis=-1)


def look_at_rotation(approach: jax.Array) -> jax.Array:
    """Hand rotation whose +z (approach axis) is `approach` and whose +x points down and back toward the robot.

    The hint (-1, 0, -1)/sqrt(2) keeps the fingers (hand y) horizontal for top-down and frontal approaches alike,
    and for frontal approaches puts hand x down, the roll in which the Panda reaches low horizontal poses without
    running joint 5 into its limit. It degenerates only for an approach along (-1, 0, -1), i.e. toward the robot
    from beyond the object, which the initial-pose sampler never produces.

    Args:
      approach: (3,) approach direction in the world (need not be unit).
    Returns:
      (3, 3) world_from_hand rotation.
    """
    z = approach / jnp.linalg.norm(approach)
    hint = jnp.array([-1.0, 0.0, -1.0]) / jnp.sqrt(2.0)
    x = hint - jnp.dot(hint, z) * z
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=-1)


def rotation_from_vector(rotvec: jax.Array) -> jax.Array:
    """(3,) rotation vector (axis * angle, rad) -> (3, 3) rotation matrix (exponential map)."""
    return jaxlie.SO3.exp(rotvec).as_matrix()
