"""The dense grasp head (`Actor.dense_goals`, `losses.dense_grasp_loss`, `networks.select_dense_grasp`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from synthetic import NUM_POINTS

from gatac_jax.learn import agent, losses
from gatac_jax.learn.losses import Hyper, LossConfig
from gatac_jax.learn.networks import GRASP_DEPTH, select_dense_grasp
from gatac_jax.sim.geometry import euler_sxyz_to_matrix, matrix_to_quat_wxyz

HYPER = Hyper(q=jnp.float32(1.5), alpha=jnp.float32(0.01), lam=jnp.float32(0.9))


def grasp(euler, contact):
    """A hand pose (7,) whose contact point (between the fingertips) is `contact` (3,), in the hand frame."""
    rot = euler_sxyz_to_matrix(jnp.asarray(euler, jnp.float32))
    return jnp.concatenate([matrix_to_quat_wxyz(rot), jnp.asarray(contact) - GRASP_DEPTH * rot[:, 2]])


# Grasps of one object in the hand frame: two about the contact point (0, 0, 0.3), the first turned 0.4 rad away from
# the hand's rotation, the second 0.1 rad (so nearer the hand), and one about (0.1, 0, 0.3).
NEAR_A = grasp([0.0, 0.4, 0.0], [0.0, 0.0, 0.3])
NEAR_B = grasp([0.0, 0.1, 0.0], [0.005, 0.0, 0.3])
OTHER = grasp([0.0, 0.0, 0.0], [0.1, 0.0, 0.3])
SET_POINTS = losses.goal_control_points(jnp.stack([NEAR_A, NEAR_B, OTHER]))[None]  # (B=1, G=3, 6, 3)
CENTRES = jnp.array([[[0.0, 0.0, 0.29], [0.1, 0.0, 0.28], [0.3, 0.0, 0.3]]])  # (B=1, M=3, 3)


def dense_loss(pred, valid=(True, True, True), set_valid=(True, True, True), logits=(5.0, 5.0, -5.0)):
    return losses.dense_grasp_loss(pred[None], jnp.array([logits]), CENTRES, jnp.array([valid]), SET_POINTS,
                                   jnp.array([set_valid]), radius=0.03)


def test_each_centre_targets_the_grasp_nearest_the_hand_among_those_near_it():
    # Centre 0: NEAR_A and NEAR_B are within 3 cm, NEAR_B is nearer the hand; centre 1: OTHER; centre 2: none.
    match, score = dense_loss(jnp.stack([NEAR_B, OTHER, OTHER]))
    assert float(match) == pytest.approx(0.0, abs=1e-6)
    assert float(score) < 0.01  # logits agree with "has a grasp": yes, yes, no
    match_a, _ = dense_loss(jnp.stack([NEAR_A, OTHER, OTHER]))
    assert float(match_a) > 0.005
    # Without NEAR_B in the set, NEAR_A is centre 0's target.
    match_a, _ = dense_loss(jnp.stack([NEAR_A, OTHER, OTHER]), set_valid=(True, False, True))
    assert float(match_a) == pytest.approx(0.0, abs=1e-6)


def test_centres_without_a_grasp_or_invalid_train_no_match_and_the_score_learns_which():
    # Centre 2's prediction is anything: it has no grasp within the radius, so only its score counts.
    match, _ = dense_loss(jnp.stack([NEAR_B, OTHER, NEAR_A]))
    assert float(match) == pytest.approx(0.0, abs=1e-6)
    # An invalid centre counts for neither.
    match, score = dense_loss(jnp.stack([NEAR_B, NEAR_A, NEAR_A]), valid=(True, False, True))
    assert float(match) == pytest.approx(0.0, abs=1e-6)
    _, wrong_score = dense_loss(jnp.stack([NEAR_B, OTHER, OTHER]), logits=(5.0, 5.0, 5.0))
    assert float(wrong_score) > 1.0


def test_the_chosen_grasp_is_the_scored_one_nearest_the_hand_else_the_fallback():
    grasps = jnp.stack([OTHER, NEAR_A, grasp([0.0, 0.0, 0.0], [0.0, 0.0, 0.15])])[None]  # the last is nearest
    fallback = jnp.array([[1.0, 0, 0, 0, 0, 0, 1.0]])
    valid = jnp.array([[True, True, True]])
    chosen = select_dense_grasp(grasps, jnp.array([[1.0, 1.0, 1.0]]), valid, fallback)
    np.testing.assert_allclose(chosen[0], grasps[0, 2], atol=1e-6)
    chosen = select_dense_grasp(grasps, jnp.array([[1.0, 1.0, -1.0]]), valid, fallback)  # unscored: not chosen
    np.testing.assert_allclose(chosen[0], grasps[0, 1], atol=1e-6)
    chosen = select_dense_grasp(grasps, jnp.array([[1.0, 1.0, 1.0]]), jnp.array([[True, True, False]]), fallback)
    np.testing.assert_allclose(chosen[0], grasps[0, 1], atol=1e-6)
    chosen = select_dense_grasp(grasps, jnp.array([[-1.0, -1.0, -1.0]]), valid, fallback)
    np.testing.assert_allclose(chosen[0], fallback[0], atol=1e-6)


def with_sets(batch):
    """Every row's object: its own goal and a second grasp 2 cm aside, in the row's hand frame (pose identity)."""
    b = batch["goal"].shape[0]
    goals = jnp.stack([batch["goal"], batch["goal"].at[:, 4].add(0.02)], axis=1)  # (B, 2, 7)
    batch = dict(batch, goal_set_points=losses.goal_control_points(goals.reshape(-1, 7)).reshape(b, 2, 6, 3),
                 goal_set_valid=jnp.ones((b, 2), bool))
    return batch


@pytest.mark.parametrize("algo", ["bc", "tac"])
def test_the_actor_loss_trains_the_dense_head_and_its_grasp_drives_the_action(batch, algo):
    config = agent.AgentConfig(preset="cpu", goal_conditioned=True,
                               loss=LossConfig(algo=algo, dense_radius=0.05, dense_weight=2.0))
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    batch = with_sets(batch)
    obs = (batch["points"], batch["valid"], batch["remaining"])
    (_, _, _), sown = config.actor.apply(state.actor_params, *obs, mutable=["intermediates"])
    grasps, logits, centre_xyz, centre_valid = sown["intermediates"]["dense_grasps"][0]
    m1 = config.encoder.sa1.num_centres
    assert grasps.shape == (len(batch["goal"]), m1, 7) and logits.shape == centre_valid.shape == grasps.shape[:2]
    loss, metrics = losses.actor_loss(state.actor_params, state.critic_params, batch, jax.random.PRNGKey(2), HYPER,
                                      jnp.float32(1.0), config.loss, config.actor.apply, config.critic.apply)
    match, score = losses.dense_grasp_loss(grasps, logits, centre_xyz, centre_valid, batch["goal_set_points"],
                                           batch["goal_set_valid"], 0.05)
    np.testing.assert_allclose(metrics["dense_match"], match, rtol=1e-5)
    np.testing.assert_allclose(metrics["dense_score"], score, rtol=1e-5)
    no_dense = dataclasses_replace(config.loss, dense_radius=0.0)
    loss_without, _ = losses.actor_loss(state.actor_params, state.critic_params, batch, jax.random.PRNGKey(2),
                                        HYPER, jnp.float32(1.0), no_dense, config.actor.apply, config.critic.apply)
    expected = 2.0 * (float(match) + losses.DENSE_SCORE_WEIGHT * float(score))
    assert float(loss) - float(loss_without) == pytest.approx(expected, rel=1e-4)
    # The action reads the dense head's grasp: with every centre scored (a large score bias), moving the dense
    # output layer's bias changes the mean, and the global goal head's bias does not (the dense choice replaced it).
    params = dict(state.actor_params["params"])
    params["dense_out"] = {**params["dense_out"], "bias": params["dense_out"]["bias"].at[7].set(10.0)}
    base = config.actor.apply({"params": params}, *obs)[0]
    for layer, changes in (("dense_out", True), ("goal", False)):
        bias = params[layer]["bias"].at[:].add(jnp.linspace(-0.3, 0.3, params[layer]["bias"].shape[0]))
        moved = {"params": {**params, layer: {**params[layer], "bias": bias}}}
        mean = config.actor.apply(moved, *obs)[0]
        assert bool(jnp.any(jnp.abs(mean - base) > 1e-4)) == changes, layer


def test_an_empty_cloud_gives_finite_dense_gradients(batch):
    # A row before the camera saw the object: no valid point, so every centre is invalid and its features zero.
    config = agent.AgentConfig(preset="cpu", goal_conditioned=True, loss=LossConfig(algo="bc", dense_radius=0.05))
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    batch = with_sets(batch)
    batch = dict(batch, valid=batch["valid"].at[0].set(False), points=batch["points"].at[0].set(0.0))
    grads = jax.grad(lambda p: losses.actor_loss(p, state.critic_params, batch, jax.random.PRNGKey(2), HYPER,
                                                 jnp.float32(1.0), config.loss, config.actor.apply,
                                                 config.critic.apply)[0])(state.actor_params)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))


def dataclasses_replace(obj, **changes):
    import dataclasses

    return dataclasses.replace(obj, **changes)


def test_the_dense_head_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match="goal_conditioned"):
        agent.AgentConfig(loss=LossConfig(dense_radius=0.03))
    with pytest.raises(ValueError, match="augment none"):
        agent.AgentConfig(loss=LossConfig(dense_radius=0.03), goal_conditioned=True, augment="mirror")
    with pytest.raises(ValueError, match="dense_radius"):
        LossConfig(dense_radius=-0.01)


@pytest.mark.parametrize("context,moments", [(True, False), (False, True)])
def test_the_dense_head_reads_the_context_and_moments_it_is_given(batch, context, moments):
    base = agent.AgentConfig(preset="cpu", goal_conditioned=True, loss=LossConfig(algo="bc", dense_radius=0.05))
    config = agent.AgentConfig(preset="cpu", goal_conditioned=True, loss=base.loss, dense_context=context,
                               dense_moments=moments)
    obs = (batch["points"], batch["valid"], batch["remaining"])
    width = {c: c.actor.init(jax.random.PRNGKey(0), *obs)["params"]["dense0"]["kernel"].shape[0]
             for c in (base, config)}
    extra = config.encoder.sa2.widths[-1] if context else 9
    assert width[config] == width[base] + extra
    # Its grasps depend on the new inputs: zeroing their rows of the first layer moves them.
    params = config.actor.init(jax.random.PRNGKey(0), *obs)
    cut = dict(params["params"])
    cut["dense0"] = {**cut["dense0"], "kernel": cut["dense0"]["kernel"].at[width[base]:].set(0.0)}

    def grasps(p):
        return config.actor.apply(p, *obs, mutable=["intermediates"])[1]["intermediates"]["dense_grasps"][0][0]

    assert float(jnp.max(jnp.abs(grasps(params) - grasps({"params": cut})))) > 1e-4
    with pytest.raises(ValueError, match="dense_radius"):
        agent.AgentConfig(goal_conditioned=True, dense_moments=True)
