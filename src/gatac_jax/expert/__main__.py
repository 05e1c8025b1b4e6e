"""`python -m gatac_jax.expert`: the expert gate, success of pure expert episodes per object and overall.

Episodes are spread round-robin over the objects (so `--episodes 1000` on the 500 training shapes runs each twice)
and run in batches of `--num-envs` inside one compiled program. Every object of the set counts: one without a
collision-free grasp, or a mesh of a folder that could not be imported, gets its round-robin share of the episodes
as failures, without running them (the expert has nothing to follow), so `overall` is over the whole set;
`overall_with_grasps` is over the objects that were run.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time

import numpy as np

from gatac_jax.cli import ArgumentParser, output_file
from gatac_jax.jax_setup import enable_compilation_cache


def parse_args(argv):
    # For the defaults that the help names (this imports the env and the expert, which main needs anyway).
    from gatac_jax.config import EnvConfig
    from gatac_jax.expert.episodes import DartConfig

    env_defaults, dart = EnvConfig(), DartConfig()
    p = ArgumentParser(prog="python -m gatac_jax.expert", description=__doc__.splitlines()[0])
    p.add_argument("--objects", default="train", help="train (procedural), ycb (the 9 proxies), a mesh file/folder, or a comma-separated "
                                                    "list of these")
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
                   help="write {objects: {name: {success, episodes, grasps}}, overall, overall_with_grasps, "
                        "without_grasps, median_steps} to FILE")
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


def share_episodes(episodes: int, num_objects: int) -> np.ndarray:
    """(K,) int: how many of `episodes` each of K objects gets round-robin (the first `episodes % K` one more), as
    `rollout.round_robin` spreads them."""
    return episodes // num_objects + (np.arange(num_objects) < episodes % num_objects)


def gate_result(names: list[str], grasps: np.ndarray, out: dict[str, np.ndarray], without_grasps: list[str],
                episodes: int, refused: list[tuple[str, str]] = ()) -> dict:
    """The gate's result over every object of a set: `names` (K,) the objects with grasps, `grasps` (K,) their
    grasp counts, `out` what `rollout.round_robin` returned for them (success (K,) rates, episodes (K,), overall,
    steps); `without_grasps` the names of the set's objects without a grasp and `refused` (name, reason) its
    meshes that could not be imported, which follow the K in that order in the set's round-robin order, and
    `episodes` the episodes over the whole set. Each of those counts its share (`share_episodes`) as failures;
    objects with no episode (fewer episodes than objects) are left out."""
    failed = list(without_grasps) + [n for n, _ in refused]
    share = share_episodes(episodes, len(names) + len(failed))[len(names):]
    reasons = dict(refused)
    objects = {n: {"success": float(out["success"][i]), "episodes": int(out["episodes"][i]),
                   "grasps": int(grasps[i])} for i, n in enumerate(names) if out["episodes"][i]}
    objects |= {n: {"success": 0.0, "episodes": int(k), "grasps": 0} | ({"refused": reasons[n]} if n in reasons
                                                                          else {})
                for n, k in zip(failed, share) if k}
    successes = float(np.sum(out["success"] * out["episodes"]))
    counted = int(np.sum(out["episodes"])) + int(share.sum())
    return {"objects": objects, "overall": successes / max(counted, 1),
            "overall_with_grasps": float(out["overall"]), "without_grasps": list(without_grasps),
            "refused": reasons,
            "median_steps": float(np.median(out["steps"])) if len(out["steps"]) else float("nan")}


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    enable_compilation_cache()
    import jax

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
    failed = len(lib.without_grasps) + len(lib.refused)
    num_set = len(lib.objects) + failed  # every object of the set counts (module docstring)
    episodes = args.episodes or (1000 if args.objects == "train" else 30 * num_set)
    # The objects with grasps come first in the round-robin order, so theirs is the first part of the share.
    episodes_run = int(share_episodes(episodes, num_set)[: len(lib.objects)].sum())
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
        print(f"{done:>6}/{episodes_run} episodes  success so far {success:.3f}  ({time.perf_counter() - t0:.0f} s)",
              flush=True)

    out = (rollout.round_robin(run_batch, k, episodes_run, args.num_envs, args.seed, progress) if episodes_run
           else {"success": np.zeros(k), "episodes": np.zeros(k, int), "overall": 0.0, "steps": np.zeros(0)})
    result = gate_result(lib.names, lib.grasp_valid.sum(axis=1), out, list(lib.without_grasps), episodes,
                         list(lib.refused))
    rows = result["objects"]
    worst = sorted(rows.items(), key=lambda kv: kv[1]["success"])
    print(f"\n{'object':<34} {'success':>8} {'episodes':>9} {'grasps':>7}")
    for name, row in (worst if len(rows) <= 20 else worst[:20]):
        print(f"{name:<34} {row['success']:>8.3f} {row['episodes']:>9d} {row['grasps']:>7d}")
    if len(rows) > 20:
        print(f"... ({len(rows) - 20} more objects; the 20 worst are shown)")
    total = sum(row["episodes"] for row in rows.values())
    print(f"{'overall':<34} {result['overall']:>8.3f} {total:>9d}")
    if failed:
        print(f"{failed} of {num_set} objects count as failures over their {total - int(out['episodes'].sum())} "
              f"episodes, unrun: {len(lib.without_grasps)} without a collision-free grasp, {len(lib.refused)} "
              f"that could not be imported (over the {k} run: {result['overall_with_grasps']:.3f})")
        if lib.without_grasps:  # the one line that names them (library.load logs them at debug level only)
            print(f"  without a collision-free grasp: {library.listed(lib.without_grasps)}")
        for name, reason in lib.refused:
            print(f"  not imported: {reason}")
    print(f"median steps before the close: {result['median_steps']:.0f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
