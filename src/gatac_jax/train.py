"""`python -m gatac_jax.train`: train GA-TAC (default, q = 1.5), GA-DDPG or BC on the grasping environment.

Each iteration is one compiled program: an episode in each of --num-envs envs (an expert iteration with DART, or a
policy iteration with expert-initialised starts and DAgger labels), the transitions into the expert / online
buffers, then --updates-per-episode x --num-envs gradient updates. The host only logs (a progress bar,
<out>/metrics.csv, the wall-clock columns in <out>/timing.csv, TensorBoard events in <out>/tensorboard),
evaluates the deterministic policy on the eval objects every --eval-every iterations, and saves orbax checkpoints
(<out>/checkpoints) that --resume continues from.
With no arguments it runs the `cpu` preset, sized for ~30 minutes on 2 CPU cores. Evaluate a run with
`python -m gatac_jax.evaluate --checkpoint <out>`.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import logging
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from gatac_jax import cli
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.training.config import PRESET_DEFAULTS, RESUMABLE_CHANGES, TrainConfig, with_preset

log = logging.getLogger("gatac_jax.train")


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, TrainConfig, dict[str, Any]]:
    """(the options, the run's config, the config fields the command line set)."""
    # Every TrainConfig field is an option (`cli.add_config_options`); --help shows the defaults of the preset that
    # the command line names, so the preset is read first (a bad one is the full parser's to report).
    preset = argparse.ArgumentParser(add_help=False)
    preset.add_argument("--preset", nargs="?")
    chosen = preset.parse_known_args(argv)[0].preset
    defaults = with_preset(chosen) if chosen in PRESET_DEFAULTS else TrainConfig()
    p = cli.ArgumentParser(prog="python -m gatac_jax.train", description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_config_options(p, defaults)
    p.add_argument("--out", type=Path, help="run folder (default runs/<algo>[-q<q>]-seed<seed>)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the latest checkpoint in --out, with the config it was written with; "
                        "options given must agree with it, except " + ", ".join(
                            "--" + f.replace("_", "-") for f in RESUMABLE_CHANGES))
    p.add_argument("--profile", type=Path, help="write a jax.profiler trace of iterations 2-3 to this folder")
    p.add_argument("--no-progress", action="store_true", help="plain log lines instead of the progress bar")
    args = p.parse_args(argv)
    overrides = cli.config_overrides(args, defaults)
    try:
        config = with_preset(overrides.get("preset", defaults.preset),
                             **{k: v for k, v in overrides.items() if k != "preset"})
    except ValueError as err:
        p.error(str(err))
    if args.out is None:
        q = f"-q{config.q:g}" if config.algo == "tac" else ""
        args.out = Path("runs") / f"{config.algo}{q}-seed{config.seed}"
    if args.out.exists() and not args.out.is_dir():
        p.error(f"--out {args.out} is a file, not a run folder")
    return args, config, overrides


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def interruptible() -> None:
    """Ctrl-C (SIGINT) stops the run between iterations even where the shell started it in the background: a
    non-interactive shell starts background jobs with SIGINT ignored, and Python then never raises
    KeyboardInterrupt, so `timeout -s INT` (experiments/gpu_variants.sh) or `kill -INT` had no effect."""
    signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv: list[str] | None = None) -> int:
    args, config, overrides = parse_args(sys.argv[1:] if argv is None else argv)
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
        # The run keeps the config it was written with (whatever the defaults are today); options given on the
        # command line must agree with it, except those that a resumed run may change.
        try:
            config = dataclasses.replace(stored, **overrides)
        except ValueError as err:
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

    lib, eval_objects = load_objects(config)
    return Trainer(config, lib, eval_objects)


def load_objects(config: TrainConfig):
    """(training library, eval object specs or None: evaluate on the training objects) of `config`."""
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
    # Replaced whole (a kill -9 mid-write would otherwise leave half a file), as the CSVs are (`training/logs.py`).
    tmp = run_dir / "config.json.tmp"
    tmp.write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    os.replace(tmp, run_dir / "config.json")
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
