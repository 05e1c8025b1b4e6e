"""How the expert fails on an object set: each failed episode sorted by what the trajectory shows (issue 23, item 5).

    .venv/bin/python experiments/expert_failures.py --objects DIR --scale S [--stride 4] [--meshes 84]
        [--episodes 1] [--num-envs 84] [--push 0.01] [--pose set|alone] [--seed 0] [--json FILE]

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
`--pose`: `set` (the default) runs the chosen objects in the env of the whole set, with the set's grasps; `alone`
builds an env of the chosen objects alone, with grasp sets sampled anew as the library samples a mesh's (with the
fingertip fallback). An object left without a grasp counts as the outcome "no grasp". Before IMPORT_VERSION 3 the
import stood every mesh on its lowest point, and this script re-posed the ones that tip (`--pose stable`); the
import now places each mesh in a pose it rests in itself (`objects/resting.py`).
For each outcome it prints the count, the median approach angle of the chosen grasp (degrees from straight down),
the median object height (m, the placed object's extent in z), the median displacement before the close (m)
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
from expert_runs import episodes_program, load_set, run_all, spread

OUTCOMES = ("lifted", "no grasp", "reset failed", "fell", "never at its grasp", "pushed, then closed",
            "closed, not lifted")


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
    p.add_argument("--pose", choices=("set", "alone"), default="set",
                   help="set: the whole set's env and grasps; alone: the chosen objects in their own env, grasps "
                        "sampled anew (see above)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the per-episode rows to this file")
    args = p.parse_args(argv)
    if min(args.stride, args.meshes, args.episodes, args.num_envs) < 1 or args.push <= 0:
        print("error: --stride, --meshes, --episodes and --num-envs must be >= 1, --push > 0", file=sys.stderr)
        return 2

    from gatac_jax.jax_setup import enable_compilation_cache

    enable_compilation_cache()
    import jax

    from gatac_jax.objects.surface import object_mesh
    from gatac_jax.sim.object_spec import quat_to_matrix

    lib = load_set(args.objects, args.scale)
    if lib is None:
        return 2
    from gatac_jax.objects.library import compute_grasps

    chosen = spread(len(lib.objects), 0, args.stride, args.meshes)
    objects, poses, valid = lib.objects, lib.grasp_poses, lib.grasp_valid
    no_grasp = []
    if args.pose != "set":
        picked = tuple(lib.objects[m] for m in chosen)
        arrays = compute_grasps(picked, fingertip_fallback=True)
        keep = arrays["grasp_valid"].sum(1) > 0
        no_grasp = [o.name for o, k in zip(picked, keep) if not k]
        objects = tuple(o for o, k in zip(picked, keep) if k)
        poses, valid = arrays["grasp_poses"][keep], arrays["grasp_valid"][keep]
        print(f"alone: {len(no_grasp)} of {len(picked)} objects left without a grasp")
        chosen = list(range(len(objects)))
    ids = np.repeat(chosen, args.episodes)
    out = run_all(episodes_program(objects, poses, valid),
                  jax.random.split(jax.random.PRNGKey(args.seed), len(ids)), ids, args.num_envs)

    heights = {m: float(np.ptp(object_mesh(objects[m]).bounds[:, 2])) for m in chosen}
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
        grasp_z = out["hand_rot"][i, 0] @ quat_to_matrix(goal[:4] / np.linalg.norm(goal[:4]))[:, 2]
        rows.append({"object": objects[m].name, "outcome": outcome_of(
            bool(out["success"][i]), bool(out["reset_ok"][i]), bool(out["fell"][i]), reached, moved, args.push),
            "moved_before_close": moved, "first_moved_step": first_moved, "steps": int(out["steps"][i]),
            "approach_deg": float(np.degrees(np.arccos(np.clip(-grasp_z[2], -1.0, 1.0)))),
            "height": heights[m],
            "grasps": int(valid[m].sum())})
    rows += [{"object": name, "outcome": "no grasp", "grasps": 0} for name in no_grasp for _ in range(args.episodes)]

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
        if name == "no grasp":
            print(f"{name:<22} {len(group):>8} {len(group) / len(rows):>6.2f}")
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
