"""Fixtures of the learner tests."""

import jax
import pytest
from synthetic import synthetic_batch


@pytest.fixture(scope="session")
def batch():
    return synthetic_batch(jax.random.PRNGKey(0))
