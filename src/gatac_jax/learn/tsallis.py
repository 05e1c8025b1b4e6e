"""Tsallis statistics in the paper's entropic index q (`tac.md` §1-2): ln_q, exp_q and the per-dimension LNQ.

Conventions (q = 1 is Shannon):
  ln_q(x)  = (x^(q-1) - 1) / (q - 1),    exp_q(x) = [1 + (q-1) x]_+^(1/(q-1)),    S_q(p) = E_p[-ln_q p].
q may be a traced array (a vmapped population of q values): the q = 1 limit is taken with a masked denominator, so
the unused branch never produces 0/0 and gradients stay finite.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_Q_ONE_TOLERANCE = 1e-6
DENSITY_FLOOR = 1e-6  # TAC's floor on each per-dimension density (also at q = 1)
JACOBIAN_EPS = 1e-6  # TAC adds this to the clipped tanh Jacobian
STD_EPS = 1e-8


def _is_one(q: jax.Array) -> jax.Array:
    return jnp.abs(q - 1.0) < _Q_ONE_TOLERANCE


def ln_q_from_log(log_x: jax.Array, q: jax.Array) -> jax.Array:
    """ln_q(exp(log_x)) computed stably as expm1((q-1) log_x) / (q-1); log_x at q = 1."""
    q = jnp.asarray(q, log_x.dtype)
    one = _is_one(q)
    safe = jnp.where(one, 1.0, q - 1.0)
    return jnp.where(one, log_x, jnp.expm1(safe * log_x) / safe)


def ln_q(x: jax.Array, q: jax.Array) -> jax.Array:
    """Tsallis q-logarithm of x > 0."""
    return ln_q_from_log(jnp.log(x), q)


def exp_q(x: jax.Array, q: jax.Array) -> jax.Array:
    """Tsallis q-exponential, the inverse of ln_q on its range: [1 + (q-1) x]_+^(1/(q-1)); exp(x) at q = 1."""
    q = jnp.asarray(q, jnp.result_type(x, jnp.float32))
    one = _is_one(q)
    safe = jnp.where(one, 1.0, q - 1.0)
    base = jnp.maximum(1.0 + safe * x, 0.0)
    # log(0) -> -inf -> exp -> 0 for q < 1 cut-offs; guard the log's gradient with a positive stand-in.
    positive = base > 0
    value = jnp.exp(jnp.log(jnp.where(positive, base, 1.0)) / safe)
    return jnp.where(one, jnp.exp(x), jnp.where(positive, value, 0.0))


def gaussian_tsallis_entropy(sigma: jax.Array, q: jax.Array) -> jax.Array:
    """Closed form S_q of N(mu, sigma^2): (1 - (2 pi sigma^2)^((1-q)/2) / sqrt(q)) / (q-1); Shannon at q = 1."""
    q = jnp.asarray(q, jnp.float32)
    one = _is_one(q)
    safe = jnp.where(one, 2.0, q)
    tsallis = (1.0 - (2 * jnp.pi * sigma**2) ** ((1.0 - safe) / 2.0) / jnp.sqrt(safe)) / (safe - 1.0)
    return jnp.where(one, 0.5 * jnp.log(2 * jnp.pi * jnp.e * sigma**2), tsallis)


def squashed_log_density(z: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Per-dimension log-density of u = tanh(z), z ~ N(mean, exp(log_std)^2), exactly as TAC computes it:
    log N(z) - log(clip(1 - tanh(z)^2, 0, 1) + 1e-6), the clip passing its gradient straight through. (..., A)."""
    std = jnp.exp(log_std)
    log_normal = -0.5 * (((z - mean) / (std + STD_EPS)) ** 2 + 2.0 * log_std + jnp.log(2.0 * jnp.pi))
    # 1 - tanh(z)^2 as 4 sigmoid(2z) sigmoid(-2z), the same value without float32's cancellation: XLA's tanh is
    # exactly 1 beyond |z| ~ 7.9, where 1 - tanh^2 (4.5e-7 at z = 8) still matters beside the 1e-6 below.
    jac = 4.0 * jax.nn.sigmoid(2.0 * z) * jax.nn.sigmoid(-2.0 * z)
    jac = jac + jax.lax.stop_gradient(jnp.clip(jac, 0.0, 1.0) - jac)
    return log_normal - jnp.log(jac + JACOBIAN_EPS)


def lnq_per_dimension(z: jax.Array, mean: jax.Array, log_std: jax.Array, q: jax.Array) -> jax.Array:
    """TAC's LNQ(s, a) = sum_i ln_q(pi_i(a_i | s)) over action dimensions, with its clamps (`tac.md` §2.2).

    Each dimension's density x_i is floored at 1e-6 and, for q >= 2, capped at 10^(8/(q-1)) so that x^(q-1) stays
    below 1e8; the joint density is never formed (it would overflow). At q = 1 this is log pi(a|s) (with the floor).
    Args: z, mean, log_std: (..., A) pre-tanh sample and Gaussian parameters; q: scalar. Returns (...,).
    """
    q = jnp.asarray(q, z.dtype)
    log_x = squashed_log_density(z, mean, log_std)
    log_cap = jnp.where(q >= 2.0, 8.0 * jnp.log(10.0) / jnp.maximum(q - 1.0, 1.0), jnp.inf)
    log_x = jnp.clip(log_x, jnp.log(DENSITY_FLOOR), log_cap)
    return jnp.sum(ln_q_from_log(log_x, q), axis=-1)
