"""PointNet++ ops against plain numpy references; masks; encoder shapes; the SA2 layouts and precisions."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.learn import pointnet2
from gatac_jax.learn.pointnet2 import PointNet2, PointNetConfig, SetAbstraction

TINY = PointNetConfig(SetAbstraction(8, 0.05, 16, (16,)), SetAbstraction(8, 0.1, 8, (16,)), (32,), (32,))


def numpy_fps(xyz, valid, num):
    idx = [int(np.argmax(valid))]
    dist = np.where(valid, np.inf, -np.inf)
    for _ in range(1, num):
        d = ((xyz - xyz[idx[-1]]) ** 2).sum(-1)
        dist = np.where(valid, np.minimum(dist, d), -np.inf)
        idx.append(int(np.argmax(dist)))
    return np.array(idx)


def test_farthest_point_sampling_matches_reference_and_skips_invalid():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(200, 3)).astype(np.float32)
    valid = rng.uniform(size=200) > 0.3
    idx = np.asarray(pointnet2.farthest_point_sample(jnp.asarray(xyz), jnp.asarray(valid), 16))
    np.testing.assert_array_equal(idx, numpy_fps(xyz, valid, 16))
    assert valid[idx].all()
    assert len(set(idx.tolist())) == 16


def test_ball_query_takes_first_hits_in_index_order_and_pads_with_the_first():
    xyz = jnp.array([[0.0, 0, 0], [5, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.015, 0, 0], [0.0, 0.01, 0]])
    valid = jnp.array([True, True, True, True, False, True])
    centres = jnp.array([[0.0, 0, 0], [5.0, 0, 0], [9.0, 9, 9]])
    idx, ok = pointnet2.ball_query(xyz, valid, centres, radius=0.025, num_samples=4)
    np.testing.assert_array_equal(np.asarray(idx[0]), [0, 2, 3, 5])  # point 4 is invalid
    np.testing.assert_array_equal(np.asarray(idx[1]), [1, 1, 1, 1])  # one hit, padded with it
    assert bool(ok[0].all()) and bool(ok[1].all()) and not bool(ok[2].any())  # an empty ball is masked


def numpy_ball_query(xyz, valid, centres, radius, k):
    """Per centre: the first k valid points within radius in index order, padded with the first; None if empty."""
    out = []
    for c in centres:
        hits = np.flatnonzero((((xyz - c) ** 2).sum(-1) < radius**2) & valid)
        out.append(None if len(hits) == 0 else np.concatenate([hits[:k], np.full(max(0, k - len(hits)), hits[0])]))
    return out


def test_ball_query_matches_reference_on_hand_frame_clouds():
    """A cloud the size and place of a real observation (~0.3 m in front of the hand), with invalid points and
    centres off the points: every ball equals the brute-force first-k-in-index-order answer."""
    rng = np.random.default_rng(1)
    xyz = (rng.uniform(-0.05, 0.05, size=(1024, 3)) + [0.0, 0.02, 0.3]).astype(np.float32)
    valid = rng.uniform(size=1024) > 0.2
    centres = np.concatenate([xyz[rng.choice(1024, 24, replace=False)] + rng.normal(0, 0.01, size=(24, 3)),
                              [[0.0, 0.0, 0.0]]]).astype(np.float32)  # the last ball is empty
    idx, ok = pointnet2.ball_query(jnp.asarray(xyz), jnp.asarray(valid), jnp.asarray(centres), 0.02, 16)
    idx, ok = np.asarray(idx), np.asarray(ok)
    reference = numpy_ball_query(xyz, valid, centres, 0.02, 16)
    assert reference[-1] is None and sum(r is not None and len(set(r)) < 16 for r in reference) > 0  # both cases
    for i, ref in enumerate(reference):
        if ref is None:
            assert not ok[i].any()
        else:
            assert ok[i].all()
            np.testing.assert_array_equal(idx[i], ref)


def test_invalid_points_never_change_the_encoding(batch):
    model = PointNet2(TINY)
    xyz, valid = batch["points"][:4], batch["valid"][:4]
    feats = jnp.zeros(xyz.shape[:-1] + (0,))
    params = model.init(jax.random.PRNGKey(0), xyz, feats, valid)
    out = model.apply(params, xyz, feats, valid)
    moved = jnp.where(valid[..., None], xyz, xyz + 10.0 * jax.random.normal(jax.random.PRNGKey(1), xyz.shape))
    np.testing.assert_allclose(model.apply(params, moved, feats, valid), out, atol=1e-5)
    assert out.shape == (4, 32)
    # An empty cloud gives a finite encoding.
    empty = model.apply(params, xyz, feats, jnp.zeros_like(valid))
    assert bool(jnp.isfinite(empty).all())


def test_presets_give_their_feature_sizes(batch):
    for name, size in (("cpu", 128), ("paper", 512)):
        model = PointNet2(pointnet2.PRESETS[name])
        xyz, valid = batch["points"][:2], batch["valid"][:2]
        feats = jnp.zeros(xyz.shape[:-1] + (0,))
        out = jax.eval_shape(lambda: model.init_with_output(jax.random.PRNGKey(0), xyz, feats, valid)[0])
        assert out.shape == (2, size)


def test_precomputed_groups_give_the_same_encoding(batch):
    model = PointNet2(TINY)
    xyz, valid = batch["points"][:4], batch["valid"][:4]
    feats = jnp.ones(xyz.shape[:-1] + (2,))
    params = model.init(jax.random.PRNGKey(0), xyz, feats, valid)
    groups = pointnet2.group_indices(TINY, xyz, valid)
    assert groups.balls1.shape == (4, TINY.sa1.num_centres, TINY.sa1.num_samples)
    np.testing.assert_array_equal(model.apply(params, xyz, feats, valid, groups), model.apply(params, xyz, feats, valid))
    # Groups of other clouds change the encoding: they are really used.
    other = pointnet2.group_indices(TINY, xyz[::-1], valid[::-1])
    assert not np.allclose(model.apply(params, xyz, feats, valid, other), model.apply(params, xyz, feats, valid))


def test_shared_features_equal_the_same_features_on_every_point(batch):
    """The critic's action enters as `shared` features after grouping; that must equal giving every point the
    same channels (GA-DDPG's concatenation), with the same parameters."""
    model = PointNet2(TINY)
    xyz, valid = batch["points"][:4], batch["valid"][:4]
    shared = jax.random.normal(jax.random.PRNGKey(2), (4, 6))
    per_point = jnp.broadcast_to(shared[:, None, :], xyz.shape[:-1] + (6,))
    params = model.init(jax.random.PRNGKey(0), xyz, per_point, valid)
    none = jnp.zeros(xyz.shape[:-1] + (0,))
    np.testing.assert_allclose(model.apply(params, xyz, none, valid, shared=shared),
                               model.apply(params, xyz, per_point, valid), rtol=1e-5, atol=1e-6)


def test_interpolated_features_weigh_the_nearest_valid_sources_by_inverse_distance():
    points = jnp.array([[[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [2.0, 0.0, 0.0]]])
    sources = jnp.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.3, 0.0, 0.0]]])
    feats = jnp.array([[[1.0, 0.0], [3.0, 1.0], [100.0, 0.0], [50.0, 0.0]]])
    valid = jnp.array([[True, True, False, True]])  # source 2 is invalid: never used however near
    out = np.asarray(pointnet2.interpolate_features(points, sources, feats, valid, k=2))
    assert abs(out[0, 0, 0] - 1.0) < 1e-3  # a point on a source takes its feature
    w = np.array([1 / (1e-6 + 0.25), 1 / (1e-6 + 0.05)])  # point 1: sources 0 and 3 are its two nearest valid
    np.testing.assert_allclose(out[0, 1], (w @ np.array([[1.0, 0.0], [50.0, 0.0]])) / w.sum(), rtol=1e-5)
    w = np.array([1 / (1e-6 + 1.0), 1 / (1e-6 + 1.7)])  # point 2: sources 1 and 3
    np.testing.assert_allclose(out[0, 2], (w @ np.array([[3.0, 1.0], [50.0, 0.0]])) / w.sum(), rtol=1e-5)
    none = pointnet2.interpolate_features(points, sources, feats, jnp.zeros_like(valid))
    assert float(jnp.max(jnp.abs(none))) == 0.0


def test_ball_moments_give_the_mean_and_the_covariance_of_the_valid_points():
    rng = np.random.default_rng(0)
    rel = rng.normal(size=(2, 3, 10, 3)).astype(np.float32) * np.array([0.5, 0.2, 0.01], np.float32)
    ok = np.ones((2, 3, 10), bool)
    ok[1, 2, 6:] = False  # a ball with 6 points
    ok[0, 1] = False  # an empty ball
    out = np.asarray(pointnet2.ball_moments(jnp.asarray(rel), jnp.asarray(ok)))
    pts = rel[1, 2, :6]
    cov = np.cov(pts.T, bias=True)
    np.testing.assert_allclose(out[1, 2, :3], pts.mean(0), atol=1e-6)
    np.testing.assert_allclose(out[1, 2, 3:], cov[[0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]], atol=1e-6)
    assert np.all(out[0, 1] == 0.0)
    # A flat ball (z spread 0.01) has its least variance along z.
    assert out[0, 0, 5] < min(out[0, 0, 3], out[0, 0, 4])


def test_centres_carry_context_and_moments_that_invalid_points_never_change(batch):
    model = PointNet2(TINY)
    xyz, valid = batch["points"][:4], batch["valid"][:4]
    feats = jnp.zeros(xyz.shape[:-1] + (0,))
    params = model.init(jax.random.PRNGKey(0), xyz, feats, valid)
    _, centres = model.apply(params, xyz, feats, valid, centres=True)
    assert centres.context.shape == (4, TINY.sa1.num_centres, TINY.sa2.widths[-1])
    assert centres.moments.shape == (4, TINY.sa1.num_centres, 9)
    assert float(jnp.max(jnp.abs(centres.context))) > 0 and float(jnp.max(jnp.abs(centres.moments))) > 0
    moved = jnp.where(valid[..., None], xyz, xyz + 10.0 * jax.random.normal(jax.random.PRNGKey(1), xyz.shape))
    _, again = model.apply(params, moved, feats, valid, centres=True)
    np.testing.assert_allclose(again.context, centres.context, atol=1e-5)
    np.testing.assert_allclose(again.moments, centres.moments, atol=1e-5)


def test_ball_moments_are_in_ball_radii_with_or_without_normalise(batch):
    xyz, valid = batch["points"][:2], batch["valid"][:2]
    feats = jnp.zeros(xyz.shape[:-1] + (0,))
    moments = []
    for normalise in (False, True):
        model = PointNet2(PointNetConfig(TINY.sa1, TINY.sa2, TINY.global_widths, TINY.fc_widths, normalise=normalise))
        params = model.init(jax.random.PRNGKey(0), xyz, feats, valid)
        moments.append(model.apply(params, xyz, feats, valid, centres=True)[1].moments)
    np.testing.assert_allclose(moments[1], moments[0], atol=1e-5)
    assert float(jnp.max(jnp.abs(moments[0][..., :3]))) <= 1.0 + 1e-5  # offsets within one radius


# SA2 draws 16 samples from SA1's 8 centres: its balls repeat rows, the case the pair layout is for.
REPEATING = PointNetConfig(SetAbstraction(8, 0.05, 16, (16, 16)), SetAbstraction(4, 0.1, 16, (16, 24)), (32,), (32,))


def _encode_and_grad(config, params, xyz, feats, valid, shared):
    model = PointNet2(config)

    def loss(p):
        h, centres = model.apply(p, xyz, feats, valid, shared=shared, centres=True)
        return jnp.sum(h * jnp.arange(h.shape[-1])) + jnp.sum(centres.context), (h, centres.context)

    (_, outputs), grads = jax.value_and_grad(loss, has_aux=True)(params)
    return outputs, grads


@pytest.mark.parametrize("point_norm, normalise", [(True, False), (False, True)])
def test_sa2_pair_layout_is_the_ball_layout(batch, point_norm, normalise):
    """Pooling SA2's MLP over (centre, SA1 centre) pairs, with the first layer split into two terms, is the same
    function as GA-DDPG's gathered balls, and has the same gradient, with or without LayerNorm and biases."""
    balls = dataclasses.replace(REPEATING, point_norm=point_norm, normalise=normalise, sa2_layout="balls")
    pairs = dataclasses.replace(balls, sa2_layout="pairs")
    assert dataclasses.replace(balls, sa2_layout=None).sa2_uses_pairs and not balls.sa2_uses_pairs
    xyz, valid = batch["points"][:4], batch["valid"][:4]
    valid = valid.at[3].set(False)  # an empty cloud: every ball empty
    feats = jnp.zeros(xyz.shape[:-1] + (0,))
    shared = jax.random.normal(jax.random.PRNGKey(2), (4, 6))
    params = PointNet2(balls).init(jax.random.PRNGKey(0), xyz, feats, valid, shared=shared)
    (h_b, ctx_b), g_b = _encode_and_grad(balls, params, xyz, feats, valid, shared)
    (h_p, ctx_p), g_p = _encode_and_grad(pairs, params, xyz, feats, valid, shared)
    assert float(jnp.abs(h_b).max()) > 0.1
    np.testing.assert_allclose(h_p, h_b, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ctx_p, ctx_b, rtol=1e-5, atol=1e-5)
    flat_b, flat_p = jax.tree.leaves(g_b), jax.tree.leaves(g_p)
    assert len(flat_b) == len(flat_p)
    for a, b in zip(flat_b, flat_p):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5)


def test_ball_members_mark_the_points_a_ball_holds():
    balls = jnp.array([[[2, 0, 2, 2], [1, 1, 1, 1]]])  # (1, 2, 4): a ball with repeats, an empty one
    ok = jnp.array([[[True] * 4, [False] * 4]])
    np.testing.assert_array_equal(pointnet2.ball_members(balls, ok, 3), [[[True, False, True], [False] * 3]])


def test_presets_choose_pairs_only_where_balls_repeat():
    assert pointnet2.PRESETS["paper"].sa2_uses_pairs  # 128 samples over 32 centres
    assert not pointnet2.PRESETS["cpu"].sa2_uses_pairs  # 16 samples over 16 centres: no repeat to save


def test_bf16_encoder_keeps_float32_parameters_and_outputs_near_float32(batch):
    fp32 = dataclasses.replace(REPEATING, normalise=True)
    bf16 = dataclasses.replace(fp32, precision="bf16")
    xyz, valid = batch["points"][:4], batch["valid"][:4]
    feats = jnp.zeros(xyz.shape[:-1] + (0,))
    params = PointNet2(bf16).init(jax.random.PRNGKey(0), xyz, feats, valid)
    assert {leaf.dtype for leaf in jax.tree.leaves(params)} == {jnp.dtype(jnp.float32)}
    (h16, _), g16 = _encode_and_grad(bf16, params, xyz, feats, valid, None)
    (h32, _), g32 = _encode_and_grad(fp32, params, xyz, feats, valid, None)
    assert h16.dtype == jnp.float32 and {g.dtype for g in jax.tree.leaves(g16)} == {jnp.dtype(jnp.float32)}
    # bfloat16 keeps 8 bits of mantissa: the encodings agree to a few per cent of their spread, not bitwise.
    spread = float(jnp.std(h32))
    assert 0 < float(jnp.abs(h16 - h32).max()) < 0.05 * spread * 10
    assert float(jnp.sqrt(jnp.mean((h16 - h32) ** 2))) < 0.05 * spread
    with pytest.raises(ValueError, match="precision"):
        dataclasses.replace(fp32, precision="fp8")


def test_point_norm_off_leaves_layer_norm_only_in_the_group_all_layer_and_the_head(batch):
    xyz, valid = batch["points"][:2], batch["valid"][:2]
    feats = jnp.zeros(xyz.shape[:-1] + (0,))
    for norm in (True, False):
        params = PointNet2(dataclasses.replace(REPEATING, point_norm=norm)).init(jax.random.PRNGKey(0), xyz, feats,
                                                                                 valid)["params"]
        assert ("LayerNorm_0" in params["sa1"] and "LayerNorm_0" in params["sa2"]) == norm
        assert "LayerNorm_0" in params["sa3"] and "fc0_norm" in params
        assert ("bias" in params["sa2"]["Dense_0"]) == (not norm)  # LayerNorm's own bias replaces the Dense's
