"""Damped-least-squares inverse kinematics, generic over the kinematics provider.

Two providers exist: `mjx.jac` on the compiled scene (the per-action IK; it sees the model exactly as simulated)
and the closed-form DH chain (`panda_dh`, the cheap provider for the initial-pose sampler).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from gatac_jax.sim.geometry import rotation_error

# q (7,) -> (hand position (3,), hand rotation (3, 3), Jacobian (6, 7) [linear; angular])
Kinematics = Callable[[jax.Array], tuple[jax.Array, jax.Array, jax.Array]]


def dls_ik(
    kinematics: Kinematics,
    target_pos: jax.Array,
    target_rot: jax.Array,
    q_init: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    iterations: int,
    damping: float = 0.05,
    max_step: float = 0.5,
    q_rest: jax.Array | None = None,
    nullspace_gain: float = 0.1,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Solves for joints that put the hand at (target_pos (3,) m, target_rot (3, 3)).

    Each iteration takes dq = J+ e + (I - J+ J) k (q_rest - q), with J+ = J^T (J J^T + damping^2 I)^-1 and
    e = [position error (m); rotation vector (rad)]; clips each joint's step to `max_step` rad and projects q onto
    the joint limits [lower, upper] (7,). The null-space pull toward `q_rest` (7,) matters: without it the seventh
    degree of freedom drifts over many actions until joints 1, 6 or 7 sit at a limit and the hand can no longer turn.
    Returns (q (7,), position error (m), rotation error (rad)), the errors measured at the returned q.
    """

    def error_and_jacobian(q):
        pos, rot, jac = kinematics(q)
        err = jnp.concatenate([target_pos - pos, rotation_error(target_rot, rot)])
        return err, jac

    def iteration(q, _):
        err, jac = error_and_jacobian(q)
        pinv = jac.T @ jnp.linalg.inv(jac @ jac.T + (damping**2) * jnp.eye(6))  # (7, 6)
        dq = pinv @ err
        if q_rest is not None:
            dq = dq + (jnp.eye(7) - pinv @ jac) @ (nullspace_gain * (q_rest - q))
        return jnp.clip(q + jnp.clip(dq, -max_step, max_step), lower, upper), None

    q, _ = jax.lax.scan(iteration, jnp.clip(q_init, lower, upper), None, length=iterations)
    err, _ = error_and_jacobian(q)
    return q, jnp.linalg.norm(err[:3]), jnp.linalg.norm(err[3:])
