"""The paper's Table 1 from a population of trained members: success per object and agent, mean ± 95 % CI over
training seeds.

Input: one result dict per member (one trained run), shaped like `gatac_jax.evaluate.evaluate_run`'s return value
plus the member's training seed:

    {"objects": {name: {"success": float in [0, 1], "std": float, "episodes": int}},
     "overall": float, "overall_std": float, "algo": "tac" | "ddpg" | "bc", "q": float, "seed": int, ...}

`std` and `overall_std` there are spreads over *evaluation* seeds of one member; they are not used: the interval
here is over *training* seeds (members), the variation that matters when comparing algorithms.

Members are grouped into agents (the algorithm, and q for GA-TAC only: q means nothing to DDPG and BC), columns
ordered GA-TAC by increasing q, then GA-DDPG, then BC. `write_all` writes table1.md, table1.csv, table1.json and
success_vs_q.png.

This module takes plain dicts and imports nothing of gatac_jax (layer: training; tests/test_layers.py).
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

MEAN_ROW = "mean"  # the row of each member's overall success (its mean over objects), aggregated over seeds
_ALGO_ORDER = ("tac", "ddpg", "bc")  # column order: GA-TAC (by q), GA-DDPG, BC


def agent_label(algo: str, q: float | None = None) -> str:
    """The column label: "GA-TAC q=1.5" (q formatted with :g), "GA-DDPG" or "BC"."""
    if algo == "tac":
        return f"GA-TAC q={float(q):g}"
    if algo == "ddpg":
        return "GA-DDPG"
    if algo == "bc":
        return "BC"
    raise ValueError(f"unknown algo {algo!r}: expected one of {list(_ALGO_ORDER)}")


def t_quantile_975(dof: int) -> float:
    """Student t's 0.975 quantile for `dof` degrees of freedom: the factor of a two-sided 95 % interval."""
    if dof < 1:
        raise ValueError(f"a t interval needs at least 1 degree of freedom, got {dof}")
    # scipy is a declared dependency (pyproject.toml); imported here because scipy.stats is slow to import and
    # only this function needs it.
    from scipy import stats

    return float(stats.t.ppf(0.975, dof))


def ci95_half_width(values) -> float | None:
    """Half-width of the 95 % confidence interval of the mean of `values` (one per training seed), Student t:
    t_{0.975, n-1} * std(ddof=1) / sqrt(n). None for a single value: one seed gives no estimate of the spread."""
    x = np.asarray(values, dtype=np.float64)
    n = x.size
    if n < 2:
        return None
    # ddof=1: the unbiased sample variance, which the t interval assumes (ddof=0 would make it too narrow).
    return float(t_quantile_975(n - 1) * x.std(ddof=1) / math.sqrt(n))


def _object_names(results: list[dict]) -> list[str]:
    """The objects every member was evaluated on, in the first member's order; ValueError when they differ."""
    if not results:
        raise ValueError("no member results to summarise")
    names = list(results[0]["objects"])
    if MEAN_ROW in names:
        raise ValueError(f"an object is named {MEAN_ROW!r}, the name of the table's mean row")
    for r in results[1:]:
        if set(r["objects"]) != set(names):
            missing, extra = sorted(set(names) - set(r["objects"])), sorted(set(r["objects"]) - set(names))
            raise ValueError(
                f"members were evaluated on different objects: member {r.get('checkpoint', '?')} (seed "
                f"{r.get('seed')}) lacks {missing} and has extra {extra} compared with the first member "
                f"({results[0].get('checkpoint', '?')})")
    return names


def _agent_key(r: dict) -> tuple[int, float, str]:
    """Sort/group key of a member's agent: (algo rank, q for GA-TAC else 0, algo)."""
    algo = r["algo"]
    if algo not in _ALGO_ORDER:
        raise ValueError(f"unknown algo {algo!r} (member {r.get('checkpoint', '?')}): expected one of "
                         f"{list(_ALGO_ORDER)}")
    return _ALGO_ORDER.index(algo), float(r["q"]) if algo == "tac" else 0.0, algo


def _cell(values) -> dict[str, Any]:
    return {"mean": float(np.mean(values)), "ci95": ci95_half_width(values)}


def summarise(results: list[dict]) -> dict:
    """Table 1 as a JSON-able dict:

        {"objects": [object names, in the first member's order],
         "agents": [{"label": str, "algo": str, "q": float for GA-TAC else None,
                     "seeds": [training seeds, sorted], "n": number of seeds,
                     "per_seed_overall": [each member's overall success, in the order of "seeds"],
                     "rows": {object name or "mean": {"mean": mean over seeds, "ci95": half-width or None}}}]}

    Agents are ordered GA-TAC by increasing q, then GA-DDPG, then BC. Row "mean" aggregates each member's
    "overall" (its mean over objects). ValueError when members differ in their objects, an algo is unknown, or
    one agent has a training seed twice."""
    names = _object_names(results)
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault(_agent_key(r), []).append(r)
    agents = []
    for key in sorted(groups):
        _, q, algo = key
        members = sorted(groups[key], key=lambda r: int(r["seed"]))
        seeds = [int(r["seed"]) for r in members]
        label = agent_label(algo, q)
        if len(set(seeds)) != len(seeds):
            # The same seed twice would count one run's result twice and shrink the interval.
            raise ValueError(f"{label}: a training seed appears more than once: {seeds}")
        overall = [float(r["overall"]) for r in members]
        rows = {n: _cell([float(r["objects"][n]["success"]) for r in members]) for n in names}
        rows[MEAN_ROW] = _cell(overall)
        agents.append({"label": label, "algo": algo, "q": q if algo == "tac" else None, "seeds": seeds,
                       "n": len(seeds), "per_seed_overall": overall, "rows": rows})
    return {"objects": names, "agents": agents}


def _format_cell(cell: dict) -> str:
    if cell["ci95"] is None:
        return f"{cell['mean']:.3f}"
    return f"{cell['mean']:.3f} ± {cell['ci95']:.3f}"


def markdown(summary: dict) -> str:
    """A Markdown table: one row per object and a final "mean" row, one column per agent ("0.533 ± 0.042", or
    "0.533" for an agent of one seed), and a footnote giving each agent's number of training seeds."""
    agents = summary["agents"]
    lines = ["| object | " + " | ".join(a["label"] for a in agents) + " |",
             "| --- |" + " ---: |" * len(agents)]
    for row in list(summary["objects"]) + [MEAN_ROW]:
        lines.append(f"| {row} | " + " | ".join(_format_cell(a["rows"][row]) for a in agents) + " |")
    counts = ", ".join(f"{a['label']}: N={a['n']}" for a in agents)
    note = "mean ± 95 % CI over N training seeds (Student t); " + counts
    if any(a["n"] < 2 for a in agents):
        note += " (N=1: mean only, no interval)"
    return "\n".join(lines) + "\n\n" + note + "\n"


def _tmp(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def _write_text_atomic(path: Path, text: str) -> None:
    # Written next to the target, then renamed over it: a reader never sees a half-written file.
    tmp = _tmp(path)
    tmp.write_text(text)
    os.replace(tmp, path)


def write_csv(summary: dict, path) -> None:
    """A CSV of columns object, then "<label> mean", "<label> ci95" per agent (ci95 empty for one seed); one row
    per object and a final "mean" row. Written atomically."""
    path = Path(path)
    tmp = _tmp(path)
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["object"] + [f"{a['label']} {col}" for a in summary["agents"] for col in ("mean", "ci95")])
        for row in list(summary["objects"]) + [MEAN_ROW]:
            cells = []
            for a in summary["agents"]:
                c = a["rows"][row]
                cells += [repr(c["mean"]), "" if c["ci95"] is None else repr(c["ci95"])]
            w.writerow([row] + cells)
    os.replace(tmp, path)


def plot_success_vs_q(summary: dict, path) -> bool:
    """Mean success over objects (the "mean" row) against q for the GA-TAC agents, error bars the 95 % CI over
    seeds; GA-DDPG and BC as horizontal lines with their CI shaded. Saves a PNG (atomically). Returns False, and
    writes nothing, when there is no GA-TAC agent."""
    tac = [a for a in summary["agents"] if a["algo"] == "tac"]
    if not tac:
        return False
    # Lazy, as in logs.plot_learning_curve: matplotlib costs its import only to those who plot.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = np.array([a["q"] for a in tac])
    means = np.array([a["rows"][MEAN_ROW]["mean"] for a in tac])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(qs, means, "C0o-", label="GA-TAC")
    with_ci = [(a["q"], a["rows"][MEAN_ROW]["mean"], a["rows"][MEAN_ROW]["ci95"]) for a in tac
               if a["rows"][MEAN_ROW]["ci95"] is not None]
    if with_ci:  # a one-seed q gets its point and no bar
        x, y, e = zip(*with_ci)
        ax.errorbar(x, y, yerr=e, fmt="none", ecolor="C0", capsize=4)
    for algo, color in (("ddpg", "C1"), ("bc", "C2")):
        for a in (a for a in summary["agents"] if a["algo"] == algo):
            m, ci = a["rows"][MEAN_ROW]["mean"], a["rows"][MEAN_ROW]["ci95"]
            ax.axhline(m, color=color, linestyle="--", label=a["label"])
            if ci is not None:
                ax.axhspan(m - ci, m + ci, color=color, alpha=0.15)
    ax.set_xlabel("entropic index q")
    ax.set_ylabel("success rate (mean over objects)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("Success against q (mean ± 95 % CI over training seeds)")
    fig.tight_layout()
    path = Path(path)
    tmp = _tmp(path)
    fig.savefig(tmp, dpi=120, format="png")  # format given: the .tmp suffix would not tell matplotlib
    plt.close(fig)
    os.replace(tmp, path)
    return True


def write_all(results: list[dict], out_dir) -> dict:
    """Summarises `results` and writes out_dir/table1.md, table1.csv, table1.json and success_vs_q.png (the PNG
    only when there is a GA-TAC agent), each atomically. Returns the summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(results)
    _write_text_atomic(out_dir / "table1.md", markdown(summary))
    write_csv(summary, out_dir / "table1.csv")
    _write_text_atomic(out_dir / "table1.json", json.dumps(summary, indent=2) + "\n")
    plot_success_vs_q(summary, out_dir / "success_vs_q.png")
    return summary
