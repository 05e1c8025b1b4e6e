"""How much spreading a batch over the CPU's devices (`jax_setup.shard_batch`) buys, and how busy it keeps the cores.

Times, in one process, the batched env step of `bench env` (AutoReset, random actions, 10 steps per call) and one
expert iteration's episodes of the default run (`training_episodes`, the 32 envs of the cpu preset), each twice
after a warm-up call, and prints the wall time and the process's CPU time per wall second (2.0: both cores of a
2-core machine busy). `single` keeps every batch on one device (as with `GATAC_JAX_CPU_DEVICES=1`, but with the
same devices present); `spread` spreads it over all of them.

  .venv/bin/python experiments/spread_timing.py single
  .venv/bin/python experiments/spread_timing.py spread
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp

from gatac_jax import jax_setup


def timed(name: str, compiled, make_args) -> None:
    jax.block_until_ready(compiled(*make_args(0)))  # warm-up
    for i in (1, 2):
        args = make_args(i)
        wall, cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"{name}: {wall:.2f} s, CPU s per wall s {cpu / wall:.2f}", flush=True)


def main(mode: str) -> None:
    if mode == "single":
        jax_setup.batch_sharding = lambda batch: None
    jax_setup.enable_compilation_cache()
    from gatac_jax.env.autoreset import AutoReset
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.expert.policy import Expert, ExpertConfig
    from gatac_jax.objects import library
    from gatac_jax.training import episodes
    from gatac_jax.training.config import TrainConfig

    config = TrainConfig()
    batch = config.num_envs
    lib = library.load(config.objects, count=config.object_count)
    env = GraspEnv(lib.objects, config.env_config())
    print(f"{mode}: {jax.device_count()} devices, batches of {batch}", flush=True)

    stepping = AutoReset(env)
    limits = jnp.array(env.config.action_limits)

    def steps(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (batch, 6), minval=-1.0, maxval=1.0) * limits
            return jax_setup.shard_batch(stepping.step(s, a), batch), None

        return jax.lax.scan(body, jax_setup.shard_batch(state, batch), jax.random.split(key, 10))[0]

    state = jax.jit(stepping.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    compiled = jax.jit(steps).lower(state, jax.random.PRNGKey(1)).compile()
    timed(f"{mode} env step x 10", compiled, lambda i: (state, jax.random.PRNGKey(i)))

    expert = Expert(env, lib.grasp_poses, lib.grasp_valid, ExpertConfig())

    def expert_iteration(keys, ids):
        rows, mask, stats = episodes.training_episodes(
            env, expert, lambda obs, key: jnp.zeros((batch, 6)), keys, ids, jnp.bool_(True),
            expert_init_max=config.expert_init_steps, dagger_steps=config.dagger_steps,
            dagger_prob=config.dagger_prob)
        return jnp.sum(mask), stats["success"]

    ids = jnp.arange(batch, dtype=jnp.int32) % env.num_objects
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    compiled = jax.jit(expert_iteration).lower(keys, ids).compile()
    timed(f"{mode} expert episodes (32 envs)", compiled,
          lambda i: (jax.random.split(jax.random.PRNGKey(i), batch), ids))


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in ("single", "spread"):
        print("usage: spread_timing.py single|spread", file=sys.stderr)
        sys.exit(2)
    main(sys.argv[1])
