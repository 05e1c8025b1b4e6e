"""`python -m gatac_jax.evaluate --checkpoint RUN_DIR [RUN_DIR ...]`: per-object success of trained policies.

Loads each run's latest orbax checkpoint (or --step), runs the deterministic policy (tanh of the mean; the
point-cloud trigger decides when to grasp) for --episodes per object under each of --seeds evaluation seeds, and
prints the paper's Table 1 layout: one row per object, one column per checkpoint, mean +- std over the seeds.
Writes the table as markdown (--markdown) and CSV (--csv), and JSON (--json) in the expert gate's shape with a
`std` beside each `success` (several checkpoints: {"checkpoints": {label: ...}}), and a bar chart of the success
per object with 95 % confidence intervals (--plot; by default next to the first of --markdown, --csv, --json that
is given, as a .png of the same name).

`--benchmark handover` runs the policies in the human-to-robot handover scene instead (`env/handover.py`,
Handover-Sim's rules; --variant hold waits 3 s first, wo-hold does not) for --episodes scenes per object (default
144) under each seed, and prints the seed's Table 2 layout: one row per metric (success, mean accumulated exec /
plan / total time over the successes, each failure), one column per checkpoint, mean +- std over the seeds.
`--expert` adds Table 2's reference column: the expert adapted to the handover (`expert/handover.py`). A time with no
success to average over is "-" in the markdown, an empty cell in the CSV and null in the JSON.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
from pathlib import Path


from gatac_jax.cli import ArgumentParser, output_file, quiet_logging
from gatac_jax.config import HANDOVER_POINTS
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.training.evaluation import ACTORS, evaluate_run, plot_success

BENCHMARKS = ("grasp", "handover")
EPISODES = {"grasp": 30, "handover": 144}  # default --episodes per object and seed


def parse_args(argv):
    p = ArgumentParser(prog="python -m gatac_jax.evaluate", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", nargs="+", default=[], type=Path, metavar="RUN_DIR",
                   help="run folders written by train (their checkpoints/ subfolder)")
    p.add_argument("--expert", action="store_true",
                   help="handover only: add the expert's reference column (expert/handover.py), in the scene of the "
                        "first checkpoint's camera and horizon (the defaults' without one)")
    p.add_argument("--step", type=int, help="checkpoint iteration to load (default: the latest of each run)")
    p.add_argument("--objects", default="ycb", help="ycb (default), train, a mesh file / folder (needs --scale), or a "
                                                  "comma-separated list of these")
    p.add_argument("--scale", type=float, help="mesh units -> metres, for mesh paths")
    p.add_argument("--benchmark", choices=BENCHMARKS, default="grasp",
                   help="grasp (default): tabletop grasp and lift; handover: the human-to-robot handover scene")
    p.add_argument("--variant", choices=("hold", "wo-hold"),
                   help="handover only: hold (default) waits 3 s at the initial joints first, wo-hold does not")
    p.add_argument("--points", choices=HANDOVER_POINTS,
                   help="handover only: view (default, Handover-Sim's) observes the current view's points alone; "
                        "accumulate keeps the tabletop's world-frame accumulation across steps (an ablation)")
    p.add_argument("--episodes", type=int,
                   help="episodes per object and seed (default: 30 for grasp, 144 scenes for handover)")
    p.add_argument("--seeds", type=int, default=3, help="evaluation seeds (default 3)")
    p.add_argument("--num-envs", type=int, help="envs per batch (default: the run's --num-envs)")
    p.add_argument("--actor", choices=ACTORS, default="online",
                   help="online (default): the trained actor; target: its Polyak average (the TD target's actor, "
                        "an average over ~1/tau updates); average: the uniform average over the run's last "
                        "iterations (a run trained with --actor-average-from)")
    p.add_argument("--json", type=output_file, metavar="FILE", help="write the results as JSON")
    p.add_argument("--csv", type=output_file, metavar="FILE", help="write the table as CSV")
    p.add_argument("--markdown", type=output_file, metavar="FILE", help="write the table as markdown")
    p.add_argument("--plot", type=output_file, metavar="FILE",
                   help="write a bar chart per object with 95 %% intervals (default: beside the first table file, "
                        ".png)")
    args = p.parse_args(argv)
    for name in ("variant", "expert", "points"):
        if getattr(args, name) not in (None, False) and args.benchmark != "handover":
            p.error(f"--{name} is an option of --benchmark handover")
    if not args.checkpoint and not args.expert:
        p.error("the following arguments are required: --checkpoint" + (" (or --expert)" * (args.benchmark ==
                                                                                           "handover")))
    args.variant = args.variant or "hold"
    args.points = args.points or "view"
    if args.episodes is None:
        args.episodes = EPISODES[args.benchmark]
    for name in ("episodes", "seeds", "num_envs"):
        value = getattr(args, name)
        if value is not None and value < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.scale is not None and not (math.isfinite(args.scale) and args.scale > 0):
        p.error(f"--scale must be a positive finite number, got {args.scale}")
    return args


def table_rows(results: dict[str, dict]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the Table-1 layout: object, then 'mean +- std' per checkpoint; the last row is the mean."""
    labels = list(results)
    names = list(next(iter(results.values()))["objects"])
    header = ["object"] + labels
    rows = [[n] + [f"{r['objects'][n]['success']:.3f} ± {r['objects'][n]['std']:.3f}" for r in results.values()]
            for n in names]
    rows.append(["mean"] + [f"{r['overall']:.3f} ± {r['overall_std']:.3f}" for r in results.values()])
    return header, rows


def markdown(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "| --- |" + " ---: |" * (len(header) - 1)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _label(run_dir: Path, taken: set[str]) -> str:
    label = run_dir.absolute().name
    while label in taken:
        label = f"{run_dir.absolute().parent.name}/{label}"
        run_dir = run_dir.absolute().parent
    return label


def _finite_or_none(value):
    """`value` with every non-finite float (nested in dicts, lists, tuples) replaced by None."""
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_text(payload) -> str:
    """`payload` as strict JSON: a non-finite float (a handover time with no success to average over) as null, since
    json.dumps would write NaN, which strict parsers (jq, JSON.parse) reject."""
    return json.dumps(_finite_or_none(payload), indent=2, allow_nan=False) + "\n"


def _csv_number(value: float) -> str:
    """A CSV cell: 4 decimals, empty for a non-finite value (as the training log leaves a missing value)."""
    return f"{value:.4f}" if math.isfinite(value) else ""


def write_tables(args, results: dict[str, dict], title: str, header: list[str], rows: list[list[str]],
                 csv_rows: list[list[str]]) -> None:
    """Prints the table under `title` and writes it as markdown, `csv_rows` (a header row first) as CSV and the
    results as JSON, where the arguments ask for them."""
    table = markdown(header, rows)
    print(f"\n{title}\n\n{table}", end="")
    if args.markdown:
        args.markdown.write_text(table)
    if args.csv:
        with args.csv.open("w", newline="") as f:
            csv.writer(f).writerows(csv_rows)
    if args.json:
        payload = next(iter(results.values())) if len(results) == 1 else {"checkpoints": results}
        args.json.write_text(json_text(payload))


def write_handover(args, results: dict[str, dict]) -> None:
    """Table 2's layout: one row per metric, one column per checkpoint."""
    from gatac_jax.training import handover_eval

    csv_rows = [["metric"] + [f"{lab} {k}" for lab in results for k in ("mean", "std")]]
    csv_rows += [[f"{label} ({unit})"] + [_csv_number(r['metrics'][key][k]) for r in results.values()
                                          for k in ("mean", "std")] for key, label, unit in handover_eval.METRICS]
    write_tables(args, results, f"Handover ({args.variant}, points: {args.points}) on {args.objects}: "
                 f"{args.episodes} scenes x {args.seeds} seeds per object; mean ± std over seeds",
                 *handover_eval.table_rows(results),
                 csv_rows)


def write_grasp(args, results: dict[str, dict]) -> None:
    """Table 1's layout, one row per object and one column per checkpoint, and the bar chart."""
    names = list(next(iter(results.values()))["objects"])
    csv_rows = [["object"] + [f"{lab} {k}" for lab in results for k in ("success", "std")]]
    csv_rows += [[name] + [f"{r['objects'][name][k]:.4f}" for r in results.values() for k in ("success", "std")]
                 for name in names]
    csv_rows.append(["mean"] + [f"{r[k]:.4f}" for r in results.values() for k in ("overall", "overall_std")])
    write_tables(args, results, f"Success on {args.objects} ({args.episodes} episodes x {args.seeds} seeds per "
                 "object; mean ± std over seeds)", *table_rows(results), csv_rows)
    plot = args.plot or next((f.with_suffix(".png") for f in (args.markdown, args.csv, args.json) if f), None)
    if plot is not None:
        plot_success(results, plot, f"success on {args.objects}: {args.episodes} episodes x {args.seeds} seeds "
                                    "per object")
        print(f"bar chart: {plot}")


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    quiet_logging()
    enable_compilation_cache()
    from gatac_jax.objects import library
    from gatac_jax.objects.mesh_import import MeshImportError
    from gatac_jax.training import handover_eval
    from gatac_jax.training.checkpoint import CheckpointError, load_config
    from gatac_jax.training.config import TrainConfig

    try:
        objects = library.object_set(args.objects, args.scale)
        for run_dir in args.checkpoint:  # every run has the checkpoint asked for, before minutes of evaluation
            load_config(run_dir, args.step)
        results: dict[str, dict] = {}
        if args.expert:
            config = load_config(args.checkpoint[0], args.step)[0] if args.checkpoint else TrainConfig()
            if args.num_envs is not None:
                config = dataclasses.replace(config, num_envs=args.num_envs)
            lib = library.load(args.objects, args.scale)
            if lib.without_grasps:  # the one line about them (library.load logs them at debug level only)
                total = len(lib.objects) + len(lib.without_grasps)
                print(f"expert: leaves out {len(lib.without_grasps)} of the {total} objects, which have no "
                      f"collision-free grasp to follow ({library.listed(lib.without_grasps)})", flush=True)
            results["expert"] = handover_eval.evaluate_expert(config, lib, args.episodes, args.seeds,
                                                              args.variant == "hold", args.points)
            m = results["expert"]["metrics"]["success"]
            print(f"expert: success {m['mean']:.3f} ± {m['std']:.3f}", flush=True)
        for run_dir in args.checkpoint:
            label = _label(run_dir, set(results))
            if args.benchmark == "handover":
                results[label] = handover_eval.evaluate_run(run_dir, args.step, objects, args.episodes, args.seeds,
                                                            args.num_envs, args.actor, args.variant == "hold",
                                                            args.points)
                m = results[label]["metrics"]["success"]
                print(f"{label}: success {m['mean']:.3f} ± {m['std']:.3f}", flush=True)
            else:
                results[label] = evaluate_run(run_dir, args.step, objects, args.episodes, args.seeds,
                                              args.num_envs, args.actor)
                print(f"{label}: overall {results[label]['overall']:.3f} ± {results[label]['overall_std']:.3f}",
                      flush=True)
    except (CheckpointError, MeshImportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.benchmark == "handover":
        write_handover(args, results)
    else:
        write_grasp(args, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
