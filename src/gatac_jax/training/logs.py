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
