"""A copy of a run's checkpoint without its replay buffers, small enough to carry to the device machine (the
device tool carries 64 MiB; a cpu-preset checkpoint with its buffers is ~760 MB). The copy's config has a replay
capacity of 1 and its carry that config's empty buffers; the agent (parameters, targets, optimiser state), the
iteration and the rest are the run's. `python -m gatac_jax.evaluate` (either benchmark) loads it as it loads the
run: evaluation never reads the buffers. Training on from it would start with empty buffers: don't.

    .venv/bin/python experiments/slim_checkpoint.py RUN_DIR OUT_DIR [--step N]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from gatac_jax.training import checkpoint
from gatac_jax.training.evaluation import load_run
from gatac_jax.training.trainer import init_carry


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("out_dir", type=Path)
    p.add_argument("--step", type=int)
    args = p.parse_args(argv)
    if args.out_dir.exists():
        print(f"error: {args.out_dir} exists", file=sys.stderr)
        return 2
    try:
        config, progress, step, carry = load_run(args.run_dir, args.step)
    except checkpoint.CheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    slim_config = dataclasses.replace(config, replay_capacity=1)
    empty = init_carry(slim_config)
    slim = dataclasses.replace(carry, expert_buffer=empty.expert_buffer, online_buffer=empty.online_buffer)
    checkpoint.save(args.out_dir, step, slim, slim_config, dict(progress, slimmed_from=str(args.run_dir)))
    (args.out_dir / "config.json").write_text(json.dumps(slim_config.to_dict(), indent=2) + "\n")
    print(f"{args.out_dir}: checkpoint {step} of {args.run_dir} without its replay buffers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
