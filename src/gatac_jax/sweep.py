"""`python -m gatac_jax.sweep`: the paper's Table 1 from one command. Trains a population per algorithm, every
member of it in one compiled program, then evaluates every member and writes the table.

    python -m gatac_jax.sweep --algo tac,ddpg,bc --q 1.0,1.2,1.5,1.8,2.0 --seeds 0,1,2 --out runs/table1

GA-TAC's members are every (q, seed) pair; GA-DDPG's and BC's one per seed (q is GA-TAC's alone). The members of
one algorithm differ only in their seeds and in the traced hyper-parameters (`TrainConfig.hyper`), so they share
one trace and one compile (`training/loop.py`) and one iteration-kind schedule (--schedule-seed, default the
first seed): every member runs the same kind of iteration, expert or policy. On a GPU the members run as one
vmapped batch (`Trainer.population_iteration`); on the CPU in turn through the solo program, and then member i
equals, cell for cell of metrics.csv, a solo `python -m gatac_jax.train` run with its seed, hyper-parameters and
--schedule-seed (--vectorise chooses). Every other option is train's and applies to every member.

Each member is a run folder of its own under --out (<algo>[-q<q>]-seed<seed>: config.json, metrics.csv,
TensorBoard events, orbax checkpoints), which `python -m gatac_jax.evaluate` loads and --resume continues. At the
end every member's deterministic policy is evaluated (--table-episodes per object x --table-seeds evaluation
seeds, on --table-objects) and --out receives table1.md, table1.csv, table1.json (per object and mean: the mean
over training seeds and its 95 % interval, one column per agent, as the paper's Table 1) and success_vs_q.png.
The sweep is the tabletop's: --scene handover is refused (its table would not be the handover benchmark's).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

from gatac_jax import cli
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.learn.losses import ALGOS
from gatac_jax.training.config import TrainConfig, defaults_for_argv, with_preset
from gatac_jax.training.loop import Member, label_of, train_members

# Parsed here as lists, not as train's single values.
LISTED = ("algo", "q", "seed")
VECTORISE = {"auto": None, "yes": True, "no": False}


def _list(kind: type, name: str):
    def parse(text: str) -> list:
        try:
            values = [kind(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"--{name} takes comma-separated {kind.__name__}s, got {text!r}")
        if not values or len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"--{name} takes distinct comma-separated values, got {text!r}")
        return values
    return parse


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, dict[str, Any]]:
    """(the options, the TrainConfig fields the command line set for every member)."""
    defaults = defaults_for_argv(argv)
    p = cli.ArgumentParser(prog="python -m gatac_jax.sweep", description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", type=_list(str, "algo"), default=[defaults.algo],
                   help=f"comma-separated algorithms, of {', '.join(ALGOS)}; one population each, trained in turn "
                        f"(default {defaults.algo})")
    p.add_argument("--q", type=_list(float, "q"), default=[defaults.q],
                   help=f"comma-separated Tsallis entropic indices of GA-TAC's members (default {defaults.q:g})")
    p.add_argument("--seeds", type=_list(int, "seeds"), default=[0, 1, 2],
                   help="comma-separated training seeds (default 0,1,2)")
    cli.add_config_options(p, defaults, exclude=LISTED)
    p.add_argument("--out", type=Path, required=True, help="the sweep's folder: one run folder per member, and the table")
    p.add_argument("--resume", action="store_true",
                   help="continue every member from its latest checkpoint (members whose population has none "
                        "start fresh); options given must agree with the checkpoints' configs")
    p.add_argument("--vectorise", choices=tuple(VECTORISE), default="auto",
                   help="yes: the members run as one vmapped batch (an accelerator's way; a member matches its "
                        "solo run to float rounding); no: in turn through the solo run's program (exactly a solo "
                        "run's numbers); auto (default): yes unless on the CPU")
    p.add_argument("--table-objects", default="ycb", help="objects of the final evaluation (default ycb)")
    p.add_argument("--table-episodes", type=int, default=30, help="episodes per object and evaluation seed (default 30)")
    p.add_argument("--table-seeds", type=int, default=3, help="evaluation seeds (default 3)")
    p.add_argument("--table-num-envs", type=int,
                   help="envs per batch of the final evaluation (default the members' --num-envs); on a GPU, "
                        "--table-episodes x the objects (270 for ycb) runs each evaluation seed in one batch")
    p.add_argument("--no-table", action="store_true", help="train only; no final evaluation or table")
    p.add_argument("--profile", type=Path,
                   help="write a jax.profiler trace of the first population's third and fourth iterations here")
    p.add_argument("--no-progress", action="store_true", help="plain log lines instead of the progress bar")
    args = p.parse_args(argv)
    unknown = [a for a in args.algo if a not in ALGOS]
    if unknown:
        p.error(f"--algo must be among {', '.join(ALGOS)}; got {', '.join(unknown)}")
    for name in ("table_episodes", "table_seeds", "table_num_envs"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if not all(math.isfinite(q) for q in args.q):
        p.error(f"--q must be finite, got {args.q}")
    if args.out.exists() and not args.out.is_dir():
        p.error(f"--out {args.out} is a file, not a folder")
    overrides = cli.config_overrides(args, defaults, exclude=LISTED)
    # The table at the end is the tabletop Table 1, whatever the scene the members trained in: refused rather than
    # a table that does not measure the training's task.
    if overrides.get("scene", defaults.scene) != "tabletop":
        p.error("--scene handover is not for the sweep, whose table is the tabletop Table 1: fine-tune with "
                "python -m gatac_jax.train --scene handover --init-from RUN, compare with python -m "
                "gatac_jax.evaluate --benchmark handover")
    try:  # every member's config is valid before anything runs
        for algo in args.algo:
            if len({c.schedule_key_seed for c in _configs(algo, args.q, args.seeds, overrides)}) > 1:
                p.error("--schedule-seed none gives every member its own schedule; a population shares one "
                        "(default: the first seed's)")
    except ValueError as err:
        p.error(str(err))
    return args, overrides


def _configs(algo: str, qs: list[float], seeds: list[int], overrides: dict[str, Any]) -> list[TrainConfig]:
    """The members' configs of one algorithm's population (GA-TAC: every q and seed; others: every seed)."""
    preset = overrides.get("preset", TrainConfig.preset)
    shared = {k: v for k, v in overrides.items() if k != "preset"}
    # One schedule for the population: the first seed's unless the command line names one.
    shared.setdefault("schedule_seed", seeds[0])
    pairs = [(q, s) for q in qs for s in seeds] if algo == "tac" else [(None, s) for s in seeds]
    return [with_preset(preset, algo=algo, seed=s, **({} if q is None else {"q": q}), **shared) for q, s in pairs]


def _members(algo: str, args, overrides: dict[str, Any]) -> list[Member]:
    """The population of `algo`, each member's config checked against its checkpoint when resuming."""
    from gatac_jax.training import checkpoint

    members = [Member(c, args.out / label_of(c)) for c in _configs(algo, args.q, args.seeds, overrides)]
    kept = [checkpoint.latest_step(m.run_dir) is not None for m in members]
    if not args.resume:
        if any(kept):
            taken = next(m.run_dir for m, k in zip(members, kept) if k)
            raise checkpoint.CheckpointError(f"{taken} already holds checkpoints: pass --resume to continue the "
                                             "sweep, or another --out")
        return members
    if not any(kept):
        return members
    if not all(kept):
        missing = next(m.run_dir for m, k in zip(members, kept) if not k)
        raise checkpoint.CheckpointError(f"--resume: {missing} holds no checkpoint, its population's other "
                                         "members do")
    resumed = []
    for m in members:
        stored, _, _ = checkpoint.load_config(m.run_dir)
        config = dataclasses.replace(stored, **{k: v for k, v in overrides.items() if k != "preset"})
        diffs = stored.mismatches(config)
        if diffs:
            raise checkpoint.CheckpointError(f"--resume: checkpoint {m.run_dir} was written with another config "
                                             f"(checkpoint != now): {'; '.join(diffs)}")
        resumed.append(Member(config, m.run_dir))
    return resumed


def _table(members: list[Member], objects, args) -> dict:
    """Evaluates every member on `objects` (kept beside its checkpoints as table_eval.json, so that a resumed sweep
    does not evaluate again) and writes the table."""
    from gatac_jax.training import checkpoint, table1
    from gatac_jax.training.evaluation import evaluate_run

    results = []
    for m in members:
        path = m.run_dir / "table_eval.json"
        want = {"objects_set": args.table_objects, "episodes_per_seed": args.table_episodes,
                "eval_seeds": args.table_seeds, "step": checkpoint.latest_step(m.run_dir)}
        if path.exists():
            stored = json.loads(path.read_text())
            if all(stored.get(k) == v for k, v in want.items()):
                results.append(stored)
                continue
        result = dict(evaluate_run(m.run_dir, None, objects, args.table_episodes, args.table_seeds,
                                   args.table_num_envs), **want)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(result, indent=2) + "\n")
        tmp.replace(path)
        print(f"{m.label}: {result['overall']:.3f}", flush=True)
        results.append(result)
    return table1.write_all(results, args.out)


def main(argv: list[str] | None = None) -> int:
    args, overrides = parse_args(sys.argv[1:] if argv is None else argv)
    cli.interruptible()
    cli.quiet_logging()
    enable_compilation_cache()
    from gatac_jax.objects import library
    from gatac_jax.objects.mesh_import import MeshImportError
    from gatac_jax.training.checkpoint import CheckpointError
    from gatac_jax.training.table1 import markdown

    try:  # every check before any training
        populations = [_members(algo, args, overrides) for algo in args.algo]
        table_objects = None if args.no_table else library.object_set(args.table_objects, None)
        for i, members in enumerate(populations):
            status = train_members(members, resume=args.resume, profile=args.profile if i == 0 else None,
                                   show_progress=not args.no_progress, vectorise=VECTORISE[args.vectorise])
            if status:
                return status
        if not args.no_table:
            summary = _table([m for members in populations for m in members], table_objects, args)
            print(f"\nTable 1: {args.table_objects}, {args.table_episodes} episodes x {args.table_seeds} evaluation "
                  f"seeds per object and member\n\n{markdown(summary)}", end="")
    except (CheckpointError, MeshImportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted: --resume continues {args.out} from its members' checkpoints", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
