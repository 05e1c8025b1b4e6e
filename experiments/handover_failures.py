"""Where handover episodes lose the object: for each episode of the hold variant, the phase of the step in which
the object left the human hand (policy, close, retreat, or never) and how the episode ended, with the policy steps
the episode took (the cage trigger or the horizon ended them), per object and in all.

    python experiments/handover_failures.py RUN [--episodes 16] [--seed 0] [--expert | --expert-trigger]
                                            [--points view|accumulate]

RUN's deterministic policy acts, as `evaluate --benchmark handover` runs it, on the same scenes (evaluation seed
`--seed` of `EVAL_SEED_BASE`). `--expert` runs the handover expert instead, in RUN's scene (camera, horizon);
`--expert-trigger` lets the cage trigger end the expert's approach too, as it ends a policy's. docs/results.md
("Where the agents' handovers fail") reports its output.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.config import HANDOVER_POINTS
from gatac_jax.env import handover_rollout, rollout
from gatac_jax.env.handover import RETREAT, WAIT
from gatac_jax.env.grasp import CLOSE, POLICY
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.objects import library
from gatac_jax.training import episodes
from gatac_jax.training.evaluation import EVAL_SEED_BASE, actor_params, load_run
from gatac_jax.training.handover_eval import HandoverEvaluator
from gatac_jax.training.trainer import evaluator_key, make_act

PHASES = {POLICY: "policy", CLOSE: "close", RETREAT: "retreat", WAIT: "wait"}
OUTCOMES = ("success", "hand_contact", "drop", "timeout")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=16, help="scenes per object")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (EVAL_SEED_BASE + this)")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--expert", action="store_true")
    who.add_argument("--expert-trigger", action="store_true")
    p.add_argument("--points", choices=HANDOVER_POINTS, default="view",
                   help="the scene's points (HandoverConfig.points); docs/results.md's breakdown of 2026-12-24 "
                        "was measured with accumulate")
    args = p.parse_args()
    enable_compilation_cache()

    config, _, _, carry = load_run(args.run, None)
    expert = args.expert or args.expert_trigger
    lib = library.load("ycb", None)
    evaluator = HandoverEvaluator(evaluator_key(config), lib.objects, hold=True,
                                  expert_grasps=(lib.grasp_poses, lib.grasp_valid) if expert else None,
                                  points=args.points)
    env, params = evaluator.env, actor_params(args.run, carry, "online")

    def batch(params, keys, object_ids):
        state = jax.vmap(env.reset)(keys, object_ids)
        step_keys = handover_rollout.step_keys(jax.random.fold_in(keys[0], 1), env)
        if expert:
            inner = evaluator._controller(params, evaluator._plan(state))

            def decide(s, k):
                d = inner(s, k)
                return d._replace(use_trigger=jnp.ones_like(d.use_trigger)) if args.expert_trigger else d
        else:
            decide = episodes.policy_controller(make_act(evaluator.config, params, deterministic=True))
        record = lambda s, d, n: {"phase": s.info["phase"], "held": n.info["held"], "done": s.done}  # noqa: E731
        final, records = rollout.controlled_steps(env, state, step_keys, decide, record)
        return handover_rollout.outcome(env, final), records

    run_batch = jax.jit(batch)
    total, size = env.num_objects * args.episodes, evaluator.config.num_envs
    names = [o.name for o in env.objects]
    overall, per_object = collections.Counter(), collections.defaultdict(collections.Counter)
    steps = collections.defaultdict(list)
    for start in range(0, total, size):
        ids, keys = rollout.batch_episodes(env.num_objects, size, EVAL_SEED_BASE + args.seed, start)
        out, records = jax.device_get(run_batch(params, keys, jnp.asarray(ids, jnp.int32)))
        for e in range(min(size, total - start)):
            # The first step, while the episode ran, after which the object was no longer held.
            released = np.flatnonzero(~records["held"][:, e] & ~records["done"][:, e])
            phase = "never" if released.size == 0 else PHASES[int(records["phase"][released[0], e])]
            ended = next((k for k in OUTCOMES if out[k][e]), "diverged")
            overall[(phase, ended)] += 1
            per_object[names[ids[e]]][(phase, ended)] += 1
            steps[(phase, ended)].append(int(out["steps"][e]))
    print(f"{args.run} ({'expert' + ' with the trigger' * args.expert_trigger if expert else 'policy'}), "
          f"{total} episodes: released during -> outcome: episodes; policy steps min / median / max")
    for key, n in overall.most_common():
        s = np.array(steps[key])
        print(f"  {key[0]:>8} -> {key[1]:<12} {n:4d}   {s.min()} / {int(np.median(s))} / {s.max()}")
    for name, counts in per_object.items():
        print(f"  {name}: " + ", ".join(f"{a}->{b} {n}" for (a, b), n in counts.most_common()))


if __name__ == "__main__":
    main()
