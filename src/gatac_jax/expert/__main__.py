"""`python -m gatac_jax.expert`: the expert gate, success of pure expert episodes per object and overall.

Episodes are spread round-robin over the objects (so `--episodes 1000` on the 500 training shapes runs each twice)
and run in batches of `--num-envs` inside one compiled program.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time

from gatac_jax.cli import ArgumentParser, output_file
from gatac_jax.jax_setup import enable_compilation_cache


def parse_args(argv):
    # For the defaults that the help names (this imports the env and the expert, which main needs anyway).
    from gatac_jax.config import EnvConfig
    from gatac_jax.expert.episodes import DartConfig

    env_defaults, dart = EnvConfig(), DartConfig()
    p = ArgumentParser(prog="python -m gatac_jax.expert", description=__doc__.splitlines()[0])
    p.add_argument("--objects", default="train", help="train (procedural), ycb (the 9 proxies) or a mesh file/folder")
    p.add_argument("--scale", type=float, default=None, help="factor from the mesh units to metres (mesh paths)")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes in all (default: 1000 for train, 30 per object otherwise)")
    p.add_argument("--num-envs", type=int, default=64, help="envs per batch (default 64)")
    p.add_argument("--camera", default="112x112", help="wrist camera HxW or none (default 112x112)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dart", action="store_true",
                   help=f"add DART perturbations (steps {dart.steps[0]}-{dart.steps[1]}, p = {dart.prob:g})")
    p.add_argument("--trigger", action="store_true",
                   help="the point-cloud grasp trigger may also close the hand (as in the learner's episodes); "
                        "shows how much of the expert's success survives a learner that closes on the trigger")
    p.add_argument("--trigger-min-points", type=int, default=None,
                   help="points in the cage box that fire the trigger (default: EnvConfig's, "
                        f"{env_defaults.trigger_min_points})")
    p.add_argument("--trigger-z", type=float, nargs=2, metavar=("MIN", "MAX"), default=None,
                   help="the cage box along the approach, m in the hand frame (default: EnvConfig's, "
                        f"{' '.join(f'{z:g}' for z in env_defaults.trigger_z_range)}; Handover-Sim's: 0.06 0.11)")
    p.add_argument("--json", type=output_file, metavar="FILE",
                   help="write {objects: {name: {success, episodes}}, overall, median_steps} to FILE")
    args = p.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        p.error("--episodes must be >= 1")
    if args.num_envs < 1:
        p.error("--num-envs must be >= 1")
    if (args.trigger_min_points is not None or args.trigger_z is not None) and not args.trigger:
        p.error("--trigger-min-points and --trigger-z need --trigger")
    low_high = args.trigger_z
    if low_high is not None and not (math.isfinite(low_high[1]) and 0.0 <= low_high[0] < low_high[1]):
        p.error("--trigger-z needs finite 0 <= MIN < MAX")
    if args.scale is not None and not (math.isfinite(args.scale) and args.scale > 0):
        p.error(f"--scale must be a positive finite number, got {args.scale}")
    return args


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    enable_compilation_cache()
    import jax
    import numpy as np

    from gatac_jax.config import EnvConfig
    from gatac_jax.env import rollout
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.expert.policy import Expert
    from gatac_jax.expert.episodes import DartConfig, expert_episodes
    from gatac_jax.objects import library
    from gatac_jax.objects.mesh_import import MeshImportError
    from gatac_jax.sim.camera import parse_camera

    try:
        camera = parse_camera(args.camera)
        lib = library.load(args.objects, args.scale)
    except (MeshImportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    episodes = args.episodes or (1000 if args.objects == "train" else 30 * len(lib.objects))
    trigger = {}
    if args.trigger_min_points is not None:
        trigger["trigger_min_points"] = args.trigger_min_points
    if args.trigger_z is not None:
        trigger["trigger_z_range"] = tuple(args.trigger_z)
    env = GraspEnv(lib.objects, EnvConfig(camera=camera, **trigger))
    expert = Expert(env, lib.grasp_poses, lib.grasp_valid)
    run_batch = jax.jit(lambda keys, ids: expert_episodes(env, expert, keys, ids, DartConfig(enabled=args.dart),
                                                          use_trigger=args.trigger))

    k = len(lib.objects)
    t0 = time.perf_counter()

    def progress(done: int, success: float) -> None:
        print(f"{done:>6}/{episodes} episodes  success so far {success:.3f}  ({time.perf_counter() - t0:.0f} s)",
              flush=True)

    out = rollout.round_robin(run_batch, k, episodes, args.num_envs, args.seed, progress)
    rates, counts = out["success"], out["episodes"]
    result = {"objects": {o.name: {"success": float(rates[i]), "episodes": int(counts[i])}
                          for i, o in enumerate(lib.objects) if counts[i]},
              "overall": float(out["overall"]),
              "median_steps": float(np.median(out["steps"]))}
    worst = sorted(result["objects"].items(), key=lambda kv: kv[1]["success"])
    print(f"\n{'object':<34} {'success':>8} {'episodes':>9}")
    for name, row in (worst if k <= 20 else worst[:20]):
        print(f"{name:<34} {row['success']:>8.3f} {row['episodes']:>9d}")
    if k > 20:
        print(f"... ({k - 20} more objects; the 20 worst are shown)")
    print(f"{'overall':<34} {result['overall']:>8.3f} {int(counts.sum()):>9d}")
    print(f"median steps before the close: {result['median_steps']:.0f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
