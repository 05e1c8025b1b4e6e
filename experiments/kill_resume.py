"""R2 of docs/reliability.md: SIGKILL a short training run at random points, resume it each time, and compare the
result with the same run left alone.

    .venv/bin/python experiments/kill_resume.py [--kills 5] [--seed 0] [--workdir DIR]

A reference run trains straight through in its own process. Then the same command runs again and is killed
(`kill -9`, no chance to clean up) at a uniformly random time within the reference's span of iterations, then
restarted with `--resume` (or from scratch while it has no checkpoint yet), until `--kills` kills have landed on
a running process; a last `--resume` runs it to the end. After every kill the script checks that every kept
checkpoint restores (`checkpoint.restore_carry`). At the end the resumed run's metrics.csv must be byte-identical to
the reference's and every array of its final checkpoint (parameters, optimiser states, replay buffers, PRNG key)
equal. Prints one line per kill and the verdict; exits 1 on any mismatch. Checkpoints are written every iteration
so that kills also land inside checkpoint writes.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

# 3 training shapes, 4 envs, an 8x8 camera, 6 policy steps, 4 updates per iteration: 11 iterations of ~1 s.
RUN = ["--objects", "train", "--object-count", "4", "--num-envs", "4", "--camera", "8x8", "--horizon", "6",
       "--batch-size", "16", "--updates-per-episode", "1", "--replay-capacity", "300", "--updates", "40",
       "--eval-every", "5", "--eval-episodes", "9", "--checkpoint-every", "1", "--no-progress"]


def command(out: Path, resume: bool) -> list[str]:
    return [sys.executable, "-m", "gatac_jax.train", *RUN, "--out", str(out)] + (["--resume"] if resume else [])


def first_row_time(out: Path, proc: subprocess.Popen, t0: float, timeout: float = 900.0) -> float:
    """Seconds from t0 until a fresh run's metrics.csv holds its first row (the compile is done), or until the
    process ends."""
    csv_path = out / "metrics.csv"
    while time.perf_counter() - t0 < timeout:
        if csv_path.exists() and csv_path.read_text().count("\n") >= 2:
            return time.perf_counter() - t0
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    return time.perf_counter() - t0


def restores(out: Path) -> tuple[list[int], bool]:
    """(kept checkpoint steps, whether every one restores onto a fresh carry of its config)."""
    from gatac_jax.training import checkpoint
    from gatac_jax.training.trainer import init_carry

    steps = checkpoint.all_steps(out)
    for step in steps:
        try:
            config, _, _ = checkpoint.load_config(out, step)
            checkpoint.restore_carry(out, init_carry(config), step)
        except checkpoint.CheckpointError as err:
            print(f"    checkpoint {step} does not restore: {err}")
            return steps, False
    return steps, True


def final_arrays(out: Path) -> list[np.ndarray]:
    from gatac_jax.training import checkpoint
    from gatac_jax.training.trainer import init_carry

    import jax

    config, _, step = checkpoint.load_config(out)
    return [np.asarray(x) for x in jax.tree.leaves(checkpoint.restore_carry(out, init_carry(config), step))]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kills", type=int, default=5)
    p.add_argument("--seed", type=int, default=0, help="seed of the kill times")
    p.add_argument("--workdir", type=Path, default=Path("runs/kill_resume"))
    args = p.parse_args()
    rng = random.Random(args.seed)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    reference, killed = args.workdir / "reference", args.workdir / "killed"
    for d in (reference, killed):
        if d.exists():
            sys.exit(f"error: {d} exists; pass another --workdir")
    args.workdir.mkdir(parents=True, exist_ok=True)
    log = (args.workdir / "stderr.log").open("w")  # every process's stderr, in order

    t0 = time.perf_counter()
    proc = subprocess.Popen(command(reference, False), env=env, stdout=subprocess.DEVNULL, stderr=log)
    startup = first_row_time(reference, proc, t0)
    if proc.wait() != 0:
        sys.exit(f"error: the reference run failed (its stderr: {args.workdir / 'stderr.log'})")
    span = time.perf_counter() - t0 - startup
    print(f"reference: first iteration after {startup:.1f} s, then {span:.1f} s to the end")

    from gatac_jax.training import checkpoint

    iterations = checkpoint.load_config(reference)[2]
    kills = 0
    while kills < args.kills:
        latest = checkpoint.latest_step(killed)
        resume = latest is not None
        # A random point of what is left of the run: its start-up (as long as the reference's: the compiled
        # programs come from the persistent cache), then its remaining iterations.
        delay = startup + rng.uniform(0.0, span * (1 - (latest or 0) / iterations))
        t0 = time.perf_counter()
        proc = subprocess.Popen(command(killed, resume), env=env, stdout=subprocess.DEVNULL, stderr=log)
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            pass
        if proc.poll() is not None:  # it finished first: start a fresh run to place the kill in
            print(f"    the run ended before its kill at {delay:.1f} s; starting it again from scratch")
            subprocess.run(["rm", "-rf", str(killed)], check=True)
            continue
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills += 1
        rows = max(0, (killed / "metrics.csv").read_text().count("\n") - 1) if (killed / "metrics.csv").exists() else 0
        steps, ok = restores(killed)
        leftovers = [p.name for p in (killed / "checkpoints").iterdir()
                     if not p.name.isdigit()] if (killed / "checkpoints").exists() else []
        print(f"kill {kills}: {time.perf_counter() - t0:.1f} s after {'--resume' if resume else 'start'}, "
              f"metrics.csv {rows} rows, checkpoints kept {steps}, all restore: {ok}, other entries {leftovers}")
        if not ok:
            return 1

    resume = checkpoint.latest_step(killed) is not None
    if subprocess.run(command(killed, resume), env=env, stdout=subprocess.DEVNULL, stderr=log).returncode != 0:
        print(f"error: the last resume failed (its stderr: {args.workdir / 'stderr.log'})")
        return 1
    same_csv = (killed / "metrics.csv").read_bytes() == (reference / "metrics.csv").read_bytes()
    a, b = final_arrays(killed), final_arrays(reference)
    same_arrays = len(a) == len(b) and all(x.dtype == y.dtype and np.array_equal(x, y) for x, y in zip(a, b))
    print(f"after {kills} kills: metrics.csv byte-identical: {same_csv}; final checkpoint's {len(a)} arrays equal: "
          f"{same_arrays}")
    return 0 if same_csv and same_arrays else 1


if __name__ == "__main__":
    sys.exit(main())
