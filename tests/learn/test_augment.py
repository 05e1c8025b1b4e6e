"""Mirror augmentation, normalised encoder inputs and the flip-symmetric goal loss."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.learn import agent, augment, losses, pointnet2
from gatac_jax.learn.networks import Actor
from gatac_jax.sim.geometry import euler_sxyz_to_matrix, quat_wxyz_to_matrix

from synthetic import NUM_POINTS


def _pose(rot, t):
    return np.block([[np.asarray(rot), np.asarray(t)[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])


@pytest.mark.parametrize("signs", [row for row in np.asarray(augment.SIGNS)])
def test_reflections_conjugate_actions_and_goals(batch, signs):
    """The reflected delta pose and goal are S T S with S = diag(signs), for every row."""
    s = jnp.broadcast_to(jnp.asarray(signs), (batch["action"].shape[0], 3))
    out = augment.reflect_batch(batch, s)
    S = np.diag(np.append(signs, 1.0))
    for i in range(4):
        a, a2 = batch["expert_action"][i], out["expert_action"][i]
        expected = S @ _pose(euler_sxyz_to_matrix(a[3:]), a[:3]) @ S
        np.testing.assert_allclose(_pose(euler_sxyz_to_matrix(a2[3:]), a2[:3]), expected, atol=1e-5)
        g, g2 = batch["goal"][i], out["goal"][i]
        expected = S @ _pose(quat_wxyz_to_matrix(g[:4]), g[4:]) @ S
        np.testing.assert_allclose(_pose(quat_wxyz_to_matrix(g2[:4]), g2[4:]), expected, atol=1e-5)
    np.testing.assert_allclose(out["points"], batch["points"] * signs)
    np.testing.assert_allclose(out["next_points"], batch["next_points"] * signs)


def test_point_matching_losses_are_invariant_under_the_reflections(batch):
    mask = jnp.ones(batch["action"].shape[0], bool)
    pred_goal = jnp.roll(batch["goal"], 1, axis=0)
    for signs in augment.SIGNS:
        s = jnp.broadcast_to(signs, (batch["action"].shape[0], 3))
        out = augment.reflect_batch(batch, s)
        bc = losses.point_matching(losses.action_control_points(batch["action"]),
                                   losses.action_control_points(batch["expert_action"]), mask)
        bc_r = losses.point_matching(losses.action_control_points(out["action"]),
                                     losses.action_control_points(out["expert_action"]), mask)
        np.testing.assert_allclose(bc_r, bc, rtol=1e-5)
        aux = losses.goal_loss(pred_goal, batch["goal"], mask, symmetric=False)
        aux_r = losses.goal_loss(augment.reflect_goal(pred_goal, s), out["goal"], mask, symmetric=False)
        np.testing.assert_allclose(aux_r, aux, rtol=1e-5)


def test_draw_signs_per_mode():
    key = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(augment.draw_signs(key, 64, "none"), jnp.ones((64, 3)))
    mirror = np.asarray(augment.draw_signs(key, 256, "mirror"))
    assert set(map(tuple, mirror)) == {(1.0, 1.0, 1.0), (1.0, -1.0, 1.0)}
    assert len(set(map(tuple, np.asarray(augment.draw_signs(key, 256, "all"))))) == 4
    with pytest.raises(ValueError, match="augment"):
        augment.draw_signs(key, 4, "rotate")
    with pytest.raises(ValueError, match="augment"):
        agent.AgentConfig(augment="rotate")


def test_symmetric_goal_loss_ignores_the_half_turn(batch):
    mask = jnp.ones(batch["goal"].shape[0], bool)
    def turned(goal):  # the grasp turned by pi about its own approach axis: q * (0, 0, 0, 1), wxyz
        w, x, y, z = goal[:, 0], goal[:, 1], goal[:, 2], goal[:, 3]
        return jnp.concatenate([jnp.stack([-z, y, -x, w], axis=-1), goal[:, 4:]], axis=-1)

    flipped = turned(batch["goal"])
    assert float(losses.goal_loss(flipped, batch["goal"], mask, symmetric=False)) > 0.05
    np.testing.assert_allclose(losses.goal_loss(flipped, batch["goal"], mask, symmetric=True), 0.0, atol=1e-6)
    other = jnp.roll(batch["goal"], 1, axis=0)
    sym = losses.goal_loss(other, batch["goal"], mask, symmetric=True)
    assert 0.0 < float(sym) <= float(losses.goal_loss(other, batch["goal"], mask, symmetric=False))


def test_normalised_encoder_is_translation_equivariant_in_its_goal(batch):
    """With `normalise` the features see the cloud about its centroid: shifting the cloud changes only the
    appended centroid, and an actor whose goal-head weights on it are zero shifts its goal with the cloud."""
    encoder = dataclasses.replace(pointnet2.PRESETS["cpu"], normalise=True)
    actor = Actor(encoder)
    xyz, valid, remaining = batch["points"][:4], batch["valid"][:4], batch["remaining"][:4]
    params = actor.init(jax.random.PRNGKey(0), xyz, valid, remaining)
    shift = jnp.array([0.03, -0.02, 0.05])
    fc0 = params["params"]["encoder"]["fc0"]["kernel"]
    # Zero the FC rows of the appended centroid (the last 3 inputs): the encoder is then blind to position.
    params["params"]["encoder"]["fc0"]["kernel"] = fc0.at[-3:].set(0.0)
    _, _, goal = actor.apply(params, xyz, valid, remaining)
    _, _, goal_shifted = actor.apply(params, xyz + shift, valid, remaining)
    np.testing.assert_allclose(goal_shifted[:, 4:], goal[:, 4:] + shift, atol=1e-5)
    np.testing.assert_allclose(goal_shifted[:, :4], goal[:, :4], atol=1e-5)
    # Without `normalise` the same shift changes the features themselves.
    plain = Actor(pointnet2.PRESETS["cpu"])
    p2 = plain.init(jax.random.PRNGKey(0), xyz, valid, remaining)
    a, _, _ = plain.apply(p2, xyz, valid, remaining)
    b, _, _ = plain.apply(p2, xyz + shift, valid, remaining)
    assert float(jnp.max(jnp.abs(a - b))) > 1e-4
    assert xyz.shape[1] == NUM_POINTS


def test_update_with_augmentation_and_normalise_is_finite_and_uses_the_key(batch):
    config = agent.AgentConfig(preset="cpu", augment="all", normalise=True,
                               loss=losses.LossConfig(algo="tac", aux_symmetric=True))
    hyper = losses.Hyper(q=jnp.asarray(1.5), alpha=jnp.asarray(0.01), lam=jnp.asarray(0.9))
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    update = jax.jit(lambda s, k: agent.update(config, s, batch, k, hyper))
    s1, m1 = update(state, jax.random.PRNGKey(1))
    _, m2 = update(state, jax.random.PRNGKey(2))
    assert all(bool(jnp.isfinite(v)) for v in m1.values())
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(s1.actor_params))
    # Different reflections of the same batch (other keys) give a different actor loss.
    assert float(m1["bc"]) != float(m2["bc"])


def test_goal_conditioned_mean_reads_the_goal_prediction_without_its_gradient(batch):
    xyz, valid, remaining = batch["points"][:4], batch["valid"][:4], batch["remaining"][:4]
    for conditioned in (False, True):
        actor = Actor(pointnet2.PRESETS["cpu"], goal_conditioned=conditioned)
        params = actor.init(jax.random.PRNGKey(0), xyz, valid, remaining)
        moved = jax.tree.map(lambda x: x, params)
        moved["params"]["goal"]["bias"] = params["params"]["goal"]["bias"] + 0.05
        mean, _, _ = actor.apply(params, xyz, valid, remaining)
        mean_moved, _, _ = actor.apply(moved, xyz, valid, remaining)
        changed = float(jnp.max(jnp.abs(mean - mean_moved)))
        assert (changed > 1e-5) == conditioned
        grads = jax.grad(lambda p: jnp.sum(actor.apply(p, xyz, valid, remaining)[0]))(params)
        np.testing.assert_array_equal(grads["params"]["goal"]["bias"], 0.0)
