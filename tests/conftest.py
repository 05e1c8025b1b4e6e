"""Shared test set-up: JAX's persistent compilation cache, so that repeated runs skip recompiling the env step, and
the compiled programs of one test module freed before the next.

Why the freeing: XLA's CPU backend maps the code, read-only data and data of every loaded kernel as separate
regions, and Linux allows a process 65 530 of them (vm.max_map_count). With every module's programs kept, the suite
passed 26 000 maps in its first 6 minutes and, ~30 minutes in, aborted in the persistent cache's write ("Fatal
Python error: Aborted"); freed per module, it peaked at 33 631 (docs/reliability.md). Programs shared within a
module stay; a later module that needs one traces it again.
"""

import gc
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Two CPU devices whatever the machine's cores, so that every test sees the same device layout (the env and update
# batches are spread over them, `jax_setup.shard_batch`).
os.environ.setdefault("GATAC_JAX_CPU_DEVICES", "2")

import jax  # noqa: E402
import pytest  # noqa: E402

from gatac_jax.jax_setup import enable_compilation_cache  # noqa: E402

enable_compilation_cache()


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    yield
    jax.clear_caches()
    gc.collect()
