"""Where the cold compile of the training iteration goes: the whole iteration, then its parts compiled alone.

    .venv/bin/python experiments/compile_breakdown.py [--preset cpu] [--json FILE]

Each program is traced and lowered (`jit(...).lower`, timed as "lower s") and then compiled by XLA ("compile s"),
with JAX's persistent compilation cache off, so every compile is a cold one. The parts are the iteration's
pieces as `training/trainer.py` puts them together: the iteration's episodes (both kinds, one `lax.cond`), the
grouping of their rows (when the preset stores it), the scan of the iteration's updates, and, beside the
iteration, the policy evaluation's program. Parts compiled alone skip the fusions across their boundaries, so
their sum is only roughly the whole.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp


def timed(name: str, fn, *args) -> dict:
    """Lowers and compiles jit(fn) on args; returns {part, lower_s, compile_s}."""
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    row = {"part": name, "lower_s": round(t1 - t0, 1), "compile_s": round(t2 - t1, 1)}
    print(f"{name:<40} {row['lower_s']:>8.1f} {row['compile_s']:>10.1f}", flush=True)
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--json", help="also write the rows to FILE")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)

    from gatac_jax.jax_setup import shard_batch
    from gatac_jax.learn import agent
    from gatac_jax.training import trainer as trainer_module
    from gatac_jax.training.config import with_preset
    from gatac_jax.training.loop import load_objects

    config = trainer_module.run_key(with_preset(args.preset))
    lib, eval_objects = load_objects(config)
    trainer = trainer_module.Trainer(config, lib, eval_objects)
    carry = trainer_module.init_carry(config)
    hyper, key = config.hyper(), trainer_module.schedule_key(config)
    print(f"{'program':<40} {'lower s':>8} {'compile s':>10}")
    rows = [timed("iteration (all of it)", lambda c, h, k: trainer_module.iteration(trainer, c, h, k),
                  carry, hyper, key)]

    def training_episodes(actor_params, hyper, keys, object_ids, expert_iteration):
        return trainer_module.training_episodes(trainer, actor_params, hyper, keys, object_ids, expert_iteration)

    keys = jax.random.split(jax.random.PRNGKey(0), config.num_envs)
    ids = jnp.zeros(config.num_envs, jnp.int32)
    rows.append(timed("episodes (expert and policy)", training_episodes, carry.agent.actor_params, hyper, keys,
                      ids, jnp.asarray(True)))
    shapes = jax.eval_shape(training_episodes, carry.agent.actor_params, hyper, keys, ids, jnp.asarray(True))[0]
    sample_rows = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    if config.store_groups:
        rows.append(timed("grouping of the rows", lambda r: agent.grouping_rows(trainer.agent_config,
                                                                                shard_batch(r)), sample_rows))

    def updates(train_state, expert_buffer, online_buffer, hyper, key):
        return trainer_module.learn_iteration(trainer, train_state, expert_buffer, online_buffer, hyper, key)

    rows.append(timed(f"updates ({config.updates_per_iteration} in a scan)", updates, carry.agent,
                      carry.expert_buffer, carry.online_buffer, hyper, jax.random.PRNGKey(1)))
    evaluator = trainer.evaluator
    rows.append(timed("policy evaluation (beside the iteration)", evaluator._batch, carry.agent.actor_params,
                      keys, ids))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"preset": args.preset, "device": jax.devices()[0].device_kind, "jax": jax.__version__,
                       "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
