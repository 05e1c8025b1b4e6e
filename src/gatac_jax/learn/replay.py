"""On-device ring-buffer replay with compact point storage (jittable `add` and `sample`).

Each row is one transition: the observation and the next observation (points as float16 in the hand frame,
validity masks as bool), actions, labels and flags (see `losses.py` for the field meanings). Storing the next
observation explicitly doubles the point storage but keeps a row self-contained, which is what lets a batch of
environments that finish at different times write rows independently.

Bytes per transition at N = 1024 points: 2 x (1024 x 3 x 2 B + 1024 B) = 14,336 B of points and masks, plus
~124 B of scalars and vectors: about 14.5 KB (`transition_bytes`). The cpu preset also stores both clouds' PointNet++
grouping (int16 indices and flags, 2 x 1,200 B: 16.8 KB a row), since recomputing it dominated a CPU update. 24 GiB of host memory hold ~1.7M transitions,
80 GB of GPU memory ~5.5M (before anything else uses it); GA-DDPG keeps 2 x 500k.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.learn.networks import ACTION_DIM, GOAL_DIM
from gatac_jax.learn.pointnet2 import PointNetConfig


def group_spec(encoder: PointNetConfig) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Row fields of one cloud's stored PointNet++ grouping (`pointnet2.Groups`, one cloud): `groups_<field>`."""
    m1, k1, m2, k2 = (encoder.sa1.num_centres, encoder.sa1.num_samples, encoder.sa2.num_centres,
                      encoder.sa2.num_samples)
    return {"groups_centres1": ((m1,), jnp.int16), "groups_balls1": ((m1, k1), jnp.int16),
            "groups_ok1": ((m1, k1), jnp.bool_), "groups_centres2": ((m2,), jnp.int16),
            "groups_balls2": ((m2, k2), jnp.int16), "groups_ok2": ((m2, k2), jnp.bool_)}


# The row's object and its pose in the hand frame [qw, qx, qy, qz, tx, ty, tz]: with the grasp sets, the grasps of
# a set-valued goal target (`losses.goal_set_points`).
OBJECT_FIELDS = {"object_id": ((), jnp.int32), "object_pose": ((7,), jnp.float32)}


def transition_spec(num_points: int, encoder: PointNetConfig | None = None, objects: bool = False
                    ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Field name -> (per-row shape, storage dtype). With `encoder`, each row also stores the grouping of both
    clouds (FPS and ball-query indices): it depends on the points alone, so the update need not recompute it.
    With `objects`, it also stores `OBJECT_FIELDS` (32 B)."""
    obs = {"points": ((num_points, 3), jnp.float16), "valid": ((num_points,), jnp.bool_),
           "remaining": ((), jnp.float32)}
    if encoder is not None:
        obs.update(group_spec(encoder))
    spec = dict(obs)
    spec.update({"next_" + k: v for k, v in obs.items()})
    spec.update({
        "action": ((ACTION_DIM,), jnp.float32), "expert_action": ((ACTION_DIM,), jnp.float32),
        "goal": ((GOAL_DIM,), jnp.float32), "reward": ((), jnp.float32), "terminal": ((), jnp.float32),
        "expert": ((), jnp.bool_), "expert_episode": ((), jnp.bool_), "dart": ((), jnp.bool_),
        "success": ((), jnp.bool_),
    })
    if objects:
        spec.update(OBJECT_FIELDS)
    return spec


def transition_bytes(num_points: int, encoder: PointNetConfig | None = None, objects: bool = False) -> int:
    return sum(int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
               for shape, dtype in transition_spec(num_points, encoder, objects).values())


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Replay:
    """data: field -> (capacity, ...) arrays; insert: next row to write; size: rows filled (<= capacity)."""

    data: dict[str, jax.Array]
    insert: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return next(iter(self.data.values())).shape[0]


def init(capacity: int, num_points: int, encoder: PointNetConfig | None = None, objects: bool = False) -> Replay:
    """An empty buffer; with `encoder`, rows also hold both clouds' grouping, with `objects` the row's object
    (`transition_spec`)."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be >= 1, got {capacity}")
    spec = transition_spec(num_points, encoder, objects)
    data = {k: jnp.zeros((capacity,) + shape, dtype) for k, (shape, dtype) in spec.items()}
    return Replay(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def add(replay: Replay, rows: dict[str, jax.Array], mask: jax.Array | None = None) -> Replay:
    """Writes the rows (leading axis R) where mask (R,) is True, in order, wrapping around the ring."""
    first = jax.tree.leaves(rows)[0]
    num = first.shape[0]
    mask = jnp.ones(num, bool) if mask is None else mask
    offsets = jnp.cumsum(mask) - 1
    slots = jnp.where(mask, (replay.insert + offsets) % replay.capacity, replay.capacity)  # OOB -> dropped
    data = {k: v.at[slots].set(rows[k].astype(v.dtype), mode="drop") for k, v in replay.data.items()}
    written = jnp.sum(mask).astype(jnp.int32)
    return Replay(data, (replay.insert + written) % replay.capacity,
                  jnp.minimum(replay.size + written, replay.capacity))


def sample(replay: Replay, key: jax.Array, batch_size: int) -> dict[str, jax.Array]:
    """Uniform rows with replacement, points back in float32. An empty buffer returns row 0 (zeros)."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(replay.size, 1))
    return {k: (v[idx].astype(jnp.float32) if v.dtype == jnp.float16 else v[idx]) for k, v in replay.data.items()}


def sample_mixture(expert: Replay, online: Replay, key: jax.Array, batch_size: int) -> dict[str, jax.Array]:
    """GA-DDPG's batch: half from the expert buffer, half from the online buffer (all expert while online is empty)."""
    k_e, k_o, k_f = jax.random.split(key, 3)
    half = batch_size // 2
    from_expert = sample(expert, k_e, batch_size - half)
    from_online = sample(online, k_o, half)
    fallback = sample(expert, k_f, half)
    from_online = jax.tree.map(lambda o, f: jnp.where(online.size > 0, o, f), from_online, fallback)
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), from_expert, from_online)
