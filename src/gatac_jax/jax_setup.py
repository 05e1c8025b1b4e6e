"""Process-wide JAX settings shared by the CLIs and the tests, and a quiet import of MuJoCo MJX.

The persistent compilation cache matters here: the environment step compiles in tens of seconds on a CPU, and every
new process (a test run, a benchmark, a training resume) would otherwise pay that again.

On a CPU, JAX is given one device per core (`use_every_cpu_core`, at import) and batches of envs or of replay rows
are spread over the devices (`shard_batch`). XLA's CPU backend runs the env step's fused loops on one thread, so a
single device kept ~1.4 of 2 cores busy and a batch spread over two kept ~1.8 (docs/benchmarks.md).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import sys
from pathlib import Path

import jax
from jax.sharding import NamedSharding, PartitionSpec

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


# `$GATAC_JAX_CPU_DEVICES` overrides the count (1: one device, as JAX's default).
CPU_DEVICES_VARIABLE = "GATAC_JAX_CPU_DEVICES"
# At most this many by default: every device keeps its own copy of what is not spread, the replay buffers among
# them (~1 GB for the cpu preset), so a many-core machine would otherwise hold dozens of copies.
MAX_DEFAULT_CPU_DEVICES = 4


def use_every_cpu_core() -> None:
    """Gives JAX's CPU backend one device per usable core, at most `MAX_DEFAULT_CPU_DEVICES` (or
    `$GATAC_JAX_CPU_DEVICES`), so that `shard_batch` can run a batch's shares side by side. Must run before JAX
    initialises a backend: it does nothing once one is up, nor where the count was set otherwise
    (`jax_num_cpu_devices`, XLA's `xla_force_host_platform_device_count`)."""
    if jax.config.jax_num_cpu_devices != -1 or "xla_force_host_platform_device_count" in os.environ.get(
            "XLA_FLAGS", ""):
        return
    text = os.environ.get(CPU_DEVICES_VARIABLE, "")
    if not text:
        count = min(len(os.sched_getaffinity(0)), MAX_DEFAULT_CPU_DEVICES)
    elif text.isdigit() and int(text) >= 1:
        count = int(text)
    else:  # read at import, before any command line is parsed: the CLIs' one-line error, by hand
        print(f"error: ${CPU_DEVICES_VARIABLE} must be a positive integer, got {text!r}", file=sys.stderr)
        raise SystemExit(2)
    with contextlib.suppress(RuntimeError):  # a backend is already up: keep its devices
        jax.config.update("jax_num_cpu_devices", count)


use_every_cpu_core()

# MuJoCo picks its OpenGL back end when it is first imported; its default (GLFW) needs a display. The package's
# only rendering is offscreen (videos, `training/video.py`), so on Linux it asks for EGL, which runs headless
# (through Mesa on a machine without a GPU), unless $MUJOCO_GL names another. This module is imported before
# any of the package's modules import mujoco.
if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")


def batch_sharding(batch: int) -> NamedSharding | None:
    """How a leading batch axis of `batch` entries is spread: over the largest number of the default backend's
    devices that divides it; None where that is one device (nothing to spread)."""
    devices = jax.devices()
    count = math.gcd(batch, len(devices))
    if count == 1:
        return None
    mesh = jax.sharding.Mesh(devices[:count], ("batch",), axis_types=(jax.sharding.AxisType.Auto,))
    return NamedSharding(mesh, PartitionSpec("batch"))


def shard_batch(tree, batch: int | None = None):
    """Inside jit: asks XLA to split every array leaf of `tree` whose leading axis is the batch (`batch` entries,
    by default the first leaf's leading size) over the devices (`batch_sharding`); the other leaves are left as
    they are. The computation is the same, only where it runs changes (float results may differ at rounding,
    docs/benchmarks.md); with one device it returns `tree` as is."""
    leaves = [x for x in jax.tree.leaves(tree) if getattr(x, "ndim", 0)]
    if not leaves:
        return tree
    batch = leaves[0].shape[0] if batch is None else batch
    sharding = batch_sharding(batch)
    if sharding is None:
        return tree
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, sharding)
                        if getattr(x, "ndim", 0) and x.shape[0] == batch else x, tree)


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
