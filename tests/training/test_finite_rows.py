"""The trainer's replay filter: a row with any non-finite float is dropped, and only that row."""

import jax.numpy as jnp
import numpy as np

from gatac_jax.training.trainer import finite_rows


def test_a_row_with_any_non_finite_float_is_dropped_and_only_that_row():
    rows = {"action": jnp.zeros((5, 7)), "points": jnp.ones((5, 4, 3)), "reward": jnp.zeros(5),
            "object_id": jnp.arange(5, dtype=jnp.int32)}  # integers are finite by construction
    rows["action"] = rows["action"].at[1, 6].set(jnp.nan)
    rows["points"] = rows["points"].at[3, 2, 0].set(jnp.inf)
    rows["reward"] = rows["reward"].at[4].set(-jnp.inf)
    np.testing.assert_array_equal(finite_rows(rows), [True, False, True, False, False])
