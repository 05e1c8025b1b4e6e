"""The expert on a few meshes in their set's shared batch against each mesh compiled alone (issue 23, item 2).

    PYTHONPATH=src .venv/bin/python experiments/slot_vs_alone.py --objects DIR --scale S [--meshes 10]
        [--start 0] [--stride 1] [--episodes 30] [--num-envs 32] [--seed 0] [--json FILE]

The shared env holds the whole set (every object of `--objects` with a grasp, in mesh slots padded to the set's
largest hull, as the gate and training build it); `--meshes` of them (objects F, F + S, F + 2S, ... of the
set for `--start` F and `--stride` S) are run there and then each in an
env of its own, `--episodes` expert episodes each, without camera and DART, as the gate runs. Episode j of mesh m
has the same reset key in both (`fold_in(PRNGKey(seed), m)` split into `--episodes`), so the start poses are the
same and the two outcomes of an episode can be compared pair by pair. Prints per mesh the successes both ways with
95 % Wilson intervals, how many episodes had the same outcome, and a two-sided Fisher exact p-value; the JSON has
the same rows. Costs one compile for the shared env and one per mesh alone. Bad input: one `error:` line, exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from expert_runs import episodes_program, load_set, run_all, spread


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--objects", required=True, help="a mesh folder (or any object set, a comma-separated list)")
    p.add_argument("--scale", type=float, help="mesh units -> metres")
    p.add_argument("--meshes", type=int, default=10, help="objects compared (default 10)")
    p.add_argument("--start", type=int, default=0, help="the first object taken (default 0)")
    p.add_argument("--stride", type=int, default=1, help="take every S-th object of the set (default 1)")
    p.add_argument("--episodes", type=int, default=30, help="episodes per object and way (default 30)")
    p.add_argument("--num-envs", type=int, default=32, help="envs per batch (default 32)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the rows to this file")
    args = p.parse_args(argv)
    if min(args.meshes, args.stride, args.episodes, args.num_envs) < 1 or args.start < 0:
        print("error: --meshes, --stride, --episodes and --num-envs must be >= 1, --start >= 0", file=sys.stderr)
        return 2

    from gatac_jax.jax_setup import enable_compilation_cache

    enable_compilation_cache()
    import jax
    from scipy.stats import fisher_exact

    from gatac_jax.training.evaluation import wilson_interval

    lib = load_set(args.objects, args.scale)
    if lib is None:
        return 2

    def success(program, keys, ids) -> np.ndarray:
        return run_all(program, keys, ids, args.num_envs)["success"].astype(bool)

    chosen = spread(len(lib.objects), args.start, args.stride, args.meshes)
    keys = {m: jax.random.split(jax.random.fold_in(jax.random.PRNGKey(args.seed), m), args.episodes)
            for m in chosen}
    t0 = time.perf_counter()
    shared = success(episodes_program(lib.objects, lib.grasp_poses, lib.grasp_valid),
                     jax.numpy.concatenate([keys[m] for m in chosen]),
                     np.repeat(chosen, args.episodes)).reshape(len(chosen), args.episodes)
    print(f"shared env of {len(lib.objects)} objects: {len(chosen)} x {args.episodes} episodes in "
          f"{time.perf_counter() - t0:.0f} s (compile included)", flush=True)
    rows = []
    print(f"{'object':<24} {'in slot':>16} {'alone':>16} {'same':>6} {'Fisher p':>9}")
    for row, m in enumerate(chosen):
        t0 = time.perf_counter()
        alone = success(episodes_program((lib.objects[m],), lib.grasp_poses[m:m + 1], lib.grasp_valid[m:m + 1]),
                        keys[m], np.zeros(args.episodes, int))
        a, b = int(shared[row].sum()), int(alone.sum())
        (lo_s, hi_s), (lo_a, hi_a) = (tuple(float(x) for x in wilson_interval(np.array(k / args.episodes),
                                                                               np.array(args.episodes)))
                                      for k in (a, b))
        pvalue = float(fisher_exact([[a, args.episodes - a], [b, args.episodes - b]])[1])
        same = int(np.sum(shared[row] == alone))
        rows.append({"object": lib.objects[m].name, "episodes": args.episodes, "slot_successes": a,
                     "alone_successes": b, "slot_ci": [lo_s, hi_s], "alone_ci": [lo_a, hi_a],
                     "same_outcome": same, "fisher_p": pvalue, "alone_seconds": time.perf_counter() - t0})
        print(f"{lib.objects[m].name:<24} {a:>4}/{args.episodes:<3} {lo_s:.2f}-{hi_s:.2f} {b:>4}/{args.episodes:<3} "
              f"{lo_a:.2f}-{hi_a:.2f} {same:>6} {pvalue:>9.3f}", flush=True)
    slot_total, alone_total = sum(r["slot_successes"] for r in rows), sum(r["alone_successes"] for r in rows)
    n = len(rows) * args.episodes
    print(f"{'all':<24} {slot_total:>4}/{n:<3} {'':>9} {alone_total:>4}/{n:<3} {'':>9} "
          f"{sum(r['same_outcome'] for r in rows):>6}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"objects": args.objects, "scale": args.scale, "set_size": len(lib.objects), "rows": rows},
                      f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
