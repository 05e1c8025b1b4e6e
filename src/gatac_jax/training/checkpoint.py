"""Orbax checkpoints of a training run: the whole `Carry` (parameters, optimiser states, targets, both replay
buffers with their insert/size metadata, the PRNG key, the iteration), the TrainConfig and host-side progress.

Layout: `<out>/checkpoints/<iteration>/{carry, config, progress}`. Orbax writes each checkpoint into a temporary
folder and renames it when complete, so an interrupted save leaves the previous checkpoint intact; the latest
`max_to_keep` are kept. The carry is stored as a flat dict of its leaves (in `jax.tree` order) and rebuilt on a
template from the same config, after checking every leaf's shape and dtype. A latest checkpoint that cannot be read
(a disk fault, a copy cut short) gives way to the older one kept beside it (`restore_latest`).
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from gatac_jax.training.config import TrainConfig

# Orbax / tensorstore messages end in the whole JSON spec of the store (hundreds of characters) and may span lines.
_SPEC = re.compile(r"\s*\[tensorstore_spec=.*", re.DOTALL)
_MESSAGE_CHARS = 300


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or does not belong to this configuration."""


def checkpoint_dir(run_dir: str | Path) -> Path:
    return Path(run_dir).absolute() / "checkpoints"


def _manager(run_dir: str | Path, create: bool, max_to_keep: int = 2) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create,
                                           enable_async_checkpointing=False)
    return ocp.CheckpointManager(checkpoint_dir(run_dir), options=options,
                                 item_names=("carry", "config", "progress"))


def _leaves(tree: Any) -> dict[str, Any]:
    return {f"leaf_{i:05d}": leaf for i, leaf in enumerate(jax.tree.leaves(tree))}


def _one_line(err: Exception) -> str:
    """A library error as one line of at most `_MESSAGE_CHARS` characters: the store's spec dropped, whitespace
    collapsed."""
    text = " ".join(_SPEC.sub("", str(err)).split()) or type(err).__name__
    return text if len(text) <= _MESSAGE_CHARS else text[:_MESSAGE_CHARS - 3] + "..."


def save(run_dir: str | Path, step: int, carry: Any, config: TrainConfig, progress: dict[str, Any]) -> None:
    """Writes checkpoint `step` (the iteration count) atomically; returns when it is on disk."""
    with _manager(run_dir, create=True) as manager:
        manager.save(step, args=ocp.args.Composite(
            carry=ocp.args.StandardSave(_leaves(carry)), config=ocp.args.JsonSave(config.to_dict()),
            progress=ocp.args.JsonSave(progress)), force=True)
        manager.wait_until_finished()


def latest_step(run_dir: str | Path) -> int | None:
    if not checkpoint_dir(run_dir).is_dir():
        return None
    with _manager(run_dir, create=False) as manager:
        return manager.latest_step()


def all_steps(run_dir: str | Path) -> list[int]:
    """The steps of the checkpoints kept in `run_dir`, ascending."""
    if not checkpoint_dir(run_dir).is_dir():
        return []
    with _manager(run_dir, create=False) as manager:
        return sorted(manager.all_steps())


def _require_step(run_dir: str | Path, step: int | None) -> int:
    """`step`, or the latest if None, after checking that the run keeps it (orbax's own message for a missing one
    names neither the run's steps nor the cause)."""
    kept = all_steps(run_dir)
    if not kept:
        raise CheckpointError(f"no checkpoint in {checkpoint_dir(run_dir)}")
    if step is not None and step not in kept:
        raise CheckpointError(f"no checkpoint {step} in {checkpoint_dir(run_dir)} "
                              f"(it keeps {', '.join(map(str, kept))})")
    return kept[-1] if step is None else step


def load_config(run_dir: str | Path, step: int | None = None) -> tuple[TrainConfig, dict[str, Any], int]:
    """(config, progress, step) of checkpoint `step` (default: the latest)."""
    step = _require_step(run_dir, step)
    try:
        with _manager(run_dir, create=False) as manager:
            out = manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore(),
                                                                progress=ocp.args.JsonRestore()))
        return TrainConfig.from_dict(dict(out["config"])), dict(out["progress"]), step
    except CheckpointError:
        raise
    except Exception as err:  # orbax raises many kinds; the user needs to know which checkpoint failed
        raise CheckpointError(f"cannot read checkpoint {checkpoint_dir(run_dir) / str(step)}: "
                              f"{_one_line(err)}") from err


def restore_carry(run_dir: str | Path, template: Any, step: int | None = None) -> Any:
    """The carry of checkpoint `step`, rebuilt on `template` (a carry of the same config: `init_carry(config)`)."""
    step = _require_step(run_dir, step)
    leaves, treedef = jax.tree.flatten(template)
    # Onto this process's first device: without a sharding orbax restores the one the arrays were saved with,
    # which a machine with another device count (a run of 2 CPU devices evaluated on one GPU) does not have.
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    abstract = {f"leaf_{i:05d}": jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=device)
                for i, x in enumerate(leaves)}
    try:
        with _manager(run_dir, create=False) as manager:
            stored = manager.restore(step, args=ocp.args.Composite(carry=ocp.args.StandardRestore(abstract)))["carry"]
    except Exception as err:
        raise CheckpointError(f"cannot restore checkpoint {checkpoint_dir(run_dir) / str(step)}: "
                              f"{_one_line(err)}") from err
    if set(stored) != set(abstract):
        raise CheckpointError(f"checkpoint {step} holds {len(stored)} arrays, this config needs {len(abstract)}")
    for name, want in abstract.items():
        got = stored[name]
        if tuple(got.shape) != tuple(want.shape) or got.dtype != want.dtype:
            raise CheckpointError(f"checkpoint {step}: array {name} is {got.dtype}{tuple(got.shape)}, "
                                  f"this config needs {want.dtype}{tuple(want.shape)}")
    # Through numpy: orbax returns arrays committed to a device, and a committed input changes the compiled
    # program's cache key, which would cost a resumed run a fresh compile of the iteration.
    return jax.tree.unflatten(treedef, [jnp.asarray(np.asarray(stored[f"leaf_{i:05d}"])) for i in range(len(leaves))])


def restore_latest(run_dir: str | Path,
                   template_for: Callable[[TrainConfig], Any]) -> tuple[TrainConfig, dict[str, Any], int, Any]:
    """(config, progress, step, carry) of the latest checkpoint that can be read, the carry rebuilt on
    `template_for(config)`. When the latest cannot be read, the older ones kept are tried in turn, and a warning on
    stderr names the checkpoint skipped and why; when none can, the latest's error is raised."""
    steps = all_steps(run_dir)[::-1]
    if not steps:
        raise CheckpointError(f"no checkpoint in {checkpoint_dir(run_dir)}")
    failures: list[CheckpointError] = []
    for step in steps:
        try:
            config, progress, _ = load_config(run_dir, step)
            carry = restore_carry(run_dir, template_for(config), step)
        except CheckpointError as err:
            failures.append(err)
            continue
        for skipped in failures:
            print(f"warning: {skipped}; using checkpoint {step} instead", file=sys.stderr)
        return config, progress, step, carry
    raise failures[0]
