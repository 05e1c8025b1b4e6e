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
import logging
import sys
from pathlib import Path
from typing import Any

from gatac_jax import cli
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.training.config import RESUMABLE_CHANGES, TrainConfig, defaults_for_argv, with_preset
from gatac_jax.training.loop import Member, label_of, train_members

log = logging.getLogger("gatac_jax.train")


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, TrainConfig, dict[str, Any]]:
    """(the options, the run's config, the config fields the command line set)."""
    # Every TrainConfig field is an option (`cli.add_config_options`); --help shows the defaults of the preset that
    # the command line names, so the preset is read first.
    defaults = defaults_for_argv(argv)
    p = cli.ArgumentParser(prog="python -m gatac_jax.train", description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_config_options(p, defaults)
    p.add_argument("--out", type=Path, help="run folder (default runs/<algo>[-q<q>]-seed<seed>)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the latest checkpoint in --out, with the config it was written with; "
                        "options given must agree with it, except " + ", ".join(
                            "--" + f.replace("_", "-") for f in RESUMABLE_CHANGES))
    p.add_argument("--profile", type=Path,
                   help="write a jax.profiler trace of the third and fourth iterations to this folder")
    p.add_argument("--no-progress", action="store_true", help="plain log lines instead of the progress bar")
    args = p.parse_args(argv)
    overrides = cli.config_overrides(args, defaults)
    try:
        config = with_preset(overrides.get("preset", defaults.preset),
                             **{k: v for k, v in overrides.items() if k != "preset"})
    except ValueError as err:
        p.error(str(err))
    if args.out is None:
        args.out = Path("runs") / label_of(config)
    if args.out.exists() and not args.out.is_dir():
        p.error(f"--out {args.out} is a file, not a run folder")
    return args, config, overrides


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    args, config, overrides = parse_args(sys.argv[1:] if argv is None else argv)
    cli.interruptible()
    cli.quiet_logging()
    enable_compilation_cache()
    from gatac_jax.objects.mesh_import import MeshImportError
    from gatac_jax.training import checkpoint

    run_dir: Path = args.out
    if args.resume:
        try:
            stored, _, _ = checkpoint.load_config(run_dir)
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
    elif config.init_from is not None and checkpoint.latest_step(config.init_from) is None:
        # Here, not after the minutes of building the trainer (a mismatch of the networks is found there)
        return _fail(f"--init-from: no checkpoint in {checkpoint.checkpoint_dir(config.init_from)}")
    try:
        return train_members([Member(config, run_dir)], resume=args.resume, profile=args.profile,
                             show_progress=not args.no_progress)
    except (MeshImportError, checkpoint.CheckpointError, ValueError) as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        step = checkpoint.latest_step(run_dir)
        print(f"interrupted: {run_dir} keeps checkpoint {step}; --resume continues from it" if step is not None
              else f"interrupted before the first checkpoint of {run_dir}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
