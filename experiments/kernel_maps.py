"""How many memory maps XLA's CPU backend holds per loaded program, and what happens at the kernel's limit.

Compiles distinct small programs (40 ops each) in one process, keeps every executable alive, and prints the
process's map count (/proc/self/maps) every 20 programs. Linux allows a process vm.max_map_count maps (65 530 by
default); the loader maps each compiled kernel's code, read-only data and data separately, so a process that keeps
many programs loaded runs out of maps, and the next compile fails ("LLVM compilation error: Cannot allocate memory")
or, inside the persistent cache's write, aborts the process. This is why tests/conftest.py frees each test module's
programs. Linux only.

  python experiments/kernel_maps.py CACHE_DIR [--programs N]
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp

from gatac_jax.jax_setup import enable_compilation_cache


def map_count() -> int:
    with open(f"/proc/{os.getpid()}/maps") as f:
        return sum(1 for _ in f)


def program(i: int):
    def f(x):
        for k in range(40):
            x = jnp.sin(x * (i + k)) @ x.T if k % 5 == 0 else jnp.cumsum(x, axis=k % 2) + i
        return x
    return f


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cache_dir", help="a persistent compilation cache folder (the abort needs the cache on)")
    parser.add_argument("--programs", type=int, default=3000)
    args = parser.parse_args()
    enable_compilation_cache(args.cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    print(f"vm.max_map_count {open('/proc/sys/vm/max_map_count').read().strip()}, maps at start {map_count()}")
    kept = []  # alive, as a test module's jitted functions are until their caches go
    for i in range(args.programs):
        kept.append(jax.jit(program(i)).lower(jnp.ones((8, 8))).compile())
        if i % 20 == 0:
            print(f"programs {i + 1:5d}  maps {map_count():6d}", flush=True)


if __name__ == "__main__":
    main()
