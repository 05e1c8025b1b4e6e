"""Shared test set-up: JAX's persistent compilation cache, so that repeated runs skip recompiling the env step, and
the compiled programs of one test module freed before the next.

Why the freeing: XLA's CPU backend maps every kernel of a loaded executable into its own three memory regions (code,
read-only data, data), and the whole suite in one process loads ~20 000 kernels. Linux allows a process 65 530 maps
(vm.max_map_count); past that, the next executable's load or serialisation aborts the process ("Fatal Python error:
Aborted" in the persistent cache's write, ~30 min into the suite). A module's programs are rarely needed by the
next module, and those that are load back from the persistent cache in seconds.
"""

import gc
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import pytest  # noqa: E402

from gatac_jax.jax_setup import enable_compilation_cache  # noqa: E402

enable_compilation_cache()


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    yield
    jax.clear_caches()
    gc.collect()
