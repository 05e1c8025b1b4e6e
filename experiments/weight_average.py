"""Evaluates the uniform average of a run's actor parameters over several of its checkpoints (a weight average
in the manner of SWA or a "model soup"), on the YCB proxies with `python -m gatac_jax.evaluate`'s episodes.

    python experiments/weight_average.py RUN --steps 40,49 [--seeds 3] [--episodes 30] [--json FILE]

With one step it evaluates that checkpoint alone, and the JSON keeps the success of every evaluation seed
(`evaluate --json` keeps only their pooled mean): the first seed's episodes are those of the ablation table in
docs/results.md. Only the actor parameters are averaged; every checkpoint must come from the same run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="run folder written by python -m gatac_jax.train")
    p.add_argument("--steps", required=True, help="comma-separated checkpoint iterations to average, e.g. 40,49")
    p.add_argument("--seeds", type=int, default=3, help="evaluation seeds (default 3)")
    p.add_argument("--episodes", type=int, default=30, help="episodes per object and seed (default 30)")
    p.add_argument("--json", type=Path, help="write the results here")
    args = p.parse_args(argv)
    try:
        steps = [int(s) for s in args.steps.split(",")]
    except ValueError:
        p.error(f"--steps must be comma-separated integers, got {args.steps!r}")

    import jax

    from gatac_jax.training import evaluation
    from gatac_jax.jax_setup import enable_compilation_cache
    from gatac_jax.objects import library
    from gatac_jax.training import checkpoint
    from gatac_jax.training.trainer import evaluator_key, init_carry

    enable_compilation_cache()
    try:
        loaded = [checkpoint.load_config(args.run, s) for s in steps]
        params = [checkpoint.restore_carry(args.run, init_carry(config), s).agent.actor_params
                  for (config, _, _), s in zip(loaded, steps)]
    except checkpoint.CheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    average = jax.tree.map(lambda *leaves: sum(leaves) / len(leaves), *params)
    config = loaded[0][0]
    evaluator = evaluation.evaluator_for(evaluator_key(config), library.object_set("ycb", None))
    per_seed = np.stack([evaluator.run(average, args.episodes, evaluation.EVAL_SEED_BASE + s)["success"]
                         for s in range(args.seeds)])  # (seeds, objects)
    result = {"run": str(args.run), "steps": steps, "per_seed_mean": per_seed.mean(axis=1).tolist(),
              "per_object": dict(zip(evaluator.names, per_seed.mean(axis=0).tolist())),
              "overall": float(per_seed.mean())}
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
