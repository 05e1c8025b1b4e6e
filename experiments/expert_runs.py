"""What the expert-episode scripts share (`slot_vs_alone.py`, `expert_failures.py`): an object set loaded with
one `error:` line on bad input, the gate's expert episodes (no camera, no DART) as one jitted batch program, a
spread sample of the set's objects, and a list of episodes run through that program in fixed-size batches."""

from __future__ import annotations

import sys

import numpy as np


def load_set(objects: str, scale: float | None):
    """`library.load(objects, scale)`, or None after printing the `error:` line of a bad set."""
    from gatac_jax.objects import library
    from gatac_jax.objects.mesh_import import MeshImportError

    try:
        return library.load(objects, scale)
    except (MeshImportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return None


def episodes_program(objects, poses, valid):
    """jit((keys (B, 2), ids (B,) int32) -> `expert_episodes` outputs) for an env of `objects` with grasp sets
    `poses` (K, G, 4, 4) / `valid` (K, G), as the gate runs it: no camera, no DART."""
    import jax

    from gatac_jax.config import EnvConfig
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.expert.episodes import DartConfig, expert_episodes
    from gatac_jax.expert.policy import Expert

    env = GraspEnv(objects, EnvConfig(camera=None))
    expert = Expert(env, poses, valid)
    return jax.jit(lambda keys, ids: expert_episodes(env, expert, keys, ids, DartConfig()))


def spread(num_objects: int, start: int, stride: int, count: int) -> list[int]:
    """Object indices start, start + stride, ... below `num_objects`, at most `count` of them."""
    return list(range(start, num_objects, stride))[:count]


def run_all(program, keys, ids, batch: int) -> dict[str, np.ndarray]:
    """`program`'s outputs (numpy, leading axis N) for the episodes with reset keys (N, 2) and object ids (N,),
    run in batches of `batch` (the last one padded with copies of the first episode, which are dropped)."""
    import jax
    import jax.numpy as jnp

    n = len(ids)
    pad = (-n) % batch
    keys = jnp.concatenate([keys, jnp.repeat(keys[:1], pad, axis=0)])
    ids = np.concatenate([ids, np.repeat(ids[:1], pad)])
    parts = [jax.device_get(program(keys[s:s + batch], jnp.asarray(ids[s:s + batch], jnp.int32)))
             for s in range(0, n + pad, batch)]
    return {k: np.concatenate([part[k] for part in parts])[:n] for k in parts[0]}
