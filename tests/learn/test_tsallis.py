"""Tsallis utilities against closed forms and the reference values of `tac.md` §3."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.learn import tsallis


@pytest.mark.parametrize("q", [0.5, 1.0, 1.5, 2.0, 3.0])
def test_exp_q_inverts_ln_q(q):
    x = jnp.array([0.05, 0.5, 1.0, 2.0, 7.0])
    np.testing.assert_allclose(tsallis.exp_q(tsallis.ln_q(x, q), q), x, rtol=1e-5)


def test_ln_q_special_values_and_pseudo_additivity():
    x, y = jnp.array(0.3), jnp.array(2.5)
    np.testing.assert_allclose(tsallis.ln_q(x, 1.0), np.log(0.3), rtol=1e-6)
    np.testing.assert_allclose(tsallis.ln_q(x, 2.0), 0.3 - 1.0, rtol=1e-6)  # ln_2(x) = x - 1
    for q in (0.5, 1.5, 2.5):
        lx, ly = tsallis.ln_q(x, q), tsallis.ln_q(y, q)
        np.testing.assert_allclose(tsallis.ln_q(x * y, q), lx + ly + (q - 1) * lx * ly, rtol=1e-5)


REFERENCE = {  # tac.md §3, S_q(N(0, sigma^2))
    1.0: {0.5: 2.47806, 1.0: 1.41894, 1.5: 0.96857, 2.0: 0.71791, 3.0: 0.45406},
    0.3: {0.5: 0.45273, 1.0: 0.21497, 1.5: 0.11688, 2.0: 0.05968, 3.0: -0.01049},
}


@pytest.mark.parametrize("sigma", [1.0, 0.3])
def test_gaussian_entropy_closed_form_and_monte_carlo(sigma):
    z = jax.random.normal(jax.random.PRNGKey(0), (400_000,)) * sigma
    log_p = -0.5 * (z / sigma) ** 2 - jnp.log(sigma) - 0.5 * jnp.log(2 * jnp.pi)
    for q, expected in REFERENCE[sigma].items():
        np.testing.assert_allclose(tsallis.gaussian_tsallis_entropy(jnp.array(sigma), q), expected, atol=1e-4)
        monte_carlo = -jnp.mean(tsallis.ln_q_from_log(log_p, q))
        np.testing.assert_allclose(monte_carlo, expected, atol=1e-2)


@pytest.mark.parametrize("q, expected", [(1.0, 0.50955), (1.5, 0.39043), (2.0, 0.30774)])
def test_squashed_gaussian_entropy_matches_quadrature(q, expected):
    # u = tanh(z), z ~ N(0.5, 0.8^2): S_q by quadrature in tac.md §3; the code's +1e-6 Jacobian term lowers the
    # Monte Carlo estimate by ~3e-4.
    mean, log_std = jnp.array([0.5]), jnp.log(jnp.array([0.8]))
    z = mean + jnp.exp(log_std) * jax.random.normal(jax.random.PRNGKey(1), (400_000, 1))
    estimate = -jnp.mean(tsallis.lnq_per_dimension(z, mean, log_std, q))
    np.testing.assert_allclose(estimate, expected, atol=6e-3)


def test_lnq_at_initialisation_peak_matches_reference():
    # log_std = -9: peak density 3232.7 per dimension; ln_q = 8.08 (q=1), 111.7 (q=1.5), 3231.7 (q=2).
    mean, log_std = jnp.zeros(1), jnp.full(1, -9.0)
    z = jnp.zeros((1, 1))
    for q, expected in [(1.0, 8.08), (1.5, 111.7), (2.0, 3231.7)]:
        np.testing.assert_allclose(tsallis.lnq_per_dimension(z, mean, log_std, q), expected, rtol=2e-3)


def test_q_one_equals_shannon_log_density():
    key = jax.random.PRNGKey(2)
    mean = jax.random.normal(key, (5, 6))
    log_std = jnp.full((5, 6), -0.5)
    z = mean + 0.3
    expected = jnp.sum(jnp.maximum(tsallis.squashed_log_density(z, mean, log_std), np.log(1e-6)), axis=-1)
    np.testing.assert_allclose(tsallis.lnq_per_dimension(z, mean, log_std, 1.0), expected, rtol=1e-6)


@pytest.mark.parametrize("q", [1.0, 1.5, 2.0, 3.0])
def test_gradients_finite_at_tiny_sigma_and_traced_q(q):
    def loss(params, q):
        mean, log_std = params
        z = mean + jnp.exp(log_std) * 0.7
        return jnp.mean(tsallis.lnq_per_dimension(z, mean, log_std, q))

    params = (jnp.zeros((3, 6)), jnp.full((3, 6), jnp.log(1e-4)))
    grads = jax.jit(jax.grad(loss))(params, jnp.asarray(q))  # q traced
    for g in grads:
        assert bool(jnp.isfinite(g).all())
    grad_q = jax.grad(lambda q: tsallis.ln_q(jnp.array(0.5), q))(jnp.asarray(q))
    assert bool(jnp.isfinite(grad_q))
