"""Shared test set-up: JAX's persistent compilation cache, so that repeated runs skip recompiling the env step."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

from gatac_jax.jax_setup import enable_compilation_cache  # noqa: E402

enable_compilation_cache()
