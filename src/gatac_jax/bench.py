"""Benchmarks.

  python -m gatac_jax.bench env --batch 16,64,256 [--steps N] [--objects box|train|ycb|PATH [--scale S]] [--json FILE]
  python -m gatac_jax.bench update --preset cpu|paper --batch 256 [--algo tac] [--steps N] [--precision fp32,bf16]
                                  [--profile DIR] [--json FILE]
  python -m gatac_jax.bench faults --episodes 100000 --batch 4096 [--objects train] [--camera 56x56] [--json FILE]

`env` measures, per batch size, the compile time of the jitted batched step, then physics steps/s and env
actions/s (one action = IK + 0.15 s of physics) over `--steps` auto-resetting steps with random actions.
`update` measures the compiled learner update (actor + critic, one batch of 1024-point clouds): compile time,
updates/s over `--steps` updates inside one `lax.scan`, and the FLOPs per update that XLA's cost analysis counts.
It times GA-DDPG's network (`AgentConfig`'s defaults), not the training default's dense grasp head, whose loss
needs grasp sets in the batch; a training run's metrics.csv times that one (time/updates_per_s).
`faults` runs random-action episodes (`env/faults.py`: actions over the whole action range, a fraction of their
components NaN or inf) through the training loop's episode function and counts diverged episodes, falls, and any
non-finite value that reached an observation or a final physics state; it exits with 1 if one did.
Results go to stdout as a table and, with --json, to a list of rows.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from gatac_jax.cli import ArgumentParser, output_file, quiet_logging
from gatac_jax.jax_setup import batch_sharding, enable_compilation_cache, shard_batch
from gatac_jax.learn.losses import ALGOS
from gatac_jax.sim.camera import parse_camera
from gatac_jax.training.config import PRESET_DEFAULTS


def _parse_batches(text: str) -> list[int]:
    try:
        batches = [int(b) for b in text.split(",") if b.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--batch takes comma-separated integers, got {text!r}") from None
    if not batches or any(b < 1 for b in batches):
        raise argparse.ArgumentTypeError(f"--batch needs positive integers, got {text!r}")
    return batches


def _parse_cameras(text: str) -> list[str]:
    cameras = [c.strip() for c in text.split(",") if c.strip()]
    for c in cameras:
        try:
            parse_camera(c)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    return cameras


def _parse_precisions(text: str) -> list[str]:
    from gatac_jax.learn.pointnet2 import PRECISIONS

    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in PRECISIONS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"precisions must be among {', '.join(PRECISIONS)}; got {text!r}")
    return names


def _scale(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--scale takes a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"--scale must be a positive finite number, got {text}")
    return value


def _devices(batch: int) -> int:
    """How many devices a batch of `batch` is spread over (`jax_setup.batch_sharding`)."""
    sharding = batch_sharding(batch)
    return 1 if sharding is None else sharding.mesh.size


def bench_env(batch: int, steps: int, camera_name: str = "none", seed: int = 0, objects_name: str = "box",
              scale: float | None = None) -> dict:
    """Times the auto-resetting batched env step at one batch size; returns one JSON row.

    objects_name: "box" (one 5 x 5 x 10 cm box: one object slot), or any set `objects.library.object_set` knows
    ("train": the 500 procedural shapes, a different one per env in the training layout of 8 slots; "ycb"; a
    mesh file or folder at `scale`, whose convex parts fill mesh slots; a comma-separated list of these). The
    row names the layout: slots per kind and the mesh slots' padded hull counts."""
    from gatac_jax.config import EnvConfig
    from gatac_jax.env.autoreset import AutoReset
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.objects import library
    from gatac_jax.sim import object_spec

    cam = parse_camera(camera_name)
    objs = object_spec.TEST_BOX if objects_name == "box" else library.object_set(objects_name, scale)
    env = AutoReset(GraspEnv(objs, EnvConfig(camera=cam)))
    limits = jnp.array(env.config.action_limits)

    @jax.jit
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (batch, 6), minval=-1.0, maxval=1.0) * limits
            s = shard_batch(env.step(s, a), batch)  # spread over the devices, as training's episodes are
            return s, jnp.sum(s.done)

        state, done = jax.lax.scan(body, shard_batch(state, batch), jax.random.split(key, steps))
        return state, jnp.sum(done)

    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(seed), batch))
    key = jax.random.PRNGKey(seed + 1)
    t0 = time.perf_counter()
    compiled = run.lower(state, key).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(state, key))  # warm-up run
    t0 = time.perf_counter()
    out, resets = jax.block_until_ready(compiled(state, jax.random.PRNGKey(seed + 2)))
    elapsed = time.perf_counter() - t0
    if not bool(jnp.isfinite(out.data.qpos).all()):
        raise RuntimeError("non-finite physics state in the benchmark")
    actions_per_s = batch * steps / elapsed
    rays = 0 if cam is None else cam.num_rays
    return {
        "bench": "env",
        "objects": objects_name,
        "num_objects": env.env.num_objects,
        "slots": layout_summary(env.env),
        "batch": batch,
        "steps": steps,
        "compile_s": round(compile_s, 2),
        "seconds": round(elapsed, 3),
        "actions_per_s": round(actions_per_s, 1),
        "physics_steps_per_s": round(actions_per_s * env.env.n_substeps, 1),
        "rays_per_s": round(actions_per_s * rays, 1),  # one capture per step (resets add theirs)
        "episodes_finished": int(resets),
        "camera": camera_name,
        "devices": _devices(batch),
        "device": jax.devices()[0].device_kind,
        "jax": jax.__version__,
    }


def layout_summary(env) -> str:
    """The env's object slots, e.g. "6 box, 2 capsule, 3 mesh (V 32, F 60, P 4, E 90)": slots per kind and the
    mesh slots' padded hull counts (`sim/mesh_slots.py`)."""
    from gatac_jax.sim import object_table

    layout = object_table.slot_layout(env.objects)
    kinds = [f"{layout.count(k)} {k}" for k in object_table.BATCHABLE_KINDS if layout.count(k)]
    if "mesh" in layout and env.num_objects > 1:
        v, f, p, e = (env.table.mesh_vert.shape[2], *env.table.mesh_face.shape[2:4], env.table.mesh_edge.shape[2])
        kinds[-1] += f" (V {v}, F {f}, P {p}, E {e})"
    return ", ".join(kinds)


def bench_faults(episodes: int, batch: int, camera_name: str = "none", objects_name: str = "train",
                 bad_rate: float = 0.01, seed: int = 0, scale: float | None = None) -> dict:
    """Runs `episodes` random-action episodes in batches of `batch` (objects round-robin, one compiled program);
    returns one JSON row of totals over the counted episodes (the last batch's extra envs are not counted)."""
    import math

    import numpy as np

    from gatac_jax.config import EnvConfig
    from gatac_jax.env.faults import fault_episodes
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.objects import library
    from gatac_jax.sim import object_spec

    objs = object_spec.TEST_BOX if objects_name == "box" else library.object_set(objects_name, scale)
    env = GraspEnv(objs, EnvConfig(camera=parse_camera(camera_name)))
    run = jax.jit(lambda keys, ids: fault_episodes(env, keys, ids, bad_rate))
    fields = ("success", "fell", "diverged", "nonfinite_obs", "nonfinite_state")
    totals = dict.fromkeys(fields, 0)
    key = jax.random.PRNGKey(seed)
    ids = lambda b: jnp.asarray((np.arange(batch) + b * batch) % env.num_objects, jnp.int32)  # noqa: E731
    t0 = time.perf_counter()
    compiled = run.lower(jax.random.split(key, batch), ids(0)).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for b in range(math.ceil(episodes / batch)):
        n = min(batch, episodes - b * batch)
        out = jax.device_get(compiled(jax.random.split(jax.random.fold_in(key, b), batch), ids(b)))
        for f in fields:
            totals[f] += int(np.sum(np.asarray(out[f])[:n]))
        # A running total on stderr: a run cut short (a device call's time limit) still tells what it saw.
        print(f"batch {b + 1}: {b * batch + n} episodes, " + ", ".join(f"{f} {totals[f]}" for f in fields),
              file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t0
    return {"bench": "faults", "objects": objects_name, "camera": camera_name, "batch": batch,
            "episodes": episodes, "bad_action_rate": bad_rate, **totals, "compile_s": round(compile_s, 2),
            "seconds": round(elapsed, 2), "episodes_per_s": round(episodes / elapsed, 1),
            "device": jax.devices()[0].device_kind, "jax": jax.__version__}


def bench_update(preset: str, batch: int, algo: str, steps: int, num_points: int = 1024,
                 store_groups: bool | None = None, precision: str = "fp32", sa2_layout: str | None = None,
                 point_norm: bool | None = None, skip_unapplied_rl: bool = False, profile: Path | None = None) -> dict:
    """Times `steps` compiled updates at batch size `batch` on synthetic rows; returns one JSON row.

    Each update samples its batch from two replay buffers of 2 x batch distinct rows, as training does: with one
    fixed batch XLA hoists whatever depends on the points alone (the grouping, the gathers) out of the loop, and
    an earlier version of this benchmark timed updates ~3x faster than training ran them. `store_groups`
    (default: the preset's training default) stores the clouds' grouping with the rows, as
    `TrainConfig.store_groups` does; otherwise every update computes it. `precision`, `sa2_layout` and `point_norm`
    (None: the preset's) are the encoder's (`PointNetConfig`), `skip_unapplied_rl` the loss's (`LossConfig`).
    `profile`: a `jax.profiler` trace of one more timed call goes to that folder."""
    from gatac_jax.learn import agent, replay
    from gatac_jax.learn.losses import Hyper, LossConfig
    from gatac_jax.learn.pointnet2 import PRESETS
    from gatac_jax.training.config import with_preset

    if store_groups is None:
        store_groups = with_preset(preset).store_groups
    config = agent.AgentConfig(preset=preset, loss=LossConfig(algo=algo, skip_unapplied_rl=skip_unapplied_rl),
                               precision=precision, sa2_layout=sa2_layout, point_norm=point_norm)
    key = jax.random.PRNGKey(0)
    state = agent.init(key, config, num_points)
    n = 2 * batch  # rows per buffer
    k = jax.random.split(key, 4)
    points = jax.random.uniform(k[0], (n, num_points, 3), minval=-0.05, maxval=0.05) + jnp.array([0, 0, 0.3])
    rows = {
        "points": points, "valid": jnp.ones((n, num_points), bool), "remaining": jnp.full(n, 10.0),
        "next_points": points + 0.005 * jax.random.normal(k[3], points.shape),
        "next_valid": jnp.ones((n, num_points), bool), "next_remaining": jnp.full(n, 9.0),
        "action": jax.random.uniform(k[1], (n, 6), minval=-0.05, maxval=0.05),
        "expert_action": jax.random.uniform(k[2], (n, 6), minval=-0.05, maxval=0.05),
        "goal": jnp.tile(jnp.array([1.0, 0, 0, 0, 0, 0, 0.1]), (n, 1)),
        "reward": jnp.zeros(n), "terminal": jnp.zeros(n), "expert": jnp.ones(n, bool),
        "expert_episode": jnp.ones(n, bool), "dart": jnp.zeros(n, bool), "success": jnp.ones(n, bool),
    }
    if store_groups:
        rows.update(agent.grouping_rows(config, rows))
    encoder = PRESETS[preset] if store_groups else None
    buffers = tuple(replay.add(replay.init(n, num_points, encoder), rows) for _ in range(2))
    hyper = Hyper(jnp.asarray(1.5), jnp.asarray(0.01), jnp.asarray(0.9))

    def one(state, buffers, key):
        k_sample, k_update = jax.random.split(key)
        rows = shard_batch(replay.sample_mixture(*buffers, k_sample, batch), batch)  # data-parallel, as in training
        return agent.update(config, state, rows, k_update, hyper)

    @jax.jit
    def run(state, buffers, key):
        state, metrics = jax.lax.scan(lambda s, k: one(s, buffers, k), state, jax.random.split(key, steps))
        return state, metrics["critic_loss"][-1]

    t0 = time.perf_counter()
    compiled = run.lower(state, buffers, key).compile()
    compile_s = time.perf_counter() - t0
    flops = jax.jit(one).lower(state, buffers, key).compile().cost_analysis()
    flops = flops[0] if isinstance(flops, (list, tuple)) else flops
    jax.block_until_ready(compiled(state, buffers, key))
    t0 = time.perf_counter()
    _, loss = jax.block_until_ready(compiled(state, buffers, jax.random.PRNGKey(1)))
    elapsed = time.perf_counter() - t0
    if not bool(jnp.isfinite(loss)):
        raise RuntimeError("non-finite loss in the update benchmark")
    if profile is not None:
        with jax.profiler.trace(str(profile)):
            jax.block_until_ready(compiled(state, buffers, jax.random.PRNGKey(2)))
    return {
        "bench": "update", "preset": preset, "algo": algo, "batch": batch, "num_points": num_points,
        "steps": steps, "store_groups": store_groups, "precision": precision,
        "point_norm": config.encoder.point_norm, "skip_unapplied_rl": skip_unapplied_rl,
        "sa2_pairs": config.encoder.sa2_uses_pairs, "compile_s": round(compile_s, 2),
        "seconds_per_update": round(elapsed / steps, 5), "updates_per_s": round(steps / elapsed, 2),
        "gflops_per_update": round(float(flops.get("flops", 0)) / 1e9, 3),
        "devices": _devices(batch),
        "device": jax.devices()[0].device_kind, "jax": jax.__version__,
    }


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m gatac_jax.bench", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    env_p = sub.add_parser("env", help="batched environment step throughput")
    env_p.add_argument("--batch", type=_parse_batches, default=[16, 64, 256],
                       help="comma-separated batch sizes (default 16,64,256)")
    env_p.add_argument("--steps", type=int, default=20, help="timed env steps per batch size (default 20)")
    env_p.add_argument("--camera", type=_parse_cameras, default=["none"],
                       help="comma-separated cameras: none or HxW, e.g. none,56x56,112x112 (default none)")
    env_p.add_argument("--objects", default="box",
                       help="box: one box in every env; train, ycb, a mesh file or folder (needs --scale), or a "
                            "comma-separated list of sets: a different object per env (default box)")
    env_p.add_argument("--scale", type=_scale, help="mesh units -> metres, for mesh paths")
    env_p.add_argument("--json", type=output_file, metavar="FILE", help="also write the rows as a JSON list to FILE")
    up = sub.add_parser("update", help="learner update throughput")
    up.add_argument("--preset", choices=tuple(PRESET_DEFAULTS), default="cpu", help="encoder preset (default cpu)")
    up.add_argument("--batch", type=_parse_batches, default=[256], help="comma-separated batch sizes (default 256)")
    up.add_argument("--algo", choices=ALGOS, default="tac", help="algorithm (default tac)")
    up.add_argument("--steps", type=int, default=20, help="timed updates (default 20)")
    up.add_argument("--store-groups", action=argparse.BooleanOptionalAction, default=None,
                    help="rows carry their stored grouping, as in training (default: cpu yes, paper no)")
    up.add_argument("--precision", type=_parse_precisions, default=["fp32"],
                    help="comma-separated encoder precisions: fp32, bf16 (default fp32)")
    up.add_argument("--sa2-layout", choices=("auto", "pairs", "balls"), default="auto",
                    help="how SA2's MLP meets its balls, the same function either way (`PointNetConfig.sa2_layout`; "
                         "default auto: pairs when SA1 has fewer centres than SA2 has samples)")
    up.add_argument("--point-norm", action=argparse.BooleanOptionalAction, default=None,
                    help="LayerNorm in the encoders' point-wise MLPs (default: the preset's: cpu no, paper yes)")
    up.add_argument("--skip-unapplied-rl", action="store_true",
                    help="compute the actor's delayed RL term only on the updates that apply it "
                         "(`LossConfig.skip_unapplied_rl`; default off)")
    up.add_argument("--profile", type=Path, metavar="DIR",
                    help="write a jax.profiler trace of one more timed call per row to DIR/<precision>-<batch>")
    up.add_argument("--json", type=output_file, metavar="FILE", help="also write the rows as a JSON list to FILE")
    fp = sub.add_parser("faults", help="random-action stress episodes: divergences and non-finite values")
    fp.add_argument("--episodes", type=int, default=1000, help="episodes in all (default 1000)")
    fp.add_argument("--batch", type=int, default=256, help="envs per compiled batch (default 256)")
    fp.add_argument("--objects", default="train",
                    help="box, or a different object per env from train, ycb, a mesh path (needs --scale) or a "
                         "comma-separated list of sets (default train)")
    fp.add_argument("--scale", type=_scale, help="mesh units -> metres, for mesh paths")
    fp.add_argument("--camera", type=_parse_cameras, default=["56x56"],
                    help="none or HxW (default 56x56, the training camera)")
    fp.add_argument("--bad-action-rate", type=float, default=0.01,
                    help="probability that an action component is NaN or inf (default 0.01)")
    fp.add_argument("--json", type=output_file, metavar="FILE", help="also write the row as a JSON list to FILE")
    args = parser.parse_args(argv)
    if getattr(args, "steps", 1) < 1:
        parser.error("--steps must be >= 1")
    if args.what == "faults":
        if args.episodes < 1 or args.batch < 1:
            parser.error("--episodes and --batch must be >= 1")
        if len(args.camera) != 1:
            parser.error("faults takes one --camera")
        if not 0.0 <= args.bad_action_rate <= 1.0:
            parser.error(f"--bad-action-rate must be in [0, 1], got {args.bad_action_rate}")

    quiet_logging()  # warnings, and the object library's progress lines while a mesh set is built
    enable_compilation_cache()
    if args.what in ("env", "faults") and args.objects != "box":
        # The set is imported (and cached) here, so that a bad one is one `error:` line before any compile.
        from gatac_jax.objects import library
        from gatac_jax.objects.mesh_import import MeshImportError

        try:
            library.object_set(args.objects, args.scale)
        except (MeshImportError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    rows = []
    if args.what == "faults":
        row = bench_faults(args.episodes, args.batch, args.camera[0], args.objects, args.bad_action_rate,
                           scale=args.scale)
        print(f"{'objects':>8} {'camera':>7} {'episodes':>9} {'success':>8} {'fell':>6} {'diverged':>9} "
              f"{'non-finite obs':>15} {'non-finite state':>17} {'episodes/s':>11}  device")
        print(f"{row['objects']:>8} {row['camera']:>7} {row['episodes']:>9} {row['success']:>8} {row['fell']:>6} "
              f"{row['diverged']:>9} {row['nonfinite_obs']:>15} {row['nonfinite_state']:>17} "
              f"{row['episodes_per_s']:>11.1f}  {row['device']}", flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump([row], f, indent=2)
        return 1 if row["nonfinite_obs"] or row["nonfinite_state"] else 0
    if args.what == "update":
        print(f"{'preset':>6} {'algo':>5} {'batch':>6} {'groups':>7} {'precision':>9} {'sa2':>5} {'compile s':>10} "
              f"{'updates/s':>10} {'ms/update':>10} {'GFLOP/update':>13} {'devices':>8}  device")
        sa2_layout = None if args.sa2_layout == "auto" else args.sa2_layout
        for precision in args.precision:
            for batch in args.batch:
                trace = None if args.profile is None else args.profile / f"{precision}-{batch}"
                row = bench_update(args.preset, batch, args.algo, args.steps, store_groups=args.store_groups,
                                   precision=precision, sa2_layout=sa2_layout, point_norm=args.point_norm,
                                   skip_unapplied_rl=args.skip_unapplied_rl, profile=trace)
                rows.append(row)
                grouping = "stored" if row["store_groups"] else "update"
                print(f"{row['preset']:>6} {row['algo']:>5} {batch:>6} {grouping:>7} {precision:>9} "
                      f"{'pairs' if row['sa2_pairs'] else 'balls':>5} {row['compile_s']:>10.1f} "
                      f"{row['updates_per_s']:>10.2f} {1000 * row['seconds_per_update']:>10.1f} "
                      f"{row['gflops_per_update']:>13.2f} {row['devices']:>8}  {row['device']}", flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(rows, f, indent=2)
        return 0
    print(f"{'camera':>8} {'batch':>7} {'compile s':>10} {'actions/s':>12} {'physics steps/s':>16} "
          f"{'rays/s':>12} {'devices':>8}  device")
    for cam in args.camera:
        for batch in args.batch:
            row = bench_env(batch, args.steps, cam, objects_name=args.objects, scale=args.scale)
            if not rows:
                print(f"objects {args.objects}: {row['num_objects']}, slots {row['slots']}", flush=True)
            rows.append(row)
            print(f"{cam:>8} {row['batch']:>7} {row['compile_s']:>10.1f} {row['actions_per_s']:>12.1f} "
                  f"{row['physics_steps_per_s']:>16.0f} {row['rays_per_s']:>12.0f} {row['devices']:>8}  "
                  f"{row['device']}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
