"""Process-wide JAX settings shared by the CLIs and the tests.

The persistent compilation cache matters here: the environment step compiles in tens of seconds on a CPU, and every
new process (a test run, a benchmark, a training resume) would otherwise pay that again.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

DEFAULT_CACHE_DIR = Path(os.environ.get("GATAC_JAX_CACHE", Path.home() / ".cache" / "gatac_jax" / "xla"))


def enable_compilation_cache(cache_dir: str | os.PathLike | None = None) -> Path:
    """Turns on JAX's persistent compilation cache (idempotent) and returns its folder."""
    path = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache everything that took noticeable time to compile, however small.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
