"""PointNet++ (set abstraction) encoder in Flax, pure JAX, with validity masks.

Faithful to the ops GA-DDPG uses (`ga_ddpg.md` §6.1, liruiw/Pointnet2_PyTorch): farthest-point sampling, ball
query returning the first k points within the radius (in index order) padded with the first hit, grouping with
relative xyz prepended to the point features, shared MLPs, max-pooling, a group-all layer and an FC head.

Differences, on purpose: LayerNorm instead of BatchNorm (it normalises each sample on its own, so acting and
learning — including the TD target — see the same function; GA-DDPG runs BatchNorm in train mode even there), and
masks: an invalid point is never sampled as a centre (unless no point is valid), never grouped, never pooled, so
its coordinates cannot change the output.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class SetAbstraction:
    """One SA layer: `num_centres` FPS centres, ball radius (m), samples per ball, shared-MLP widths."""

    num_centres: int
    radius: float
    num_samples: int
    widths: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class PointNetConfig:
    sa1: SetAbstraction
    sa2: SetAbstraction
    global_widths: tuple[int, ...]  # group-all layer
    fc_widths: tuple[int, ...]  # head after the global max-pool; the last width is the feature size
    # LayerNorm in the point-wise MLPs of SA1 and SA2 (the FC head always has it). On a CPU their backward pass
    # costs more than the layers themselves (XLA materialises the broadcast scale per grouped point), so the cpu
    # preset leaves it out there; the group-all layer and the head keep it.
    point_norm: bool = True
    # Scale-free coordinates (a change beyond GA-DDPG, whose BatchNorm makes its inputs' scale irrelevant): the
    # relative xyz of each ball divided by the ball's radius, the absolute xyz taken about the cloud's centroid
    # and divided by CLOUD_SCALE, and the centroid (divided likewise) appended to the pooled feature. Without it
    # the relative xyz that carry local shape enter SA1 at +-0.02, an order below the absolute xyz beside them.
    normalise: bool = False
    # How SA2's point-wise MLP meets its balls; both give the same function (`sa2_uses_pairs`). SA2's points are
    # SA1's M1 centres, so a ball of K2 > M1 samples (the paper preset's 128 over 32 centres) repeats rows, which
    # max-pooling ignores. "pairs" runs the MLP once on every (SA2 centre, SA1 centre) pair and pools over the
    # pairs that the ball holds: M1 / K2 of the rows, and its first layer splits into a term per SA1 centre and
    # one per SA2 centre, since it is linear in [relative xyz, feature]. "balls" gathers K2 samples per ball, as
    # GA-DDPG does. None: pairs when M1 < K2.
    sa2_layout: str | None = None
    # The point-wise and group-all MLPs' matrix products and activations (`PRECISIONS`): "fp32", or "bf16" for
    # bfloat16 (parameters, LayerNorm statistics, the pooled features and everything after them stay float32).
    precision: str = "fp32"

    def __post_init__(self):
        if self.sa2_layout not in (None, "pairs", "balls"):
            raise ValueError(f"sa2_layout must be None, pairs or balls; got {self.sa2_layout!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}; got {self.precision!r}")

    @property
    def feature_size(self) -> int:
        return self.fc_widths[-1]

    @property
    def sa2_uses_pairs(self) -> bool:
        if self.sa2_layout is None:
            return self.sa1.num_centres < self.sa2.num_samples
        return self.sa2_layout == "pairs"


PRECISIONS = {"fp32": jnp.float32, "bf16": jnp.bfloat16}  # name -> compute dtype of the encoder's MLPs


PRESETS = {
    # GA-DDPG's encoder (rl_pointnet_model_spec.yaml).
    "paper": PointNetConfig(
        sa1=SetAbstraction(32, 0.02, 64, (64, 64, 128)),
        sa2=SetAbstraction(32, 0.04, 128, (128, 128, 256)),
        global_widths=(256, 256, 512),
        fc_widths=(1024, 512),
    ),
    # The same structure, smaller, for CPU training (chosen by `python -m gatac_jax.bench update`, see
    # docs/benchmarks.md): 16 then 8 centres, 16 samples per ball, two layers per MLP. SA2 groups SA1's 16 centres,
    # so more samples would only repeat them (GA-DDPG's 128 samples over 32 centres repeat each ~4 times).
    "cpu": PointNetConfig(
        sa1=SetAbstraction(16, 0.02, 16, (16, 32)),
        sa2=SetAbstraction(8, 0.04, 16, (32, 64)),
        global_widths=(64, 128),
        fc_widths=(128,),
        point_norm=False,
    ),
}


CLOUD_SCALE = 0.1  # m: the size of an object's cloud, the unit of the normalised absolute coordinates


def cloud_centroid(xyz: jax.Array, valid: jax.Array) -> jax.Array:
    """Mean of the valid points of clouds xyz (B, N, 3) with valid (B, N): (B, 3) m, zeros for an empty cloud."""
    w = valid.astype(xyz.dtype)[..., None]
    return jnp.sum(xyz * w, axis=-2) / jnp.maximum(jnp.sum(w, axis=-2), 1.0)


def first_argmax(x: jax.Array) -> jax.Array:
    """Index of the first maximum along the last axis, as int32.

    Same result as `jnp.argmax`, written as two plain reductions: XLA's CPU backend lowers argmax to a variadic
    (value, index) reduction that does not vectorise, and FPS calls it once per centre."""
    n = x.shape[-1]
    top = jnp.max(x, axis=-1, keepdims=True)
    return jnp.min(jnp.where(x == top, jnp.arange(n), n), axis=-1).astype(jnp.int32)


def farthest_point_sample(xyz: jax.Array, valid: jax.Array, num: int) -> jax.Array:
    """Indices (num,) of `num` farthest-point samples of one cloud xyz (N, 3) among its valid (N,) points.

    Starts from the first valid point (the original starts from point 0). With fewer valid points than `num`,
    valid points repeat; with none, index 0 repeats (its output is masked downstream).
    """
    coords = xyz.T  # (3, N): each distance update is then three contiguous vector operations
    first = first_argmax(valid.astype(jnp.int32))
    min_dist = jnp.where(valid, jnp.inf, -jnp.inf)

    def body(i, carry):
        idx, min_dist, last = carry
        d = jnp.sum((coords - coords[:, last][:, None]) ** 2, axis=0)
        min_dist = jnp.where(valid, jnp.minimum(min_dist, d), -jnp.inf)
        nxt = first_argmax(min_dist)
        return idx.at[i].set(nxt), min_dist, nxt

    idx = jnp.zeros(num, jnp.int32).at[0].set(first)
    idx, _, _ = jax.lax.fori_loop(1, num, body, (idx, min_dist, first))
    return jax.lax.stop_gradient(idx)


def ball_query(xyz: jax.Array, valid: jax.Array, centres: jax.Array, radius: float,
               num_samples: int) -> tuple[jax.Array, jax.Array]:
    """For each centre (M, 3): the first `num_samples` valid points of xyz (N, 3) within `radius`, in index order,
    padded with the first hit. Returns (indices (M, k), valid (M, k): False where a ball is empty).

    Squared distances come from one small matrix product, |c|^2 + |x|^2 - 2 c.x, on coordinates centred on the
    cloud's mean (so that rounding stays far below radius^2); the j-th hit of a ball is found by binary search in
    the running count of hits. Both are several times faster on a CPU than pairwise differences and a top-k.
    """
    n = xyz.shape[0]
    mid = jnp.mean(xyz, axis=0)
    x, c = xyz - mid, centres - mid
    d2 = jnp.sum(c**2, axis=-1)[:, None] + jnp.sum(x**2, axis=-1)[None, :] - 2.0 * c @ x.T  # (M, N)
    within = (d2 < radius**2) & valid[None, :]
    hits = jnp.cumsum(within.astype(jnp.int32), axis=-1)  # (M, N): hits among points 0..i
    count = hits[:, -1:]
    k = min(num_samples, n)
    slot = jnp.arange(k)
    # The (j+1)-th hit is the first index whose running count reaches j + 1.
    idx = jax.vmap(lambda h: jnp.searchsorted(h, slot + 1, side="left", method="scan_unrolled"))(hits)
    idx = jnp.minimum(idx, n - 1)  # an empty ball's search runs off the end; it is masked out anyway
    idx = jnp.where(slot[None, :] < count, idx, idx[:, :1]).astype(jnp.int32)
    if k < num_samples:  # tiny clouds: repeat the first hit up to the requested sample count
        idx = jnp.concatenate([idx, jnp.repeat(idx[:, :1], num_samples - k, axis=1)], axis=1)
    return jax.lax.stop_gradient(idx), jnp.broadcast_to(count > 0, idx.shape)


def ball_members(balls: jax.Array, ok: jax.Array, num_points: int) -> jax.Array:
    """Which of `num_points` points each ball holds: balls (B, M, K) point indices with ok (B, M, K) -> (B, M, P)
    bool. Max-pooling over a ball's members equals max-pooling over its K samples, repeats and all."""
    hit = (balls[..., None] == jnp.arange(num_points)) & ok[..., None]  # (B, M, K, P)
    return jnp.any(hit, axis=2)


def masked_max(h: jax.Array, mask: jax.Array, axis: int) -> jax.Array:
    """Max over `axis` of h where mask (h.shape without the channel axis); 0 where nothing is valid."""
    m = mask[..., None]
    out = jnp.max(jnp.where(m, h, -jnp.inf), axis=axis)
    return jnp.where(jnp.any(m, axis=axis), out, 0.0)


class SharedMLP(nn.Module):
    """Point-wise Dense -> LayerNorm -> ReLU layers on the last axis (Dense with bias -> ReLU without `norm`),
    computed in `dtype`; the output is in `dtype` too.

    Called as `mlp(x)` on rows x (..., C), or as `mlp(points=p, centres=c, scale=s)` on every pair of a point
    p (B, P, 3 + F) [xyz, feature] and a centre c (B, M, 3): the rows [(p_xyz - c) * s, p_feature] (B, M, P, 3 + F)
    without building them, since the first layer is linear in its input (its kernel K gives p K - [c s, 0] K).
    """

    widths: tuple[int, ...]
    norm: bool = True
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x=None, *, points=None, centres=None, scale=1.0):
        layers = [(nn.Dense(w, use_bias=not self.norm, dtype=self.dtype),
                   nn.LayerNorm(dtype=self.dtype) if self.norm else None) for w in self.widths]
        (first, _) = layers[0]
        if x is None:
            scaled = jnp.concatenate([points[..., :3] * scale, points[..., 3:]], axis=-1)
            per_point = first(scaled)  # (B, P, W), with the bias when there is one
            kernel = first.variables["params"]["kernel"][:3].astype(self.dtype)
            per_centre = (centres * scale).astype(self.dtype) @ kernel  # (B, M, W)
            x = per_point[:, None, :, :] - per_centre[:, :, None, :]
        else:
            x = first(x)
        for i, (dense, norm) in enumerate(layers):
            if i:
                x = dense(x)
            x = nn.relu(norm(x) if norm is not None else x)
        return x


class Groups(NamedTuple):
    """The index part of both SA layers, for a batch of B clouds. It depends on the points alone, so one
    computation serves every encoder pass over the same clouds (`group_indices`).

    centres1 (B, M1) indices into the N points; balls1 (B, M1, K1) indices into the N points; ok1 (B, M1, K1)
    False for an empty ball; centres2 (B, M2) indices into the M1 centres; balls2 (B, M2, K2) and ok2 likewise.
    """

    centres1: jax.Array
    balls1: jax.Array
    ok1: jax.Array
    centres2: jax.Array
    balls2: jax.Array
    ok2: jax.Array


def _layer_indices(layer: SetAbstraction, xyz: jax.Array, valid: jax.Array):
    """One cloud, one layer: (centre indices (M,), ball indices (M, K), ball ok (M, K))."""
    centres = farthest_point_sample(xyz, valid, layer.num_centres)
    balls, ok = ball_query(xyz, valid, xyz[centres], layer.radius, layer.num_samples)
    return centres, balls, ok


def group_indices(config: PointNetConfig, xyz: jax.Array, valid: jax.Array) -> Groups:
    """FPS and ball queries of both SA layers for clouds xyz (B, N, 3) with valid (B, N).

    It costs ~20 ms at B = 128 on a 2-core CPU (cpu preset; 85 ms before the faster FPS and ball query), and an
    update runs the encoders five times over two sets of clouds (s and s'): so it is computed once per set, or
    stored with the replay rows (`agent.grouping_rows`), and passed in."""

    def one(xyz, valid):
        c1, b1, ok1 = _layer_indices(config.sa1, xyz, valid)
        c2, b2, ok2 = _layer_indices(config.sa2, xyz[c1], valid[c1])
        return Groups(c1, b1, ok1, c2, b2, ok2)

    return jax.lax.stop_gradient(jax.vmap(one)(xyz, valid))


class Centres(NamedTuple):
    """SA1's centres of a batch of B clouds, for heads that predict per centre (`PointNet2(..., centres=True)`):
    xyz (B, M1, 3) hand frame m, features (B, M1, C1) the pooled local features of each ball, valid (B, M1);
    context (B, M1, C2) SA2's features interpolated at each centre (`interpolate_features`); moments (B, M1, 9) the
    ball's first and second moments (`ball_moments`). A head that does not read the last two costs nothing for
    them under jit (dead code)."""

    xyz: jax.Array
    features: jax.Array
    valid: jax.Array
    context: jax.Array
    moments: jax.Array


def _take(values: jax.Array, idx: jax.Array) -> jax.Array:
    """Per-cloud gather: values (B, N, ...) at idx (B, ...) -> (B, ..., ...)."""
    return jax.vmap(lambda v, i: v[i])(values, idx)


def interpolate_features(xyz: jax.Array, source_xyz: jax.Array, source_features: jax.Array,
                         source_valid: jax.Array, k: int = 3) -> jax.Array:
    """PointNet++'s feature propagation: at points xyz (B, M, 3), the inverse-distance weighted mean of the
    features (B, S, C) of the k nearest valid sources (source_xyz (B, S, 3), source_valid (B, S)). Returns
    (B, M, C); zeros where no source is valid. A point on a source takes that source's feature."""
    d = jnp.linalg.norm(xyz[:, :, None, :] - source_xyz[:, None, :, :], axis=-1)  # (B, M, S)
    d = jnp.where(source_valid[:, None, :], d, jnp.inf)
    neg, idx = jax.lax.top_k(-d, min(k, d.shape[-1]))  # the k nearest
    w = jnp.where(jnp.isfinite(neg), 1.0 / (1e-6 - neg), 0.0)  # 1e-6 m: a source at the point dominates
    w = w / jnp.maximum(jnp.sum(w, axis=-1, keepdims=True), 1e-12)
    near = _take(source_features, idx)  # (B, M, k, C)
    return jnp.sum(w[..., None] * near, axis=2)


def ball_moments(rel: jax.Array, ok: jax.Array) -> jax.Array:
    """The local shape of balls: rel (B, M, K, 3) the grouped points relative to their centre, in units of the
    ball's radius, ok (B, M, K). Returns (B, M, 9): the mean offset (3) and the covariance about it (xx, yy, zz,
    xy, xz, yz), zeros for an empty ball. The ball query pads a ball of fewer than K points with its first hit,
    which weighs that point a little more. Why: the surface's orientation is the covariance's least axis, which
    max-pooled point-wise layers of width 16-32 only approximate (docs/results.md)."""
    w = ok.astype(rel.dtype)[..., None]
    count = jnp.maximum(jnp.sum(w, axis=2), 1.0)  # (B, M, 1)
    mean = jnp.sum(rel * w, axis=2) / count
    d = (rel - mean[:, :, None, :]) * w
    cov = jnp.einsum("bmki,bmkj->bmij", d, d) / count[..., None]
    i, j = jnp.array([0, 1, 2, 0, 0, 1]), jnp.array([0, 1, 2, 1, 2, 2])
    return jnp.concatenate([mean, cov[..., i, j]], axis=-1)


class PointNet2(nn.Module):
    """Encodes a batch of clouds: xyz (B, N, 3) m, features (B, N, C), valid (B, N) -> (B, feature_size).

    `groups` (from `group_indices` on the same xyz and valid) skips recomputing the grouping. `shared` (B, S) are
    features common to every point of a cloud (the critic's action): the result equals passing them broadcast as
    per-point features, but they are appended after the grouping gather, so no gradient is scattered back through
    a (B, N, S) copy (on a CPU that scatter made a large part of the backward pass). With `centres` it returns
    (feature (B, feature_size), `Centres`): SA1's centres with their local features.
    """

    config: PointNetConfig

    @nn.compact
    def __call__(self, xyz, features, valid, groups: Groups | None = None, shared: jax.Array | None = None,
                 centres: bool = False):
        cfg = self.config
        g = group_indices(cfg, xyz, valid) if groups is None else groups
        # The grouping above is in metres; `normalise` rescales only the features (an isometry and a scale, so
        # the grouping is the same).
        if cfg.normalise:
            centroid = cloud_centroid(xyz, valid)
            pos = (xyz - centroid[:, None, :]) / CLOUD_SCALE
            rel_scale1, rel_scale2 = CLOUD_SCALE / cfg.sa1.radius, CLOUD_SCALE / cfg.sa2.radius
        else:
            pos, rel_scale1, rel_scale2 = xyz, 1.0, 1.0
        feats = jnp.concatenate([pos, features], axis=-1)  # absolute xyz is a feature too, as in GA-DDPG

        def grouped(points, point_feats, centres, balls, rel_scale):
            centre_xyz = _take(points, centres)  # (B, M, 3)
            rel = (_take(points, balls) - centre_xyz[:, :, None, :]) * rel_scale  # (B, M, K, 3)
            return centre_xyz, jnp.concatenate([rel, _take(point_feats, balls)], axis=-1)

        dtype = PRECISIONS[cfg.precision]

        def pooled(h, mask, axis):  # back to float32 once the grouped rows are reduced
            return masked_max(h, mask, axis).astype(jnp.float32)

        c1, g1 = grouped(pos, feats, g.centres1, g.balls1, rel_scale1)
        if shared is not None:
            g1 = jnp.concatenate([g1, jnp.broadcast_to(shared[:, None, None, :], g1.shape[:3] + shared.shape[-1:])],
                                 axis=-1)
        f1 = pooled(SharedMLP(cfg.sa1.widths, cfg.point_norm, dtype, name="sa1")(g1), g.ok1, axis=2)  # (B, M1, C1)
        v1 = _take(valid, g.centres1)
        sa2 = SharedMLP(cfg.sa2.widths, cfg.point_norm, dtype, name="sa2")
        if cfg.sa2_uses_pairs:
            c2 = _take(c1, g.centres2)
            h2 = sa2(points=jnp.concatenate([c1, f1], axis=-1), centres=c2, scale=rel_scale2)  # (B, M2, M1, C2)
            f2 = pooled(h2, ball_members(g.balls2, g.ok2, c1.shape[1]), axis=2)  # (B, M2, C2)
        else:
            c2, g2 = grouped(c1, f1, g.centres2, g.balls2, rel_scale2)
            f2 = pooled(sa2(g2), g.ok2, axis=2)  # (B, M2, C2)
        v2 = _take(v1, g.centres2)
        g3 = SharedMLP(cfg.global_widths, dtype=dtype, name="sa3")(jnp.concatenate([c2, f2], axis=-1))
        h = pooled(g3, v2, axis=1)  # (B, C3)
        if cfg.normalise:  # where the cloud is, which the centred coordinates no longer say
            h = jnp.concatenate([h, centroid / CLOUD_SCALE], axis=-1)
        for i, w in enumerate(cfg.fc_widths):
            h = nn.relu(nn.LayerNorm(name=f"fc{i}_norm")(nn.Dense(w, name=f"fc{i}")(h)))
        if centres:
            xyz1 = _take(xyz, g.centres1)
            # The grouped relative xyz, in ball radii: `normalise` scaled them so already, else they are in metres.
            rel1 = g1[..., :3] / (1.0 if cfg.normalise else cfg.sa1.radius)
            context = interpolate_features(xyz1, _take(xyz1, g.centres2), f2, v2)
            return h, Centres(xyz1, f1, v1, context, ball_moments(rel1, g.ok1))
        return h
