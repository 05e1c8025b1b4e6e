"""`python -m gatac_jax.render --checkpoint RUN_DIR | --expert --episodes N --out DIR`: videos of episodes.

Runs N episodes (round-robin over --objects, one batch, one compiled program) of a trained run's deterministic
policy (tanh of the mean; the point-cloud trigger decides when to grasp: the evaluation's episodes) or of the
expert, records every state inside the compiled rollout, and renders each episode on the host into
DIR/episodeNN-OBJECT-success|failure.mp4 and .gif. Each frame shows, side by side, an outside view (MuJoCo's
offscreen renderer; headless through EGL), the wrist camera's depth image with the object's pixels tinted, and
the accumulated point cloud in the hand frame with the hand, the predicted goal and the expert's goal drawn as
grippers; a line below gives the step, phase, action, trigger and result.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path

from gatac_jax.cli import ArgumentParser, output_folder, quiet_logging
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.training.evaluation import ACTORS


def view_size(text: str) -> tuple[int, int]:
    """An argparse type: "WxH" pixels of the outside view, each side 16-2048."""
    parts = text.split("x")
    if len(parts) != 2 or not all(p.isdigit() and 16 <= int(p) <= 2048 for p in parts):
        raise argparse.ArgumentTypeError(f"expected WxH with sides 16-2048 (e.g. 320x240), got {text!r}")
    return int(parts[0]), int(parts[1])


def parse_args(argv):
    p = ArgumentParser(prog="python -m gatac_jax.render", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", type=Path, metavar="RUN_DIR", help="a run folder written by train")
    who.add_argument("--expert", action="store_true", help="the expert's episodes instead of a policy's")
    p.add_argument("--step", type=int, help="checkpoint iteration to load (default: the latest)")
    p.add_argument("--actor", choices=ACTORS, default="online",
                   help="online (default): the trained actor; target: its Polyak average; average: its uniform "
                        "average over the run's last iterations (a run trained with --actor-average-from)")
    p.add_argument("--objects", default="ycb", help="ycb (default), train, or a mesh file / folder (needs --scale)")
    p.add_argument("--scale", type=float, help="mesh units -> metres, for mesh paths")
    p.add_argument("--episodes", type=int, default=2, help="episodes, round-robin over the objects (default 2)")
    p.add_argument("--seed", type=int, default=0, help="the episodes' seed (default 0)")
    p.add_argument("--out", type=output_folder, required=True, metavar="DIR", help="folder for the videos")
    p.add_argument("--size", type=view_size, default=(320, 240), metavar="WxH",
                   help="pixels of the outside view; the frame is 3 W wide (default 320x240)")
    p.add_argument("--fps", type=float, default=4.0, help="frames per second (default 4; an action is 0.15 s)")
    p.add_argument("--no-gif", action="store_true", help="only the MP4s")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.episodes > 64:
        p.error(f"--episodes must be 1-64 (one compiled batch), got {args.episodes}")
    if args.expert and (args.step is not None or args.actor != "online"):
        p.error("--step and --actor need --checkpoint")
    if not (math.isfinite(args.fps) and 0 < args.fps <= 60):
        p.error(f"--fps must be in (0, 60], got {args.fps}")
    if args.scale is not None and not (math.isfinite(args.scale) and args.scale > 0):
        p.error(f"--scale must be a positive finite number, got {args.scale}")
    return args


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    quiet_logging()
    enable_compilation_cache()
    import jax
    import jax.numpy as jnp

    from gatac_jax.config import EnvConfig
    from gatac_jax.env import rollout
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.expert.policy import Expert, ExpertConfig
    from gatac_jax.objects import library
    from gatac_jax.objects.mesh_import import MeshImportError
    from gatac_jax.training import video
    from gatac_jax.training.checkpoint import CheckpointError
    from gatac_jax.training.evaluation import actor_params, load_run
    from gatac_jax.training.trainer import make_act, make_goal

    try:
        if args.checkpoint is not None:  # before the object set: a missing run fails in a second
            config, _, step, carry = load_run(args.checkpoint, args.step)
            params = actor_params(args.checkpoint, carry, args.actor)
            del carry  # the replay buffers: gigabytes the videos do not need
        lib = library.load(args.objects, args.scale)
    except (CheckpointError, MeshImportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if lib.without_grasps:  # the one line about them (library.load logs them at debug level only)
        print(f"the videos leave out {len(lib.without_grasps)} of the {len(lib.objects) + len(lib.without_grasps)} "
              f"objects, which have no collision-free grasp ({library.listed(lib.without_grasps)})", flush=True)

    if args.checkpoint is None:
        env = GraspEnv(lib.objects, EnvConfig())
        expert = Expert(env, lib.grasp_poses, lib.grasp_valid)
        who, act, goal = "expert", None, None
    else:
        env = GraspEnv(lib.objects, config.env_config())
        expert = Expert(env, lib.grasp_poses, lib.grasp_valid,
                        ExpertConfig(follow_margin=config.expert_follow_margin))
        who = f"{args.checkpoint.absolute().name} step {step}"
        act, goal = make_act(config, params, deterministic=True), make_goal(config, params)

    ids, keys = rollout.batch_episodes(env.num_objects, args.episodes, args.seed)
    t0 = time.perf_counter()
    recorded = jax.device_get(jax.jit(lambda k, i: video.record_episodes(env, expert, k, i, act, goal))(
        keys, jnp.asarray(ids, jnp.int32)))
    print(f"{args.episodes} episodes recorded in {time.perf_counter() - t0:.1f} s (compile included)", flush=True)

    args.out.mkdir(parents=True, exist_ok=True)
    outside = video.OutsideView(env, video.ViewConfig(width=args.size[0], height=args.size[1]))
    try:
        for b in range(args.episodes):
            t0 = time.perf_counter()
            name, success = lib.objects[ids[b]].name, bool(recorded["success"][b])
            safe = re.sub(r"[^\w.-]+", "_", name)  # mesh file names become file names
            stem = args.out / f"episode{b:02d}-{safe}-{'success' if success else 'failure'}"
            painter = video.EpisodePainter(outside, video.episode(recorded, b), f"{who}: {name}", success)
            try:
                images = painter.paint_all()
            finally:
                painter.close()
            video.write_video(images, stem.with_suffix(".mp4"), None if args.no_gif else stem.with_suffix(".gif"),
                              args.fps)
            print(f"{stem}.mp4{'' if args.no_gif else ' .gif'}: {len(images)} frames, "
                  f"{'success' if success else 'failure'}, {time.perf_counter() - t0:.1f} s", flush=True)
    finally:
        outside.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
