"""Process-wide JAX settings shared by the CLIs and the tests, and a quiet import of MuJoCo MJX.

The persistent compilation cache matters here: the environment step compiles in tens of seconds on a CPU, and every
new process (a test run, a benchmark, a training resume) would otherwise pay that again.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
from pathlib import Path

import jax

# mujoco-mjx's optional warp backend (mujoco/mjx/warp/__init__.py) prints these lines to stdout, with print rather
# than a logger, whenever it is imported without the warp package; this project never uses that backend.
_WARP_NOISE = re.compile(r"Failed to import (mujoco_)?warp: ")


def import_mjx_quietly() -> None:
    """Imports mujoco.mjx (idempotent) with the warp backend's import-failure lines held back; any other output
    of the import passes through. Every later `import mujoco.mjx` finds the module imported and prints nothing.
    Called by the packages whose modules import mjx (sim, env), before those modules run."""
    if "mujoco.mjx.warp" in sys.modules:
        return
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            import mujoco.mjx.warp  # noqa: F401
    finally:
        sys.stdout.write("".join(line for line in captured.getvalue().splitlines(keepends=True)
                                 if not _WARP_NOISE.match(line)))


def cache_root() -> Path:
    """The folder of everything this package caches on disk: `$GATAC_JAX_CACHE`, by default ~/.cache/gatac_jax.
    Compiled XLA programs go to its `xla/`, object sets and their grasps to its `objects/` (`objects/library.py`)."""
    return Path(os.environ.get("GATAC_JAX_CACHE", Path.home() / ".cache" / "gatac_jax"))


def enable_compilation_cache(cache_dir: str | os.PathLike | None = None) -> Path:
    """Turns on JAX's persistent compilation cache (idempotent) in `cache_dir` (default `cache_root() / "xla"`)
    and returns its folder."""
    path = Path(cache_dir) if cache_dir is not None else cache_root() / "xla"
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache everything that took noticeable time to compile, however small.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
