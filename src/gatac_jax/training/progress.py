"""The live progress display of `train`: a rich progress bar with updates/s, env actions/s and recent success,
or (with --no-progress, or when stdout is not a terminal) one plain log line every few iterations."""

from __future__ import annotations

import collections
import sys

from rich.progress import BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn, TimeElapsedColumn, \
    TimeRemainingColumn


class Progress:
    def __init__(self, total: int, start: int, enabled: bool = True, window: int = 10, log_every: int = 5):
        self.total, self.log_every = total, log_every
        self.recent = collections.deque(maxlen=window)  # success of recent policy iterations
        self.bar = None
        if enabled and sys.stdout.isatty():
            self.bar = RichProgress(TextColumn("iteration"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                    TextColumn("eta"), TimeRemainingColumn(), TextColumn("{task.fields[info]}"))
            self.bar.start()
            self.task = self.bar.add_task("train", total=total, completed=start, info="compiling ...")

    def update(self, done: int, m: dict[str, float]) -> None:
        if m["expert_iteration"] == 0.0:
            self.recent.append(m["success"])
        policy = f"{sum(self.recent) / len(self.recent):.2f}" if self.recent else "-"
        text = (f"{m['time/updates_per_s']:.1f} upd/s  {m['time/actions_per_s']:.0f} act/s  "
                f"policy success (last {len(self.recent)}) {policy}  updates {int(m['updates_done'])}")
        if "eval/success" in m:
            text += f"  eval {m['eval/success']:.2f}"
        if self.bar is not None:
            self.bar.update(self.task, completed=done, info=text)
        elif done % self.log_every == 0 or done == self.total or "eval/success" in m:
            kind = "expert" if m["expert_iteration"] else "policy"
            print(f"iteration {done}/{self.total} ({kind}: success {m['success']:.2f})  {text}", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
