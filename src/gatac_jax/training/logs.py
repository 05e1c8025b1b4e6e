"""Run logs: a CSV of every iteration's metrics, TensorBoard events (tensorboardX) and the learning-curve PNG.

The CSV's columns are fixed by its first row; on `--resume`, rows after the checkpoint's iteration are dropped
first, so a resumed run's CSV reads as if it had never stopped.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

EVAL_COLUMNS = ("eval/success", "eval/std")  # mean and std over the eval objects' success rates


class MetricsLog:
    def __init__(self, run_dir: Path, resume_after: int | None = None):
        """resume_after: keep the CSV rows of iterations <= this (a resumed run); None starts a new CSV."""
        from tensorboardX import SummaryWriter

        self.csv_path = run_dir / "metrics.csv"
        rows: list[dict[str, str]] = []
        if resume_after is not None and self.csv_path.exists():
            with self.csv_path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= resume_after]
        self._fields: list[str] | None = list(rows[0]) if rows else None
        self._file = self.csv_path.open("w", newline="")
        self._writer = None
        if rows:
            self._start_writer(self._fields)
            self._writer.writerows(rows)
        self.tb = SummaryWriter(str(run_dir / "tensorboard"), purge_step=resume_after)

    def _start_writer(self, fields):
        self._writer = csv.DictWriter(self._file, fieldnames=fields, extrasaction="ignore", restval="")
        if self._file.tell() == 0:
            self._writer.writeheader()

    def write(self, iteration: int, metrics: dict[str, Any]) -> None:
        row = {"iteration": iteration, **{k: float(v) for k, v in metrics.items()}}
        if self._writer is None:  # evaluation columns exist from the first row on, empty between evaluations
            self._fields = list(row) + [c for c in EVAL_COLUMNS if c not in row]
            self._start_writer(self._fields)
        self._writer.writerow(row)
        self._file.flush()
        for name, value in row.items():
            if name != "iteration":
                self.tb.add_scalar(name, value, iteration)

    def close(self) -> None:
        self._file.close()
        self.tb.close()


def plot_learning_curve(csv_path: Path, png_path: Path, title: str) -> bool:
    """Training success (per iteration, expert and policy iterations apart) and eval success against updates.
    Returns False when the CSV holds no rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return False
    updates = [float(r["updates_done"]) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    for flag, label, style in ((1.0, "train: expert iterations", "C1."), (0.0, "train: policy iterations", "C0.")):
        pts = [(u, float(r["success"])) for u, r in zip(updates, rows) if float(r["expert_iteration"]) == flag]
        if pts:
            ax.plot(*zip(*pts), style, alpha=0.5, label=label)
    evals = [(u, float(r["eval/success"])) for u, r in zip(updates, rows) if r.get("eval/success", "") != ""]
    if evals:
        ax.plot(*zip(*evals), "C2o-", label="eval: deterministic policy")
    ax.set_xlabel("gradient updates")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return True
