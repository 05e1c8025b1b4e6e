"""The host loop of training: one run (`python -m gatac_jax.train`) or a population of runs that share one compiled
program (`python -m gatac_jax.sweep`).

Each member of a population is a run of its own on disk: its folder holds config.json, metrics.csv, timing.csv,
TensorBoard events, orbax checkpoints and learning_curve.png, exactly as a solo run writes them, so that
`python -m gatac_jax.evaluate` and `--resume` treat them alike. The loop compiles the iteration once, then per
iteration only fetches the metrics, logs them, evaluates every `eval_every` iterations and checkpoints every
`checkpoint_every`. A non-finite metric stops every member before anything of that iteration is saved.

A population runs in one of two ways, both one compiled program for all its members:
- vectorised: `Trainer.population_iteration`, the members as one vmapped batch (an accelerator's way: one member
  leaves a GPU mostly idle); each member matches its solo run to float rounding;
- in turn: each member's carry through `Trainer.iteration`, the solo run's own program (the CPU's way: one member
  already keeps its cores busy); each member is exactly its solo run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from gatac_jax.training.config import TrainConfig

log = logging.getLogger("gatac_jax.train")


@dataclasses.dataclass(frozen=True)
class Member:
    """One run of a population: its config (seed and traced hyper-parameters may differ between members, nothing
    else) and its run folder."""

    config: TrainConfig
    run_dir: Path

    @property
    def label(self) -> str:
        return self.run_dir.name


def label_of(config: TrainConfig) -> str:
    """The default run-folder name of a config: <algo>[-q<q>]-seed<seed>."""
    q = f"-q{config.q:g}" if config.algo == "tac" else ""
    return f"{config.algo}{q}-seed{config.seed}"


def _write_config(member: Member) -> None:
    member.run_dir.mkdir(parents=True, exist_ok=True)
    # Replaced whole (a kill -9 mid-write would otherwise leave half a file), as the CSVs are (`training/logs.py`).
    tmp = member.run_dir / "config.json.tmp"
    tmp.write_text(json.dumps(member.config.to_dict(), indent=2) + "\n")
    os.replace(tmp, member.run_dir / "config.json")


def _restore(members: list[Member], fresh: list[Any]) -> tuple[list[Any], list[dict], int]:
    """The members' carries at the latest checkpoint they all keep (a kill between two members' checkpoints of
    one iteration leaves them one checkpoint apart), with their progress records and that iteration."""
    from gatac_jax.training import checkpoint

    latest = [checkpoint.restore_latest(m.run_dir, lambda _, t=t: t) for m, t in zip(members, fresh)]
    step = min(s for _, _, s, _ in latest)
    carries, progress = [], []
    for m, t, (_, prog, s, carry) in zip(members, fresh, latest):
        if s != step:
            _, prog, _ = checkpoint.load_config(m.run_dir, step)
            carry = checkpoint.restore_carry(m.run_dir, t, step)
        carries.append(carry)
        progress.append(prog)
    return carries, progress, step


def with_networks_of(carry: Any, run_dir: Path) -> Any:
    """`carry` (a fresh one) with the networks of `run_dir`'s latest checkpoint (`TrainConfig.init_from`): the
    actor's and critic's parameters and their targets. The optimiser states, the update count (so the learning-rate
    schedule starts again), the buffers and the key stay `carry`'s. Raises CheckpointError when the run cannot be
    read or its networks have other shapes than `carry`'s."""
    import jax
    import jax.numpy as jnp

    from gatac_jax.training import checkpoint
    from gatac_jax.training.trainer import init_carry

    # Shapes alone as the template: restore_carry reads no values from it (a fresh carry would be buffers' GBs).
    _, _, step, source = checkpoint.restore_latest(run_dir, lambda c: jax.eval_shape(lambda: init_carry(c)))
    names = ("actor_params", "critic_params", "actor_target", "critic_target")
    for name in names[:2]:
        mine, theirs = getattr(carry.agent, name), getattr(source.agent, name)
        shapes = lambda tree: jax.tree.map(lambda x: (x.shape, x.dtype), tree)  # noqa: E731
        if jax.tree.structure(mine) != jax.tree.structure(theirs) or shapes(mine) != shapes(theirs):
            raise checkpoint.CheckpointError(f"--init-from {run_dir}: checkpoint {step}'s {name.split('_')[0]} has "
                                             "other layers or shapes than this config's networks")
    # No copies of the four: restore_carry gives every leaf a buffer of its own (one stored array each, through
    # numpy), as a resumed run donates them too.
    networks = {n: getattr(source.agent, n) for n in names}
    carry = dataclasses.replace(carry, agent=dataclasses.replace(carry.agent, **networks))
    if carry.actor_average is not None:
        # Its own copy: the same arrays as actor_params would be donated twice by the iteration, which XLA refuses.
        carry = dataclasses.replace(carry, actor_average=jax.tree.map(lambda x: jnp.array(x, copy=True),
                                                                      networks["actor_params"]))
    log.info("networks from %s, checkpoint %d", run_dir, step)
    return carry


@functools.lru_cache(maxsize=2)
def trainer_for(config: TrainConfig):
    """The Trainer of `config` (objects loaded, programs jitted), one per config in a process: runs that differ
    only in their length, seeds or traced hyper-parameters (a resumed run, a population, the tests) reuse its
    compiled programs instead of tracing again. Call with `run_key(config)` (`training/trainer.py`)."""
    from gatac_jax.training.trainer import Trainer, evaluator_key

    lib, eval_objects = load_objects(config)
    evaluator = None
    if config.scene == "handover":  # its periodic evaluation is the benchmark's hold variant
        from gatac_jax.training.handover_eval import evaluator_for

        # `evaluator_for`'s, so that a process which also evaluates a run of the same networks on the handover
        # (`evaluate --benchmark handover`, the tests) traces that program once. Its arguments as `evaluate` passes
        # them, all positional: the lru cache keys keyword arguments apart.
        evaluator = evaluator_for(evaluator_key(config), lib.objects if eval_objects is None else eval_objects, True,
                                  "view")
    return Trainer(config, lib, eval_objects, evaluator)


def load_objects(config: TrainConfig):
    """(training library, eval object specs or None: evaluate on the training objects) of `config`."""
    from gatac_jax.objects import library

    if config.eval_every == 0 or config.eval_objects == config.objects:
        eval_objects = None  # evaluation (if any) on the training objects
    else:  # first: a bad eval set fails in a second, not after the training objects' grasps
        eval_objects = library.object_set(config.eval_objects, config.scale, count=config.object_count)
    return library.load(config.objects, config.scale, count=config.object_count), eval_objects


def train_members(members: list[Member], *, resume: bool = False, profile: Path | None = None,
                  show_progress: bool = True, vectorise: bool | None = None) -> int:
    """Trains the members to their configs' length; returns the exit status (0 done, 1 a non-finite iteration).

    The members' configs must agree on everything but the seeds and `HYPER_FIELDS` (one `run_key`) and share one
    schedule seed. `vectorise` (a population only): the members as one vmapped batch, or in turn through the solo
    program (see the module docstring); None: vmapped unless the default backend is the CPU.
    `profile`: a jax.profiler trace of the third and fourth iterations run (metrics.csv's rows start + 3 and
    start + 4). Raises CheckpointError, MeshImportError or ValueError for bad inputs, before anything is written."""
    import jax
    import numpy as np

    from gatac_jax.training import checkpoint
    from gatac_jax.training.logs import MetricsLog, plot_learning_curve
    from gatac_jax.training.progress import Progress
    from gatac_jax.training.trainer import init_carry, member, run_key, schedule_key, stack

    configs = [m.config for m in members]
    keys = {run_key(c) for c in configs}
    schedules = {(c.updates, c.eval_every, c.eval_episodes, c.checkpoint_every) for c in configs}
    if len(keys) != 1 or len(schedules) != 1:
        raise ValueError("a population's members may differ only in their seeds and traced hyper-parameters")
    if len({c.schedule_key_seed for c in configs}) != 1:
        raise ValueError("a population's members must share one --schedule-seed")
    if len({m.run_dir.resolve() for m in members}) != len(members):
        raise ValueError("two members share one run folder")
    if vectorise is None:
        vectorise = jax.default_backend() != "cpu"
    vectorise = vectorise and len(members) > 1

    if resume and all((checkpoint.latest_step(m.run_dir) or 0) >= configs[0].iterations for m in members):
        # A finished population (a resumed sweep that only writes its table): nothing to build or compile.
        log.info("every member's checkpoint already reached %d iterations: nothing to do", configs[0].iterations)
        return 0
    t_setup = time.perf_counter()
    trainer = trainer_for(keys.pop())
    carries = [init_carry(c) for c in configs]
    start, progress_records = 0, [{} for _ in members]
    if resume:
        carries, progress_records, start = _restore(members, carries)
    else:
        carries = [c if m.config.init_from is None else with_networks_of(c, Path(m.config.init_from))
                   for c, m in zip(carries, members)]
    for m in members:
        _write_config(m)
    config = configs[0]  # what the members share
    total = config.iterations
    hypers = [c.hyper() for c in configs]
    if vectorise:  # one carry and one Hyper, stacked on a leading member axis M
        carries, hypers = stack(carries), stack(hypers)
    kinds = schedule_key(config)
    names = str(members[0].run_dir) if len(members) == 1 else ", ".join(m.label for m in members)
    way = "" if len(members) == 1 else f" ({len(members)} members, {'vmapped' if vectorise else 'in turn'})"
    log.info("gatac-jax train: %s on %s, %d objects, %d envs x %d steps per iteration, %d updates per iteration, "
             "%d iterations (%d updates), out %s%s",
             config.algo + (f" q={config.q:g}" if config.algo == "tac" and len(members) == 1 else ""),
             jax.devices()[0].device_kind, trainer.env.num_objects, config.num_envs,
             trainer.env.config.horizon + trainer.env.tail_steps, config.updates_per_iteration, total, config.updates, names, way)
    if trainer.without_grasps:  # the one line about them (library.load logs them at debug level only)
        from gatac_jax.objects.library import listed

        log.warning("training leaves out %d of the %d objects of %s: they have no collision-free grasp (%s)",
                    len(trainer.without_grasps), trainer.env.num_objects + len(trainer.without_grasps),
                    config.objects, listed(trainer.without_grasps))

    t0 = time.perf_counter()
    if vectorise:
        compiled = trainer.population_iteration.lower(carries, hypers, kinds).compile()
    else:
        compiled = trainer.iteration.lower(carries[0], hypers[0], kinds).compile()
    log.info("setup %.0f s, compiled the iteration in %.0f s", t0 - t_setup, time.perf_counter() - t0)

    def run_iteration(carries):
        """(carries, per-member metrics as floats) after one iteration of every member."""
        if vectorise:
            carries, metrics = compiled(carries, hypers, kinds)
            fetched = {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}
            return carries, [{k: float(v[i]) for k, v in fetched.items()} for i in range(len(members))]
        out = [compiled(carry, hyper, kinds) for carry, hyper in zip(carries, hypers)]
        return [c for c, _ in out], [{k: float(v) for k, v in jax.device_get(m).items()} for _, m in out]

    def carry_of(carries, i: int):
        return member(carries, i) if vectorise else carries[i]

    logs = [MetricsLog(m.run_dir, resume_after=start if resume else None) for m in members]
    wall = float(progress_records[0].get("wall_s", 0.0))
    eval_per_object = max(1, math.ceil(config.eval_episodes / trainer.evaluator.env.num_objects))
    progress = Progress(total, start, enabled=show_progress)
    profiling = False
    per_member: list[dict[str, float]] = []
    try:
        for it in range(start, total):
            if profile is not None and it == start + 2:
                jax.profiler.start_trace(str(profile), create_perfetto_trace=True)  # + a Perfetto JSON
                profiling = True
            t_it = time.perf_counter()
            carries, per_member = run_iteration(carries)
            dt = time.perf_counter() - t_it
            for m, values in zip(members, per_member):
                bad = sorted(k for k, v in values.items() if not math.isfinite(v))
                if bad:  # the carry is lost: stop before it reaches a checkpoint
                    last = checkpoint.latest_step(m.run_dir)
                    who = "" if len(members) == 1 else f" of {m.label}"
                    print(f"error: iteration {it + 1}{who} turned non-finite ({', '.join(bad[:4])}); nothing of it "
                          f"was saved; the last checkpoint is {last if last is not None else 'none'}",
                          file=sys.stderr)
                    return 1
            if profiling and it == start + 3:
                jax.profiler.stop_trace()
                profiling = False
            updates = 0 if it < config.warmup_iterations else config.updates_per_iteration
            done = it + 1
            evaluating = config.eval_every and (done % config.eval_every == 0 or done == total)
            for i, (m, values) in enumerate(zip(members, per_member)):
                # The population's wall time: per member, the rates are the whole population's.
                values.update({"time/iteration_s": dt, "time/actions_per_s": values["transitions"] / dt,
                               "time/updates_per_s": updates / dt})
                if evaluating:
                    t_eval = time.perf_counter()
                    ev = trainer.evaluator.success_per_object(carry_of(carries, i).agent.actor_params,
                                                              eval_per_object, seed=m.config.seed + 10_000)
                    values.update({"eval/success": float(np.mean(ev)), "eval/std": float(np.std(ev)),
                                   "time/eval_s": time.perf_counter() - t_eval})
            wall += time.perf_counter() - t_it
            for log_, values in zip(logs, per_member):
                values["time/wall_s"] = wall
                log_.write(done, values)
            progress.update(done, per_member[0])
            if done % config.checkpoint_every == 0 or done == total:
                for i, (m, values) in enumerate(zip(members, per_member)):
                    checkpoint.save(m.run_dir, done, carry_of(carries, i), m.config,
                                    {"iteration": done, "wall_s": wall, "updates": int(values["updates_done"])})
    finally:
        progress.close()
        for log_ in logs:
            log_.close()
        if profiling:
            jax.profiler.stop_trace()
    for m in members:
        title = f"{m.config.algo}" + (f" q={m.config.q:g}" if m.config.algo == "tac" else "") + \
            f", seed {m.config.seed}"
        plot_learning_curve(m.run_dir / "metrics.csv", m.run_dir / "learning_curve.png", title)
    log.info("done: %d iterations, %d updates, %.0f s; checkpoints, metrics.csv, learning_curve.png in %s",
             total, int(per_member[0]["updates_done"]) if per_member else 0, wall, names)
    return 0
