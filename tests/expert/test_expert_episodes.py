"""The expert inside the compiled batched env: limits, goals, DART flags, DAgger labels (also replanned from the
visited state), and a box lifted."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.objects import grasps
from gatac_jax.expert.policy import Expert, ExpertConfig, hand_point_distance
from gatac_jax.expert.episodes import DartConfig, expert_episodes
from gatac_jax.learn.losses import goal_control_points
from gatac_jax.sim import control, object_spec
from gatac_jax.sim.geometry import quat_wxyz_to_matrix
from gatac_jax.sim.gripper import CONTROL_POINTS_ROTZ
from gatac_jax.training.episodes import training_episodes
from gatac_jax.sim.camera import CameraConfig

BATCH = 6
# A short episode: the standoff by step 8, 5 approach steps, close, 10 lifts. No camera trigger: the expert closes.
CONFIG = EnvConfig(horizon=16, camera=CameraConfig(16, 16), grasp_trigger=False)
EXPERT = ExpertConfig(reach_steps=8)


@pytest.fixture(scope="module")
def setup():
    env = GraspEnv(object_spec.TEST_BOX, CONFIG)
    gs = grasps.sample_grasps(object_spec.TEST_BOX)
    expert = Expert(env, gs.poses[None], np.ones((1, len(gs)), bool), EXPERT)
    run = jax.jit(lambda keys, p: expert_episodes(env, expert, keys, jnp.zeros(BATCH, jnp.int32),
                                                  DartConfig(enabled=True), p))
    keys = jax.random.split(jax.random.PRNGKey(3), BATCH)
    return env, expert, run(keys, 0.0), run(keys, 1.0)


def test_expert_lifts_the_box(setup):
    _, _, clean, _ = setup
    # The test checks that the whole pipeline (grasp choice, path, close, lift) works in this short episode, not
    # the success rate: the gate measures that (docs/results.md).
    assert np.asarray(clean["success"]).sum() >= 2, np.asarray(clean["success"])
    assert not np.asarray(clean["perturbed"]).any()


def test_every_expert_action_is_within_the_limits(setup):
    env, _, clean, _ = setup
    limits = np.array([CONFIG.max_translation] * 3 + [CONFIG.max_rotation] * 3)
    for out in setup[2:]:
        assert np.all(np.abs(np.asarray(out["expert_actions"])) <= limits + 1e-5)
        assert np.all(np.isfinite(np.asarray(out["goals"])))


def test_goal_is_the_identity_at_the_grasp(setup):
    """g = the grasp in the hand frame: where the expert says it is at the grasp, g is (1, 0, 0, 0, ~0, ~0, ~0)."""
    _, _, clean, _ = setup
    at = np.asarray(clean["at_grasp"])
    goals = np.asarray(clean["goals"])[at]
    assert len(goals) >= BATCH // 2
    np.testing.assert_allclose(np.abs(goals[:, 0]), 1.0, atol=0.01)  # quaternion w (sign is arbitrary)
    assert np.linalg.norm(goals[:, 4:], axis=-1).max() < 0.01


def test_dart_flags_perturbed_steps_only_in_its_window(setup):
    _, _, _, noisy = setup
    flags = np.asarray(noisy["perturbed"])
    assert flags.any()
    steps = np.cumsum(np.asarray(noisy["policy_step"]), axis=1) - 1  # policy step index of each env step
    assert np.all((steps[flags] >= 6) & (steps[flags] <= 12))
    executed = np.asarray(noisy["actions"])[flags]
    assert np.all(np.abs(executed[:, :3]) <= 0.04 + 1e-6) and np.all(np.abs(executed[:, 3:]) <= 0.2 + 1e-6)
    # With probability 1 every window step of an unfinished episode is perturbed, and the label differs.
    assert np.any(np.abs(np.asarray(noisy["expert_actions"])[flags] - executed) > 1e-3)


def test_expert_labels_states_it_did_not_visit(setup):
    """DAgger: after DART's random actions (states the expert did not choose) it keeps labelling the same grasp.

    The goal g is the grasp in the current hand frame; mapped to the object frame through the hand and object
    poses it must stay fixed for the whole policy phase, perturbed or not (the object may be pushed)."""
    _, _, _, noisy = setup
    policy = np.asarray(noisy["policy_step"])
    goals, pos, rot, obj = (np.asarray(noisy[k]) for k in ("goals", "hand_pos", "hand_rot", "object_pose"))
    world = pos + np.einsum("btij,btj->bti", rot, goals[..., 4:])
    for b in range(BATCH):
        local = [_quat_matrix(o[3:]).T @ (w - o[:3]) for w, o in zip(world[b][policy[b]], obj[b][policy[b]])]
        assert np.abs(np.asarray(local) - local[0]).max() < 1e-3
    labels = np.asarray(noisy["expert_actions"])[np.asarray(noisy["perturbed"])]
    assert len(labels) and np.all(np.isfinite(labels))


def _quat_matrix(q):
    from gatac_jax.sim.object_spec import quat_to_matrix
    return quat_to_matrix(np.asarray(q, dtype=np.float64))


def test_grasp_choice_prefers_reachable_then_small_turns_over_distance():
    """The tiers of `Expert.choose`: reachability, then the rotation limit, then the hand-point distance."""
    from gatac_jax.expert.policy import preferred_grasp

    cost = jnp.array([0.01, 0.02, 0.30, 0.50, 0.001])
    valid = jnp.array([True, True, True, True, False])  # index 4 is padding: never chosen, however near
    reachable = jnp.array([False, True, True, True, True])
    small_turn = jnp.array([True, False, True, True, True])
    assert int(preferred_grasp(cost, valid, reachable, small_turn)) == 2  # the nearest of the best tier
    assert int(preferred_grasp(cost, valid, reachable, jnp.zeros(5, bool))) == 1  # no small turn: reachable
    assert int(preferred_grasp(cost, valid, jnp.zeros(5, bool), small_turn)) == 0  # none reachable: nearest


def test_a_choice_among_the_nearest_candidates_is_one_of_them_and_agrees_with_the_full_choice(setup):
    env, expert, _, _ = setup
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(11), BATCH), jnp.zeros(BATCH, jnp.int32))
    k = 4

    def costs(state):  # (G,) hand-point distance from the hand to every grasp
        rots, poss = expert.world_grasps(state)
        hand_pos, hand_rot = control.hand_pose(state.data, env.index)
        return jax.vmap(lambda r, p: hand_point_distance(hand_rot, hand_pos, r, p))(rots, poss)

    full, near, cost = jax.jit(lambda s: (jax.vmap(expert.choose)(s), expert.replan(s, k), jax.vmap(costs)(s)))(
        states)
    for b in range(BATCH):
        nearest = set(np.argsort(np.asarray(cost[b]))[:k].tolist())
        assert int(near[b]) in nearest
        if int(full[b]) in nearest:  # the full choice's tiers are the same among the candidates
            assert int(near[b]) == int(full[b])


DRIFT = jnp.array([0.0, 0.03, 0.0, 0.0, 0.0, 0.3])  # a learner that slides and turns the hand away
DRIFT_KEYS = jax.random.split(jax.random.PRNGKey(5), BATCH)


@functools.cache
def drift_episodes(env, expert, candidates: int, nearest: bool):
    """Compiled `training_episodes` (keys, expert_iteration) of the drifting learner, every learner step
    labelled; one compile per option set, shared by the tests."""
    return jax.jit(lambda keys, expert_iteration: training_episodes(
        env, expert, lambda obs, key: jnp.broadcast_to(DRIFT, (BATCH, 6)), keys, jnp.zeros(BATCH, jnp.int32),
        expert_iteration, expert_init_max=0, dagger_steps=(0, CONFIG.horizon), dagger_prob=1.0,
        replan_candidates=candidates, nearest_policy_goals=nearest))


def hand_distance(goal):
    """GA-DDPG's hand-point distance (m) between the hand (the identity in its own frame) and goals (..., 7)."""
    return np.asarray(jnp.mean(jnp.sum(jnp.abs(goal_control_points(jnp.asarray(goal)) - CONTROL_POINTS_ROTZ),
                                       axis=-1), axis=-1))


def test_replanned_dagger_labels_follow_the_visited_state(setup):
    """A learner that slides and turns the hand away from the first choice: with `replan_candidates` the labels
    (and goals) of its steps are toward the grasp chosen again at each visited state, which is nearer to the hand
    than the episode's first choice; at the first step, from the same state, both agree. The executed actions
    do not depend on the labels, so the two runs visit the same states."""
    env, expert, _, _ = setup
    fixed, mask, _ = drift_episodes(env, expert, 0, False)(DRIFT_KEYS, jnp.array(False))
    replanned, _, _ = drift_episodes(env, expert, 8, False)(DRIFT_KEYS, jnp.array(False))
    np.testing.assert_array_equal(np.asarray(fixed["points"]), np.asarray(replanned["points"]))
    mask = np.asarray(mask)
    assert np.asarray(fixed["expert"])[mask].all()  # every learner step is labelled (window 0..horizon, p = 1)
    goal_fixed, goal_replanned = np.asarray(fixed["goal"]), np.asarray(replanned["goal"])
    np.testing.assert_allclose(goal_replanned[:BATCH], goal_fixed[:BATCH], atol=1e-5)  # step 0: same state

    moved = np.abs(goal_replanned - goal_fixed).max(axis=1) > 1e-3
    assert moved[mask].any()
    assert hand_distance(goal_replanned[mask]).mean() < hand_distance(goal_fixed[mask]).mean()
    assert np.isfinite(np.asarray(replanned["expert_action"])[mask]).all()


def test_each_rows_object_pose_puts_its_goal_among_the_objects_grasps(setup):
    """The rows' object pose in the hand frame and the grasp set give back the row's goal (the expert's grasp in
    the hand frame): what a set-valued goal target (`losses.goal_set_points`) is built from."""
    from gatac_jax.learn import losses

    env, expert, _, _ = setup
    for expert_iteration in (True, False):
        rows, mask, _ = drift_episodes(env, expert, 0, False)(DRIFT_KEYS, jnp.array(expert_iteration))
        mask = np.asarray(mask)
        assert (np.asarray(rows["object_id"]) == 0).all()
        set_points = losses.goal_set_points(losses.grasp_control_points(expert.grasp_poses), rows["object_id"],
                                            rows["object_pose"])
        goal_points = goal_control_points(rows["goal"])
        to_set = np.asarray(jnp.mean(jnp.sum(jnp.abs(set_points - goal_points[:, None]), -1), -1))  # (R, G)
        assert np.all(to_set.min(axis=1)[mask] < 1e-4)
        assert np.all(np.sort(to_set, axis=1)[mask, 1] > 1e-3)  # one grasp of the set, not several


def test_a_preferred_goal_picks_among_the_grasps_within_the_margin_only():
    from gatac_jax.expert.policy import preferred_grasp

    cost = jnp.array([0.30, 0.31, 0.40, 0.305])
    valid = jnp.array([True, True, True, False])
    ones = jnp.ones(4, bool)
    follow = jnp.array([0.5, 0.1, 0.0, 0.0])  # grasp 2 is the preferred one, but 0.1 m further than the nearest
    assert int(preferred_grasp(cost, valid, ones, ones)) == 0
    assert int(preferred_grasp(cost, valid, ones, ones, follow, margin=0.0)) == 0  # margin 0: the preference is off
    assert int(preferred_grasp(cost, valid, ones, ones, follow, margin=0.02)) == 1  # 2 is too far, 3 is padding
    assert int(preferred_grasp(cost, valid, ones, ones, follow, margin=0.2)) == 2
    # The tiers come first: a reachable grasp within the margin beats an unreachable preferred one.
    reach = jnp.array([True, False, True, True])
    assert int(preferred_grasp(cost, valid, reach, ones, follow, margin=0.02)) == 0


def _goal_of(expert, env, state, grasp_id):
    rot, pos = expert.world_grasps(state, grasp_id)
    hand_pos, hand_rot = control.hand_pose(state.data, env.index)
    return Expert.goal(hand_pos, hand_rot, pos, rot)


def test_the_expert_follows_a_preferred_goal_and_training_episodes_pass_the_learners(setup):
    """With a follow margin, handing the expert one of its grasps (as a hand-frame goal) as the preferred goal
    makes the choice that grasp, or one as near to it, whenever that grasp is in the best tier within the margin;
    a margin of ~0 keeps the plain choice. `training_episodes` with `predict_goal` stores goals toward the grasp
    so chosen (not toward the plain choice, which differs in some env)."""
    env, expert, _, _ = setup
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(11), BATCH), jnp.zeros(BATCH, jnp.int32))
    follower = Expert(env, expert.grasp_poses, expert.grasp_valid, ExpertConfig(reach_steps=8, follow_margin=1.0))
    tiny = Expert(env, expert.grasp_poses, expert.grasp_valid, ExpertConfig(reach_steps=8, follow_margin=1e-7))
    n_grasps = expert.grasp_poses.shape[1]

    @jax.jit
    def choices(states, grasp_id):
        goals = jax.vmap(lambda s: _goal_of(expert, env, s, grasp_id))(states)
        return (jax.vmap(expert.choose)(states), follower.ensure_grasps(states, jnp.full(BATCH, -1), goals),
                tiny.ensure_grasps(states, jnp.full(BATCH, -1), goals), goals)

    def pairwise(state):  # (G, G) hand-point distances between the grasps, in the world frame as `choose` has them
        rots, poss = expert.world_grasps(state)
        return jax.vmap(lambda ra, pa: jax.vmap(lambda rb, pb: hand_point_distance(ra, pa, rb, pb))(rots, poss))(
            rots, poss)

    between = np.asarray(jax.jit(jax.vmap(pairwise))(states))  # (B, G, G)
    followed = 0
    for j in range(n_grasps):
        plain, chosen, kept, _ = (np.asarray(x) for x in choices(states, jnp.int32(j)))
        np.testing.assert_array_equal(kept, plain)
        distance = between[:, :, j]  # (B, G): to grasp j
        envs = np.arange(BATCH)
        assert np.all(distance[envs, chosen] <= distance[envs, plain] + 1e-6)
        followed += int((chosen != plain).sum())
    assert followed > 0

    # The episodes' own resets (training_episodes splits each key in three; the first resets).
    keys = jax.random.split(jax.random.PRNGKey(12), BATCH)
    ep_states = jax.vmap(env.reset)(jax.vmap(lambda k: jax.random.split(k, 3)[0])(keys), jnp.zeros(BATCH, jnp.int32))
    plain, chosen, _, goals = choices(ep_states, jnp.int32(n_grasps - 1))
    assert (np.asarray(plain) != np.asarray(chosen)).any()

    rows, _, _ = jax.jit(lambda keys: training_episodes(
        env, follower, lambda obs, key: jnp.zeros((BATCH, 6)), keys, jnp.zeros(BATCH, jnp.int32), jnp.array(True),
        expert_init_max=0, dagger_steps=(0, 0), dagger_prob=0.0, predict_goal=lambda obs: goals))(keys)
    expected = np.asarray(jax.vmap(lambda s, g: _goal_of(expert, env, s, g))(ep_states, chosen))
    np.testing.assert_allclose(np.asarray(rows["goal"][:BATCH]), expected, atol=1e-4)  # time-major: step 0


def test_nearest_policy_goals_are_the_visited_states_nearest_grasps(setup):
    """`Expert.nearest_goal` is the goal of the grasp nearest the hand by the expert's own hand-point distance.
    With `nearest_policy_goals`, the rows of a policy iteration store it at their state (the reset's at step 0),
    so as the learner drifts away they leave the episode's grasp; labels, executed actions and expert
    iterations are untouched."""
    env, expert, _, _ = setup

    def by_hand(state):
        rots, poss = expert.world_grasps(state)
        hand_pos, hand_rot = control.hand_pose(state.data, env.index)
        j = jnp.argmin(jax.vmap(lambda r, p: hand_point_distance(hand_rot, hand_pos, r, p))(rots, poss))
        return Expert.goal(hand_pos, hand_rot, poss[j], rots[j])

    # The episodes' own resets (training_episodes splits each key in three; the first resets).
    states = jax.vmap(env.reset)(jax.vmap(lambda k: jax.random.split(k, 3)[0])(DRIFT_KEYS),
                                 jnp.zeros(BATCH, jnp.int32))
    def assert_same_grasp(a, b):
        """Goals (B, 7) of the same grasp, or of its half-turned twin: from afar the two are an exact tie, which
        rounding in different compiled programs may break either way."""
        ra, rb = (np.asarray(quat_wxyz_to_matrix(jnp.asarray(g)[:, :4])) for g in (a, b))
        twin = rb * np.array([-1.0, -1.0, 1.0])  # R @ Rz(pi): the x and y columns flip
        same = np.minimum(np.abs(ra - rb).max(axis=(1, 2)), np.abs(ra - twin).max(axis=(1, 2)))
        assert same.max() < 1e-4, same
        np.testing.assert_allclose(np.asarray(a)[:, 4:], np.asarray(b)[:, 4:], atol=1e-5)

    got, want = jax.jit(lambda s: (jax.vmap(expert.nearest_goal)(s), jax.vmap(by_hand)(s)))(states)
    assert_same_grasp(got, want)

    fixed, mask, _ = drift_episodes(env, expert, 0, False)(DRIFT_KEYS, jnp.array(False))
    nearest, _, _ = drift_episodes(env, expert, 0, True)(DRIFT_KEYS, jnp.array(False))
    mask = np.asarray(mask)
    np.testing.assert_array_equal(np.asarray(nearest["points"]), np.asarray(fixed["points"]))
    np.testing.assert_array_equal(np.asarray(nearest["expert_action"]), np.asarray(fixed["expert_action"]))
    assert_same_grasp(nearest["goal"][:BATCH], got)  # step 0
    differs = np.abs(np.asarray(nearest["goal"]) - np.asarray(fixed["goal"])).max(axis=1) > 1e-3
    assert differs[mask].mean() > 0.2, differs[mask].mean()

    expert_rows, _, _ = drift_episodes(env, expert, 0, False)(DRIFT_KEYS, jnp.array(True))
    expert_nearest, _, _ = drift_episodes(env, expert, 0, True)(DRIFT_KEYS, jnp.array(True))
    np.testing.assert_array_equal(np.asarray(expert_nearest["goal"]), np.asarray(expert_rows["goal"]))
