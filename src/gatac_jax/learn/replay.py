"""On-device ring-buffer replay with compact point storage (jittable `add` and `sample`), in two layouts that
sample the same batches.

Each row is one transition: the observation and the next observation (points as float16 in the hand frame,
validity masks as bool), actions, labels and flags (see `losses.py` for the field meanings). `sample` returns every
`transition_spec` field, whichever layout stores them.

**copy** (`Replay`, `TrainConfig.replay_layout`'s default): every row stores its next observation as a copy,
so a row is self-contained. Bytes per transition at N = 1024 points: 2 x (1024 x 3 x 2 B + 1024 B) = 14,336 B of
points and masks, plus 96 B of scalars and vectors (+32 B with `objects`): 14,432 B, 14,464 B with objects
(`transition_bytes`). The cpu preset also stores both clouds' PointNet++ grouping (int16 indices and flags,
2 x 1,200 B: 16,832 B a row, 16,864 B with objects), since recomputing it dominated a CPU update.

**linked** (`LinkedReplay`): the clouds (points, one validity flag per cloud, the grouping if stored) live in a
table of C + F clouds beside the C transition rows. Cloud i < C is the observation of transition slot i; a
row's next observation is a reference (`next`, int32) to the cloud of the episode's next row, which the same
`add` wrote (the rows come time-major, T x B: row r's successor is row r + B, `add`'s `envs`), or, where there is
no such row (an episode's last row, a successor the mask drops, or one whose cloud differs), to one of F
"final" clouds C + j, a ring of its own (default F = C / 8, `FINALS_PER_ROW`). The validity mask is one bool
per cloud because `pointcloud.regularise` makes it so (every entry is count > 0); `sample` broadcasts it back.
Bytes per transition at N = 1024, with F = C / 8: its cloud 6,144 + 1 B, the reference 4 B, its share of the
final clouds and their owners (6,145 + 4) / 8 = 768.6 B, so 6,917.6 B of clouds (the points of one cloud alone
are 6,144 B), and the 96 B of scalars and vectors (+32 B with `objects`): 7,013.6 B, 7,045.6 B with objects (the
paper preset's rows; copy: 14,464 B, 2.05x more), 8,395.6 B with objects and the grouping (the cpu preset's;
copy: 16,864 B). 80 GB of GPU memory hold ~11.4M paper-preset transitions (copy: ~5.5M), before the networks and
the env batch take their share; GA-DDPG's 2 x 500k take 7.0 GB (copy: 14.5 GB).

A linked buffer samples exactly the copy layout's batch for the same rows, masks and key (the same slots, the
same `jax.random.randint` draw, every field bitwise; `tests/learn/test_replay.py`) as long as (a) no final cloud
is overwritten while the row that refers to it is still in the buffer (F must exceed the episodes in the buffer:
C / 8 holds episodes of 8 rows on average; the cpu preset's runs average ~22) and (b) every stored
validity mask is all-True or all-False. `LinkedReplay.lost` counts the rows that break either (the trainer logs
it as `replay_lost`); those rows' next observation (or mask) then differs from the copy layout's. All of an
episode's last rows are terminal in training (`episodes.training_episodes`), so their next observation only
enters the TD target times (1 - terminal) = 0. Both layouts assume an `add` writes at most C rows.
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


LAYOUTS = ("copy", "linked")  # TrainConfig.replay_layout
# A linked buffer's final clouds per transition slot (`init`'s default F = C / 8).
FINALS_PER_ROW = 8


def cloud_spec(num_points: int, encoder: PointNetConfig | None = None
               ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """A linked buffer's fields of one cloud: points, one validity flag, the grouping with `encoder`."""
    spec = {"points": ((num_points, 3), jnp.float16), "valid": ((), jnp.bool_)}
    if encoder is not None:
        spec.update(group_spec(encoder))
    return spec


def linked_row_spec(num_points: int, encoder: PointNetConfig | None = None, objects: bool = False
                    ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """A linked buffer's per-transition fields: `transition_spec` without both clouds, with `next`, the cloud index
    of the next observation."""
    clouds = cloud_spec(num_points, encoder)
    spec = {k: v for k, v in transition_spec(num_points, encoder, objects).items()
            if k not in clouds and k.removeprefix("next_") not in clouds}
    spec["next"] = ((), jnp.int32)
    return spec


def default_finals(capacity: int) -> int:
    """F, a linked buffer's final clouds, for C = capacity transitions."""
    return max(1, capacity // FINALS_PER_ROW)


def _bytes(spec: dict[str, tuple[tuple[int, ...], np.dtype]]) -> int:
    return sum(int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize for shape, dtype in spec.values())


def transition_bytes(num_points: int, encoder: PointNetConfig | None = None, objects: bool = False,
                     layout: str = "copy") -> float:
    """Bytes per transition of a full buffer: a copy row's; a linked row, its cloud and its share (1 / 8) of the
    final clouds and their bookkeeping (an int32 each)."""
    if layout == "copy":
        return _bytes(transition_spec(num_points, encoder, objects))
    cloud = _bytes(cloud_spec(num_points, encoder))
    return _bytes(linked_row_spec(num_points, encoder, objects)) + cloud + (cloud + 4) / FINALS_PER_ROW


def buffer_bytes(replay: "Replay | LinkedReplay") -> int:
    """Bytes of every array of a buffer (one member's)."""
    return sum(int(np.prod(leaf.shape, dtype=np.int64)) * np.dtype(leaf.dtype).itemsize for leaf in jax.tree.leaves(replay))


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


def init(capacity: int, num_points: int, encoder: PointNetConfig | None = None, objects: bool = False,
         layout: str = "copy", finals: int | None = None) -> "Replay | LinkedReplay":
    """An empty buffer of `layout` (`LAYOUTS`; linked: with `finals` final clouds, default `default_finals`); with
    `encoder`, rows also hold both clouds' grouping, with `objects` the row's object (`transition_spec`)."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be >= 1, got {capacity}")
    if layout == "linked":
        return _init_linked(capacity, num_points, encoder, objects, finals)
    if layout != "copy":
        raise ValueError(f"replay layout must be one of {LAYOUTS}, got {layout!r}")
    spec = transition_spec(num_points, encoder, objects)
    data = {k: jnp.zeros((capacity,) + shape, dtype) for k, (shape, dtype) in spec.items()}
    return Replay(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def add(replay: "Replay | LinkedReplay", rows: dict[str, jax.Array], mask: jax.Array | None = None,
        envs: int | None = None) -> "Replay | LinkedReplay":
    """Writes the rows (leading axis R) where mask (R,) is True, in order, wrapping around the ring. A linked
    buffer needs `envs`: the rows are time-major (T x B, B = envs), so that row r + B is row r's next step."""
    if isinstance(replay, LinkedReplay):
        if envs is None:
            raise ValueError("a linked replay's add needs envs (rows are time-major, T x envs)")
        return _add_linked(replay, rows, mask, envs)
    return _add_copy(replay, rows, mask)


def _add_copy(replay: Replay, rows: dict[str, jax.Array], mask: jax.Array | None = None) -> Replay:
    first = jax.tree.leaves(rows)[0]
    num = first.shape[0]
    mask = jnp.ones(num, bool) if mask is None else mask
    offsets = jnp.cumsum(mask) - 1
    slots = jnp.where(mask, (replay.insert + offsets) % replay.capacity, replay.capacity)  # OOB -> dropped
    data = {k: v.at[slots].set(rows[k].astype(v.dtype), mode="drop") for k, v in replay.data.items()}
    written = jnp.sum(mask).astype(jnp.int32)
    return Replay(data, (replay.insert + written) % replay.capacity,
                  jnp.minimum(replay.size + written, replay.capacity))


def sample(replay: "Replay | LinkedReplay", key: jax.Array, batch_size: int) -> dict[str, jax.Array]:
    """Uniform rows with replacement, points back in float32. An empty buffer returns row 0 (zeros)."""
    if isinstance(replay, LinkedReplay):
        return _sample_linked(replay, key, batch_size)
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(replay.size, 1))
    return {k: (v[idx].astype(jnp.float32) if v.dtype == jnp.float16 else v[idx]) for k, v in replay.data.items()}


def sample_mixture(expert: "Replay | LinkedReplay", online: "Replay | LinkedReplay", key: jax.Array,
                   batch_size: int) -> dict[str, jax.Array]:
    """GA-DDPG's batch: half from the expert buffer, half from the online buffer (all expert while online is empty)."""
    k_e, k_o, k_f = jax.random.split(key, 3)
    half = batch_size // 2
    from_expert = sample(expert, k_e, batch_size - half)
    from_online = sample(online, k_o, half)
    fallback = sample(expert, k_f, half)
    from_online = jax.tree.map(lambda o, f: jnp.where(online.size > 0, o, f), from_online, fallback)
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), from_expert, from_online)



# ------------------------------------------------------------------ linked layout


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LinkedReplay:
    """The linked layout (module docstring). data: field -> (C, ...) per-transition arrays (`linked_row_spec`),
    `next` among them; clouds: field -> (C + F, ...) (`cloud_spec`): cloud i < C is slot i's observation, C + j
    final cloud j; insert, size: as `Replay`'s; final_insert: the next final cloud to write; final_owner (F,):
    the ordinal of the transition whose next observation final cloud j is (-1: none yet); written: transitions
    written so far (the next one's ordinal; int32, so 2^31 of them); lost: rows written whose sample may differ
    from the copy layout's (a final cloud overwritten while its row stayed, or a mixed validity mask)."""

    data: dict[str, jax.Array]
    clouds: dict[str, jax.Array]
    insert: jax.Array
    size: jax.Array
    final_insert: jax.Array
    final_owner: jax.Array
    written: jax.Array
    lost: jax.Array

    @property
    def capacity(self) -> int:
        return self.data["next"].shape[0]

    @property
    def finals(self) -> int:
        return self.final_owner.shape[0]


def _init_linked(capacity: int, num_points: int, encoder: PointNetConfig | None, objects: bool,
                 finals: int | None) -> LinkedReplay:
    finals = default_finals(capacity) if finals is None else finals
    if finals < 1:
        raise ValueError(f"a linked replay needs >= 1 final cloud, got {finals}")
    data = {k: jnp.zeros((capacity,) + shape, dtype)
            for k, (shape, dtype) in linked_row_spec(num_points, encoder, objects).items()}
    clouds = {k: jnp.zeros((capacity + finals,) + shape, dtype)
              for k, (shape, dtype) in cloud_spec(num_points, encoder).items()}
    zero = jnp.zeros((), jnp.int32)
    return LinkedReplay(data, clouds, zero, zero, zero, jnp.full((finals,), -1, jnp.int32), zero, zero)


def _bits(x: jax.Array) -> jax.Array:
    """x as integers to compare exactly: a float's bit pattern (NaN equals itself, -0 differs from 0)."""
    if jnp.issubdtype(x.dtype, jnp.floating):
        return jax.lax.bitcast_convert_type(x, {2: jnp.uint16, 4: jnp.uint32, 8: jnp.uint64}[x.dtype.itemsize])
    return x


def _add_linked(replay: LinkedReplay, rows: dict[str, jax.Array], mask: jax.Array | None,
                envs: int) -> LinkedReplay:
    """`add` for a linked buffer: the same slots as `_add_copy`; row r's next observation refers to row r + envs's
    cloud where that row is written too and its observation is bitwise the same, else goes into the final ring."""
    cap, fin = replay.capacity, replay.finals
    num = jax.tree.leaves(rows)[0].shape[0]
    mask = jnp.ones(num, bool) if mask is None else mask
    offsets = jnp.cumsum(mask) - 1
    slots = jnp.where(mask, (replay.insert + offsets) % cap, cap)  # OOB -> dropped, as in _add_copy
    written = jnp.sum(mask).astype(jnp.int32)

    def cloud(prefix):
        out = {}
        for k, v in replay.clouds.items():
            x = rows[prefix + k]
            out[k] = (x[:, 0] if k == "valid" else x).astype(v.dtype)
        return out

    obs, nxt = cloud(""), cloud("next_")
    uniform = (jnp.all(rows["valid"] == rows["valid"][:, :1], axis=1)
               & jnp.all(rows["next_valid"] == rows["next_valid"][:, :1], axis=1))
    succ = jnp.arange(num) + envs
    linked = mask & (succ < num)
    succ = jnp.minimum(succ, num - 1)
    linked = linked & mask[succ]
    for k in obs:
        same = _bits(obs[k][succ]) == _bits(nxt[k])
        linked = linked & jnp.all(same.reshape(num, -1), axis=1)
    final = mask & ~linked
    final_offsets = jnp.cumsum(final) - 1
    final_slots = jnp.where(final, (replay.final_insert + final_offsets) % fin, fin)
    next_ref = jnp.where(linked, slots[succ], cap + final_slots)

    data = {k: v.at[slots].set((next_ref if k == "next" else rows[k]).astype(v.dtype), mode="drop")
            for k, v in replay.data.items()}
    drop = cap + fin
    obs_at = jnp.where(mask, slots, drop)
    final_at = jnp.where(final, cap + final_slots, drop)
    clouds = {k: v.at[obs_at].set(obs[k], mode="drop").at[final_at].set(nxt[k], mode="drop")
              for k, v in replay.clouds.items()}

    # A final cloud overwritten while the row it belongs to stays in the buffer is lost to that row.
    after = replay.written + written
    owner = replay.final_owner[jnp.minimum(final_slots, fin - 1)]
    overwritten = final & (owner >= 0) & (owner >= after - cap)
    num_final = jnp.sum(final).astype(jnp.int32)
    lost = (jnp.sum(overwritten) + jnp.maximum(num_final - fin, 0) + jnp.sum(mask & ~uniform)).astype(jnp.int32)
    final_owner = replay.final_owner.at[final_slots].set(replay.written + offsets.astype(jnp.int32), mode="drop")
    return LinkedReplay(data, clouds, (replay.insert + written) % cap, jnp.minimum(replay.size + written, cap),
                        (replay.final_insert + num_final) % fin, final_owner, after, replay.lost + lost)


def _sample_linked(replay: LinkedReplay, key: jax.Array, batch_size: int) -> dict[str, jax.Array]:
    """`sample` for a linked buffer: the copy layout's draw of slots, both clouds gathered by reference."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(replay.size, 1))
    out = {k: v[idx] for k, v in replay.data.items() if k != "next"}
    num_points = replay.clouds["points"].shape[1]
    for prefix, at in (("", idx), ("next_", replay.data["next"][idx])):
        for k, v in replay.clouds.items():
            x = v[at]
            if k == "points":
                x = x.astype(jnp.float32)
            elif k == "valid":
                x = jnp.broadcast_to(x[:, None], (batch_size, num_points))
            out[prefix + k] = x
    return out
