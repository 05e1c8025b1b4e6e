"""`python -m gatac_jax.train`: train GA-TAC (default, q = 1.5), GA-DDPG or BC on the grasping environment.

Each iteration is one compiled program: an episode in each of --num-envs envs (an expert iteration with DART, or a
policy iteration with expert-initialised starts and DAgger labels), the transitions into the expert / online
buffers, then --updates-per-episode x --num-envs gradient updates. The host only logs (a progress bar,
<out>/metrics.csv, TensorBoard events in <out>/tensorboard), evaluates the deterministic policy on the eval objects
every --eval-every iterations, and saves orbax checkpoints (<out>/checkpoints) that --resume continues from.
With no arguments it runs the `cpu` preset, sized for ~30 minutes on 2 CPU cores. Evaluate a run with
`python -m gatac_jax.evaluate --checkpoint <out>`.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import math
import signal
import sys
import time
from pathlib import Path

from gatac_jax import cli
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.learn.augment import MODES as AUGMENT_MODES
from gatac_jax.training.config import ALGOS, POLICY_GOALS, PRESET_DEFAULTS, TrainConfig, with_preset

log = logging.getLogger("gatac_jax.train")


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, TrainConfig]:
    d = TrainConfig()
    cpu = PRESET_DEFAULTS["cpu"]
    p = cli.ArgumentParser(prog="python -m gatac_jax.train", description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=ALGOS, default=d.algo, help="bc, ddpg (GA-DDPG) or tac (GA-TAC; default)")
    p.add_argument("--q", type=float, default=d.q, help=f"Tsallis entropic index, tac only (default {d.q})")
    p.add_argument("--alpha", type=float, default=d.alpha, help=f"entropy weight, tac only (default {d.alpha})")
    p.add_argument("--max-std", type=float, help="upper bound of the policy's std before the tanh, tac only "
                                                 "(default: TAC's, e^2)")
    p.add_argument("--entropy-in-target", action=argparse.BooleanOptionalAction, default=None,
                   help="tac: the critic target carries the entropy term (default; TAC's soft target); "
                        "--no-entropy-in-target: reward-only, the paper's Eq. (7) as printed")
    p.add_argument("--lam", type=float, default=d.lam, help=f"BC weight; RL gets 1 - lam (default {d.lam})")
    p.add_argument("--aux-weight", type=float, help="goal-aux loss weight (default: cpu 0.1, paper 1 as GA-DDPG)")
    p.add_argument("--encoder-lr", type=float, help="Adam learning rate of the PointNet++ encoders (default: cpu "
                                                    "3e-3, paper 1e-3)")
    p.add_argument("--head-lr", type=float, help="AdamW learning rate of the MLP heads (default: cpu 9e-4, paper 3e-4)")
    p.add_argument("--tau", type=float, help=f"Polyak rate of the actor and Q1 target heads (default {d.tau}, "
                                             "GA-DDPG's)")
    p.add_argument("--hard-update-interval", type=int,
                   help=f"updates between copies of the Q2 head to its target (default {d.hard_update_interval}, "
                        "GA-DDPG's)")
    p.add_argument("--critic-init-scale", type=float,
                   help="the Q output layers start uniform in [-S, S] (DDPG's 3e-3), so Q starts near 0 "
                        "(default: Xavier, as GA-DDPG)")
    p.add_argument("--normalise", action=argparse.BooleanOptionalAction, default=None,
                   help="scale-free encoder inputs: ball xyz / radius, cloud xyz about its centroid / 0.1 m, "
                        "goals about the centroid (default on; beyond GA-DDPG)")
    p.add_argument("--augment", choices=AUGMENT_MODES, default=None,
                   help="mirror augmentation of every batch: mirror (left-right) or all (the gripper's four "
                        "symmetries); beyond GA-DDPG")
    p.add_argument("--aux-symmetric", action=argparse.BooleanOptionalAction, default=None,
                   help="goal-aux loss blind to the grasp's half turn about its approach axis (beyond GA-DDPG)")
    p.add_argument("--goal-conditioned", action=argparse.BooleanOptionalAction, default=None,
                   help="the actor's action head also reads its own goal prediction (default on; beyond GA-DDPG)")
    p.add_argument("--goal-set-margin", type=float,
                   help="set-valued goal target: the goal-aux loss matches the grasp nearest the prediction among "
                        "those at most this far (m of hand-point distance) further from the hand than the expert's "
                        "(default 0: the expert's grasp alone, as GA-DDPG)")
    p.add_argument("--teacher-forcing", action=argparse.BooleanOptionalAction, default=None,
                   help="the goal-conditioned action head reads the expert's goal in the BC loss, its own "
                        "prediction when acting (needs --goal-conditioned; beyond GA-DDPG)")
    p.add_argument("--dense-radius", type=float,
                   help="> 0: a dense grasp head (each encoder centre predicts the grasp nearest the hand among "
                        "those whose contact point is within this many m of it) feeds the goal-conditioned action "
                        "head (needs --goal-conditioned; default 0.03; 0: off, as GA-DDPG)")
    p.add_argument("--dense-weight", type=float, help="weight of the dense grasp loss (default 1)")
    p.add_argument("--dense-context", action=argparse.BooleanOptionalAction, default=None,
                   help="the dense head also reads the encoder's second-layer features at its centre (needs "
                        "--dense-radius)")
    p.add_argument("--dense-moments", action=argparse.BooleanOptionalAction, default=None,
                   help="the dense head also reads the mean and covariance of its ball's points (needs "
                        "--dense-radius)")
    p.add_argument("--seed", type=int, default=d.seed, help=f"PRNG seed (default {d.seed})")
    p.add_argument("--preset", choices=sorted(PRESET_DEFAULTS), default="cpu",
                   help="cpu (default: small encoder, sized for 2 cores) or paper (GA-DDPG's sizes, for a GPU)")
    p.add_argument("--num-envs", type=int, help=f"envs per iteration (default: cpu {cpu['num_envs']}, "
                                                f"paper {PRESET_DEFAULTS['paper']['num_envs']})")
    p.add_argument("--updates", type=int, help=f"gradient updates in all (default: cpu {cpu['updates']}, "
                                               f"paper {PRESET_DEFAULTS['paper']['updates']})")
    p.add_argument("--batch-size", type=int, help="transitions per update (default: cpu 128, paper 256)")
    p.add_argument("--updates-per-episode", type=float,
                   help="gradient updates per collected episode (default: cpu 30 per 7 = 4.286, paper GA-DDPG's 20 "
                        "per 7 = 2.857)")
    p.add_argument("--replay-capacity", type=int, help="transitions per buffer (default: cpu 30000, paper 500000)")
    p.add_argument("--store-groups", action=argparse.BooleanOptionalAction, default=None,
                   help="store each cloud's PointNet++ grouping with its replay row (default: cpu yes, paper no)")
    p.add_argument("--expert-ratio", type=float,
                   help=f"probability that an iteration is an expert (DART) iteration (default {d.expert_ratio})")
    p.add_argument("--expert-init-max", type=int,
                   help="policy iterations: the expert acts for the first k ~ U{0..MAX} steps (default: 15, bc 0, "
                        "as GA-DDPG)")
    p.add_argument("--explore", action=argparse.BooleanOptionalAction, default=None,
                   help="policy iterations explore: tac samples from its policy, ddpg adds Gaussian noise; "
                        "--no-explore acts with tanh(mean), as bc does (default: explore)")
    p.add_argument("--dagger-steps", type=int, nargs=2, metavar=("START", "STOP"),
                   help=f"policy steps [START, STOP) whose states may get the expert's label (default "
                        f"{d.dagger_steps[0]} {d.dagger_steps[1]}, GA-DDPG's)")
    p.add_argument("--dagger-prob", type=float,
                   help=f"probability that a step in the DAgger window is labelled (default {d.dagger_prob})")
    p.add_argument("--label-expert-init", action=argparse.BooleanOptionalAction,
                   help="policy iterations: label the expert-acted first steps too (default: no, as GA-DDPG)")
    p.add_argument("--replan-candidates", type=int,
                   help="label the learner's steps toward the grasp the expert would choose at the visited state, "
                        "among this many nearest (GA-DDPG's DAgger replans); 0: toward the episode's first choice "
                        f"(default {d.replan_candidates})")
    p.add_argument("--expert-follow-margin", type=float,
                   help="the expert's grasp of a training episode: among grasps this close (m of hand-point "
                        "distance) to the nearest, the one nearest the actor's predicted goal; 0: the nearest "
                        f"(default {d.expert_follow_margin})")
    p.add_argument("--policy-goals", choices=POLICY_GOALS,
                   help="goal of the policy iterations' rows: expert (the episode's grasp; goal-aux on successful "
                        "episodes only, as GA-DDPG) or nearest (the grasp nearest the hand at each state; goal-aux "
                        f"on every row) (default {d.policy_goals})")
    p.add_argument("--objects", default=d.objects, help="train (procedural shapes; default), ycb, or a mesh "
                                                        "file / folder (needs --scale)")
    p.add_argument("--scale", type=float, default=None,
                   help="mesh units -> metres, for mesh paths (of --objects and --eval-objects)")
    p.add_argument("--object-count", type=int, default=d.object_count,
                   help=f"procedural training shapes (default {d.object_count})")
    p.add_argument("--eval-objects", default=d.eval_objects, help="objects of the periodic evaluation (default ycb)")
    p.add_argument("--camera", help="wrist camera HxW (default: cpu 56x56, paper 112x112)")
    p.add_argument("--horizon", type=int, default=d.horizon, help=f"policy steps per episode (default {d.horizon})")
    p.add_argument("--trigger-z", type=float, nargs=2, metavar=("MIN", "MAX"),
                   help="the grasp trigger's cage box along the approach, m in the hand frame (default "
                        f"{d.trigger_z[0]} {d.trigger_z[1]}; Handover-Sim's: 0.06 0.11)")
    p.add_argument("--out", type=Path, help="run folder (default runs/<algo>[-q<q>]-seed<seed>)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--eval-every", type=int, default=d.eval_every,
                   help=f"iterations between evaluations, 0 for none (default {d.eval_every})")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes,
                   help=f"episodes per evaluation over the eval objects (default {d.eval_episodes})")
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every,
                   help=f"iterations between checkpoints; one is also written at the end (default "
                        f"{d.checkpoint_every})")
    p.add_argument("--profile", type=Path, help="write a jax.profiler trace of iterations 2-3 to this folder")
    p.add_argument("--no-progress", action="store_true", help="plain log lines instead of the progress bar")
    args = p.parse_args(argv)
    try:
        config = with_preset(
            args.preset, algo=args.algo, q=args.q, alpha=args.alpha, lam=args.lam, max_std=args.max_std,
            entropy_in_target=args.entropy_in_target, seed=args.seed,
            aux_weight=args.aux_weight, normalise=args.normalise, augment=args.augment,
            aux_symmetric=args.aux_symmetric, goal_conditioned=args.goal_conditioned,
            goal_set_margin=args.goal_set_margin, teacher_forcing=args.teacher_forcing,
            dense_radius=args.dense_radius, dense_weight=args.dense_weight, dense_context=args.dense_context,
            dense_moments=args.dense_moments,
            encoder_lr=args.encoder_lr, head_lr=args.head_lr, tau=args.tau,
            hard_update_interval=args.hard_update_interval, critic_init_scale=args.critic_init_scale,
            num_envs=args.num_envs, updates=args.updates, batch_size=args.batch_size,
            updates_per_episode=args.updates_per_episode, replay_capacity=args.replay_capacity,
            store_groups=args.store_groups, expert_ratio=args.expert_ratio,
            expert_init_max=args.expert_init_max, explore=args.explore,
            dagger_steps=tuple(args.dagger_steps) if args.dagger_steps else None, dagger_prob=args.dagger_prob,
            label_expert_init=args.label_expert_init, replan_candidates=args.replan_candidates,
            expert_follow_margin=args.expert_follow_margin, policy_goals=args.policy_goals,
            objects=args.objects, scale=args.scale, object_count=args.object_count,
            eval_objects=args.eval_objects, camera=args.camera, horizon=args.horizon, eval_every=args.eval_every,
            trigger_z=tuple(args.trigger_z) if args.trigger_z else None,
            eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every)
    except ValueError as err:
        p.error(str(err))
    if args.out is None:
        q = f"-q{config.q:g}" if config.algo == "tac" else ""
        args.out = Path("runs") / f"{config.algo}{q}-seed{config.seed}"
    if args.out.exists() and not args.out.is_dir():
        p.error(f"--out {args.out} is a file, not a run folder")
    return args, config


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def interruptible() -> None:
    """Ctrl-C (SIGINT) stops the run between iterations even where the shell started it in the background: a
    non-interactive shell starts background jobs with SIGINT ignored, and Python then never raises
    KeyboardInterrupt, so `timeout -s INT` (experiments/gpu_variants.sh) or `kill -INT` had no effect."""
    signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv: list[str] | None = None) -> int:
    args, config = parse_args(sys.argv[1:] if argv is None else argv)
    interruptible()
    cli.quiet_logging()
    enable_compilation_cache()
    from gatac_jax.objects.mesh_import import MeshImportError
    from gatac_jax.training import checkpoint

    run_dir: Path = args.out
    start_progress: dict = {}
    if args.resume:
        try:
            stored, start_progress, step = checkpoint.load_config(run_dir)
        except checkpoint.CheckpointError as err:
            return _fail(f"--resume: {err}")
        diffs = stored.mismatches(config)
        if diffs:
            return _fail(f"--resume: checkpoint {run_dir} was written with another config "
                         f"(checkpoint != now): {'; '.join(diffs)}")
    elif checkpoint.latest_step(run_dir) is not None:
        return _fail(f"{run_dir} already holds checkpoints: pass --resume to continue it, or another --out")
    try:
        return _train(args, config, run_dir, start_progress)
    except (MeshImportError, checkpoint.CheckpointError, ValueError) as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        step = checkpoint.latest_step(run_dir)
        print(f"interrupted: {run_dir} keeps checkpoint {step}; --resume continues from it" if step is not None
              else f"interrupted before the first checkpoint of {run_dir}", file=sys.stderr)
        return 130


@functools.lru_cache(maxsize=2)
def trainer_for(config: TrainConfig):
    """The Trainer of `config` (objects loaded, programs jitted), one per config in a process: runs that differ
    only in their length or schedule (a resumed run, the tests) reuse its compiled programs instead of tracing
    again. Call with `run_key(config)` (`training/trainer.py`)."""
    from gatac_jax.training.trainer import Trainer

    lib, eval_objects = _load_objects(config)
    return Trainer(config, lib, eval_objects)


def _load_objects(config: TrainConfig):
    from gatac_jax.objects import library

    if config.eval_every == 0 or config.eval_objects == config.objects:
        eval_objects = None  # evaluation (if any) on the training objects
    else:  # first: a bad eval set fails in a second, not after the training objects' grasps
        eval_objects = library.object_set(config.eval_objects, config.scale, count=config.object_count)
    return library.load(config.objects, config.scale, count=config.object_count), eval_objects


def _train(args, config: TrainConfig, run_dir: Path, start_progress: dict) -> int:
    import jax
    import numpy as np

    from gatac_jax.training import checkpoint
    from gatac_jax.training.logs import MetricsLog, plot_learning_curve
    from gatac_jax.training.progress import Progress
    from gatac_jax.training.trainer import init_carry, run_key
    t_setup = time.perf_counter()
    trainer = trainer_for(run_key(config))
    carry = init_carry(config)
    start = 0
    if args.resume:
        # The latest readable checkpoint: an unreadable latest gives way to the one before (a warning says so).
        template = carry
        _, start_progress, _, carry = checkpoint.restore_latest(run_dir, lambda _: template)
        start = int(carry.iteration)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    hyper = config.hyper()
    total = config.iterations
    log.info("gatac-jax train: %s on %s, %d objects, %d envs x %d steps per iteration, %d updates per iteration, "
             "%d iterations (%d updates), out %s", config.algo + (f" q={config.q:g}" if config.algo == "tac" else ""),
             jax.devices()[0].device_kind, trainer.env.num_objects, config.num_envs, trainer.env.config.steps_per_episode,
             config.updates_per_iteration, total, config.updates, run_dir)
    if start >= total:
        log.info("checkpoint %d already reached %d iterations: nothing to do", start, total)
        return 0

    t0 = time.perf_counter()
    compiled = trainer.iteration.lower(carry, hyper).compile()
    log.info("setup %.0f s, compiled the iteration in %.0f s", t0 - t_setup, time.perf_counter() - t0)

    metrics_log = MetricsLog(run_dir, resume_after=start if args.resume else None)
    wall = float(start_progress.get("wall_s", 0.0))
    eval_per_object = max(1, math.ceil(config.eval_episodes / trainer.evaluator.env.num_objects))
    progress = Progress(total, start, enabled=not args.no_progress)
    profiling = False
    try:
        for it in range(start, total):
            if args.profile is not None and it == start + 2:
                jax.profiler.start_trace(str(args.profile))
                profiling = True
            t_it = time.perf_counter()
            carry, metrics = compiled(carry, hyper)
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            dt = time.perf_counter() - t_it
            bad = sorted(k for k, v in metrics.items() if not math.isfinite(v))
            if bad:  # the carry is lost: stop before it reaches a checkpoint
                last = checkpoint.latest_step(run_dir)
                print(f"error: iteration {it + 1} turned non-finite ({', '.join(bad[:4])}); nothing of it was "
                      f"saved; the last checkpoint is {last if last is not None else 'none'}", file=sys.stderr)
                return 1
            if profiling and it == start + 3:
                jax.profiler.stop_trace()
                profiling = False
            updates = 0 if it < config.warmup_iterations else config.updates_per_iteration
            metrics.update({"time/iteration_s": dt, "time/actions_per_s": metrics["transitions"] / dt,
                            "time/updates_per_s": updates / dt})
            done = it + 1
            if config.eval_every and (done % config.eval_every == 0 or done == total):
                t_eval = time.perf_counter()
                ev = trainer.evaluator.run(carry.agent.actor_params, eval_per_object, seed=config.seed + 10_000)
                metrics.update({"eval/success": float(np.mean(ev["success"])),
                                "eval/std": float(np.std(ev["success"])), "time/eval_s": time.perf_counter() - t_eval})
            wall += time.perf_counter() - t_it
            metrics["time/wall_s"] = wall
            metrics_log.write(done, metrics)
            progress.update(done, metrics)
            if done % config.checkpoint_every == 0 or done == total:
                checkpoint.save(run_dir, done, carry, config, {"iteration": done, "wall_s": wall,
                                                               "updates": int(metrics["updates_done"])})
    finally:
        progress.close()
        metrics_log.close()
        if profiling:
            jax.profiler.stop_trace()
    title = f"{config.algo}" + (f" q={config.q:g}" if config.algo == "tac" else "") + f", seed {config.seed}"
    plot_learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png", title)
    log.info("done: %d iterations, %d updates, %.0f s; checkpoint, metrics.csv, learning_curve.png in %s",
             total, int(metrics["updates_done"]), wall, run_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
