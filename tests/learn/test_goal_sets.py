"""The set-valued goal target (`losses.goal_set_points`, `losses.goal_set_loss`) and teacher forcing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from synthetic import NUM_POINTS

from gatac_jax.learn import agent, losses
from gatac_jax.learn.losses import Hyper, LossConfig
from gatac_jax.sim.geometry import euler_sxyz_to_matrix, matrix_to_quat_wxyz, quat_wxyz_to_matrix

HYPER = Hyper(q=jnp.float32(1.5), alpha=jnp.float32(0.01), lam=jnp.float32(0.9))


def pose(rot, pos):
    return jnp.eye(4).at[:3, :3].set(rot).at[:3, 3].set(jnp.asarray(pos))


def as_goal(matrix):
    return jnp.concatenate([matrix_to_quat_wxyz(matrix[:3, :3]), matrix[:3, 3]])


def test_goal_set_points_are_the_grasps_composed_with_the_objects_pose_in_the_hand():
    grasps = jnp.stack([pose(euler_sxyz_to_matrix(jnp.array([0.3, -0.2, 1.0])), [0.01, 0.02, -0.05]),
                        pose(jnp.eye(3), [0.0, 0.0, 0.1])])[None]  # (K=1, G=2, 4, 4) in the object frame
    object_in_hand = pose(euler_sxyz_to_matrix(jnp.array([-0.5, 0.4, 0.2])), [0.05, -0.1, 0.3])
    points = losses.goal_set_points(losses.grasp_control_points(grasps), jnp.array([0]),
                                    as_goal(object_in_hand)[None])
    for g in range(2):
        expected = losses.goal_control_points(as_goal(object_in_hand @ grasps[0, g])[None])[0]
        np.testing.assert_allclose(points[0, g], expected, atol=1e-5)


# Grasps in the hand frame, straight ahead: the expert's choice 20 cm away, a near-tie 1 cm aside (1.3 cm further
# in hand-point distance), and one 20 cm further still.
CHOICE, TIE, FAR = (pose(jnp.eye(3), p) for p in ([0.0, 0.0, 0.20], [0.01, 0.0, 0.203], [0.0, 0.0, 0.40]))
SET = losses.grasp_control_points(jnp.stack([CHOICE, TIE, FAR]))[None]  # (B=1, G=3, 6, 3)


def set_loss(pred, margin, valid=(True, True, True), mask=(True,)):
    return float(losses.goal_set_loss(as_goal(pred)[None], as_goal(CHOICE)[None], SET, jnp.array([valid]),
                                      jnp.array(mask), margin))


def test_a_near_tie_within_the_margin_is_as_good_a_target_as_the_experts_choice():
    to_choice = float(losses.goal_loss(as_goal(TIE)[None], as_goal(CHOICE)[None], jnp.array([True]), False))
    assert to_choice > 0.005
    assert set_loss(TIE, margin=0.02) == pytest.approx(0.0, abs=1e-6)
    assert set_loss(CHOICE, margin=0.02) == pytest.approx(0.0, abs=1e-6)
    # A margin below the tie's extra distance, an invalid tie, or a masked row: the expert's choice is the target.
    assert set_loss(TIE, margin=0.001) == pytest.approx(to_choice, rel=1e-5)
    assert set_loss(TIE, margin=0.02, valid=(True, False, True)) == pytest.approx(to_choice, rel=1e-5)
    assert set_loss(TIE, margin=0.02, mask=(False,)) == 0.0


def test_a_grasp_beyond_the_margin_is_no_target():
    def pm(a, b):
        return float(losses.goal_loss(as_goal(a)[None], as_goal(b)[None], jnp.array([True]), False))

    assert pm(FAR, CHOICE) < pm(FAR, TIE)
    assert set_loss(FAR, margin=0.02) == pytest.approx(pm(FAR, CHOICE), rel=1e-5)  # the nearest of the targets
    assert set_loss(FAR, margin=0.5) == pytest.approx(0.0, abs=1e-6)


def test_each_row_gets_the_grasps_of_its_own_object():
    grasp_poses = jnp.stack([jnp.stack([CHOICE, TIE]), jnp.stack([FAR, FAR])])  # (K=2, G=2, 4, 4)
    grasp_valid = jnp.array([[True, True], [True, False]])
    identity = jnp.array([1.0, 0, 0, 0, 0, 0, 0])
    batch = {"object_id": jnp.array([1, 0]), "object_pose": jnp.stack([identity, identity])}
    out = losses.with_goal_sets(batch, losses.grasp_control_points(grasp_poses), grasp_valid)
    np.testing.assert_allclose(out["goal_set_points"][0], losses.grasp_control_points(grasp_poses[1]), atol=1e-6)
    np.testing.assert_allclose(out["goal_set_points"][1], losses.grasp_control_points(grasp_poses[0]), atol=1e-6)
    np.testing.assert_array_equal(out["goal_set_valid"], [[True, False], [True, True]])


@pytest.mark.parametrize("algo", ["bc", "tac"])
def test_both_goal_heads_train_on_the_set_valued_target(batch, algo):
    config = agent.AgentConfig(preset="cpu", loss=LossConfig(algo=algo, goal_set_margin=0.05))
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    # Every row's object: the row's own goal and a tie nearer the hand than it, in the row's hand frame
    # (object pose = identity), so that the set target differs from the plain one.
    goal_poses = jax.vmap(lambda g: pose(quat_wxyz_to_matrix(g[:4] / jnp.linalg.norm(g[:4])), g[4:]))(batch["goal"])
    ties = goal_poses.at[:, :3, 3].multiply(0.9)
    grasp_poses = jnp.stack([goal_poses, ties], axis=1)  # (K=B, G=2, 4, 4): one object per row
    batch = dict(batch, object_id=jnp.arange(batch["goal"].shape[0]),
                 object_pose=jnp.tile(jnp.array([1.0, 0, 0, 0, 0, 0, 0]), (batch["goal"].shape[0], 1)))
    sets = losses.with_goal_sets(batch, losses.grasp_control_points(grasp_poses), jnp.ones((len(ties), 2), bool))
    obs = (batch["points"], batch["valid"], batch["remaining"])
    key = jax.random.PRNGKey(2)
    _, a_metrics = losses.actor_loss(state.actor_params, state.critic_params, sets, key, HYPER, jnp.float32(1.0),
                                     config.loss, config.actor.apply, config.critic.apply)
    _, c_metrics = losses.critic_loss(state.critic_params, state.critic_target, state.actor_params,
                                      state.actor_target, sets, key, HYPER, config.loss, config.actor.apply,
                                      config.critic.apply)
    actor_goal = config.actor.apply(state.actor_params, *obs)[2]
    critic_goal = config.critic.apply(state.critic_params, *obs, batch["action"])[2]
    for metric, goal in ((a_metrics["actor_aux"], actor_goal), (c_metrics["critic_aux"], critic_goal)):
        expected = losses.goal_set_loss(goal, batch["goal"], sets["goal_set_points"], sets["goal_set_valid"],
                                        batch["success"], 0.05)
        plain = losses.goal_loss(goal, batch["goal"], batch["success"], False)
        np.testing.assert_allclose(metric, expected, rtol=1e-5)
        assert float(expected) < float(plain)


@pytest.mark.parametrize("algo", ["bc", "tac"])
def test_teacher_forcing_feeds_the_experts_goal_to_the_bc_loss_only(batch, algo):
    config = agent.AgentConfig(preset="cpu", goal_conditioned=True)
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    obs = (batch["points"], batch["valid"], batch["remaining"])
    expert_points = losses.action_control_points(batch["expert_action"])

    def bc_of(mean):
        return float(losses.point_matching(losses.action_control_points(losses.squash(mean)), expert_points,
                                           batch["expert"]))

    forced_mean = config.actor.apply(state.actor_params, *obs, goal_in=batch["goal"])[0]
    own_mean = config.actor.apply(state.actor_params, *obs)[0]
    assert bc_of(forced_mean) != pytest.approx(bc_of(own_mean), rel=1e-3)
    metrics = {}
    for forcing, expected in ((True, bc_of(forced_mean)), (False, bc_of(own_mean))):
        _, metrics[forcing] = losses.actor_loss(state.actor_params, state.critic_params, batch,
                                                jax.random.PRNGKey(2), HYPER, jnp.float32(1.0),
                                                LossConfig(algo=algo, teacher_forcing=forcing),
                                                config.actor.apply, config.critic.apply)
        assert float(metrics[forcing]["bc"]) == pytest.approx(expected, rel=1e-5)
    if algo == "tac":  # the RL term acts as the policy does, with the action head on its own prediction
        np.testing.assert_allclose(metrics[True]["rl"], metrics[False]["rl"], rtol=1e-6)


def test_the_options_refuse_what_they_cannot_do():
    with pytest.raises(ValueError, match="goal-conditioned"):
        agent.AgentConfig(loss=LossConfig(teacher_forcing=True))
    with pytest.raises(ValueError, match="augment none"):
        agent.AgentConfig(loss=LossConfig(goal_set_margin=0.02), augment="mirror")
    with pytest.raises(ValueError, match="goal_set_margin"):
        LossConfig(goal_set_margin=-0.01)
