"""Run logs: CSVs of every iteration's metrics, TensorBoard events (tensorboardX) and the learning-curve PNG.

`metrics.csv` holds what the run's seed and config determine (losses, success, counts, evaluations): two runs
with the same seed and config write byte-identical files on the CPU (docs/reliability.md, R1). The wall-clock
columns (`time/...`) go to `timing.csv` beside it. Each CSV's columns are fixed by its first row; on `--resume`,
rows after the checkpoint's iteration are dropped first, so a resumed run's CSVs read as if it had never stopped.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import numpy as np

EVAL_COLUMNS = ("eval/success", "eval/std")  # mean and std over the eval objects' success rates
TIMING_PREFIX = "time/"  # metrics of this prefix are wall-clock measurements: timing.csv
TIMING_EVAL_COLUMNS = ("time/eval_s",)  # written on evaluation rows only


class _Table:
    """One CSV of per-iteration rows, flushed after every row; with `resume_after`, the rows of iterations <= it
    are kept."""

    def __init__(self, path: Path, resume_after: int | None, always: tuple[str, ...] = ()):
        self.path, self._always = path, always
        self._writer = None
        rows: list[dict[str, str]] = []
        if resume_after is not None and path.exists():
            with path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= resume_after]
        if not rows:
            self._file = path.open("w", newline="")
            return
        # The kept rows go to a new file that replaces the old one only once it is complete: a run killed here
        # (or before its first new row, which may come minutes later, after an evaluation's compile) keeps its
        # history. Rewriting in place lost every row when a kill -9 landed in that window (docs/reliability.md, R2).
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        self._file = path.open("a", newline="")
        self._start_writer(list(rows[0]))

    def _start_writer(self, fields: list[str]) -> None:
        self._writer = csv.DictWriter(self._file, fieldnames=fields, extrasaction="ignore", restval="")
        if self._file.tell() == 0:
            self._writer.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        if self._writer is None:  # columns such as the evaluation's exist from the first row on, empty in between
            self._start_writer(list(row) + [c for c in self._always if c not in row])
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class MetricsLog:
    def __init__(self, run_dir: Path, resume_after: int | None = None):
        """resume_after: keep the CSV rows of iterations <= this (a resumed run); None starts new CSVs."""
        from tensorboardX import SummaryWriter

        self.csv_path = run_dir / "metrics.csv"
        self.timing_path = run_dir / "timing.csv"
        self._metrics = _Table(self.csv_path, resume_after, EVAL_COLUMNS)
        self._timing = _Table(self.timing_path, resume_after, TIMING_EVAL_COLUMNS)
        self.tb = SummaryWriter(str(run_dir / "tensorboard"), purge_step=resume_after)

    def write(self, iteration: int, metrics: dict[str, Any]) -> None:
        row = {k: float(v) for k, v in metrics.items()}
        self._metrics.write({"iteration": iteration,
                             **{k: v for k, v in row.items() if not k.startswith(TIMING_PREFIX)}})
        self._timing.write({"iteration": iteration, **{k: v for k, v in row.items() if k.startswith(TIMING_PREFIX)}})
        for name, value in row.items():
            self.tb.add_scalar(name, value, iteration)

    def close(self) -> None:
        self._metrics.close()
        self._timing.close()
        self.tb.close()


# The learning curve's panels after the first (success): (title, y label, [(column, label), ...]). A column that a
# run's metrics.csv lacks (another algorithm's loss) is left out, a panel with none of its columns too.
CURVE_PANELS = (
    ("critic losses", "loss", (("loss/critic_loss", "critic"), ("loss/td", "TD"), ("loss/critic_aux", "aux"))),
    ("actor losses", "loss", (("loss/actor_loss", "actor"), ("loss/bc", "BC"), ("loss/rl", "RL (-Q)"))),
    ("log-std", "mean log std of pi", (("loss/log_std", "log std"),)),
    # The goal-aux losses: L1 distances of gripper control points, predicted goal to its target, m.
    ("goal error", "control-point L1 (m)", (("loss/actor_aux", "goal aux"), ("loss/dense_match", "dense match"))),
)
POLICY_SUCCESS_WINDOW = 5  # policy iterations in the running mean of the policy-iteration panel


def _value(row: dict[str, str], column: str) -> float | None:
    text = row.get(column, "")
    return float(text) if text not in ("", None) else None


def learning_curve_figure(rows: list[dict[str, str]], title: str):
    """The learning curves of metrics.csv's rows against updates, as a matplotlib figure (the caller saves and
    closes it): success of every training iteration (expert and policy apart) and of the evaluations; the
    policy iterations' success alone, with its running mean beside the evaluation; and `CURVE_PANELS` (losses,
    log-std, goal error) over the iterations that updated (warm-up iterations have no losses)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    updates = [float(r["updates_done"]) for r in rows]
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), sharex=True)
    axes = axes.ravel()
    ax = axes[0]
    for flag, label, style in ((1.0, "train: expert iterations", "C1."), (0.0, "train: policy iterations", "C0.")):
        pts = [(u, float(r["success"])) for u, r in zip(updates, rows) if float(r["expert_iteration"]) == flag]
        if pts:
            ax.plot(*zip(*pts), style, alpha=0.5, label=label)
    evals = [(u, _value(r, "eval/success")) for u, r in zip(updates, rows) if _value(r, "eval/success") is not None]
    if evals:
        ax.plot(*zip(*evals), "C2o-", label="eval: deterministic policy")
    ax.set_title("success")

    ax = axes[1]
    policy = [(u, float(r["success"])) for u, r in zip(updates, rows) if float(r["expert_iteration"]) == 0.0]
    if policy:
        u, rate = np.array(policy).T
        ax.plot(u, rate, "C0.", alpha=0.4, label="policy iterations")
        # Trailing mean over the last POLICY_SUCCESS_WINDOW policy iterations (fewer at the start).
        total = np.concatenate([[0.0], np.cumsum(rate)])
        end = np.arange(1, len(rate) + 1)
        start = np.maximum(end - POLICY_SUCCESS_WINDOW, 0)
        ax.plot(u, (total[end] - total[start]) / (end - start), "C0-",
                label=f"running mean of {POLICY_SUCCESS_WINDOW}")
    if evals:
        ax.plot(*zip(*evals), "C2o-", label="eval")
    ax.set_title("policy-iteration success")
    for ax in axes[:2]:
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(loc="upper left", fontsize=8)

    updated = [i for i, r in enumerate(rows) if float(r["updates_done"]) > 0]
    for ax, (name, ylabel, columns) in zip(axes[2:], CURVE_PANELS):
        ax.set_title(name)
        ax.set_ylabel(ylabel)
        for j, (column, label) in enumerate(columns):
            pts = [(updates[i], _value(rows[i], column)) for i in updated if _value(rows[i], column) is not None]
            if pts:
                ax.plot(*zip(*pts), f"C{j}-", lw=1, label=label)
        if ax.lines:
            ax.legend(loc="best", fontsize=8)
        else:
            ax.text(0.5, 0.5, "not logged by this run", ha="center", va="center", transform=ax.transAxes)
    for ax in axes[2 + len(CURVE_PANELS):]:  # the grid's cells beyond the panels
        ax.remove()
    axes = axes[:2 + len(CURVE_PANELS)]
    for ax in axes:
        ax.grid(alpha=0.3)
    for ax in axes[3:]:
        ax.set_xlabel("gradient updates")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_learning_curve(csv_path: Path, png_path: Path, title: str) -> bool:
    """Writes `learning_curve_figure` of the run's metrics.csv as a PNG. Returns False when the CSV holds no
    rows."""
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return False
    fig = learning_curve_figure(rows, title)
    fig.savefig(png_path, dpi=100)
    import matplotlib.pyplot as plt  # after the figure's module chose the Agg back end

    plt.close(fig)
    return True
