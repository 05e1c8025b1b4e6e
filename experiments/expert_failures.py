"""How the expert fails on an object set: each failed episode sorted by what the trajectory shows (issue 23, item 5).

    .venv/bin/python experiments/expert_failures.py --objects DIR --scale S [--stride 4] [--meshes 84]
        [--episodes 1] [--num-envs 84] [--push 0.01] [--seed 0] [--json FILE]

Runs the expert as the gate does (no camera, no DART) in the set's shared env on `--meshes` of its objects with a
grasp (objects 0, S, 2S, ... for `--stride` S), `--episodes` each, and sorts every episode into one outcome:
- lifted: success;
- reset failed: no collision-free start (`reset_ok` false);
- fell: the object left the table;
- never at its grasp: the horizon ended before the expert reached its grasp (the scripted close ran anyway);
- pushed, then closed: the expert reached its grasp and closed, but the object had moved more than `--push` m
  during the approach (the hand ran into it on the way);
- closed, not lifted: the expert reached its grasp with the object in place (within `--push`), closed and lifted,
  and the object stayed behind or slipped out (the grasp did not hold).
For each outcome it prints the count, the median approach angle of the chosen grasp (degrees from straight down),
the median object height (m, the upright object's extent in z), the median displacement before the close (m)
and the median first step that starts with the object moved by more than `--push` (among the episodes where it
moved; the expert reaches its standoff at step 14 and then approaches). The JSON has one row per episode. Bad input:
one `error:` line, exit 2.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys

import numpy as np

OUTCOMES = ("lifted", "reset failed", "fell", "never at its grasp", "pushed, then closed", "closed, not lifted")


def outcome_of(success: bool, reset_ok: bool, fell: bool, reached: bool, moved: float, push: float) -> str:
    """The outcome (one of OUTCOMES) of one episode, from its flags and the object's displacement (m) before the
    close."""
    if success:
        return "lifted"
    if not reset_ok:
        return "reset failed"
    if fell:
        return "fell"
    if not reached:
        return "never at its grasp"
    return "pushed, then closed" if moved > push else "closed, not lifted"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--objects", required=True, help="an object set (as train's --objects)")
    p.add_argument("--scale", type=float, help="mesh units -> metres")
    p.add_argument("--stride", type=int, default=4, help="take every S-th object of the set (default 4)")
    p.add_argument("--meshes", type=int, default=84, help="objects run (default 84)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per object (default 1)")
    p.add_argument("--num-envs", type=int, default=84, help="envs per batch (default 84)")
    p.add_argument("--push", type=float, default=0.01, help="m the object may move before the close (default 0.01)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the per-episode rows to this file")
    args = p.parse_args(argv)
    if min(args.stride, args.meshes, args.episodes, args.num_envs) < 1 or args.push <= 0:
        print("error: --stride, --meshes, --episodes and --num-envs must be >= 1, --push > 0", file=sys.stderr)
        return 2

    from gatac_jax.jax_setup import enable_compilation_cache, use_every_cpu_core

    use_every_cpu_core()
    enable_compilation_cache()
    import jax
    import jax.numpy as jnp

    from gatac_jax.config import EnvConfig
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.expert.episodes import DartConfig, expert_episodes
    from gatac_jax.expert.policy import Expert
    from gatac_jax.objects import library
    from gatac_jax.objects.mesh_import import MeshImportError
    from gatac_jax.objects.surface import object_mesh
    from gatac_jax.sim import geometry

    try:
        lib = library.load(args.objects, args.scale)
    except (MeshImportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    env = GraspEnv(lib.objects, EnvConfig(camera=None))
    expert = Expert(env, lib.grasp_poses, lib.grasp_valid)
    run = jax.jit(lambda keys, ids: expert_episodes(env, expert, keys, ids, DartConfig()))

    chosen = list(range(0, len(lib.objects), args.stride))[:args.meshes]
    ids = np.repeat(chosen, args.episodes)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), len(ids))
    pad = (-len(ids)) % args.num_envs
    all_ids, all_keys = np.concatenate([ids, np.repeat(ids[:1], pad)]), jnp.concatenate(
        [keys, jnp.repeat(keys[:1], pad, axis=0)])
    parts = [jax.device_get(run(all_keys[s:s + args.num_envs], jnp.asarray(all_ids[s:s + args.num_envs], jnp.int32)))
             for s in range(0, len(all_ids), args.num_envs)]
    out = {k: np.concatenate([part[k] for part in parts])[:len(ids)] for k in parts[0]}

    heights = {m: float(np.ptp(object_mesh(lib.objects[m]).bounds[:, 2])) for m in chosen}
    rows = []
    for i, m in enumerate(ids):
        acting = out["policy_step"][i]
        reached = bool(np.any(out["at_grasp"][i]))
        # The close starts at the first step at the grasp (or after the horizon): the object's displacement up
        # to there is what the approach did to it.
        end = int(np.argmax(out["at_grasp"][i])) if reached else int(np.sum(acting))
        pos = out["object_pose"][i, :, :3]
        moved = float(np.linalg.norm(pos[min(end, len(pos) - 1)] - pos[0]))
        # The first policy step that starts with the object more than --push from where it started (-1: never).
        away = np.linalg.norm(pos - pos[0], axis=1) > args.push
        first_moved = int(np.argmax(away)) if away.any() else -1
        goal = out["goals"][i, 0]
        grasp_z = out["hand_rot"][i, 0] @ np.asarray(geometry.quat_wxyz_to_matrix(
            jnp.asarray(goal[:4] / np.linalg.norm(goal[:4]))))[:, 2]
        rows.append({"object": lib.objects[m].name, "outcome": outcome_of(
            bool(out["success"][i]), bool(out["reset_ok"][i]), bool(out["fell"][i]), reached, moved, args.push),
            "moved_before_close": moved, "first_moved_step": first_moved, "steps": int(out["steps"][i]),
            "approach_deg": float(np.degrees(np.arccos(np.clip(-grasp_z[2], -1.0, 1.0)))),
            "height": heights[m],
            "grasps": int(lib.grasp_valid[m].sum())})

    by = collections.defaultdict(list)
    for r in rows:
        by[r["outcome"]].append(r)
    print(f"{len(rows)} episodes on {len(chosen)} objects of {len(lib.objects)} with a grasp")
    print(f"{'outcome':<22} {'episodes':>8} {'share':>6} {'approach deg':>12} {'height m':>9} {'moved m':>8} "
          f"{'moved from step':>15}")
    for name in OUTCOMES:
        group = by.get(name, [])
        if not group:
            continue
        med = {k: float(np.median([r[k] for r in group])) for k in ("approach_deg", "height", "moved_before_close")}
        starts = [r["first_moved_step"] for r in group if r["first_moved_step"] >= 0]
        start = f"{np.median(starts):.0f} ({len(starts)})" if starts else "-"
        print(f"{name:<22} {len(group):>8} {len(group) / len(rows):>6.2f} {med['approach_deg']:>12.0f} "
              f"{med['height']:>9.3f} {med['moved_before_close']:>8.3f} {start:>15}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"objects": args.objects, "scale": args.scale, "push": args.push, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
