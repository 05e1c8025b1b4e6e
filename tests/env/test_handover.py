"""The handover env: the hand carries the object, Handover-Sim's release rule, success, and each failure on a case
built to cause it."""

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.config import EnvConfig, HandoverConfig
from gatac_jax.env import handover_rollout, pointcloud, rollout
from gatac_jax.env.grasp import POLICY
from gatac_jax.env.handover import RETREAT, WAIT, HandoverEnv
from gatac_jax.expert import handover as handover_expert
from gatac_jax.expert.policy import Expert, ExpertConfig
from gatac_jax.objects.grasps import sample_grasps
from gatac_jax.sim import control, geometry, human_hand, object_spec
from gatac_jax.sim.camera import CameraConfig
from gatac_jax.sim.gripper import TCP_OFFSET
from gatac_jax.sim.scene import TABLE_TOP_Z

from helpers import oracle

BATCH = 2
# As tests/env/test_grasp_env.py: 4 policy actions, a 24 x 24 camera, the trigger off (the oracle grasps).
CONFIG = HandoverConfig(env=EnvConfig(horizon=4, camera=CameraConfig(24, 24), grasp_trigger=False))
HOLD = jnp.array([[0.50, -0.05, 0.25], [0.52, 0.05, 0.27]])  # m: the object's static hold positions, one per env


class Compiled:
    """The env and its jitted, batched functions, compiled once for the module."""

    def __init__(self):
        self.env = HandoverEnv(object_spec.TEST_BOX, CONFIG)
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step))
        self.restart = jax.jit(jax.vmap(self.env.restart))
        self.with_hand_pose = jax.jit(jax.vmap(self.env.with_hand_pose))
        self.hand_pose = jax.jit(jax.vmap(lambda d: control.hand_pose(d, self.env.index)))
        self.object_pose = jax.jit(jax.vmap(self.env.object_pose))
        self.grip_pose = jax.jit(jax.vmap(human_hand.grip_pose))

    def start(self, seed):
        return self.reset(jax.random.split(jax.random.PRNGKey(seed), BATCH))

    def static_hold(self, state):
        """Restarts the episodes with the hand still at `HOLD` from the start (no approach, no sway)."""
        traj = state.info["trajectory"]
        zeros = jnp.zeros_like(traj.sway_amplitude)
        static = traj._replace(start_pos=HOLD, hold_pos=HOLD, start_yaw=jnp.zeros(BATCH), hold_yaw=jnp.zeros(BATCH),
                               approach_time=jnp.zeros(BATCH), sway_amplitude=zeros)
        return self.restart(state, static)

    def run(self, state, steps, action_fn=None):
        for _ in range(steps):
            action = jnp.zeros((BATCH, 6)) if action_fn is None else action_fn(state)
            state = self.step(state, action)
        return state


@pytest.fixture(scope="module")
def c():
    return Compiled()


def top_down_grasp(c, state):
    """Grasp poses (hand pos (B, 3), rot (B, 3, 3)): top-down, the TCP 2.5 cm below the top of the 10 cm box."""
    pos, quat = c.object_pose(state.data)
    return jax.vmap(lambda p, q: oracle.top_down_grasp(p, oracle.object_yaw(q), p[2] + 0.025))(pos, quat)


def test_the_object_rides_the_moving_hand_until_released_then_falls_and_drops(c):
    state = c.run(c.start(0), 10)  # 1.5 s, mid-approach: the robot stays far from the hand
    t = state.info["time_step"].astype(jnp.float32) * CONFIG.env.control_dt
    grip_pos, _ = c.grip_pose(state.info["trajectory"], t)
    obj_pos, _ = c.object_pose(state.data)
    start = state.info["trajectory"].start_pos
    assert float(jnp.linalg.norm(grip_pos - start, axis=-1).min()) > 0.1  # it did move
    # The drive (a 5 Hz spring with the trajectory's velocity fed forward) lags the grip by ~0.5 mm mid-approach.
    np.testing.assert_allclose(np.asarray(obj_pos), np.asarray(grip_pos), atol=2e-3)
    assert bool(state.info["held"].all()) and not bool(state.done.any())

    # Nothing holds the object once it is released (the human hand does not collide with it): it flies on with
    # the velocity the hand gave it and falls freely.
    released = state.replace(info=dict(state.info, held=jnp.zeros(BATCH, bool)))
    velocity = np.asarray(state.data.qvel[:, c.env.index.object_dof:c.env.index.object_dof + 3])
    assert float(np.linalg.norm(velocity, axis=-1).min()) > 0.02  # m/s: carried, not at rest
    # The first physics step still has the drive that the step before it set (then released for good).
    fallen = c.step(released, jnp.zeros((BATCH, 6)))
    dt = CONFIG.env.control_dt
    expected = np.asarray(obj_pos) + velocity * dt - np.array([0.0, 0.0, 0.5 * 9.81 * dt**2])  # 0.110 m of fall
    np.testing.assert_allclose(np.asarray(c.object_pose(fallen.data)[0]), expected, atol=6e-3)
    landed = c.run(fallen, 3)
    assert bool(landed.info["drop"].all()) and bool(landed.done.all())
    assert not bool(landed.info["success"].any()) and not bool(landed.info["hand_contact"].any())
    assert float(c.object_pose(landed.data)[0][:, 2].min()) > TABLE_TOP_Z - 0.01


def test_the_observed_points_are_the_current_view_of_the_moving_object_alone(c):
    """Handover-Sim's observation (`HandoverConfig.points` "view"): every point lies on the object where it is now,
    though it moved > 10 cm over the steps before; the tabletop's world-frame accumulation leaves points along its
    path (up to 0.2 m from the object in this scene)."""
    assert CONFIG.points == "view"
    state = c.run(c.start(0), 14)  # 2.1 s: near the end of the approach, close enough for the 24 x 24 camera
    start = state.info["trajectory"].start_pos
    obj_pos, obj_quat = c.object_pose(state.data)
    assert float(jnp.linalg.norm(obj_pos - start, axis=-1).min()) > 0.1
    hand_pos, hand_rot = c.hand_pose(state.data)
    world = hand_pos[:, None] + jnp.einsum("bij,bnj->bni", hand_rot, state.obs["points"])
    local = jnp.einsum("bni,bij->bnj", world - obj_pos[:, None], jax.vmap(geometry.quat_wxyz_to_matrix)(obj_quat))
    half = np.asarray(object_spec.TEST_BOX.parts[0].size)  # the 5 x 5 x 10 cm box: half extents
    assert bool(state.obs["valid"].all())
    for b in range(BATCH):
        assert len(np.unique(np.asarray(local[b]), axis=0)) > 5  # the camera sees the object
        distance = np.abs(np.asarray(local[b]))  # (N, 3) m from the box's centre along its axes
        assert np.all(distance < half + 0.004), distance.max(axis=0)


def test_points_accumulate_keeps_the_tabletops_buffer_where_view_replaces_it(c):
    """The two `HandoverConfig.points` on the same buffer and view (outside jit: the dispatch is Python)."""
    accumulating = copy.copy(c.env)
    accumulating.handover = dataclasses.replace(CONFIG, points="accumulate")
    key = jax.random.PRNGKey(0)
    old = pointcloud.accumulate(pointcloud.init_buffer(64), jnp.zeros((20, 3)), jnp.arange(20) < 10,
                                jnp.asarray(0), key)
    view, seen = jnp.ones((20, 3)), jnp.arange(20) < 5
    replaced = c.env._accumulate(old, view, seen, jnp.asarray(0), key)
    accumulated = accumulating._accumulate(old, view, seen, jnp.asarray(0), key)
    assert int(replaced["valid"].sum()) == 5 and bool(jnp.all(replaced["points"][replaced["valid"]] == 1.0))
    assert int(accumulated["valid"].sum()) == 15


def test_a_scripted_grasp_on_a_static_hold_is_released_by_the_pads_and_succeeds(c):
    state = c.static_hold(c.start(1))
    grasp_pos, grasp_rot = top_down_grasp(c, state)
    state = c.with_hand_pose(state, *jax.vmap(oracle.standoff_pose)(grasp_pos, grasp_rot))
    assert bool(state.info["reset_ok"].all())

    def act(s):
        return jax.vmap(oracle.oracle_action)(*c.hand_pose(s.data), grasp_pos, grasp_rot)

    # Policy (4 steps) and close (3 steps, 0.45 s): held until the pads have touched it for 0.1 s, then released.
    state = c.run(state, CONFIG.env.horizon, act)
    assert bool(state.info["held"].all())
    start, _ = c.object_pose(state.data)
    state = c.run(state, c.env.close_steps)
    assert not bool(state.info["held"].any()), "the pads never released the object"
    assert bool((state.info["phase"] == RETREAT).all())

    state = c.run(state, 12)
    assert bool(state.info["success"].all()), np.asarray(c.hand_pose(state.data)[0])
    assert bool(state.done.all()) and float(state.reward.min()) == 1.0
    assert not bool(state.info["hand_contact"].any() | state.info["drop"].any() | state.info["timeout"].any())
    hand_pos, _ = c.hand_pose(state.data)
    assert float(jnp.linalg.norm(hand_pos - jnp.asarray(CONFIG.goal), axis=-1).max()) < CONFIG.goal_radius
    # The object went with the hand (the goal is 0.2 m nearer the robot), still between the fingers.
    end, _ = c.object_pose(state.data)
    assert float(jnp.linalg.norm(end - start, axis=-1).min()) > 0.08
    hand_pos, hand_rot = c.hand_pose(state.data)
    tcp = hand_pos + TCP_OFFSET * hand_rot[:, :, 2]
    assert float(jnp.linalg.norm(end - tcp, axis=-1).max()) < 0.03


def test_an_off_centre_grip_is_centred_by_the_fingers_then_released(c):
    # The top-down grasp 1 cm off the box's axis along the finger travel: one finger meets the box first. The held
    # object gives (a force-limited spring, not a weld), so the coupled fingers push it between them and both pads
    # hold it for the 0.1 s that releases it (a kinematic object left one pad chattering and was never released).
    state = c.static_hold(c.start(1))  # the scene of the centred scripted grasp above
    grasp_pos, grasp_rot = top_down_grasp(c, state)
    grasp_pos = grasp_pos + 0.01 * grasp_rot[:, :, 1]
    state = c.with_hand_pose(state, *jax.vmap(oracle.standoff_pose)(grasp_pos, grasp_rot))
    assert bool(state.info["reset_ok"].all())
    state = c.run(state, CONFIG.env.horizon,
                  lambda s: jax.vmap(oracle.oracle_action)(*c.hand_pose(s.data), grasp_pos, grasp_rot))
    before, _ = c.object_pose(state.data)
    state = c.run(state, c.env.close_steps)
    assert not bool(state.info["held"].any()), "the pads never released the object"
    assert not bool(state.done.any())
    after, _ = c.object_pose(state.data)
    # Pushed toward the hand's axis along the finger travel, by about the offset.
    shift = jnp.einsum("bi,bi->b", after - before, grasp_rot[:, :, 1])
    assert float(shift.min()) > 0.004 and float(shift.max()) < 0.016, np.asarray(shift)


def test_a_pad_contact_is_one_inside_handover_sims_box_of_either_finger(c):
    # One contact between the left finger's body geom and the object, placed in the finger's frame: on its inner
    # face (inside the box: a pad contact), then 1.2 cm out from it (outside: robot contact only).
    state = jax.tree.map(lambda x: x[0], c.static_hold(c.start(4)))
    data = state.data
    (left_geoms, left_body), _ = c.env.fingers
    finger_box = next(g for g in left_geoms if c.env.mj_model.geom(g).name == "left_finger_body")
    contact = data._impl.contact
    rot, origin = data.xmat[left_body], data.xpos[left_body]

    def flags(local_point):
        pos = contact.pos.at[0].set(origin + rot @ jnp.asarray(local_point))
        geom = contact.geom.at[0].set(jnp.array([finger_box, c.env.index.object_geoms[0]]))
        one = contact.replace(pos=pos, geom=geom, dist=jnp.full_like(contact.dist, 1.0).at[0].set(-1e-3))
        return {k: bool(v) for k, v in c.env._contacts(data.replace(_impl=data._impl.replace(contact=one))).items()}

    inner = flags([0.0, 0.004, 0.02])
    assert inner["left_pad"] and inner["robot"] and not inner["right_pad"]
    outer = flags([0.0, 0.016, 0.02])
    assert not outer["left_pad"] and outer["robot"]
    beyond_tip = flags([0.0, 0.0, 0.06])
    assert not beyond_tip["left_pad"] and beyond_tip["robot"]


def test_touching_the_human_hand_ends_the_episode_as_hand_contact(c):
    state = c.static_hold(c.start(2))
    # The gripper top-down, fingers along world y, one pad right above the middle human finger (grip +x of the
    # object, 4.8 cm out), the fingertips 4 cm above it; then straight down through it.
    obj_pos, _ = c.object_pose(state.data)
    finger_top = human_hand.part_offsets(c.env.extents[0])[1, 2] + human_hand.FINGER_HALF_LENGTH \
        + human_hand.FINGER_RADIUS
    tcp = obj_pos + jnp.stack([human_hand.part_offsets(c.env.extents[0])[1, 0], 0.047, finger_top + 0.05])
    rot = jnp.tile(jnp.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]), (BATCH, 1, 1))  # x, -y, -z
    state = c.with_hand_pose(state, tcp + jnp.array([0.0, 0.0, TCP_OFFSET]), rot)
    assert bool(state.info["reset_ok"].all()) and not bool(state.info["hand_contact"].any())
    down = jnp.tile(jnp.array([0.0, 0.0, 0.03, 0.0, 0.0, 0.0]), (BATCH, 1))  # hand z points down
    state = c.run(state, 3, lambda s: down)
    assert bool(state.info["hand_contact"].all()) and bool(state.done.all())
    assert not bool(state.info["success"].any())


def test_an_episode_that_never_grasps_times_out_at_13_s(c):
    state = c.run(c.start(3), CONFIG.timeout_steps - 1)  # the robot closes in the air and retreats: no release
    assert not bool(state.done.any()) and bool(state.info["held"].all())
    state = c.step(state, jnp.zeros((BATCH, 6)))
    assert CONFIG.timeout_steps * CONFIG.env.control_dt >= CONFIG.timeout
    assert bool(state.info["timeout"].all()) and bool(state.done.all())
    assert not bool(state.info["success"].any() | state.info["hand_contact"].any() | state.info["drop"].any())


def test_config_rejects_a_timeout_inside_the_wait():
    with pytest.raises(ValueError):
        dataclasses.replace(CONFIG, wait_time=3.0, timeout=2.0)


def test_the_episode_driver_runs_every_episode_to_its_end_and_reports_handover_sims_outcome(c):
    """`handover_rollout.run` over the whole timeout: env 0 grasps a static hold (the scripted grasp above) and
    succeeds; env 1 never moves toward the object and times out at 13 s. Outcome flags and exec times agree with
    the step-by-step episodes of the tests above."""
    grasping = c.static_hold(c.start(1))
    grasp_pos, grasp_rot = top_down_grasp(c, grasping)
    grasping = c.with_hand_pose(grasping, *jax.vmap(oracle.standoff_pose)(grasp_pos, grasp_rot))
    idle = c.start(3)
    first = jnp.array([True, False])
    states = jax.tree.map(lambda a, b: jnp.where(first.reshape((BATCH,) + (1,) * (a.ndim - 1)), a, b), grasping, idle)

    def decide(s, key):
        action = jax.vmap(oracle.oracle_action)(*c.hand_pose(s.data), grasp_pos, grasp_rot)
        return rollout.Decision(jnp.where(first[:, None], action, 0.0), jnp.zeros(BATCH, bool),
                                jnp.zeros(BATCH, bool))

    keys = handover_rollout.step_keys(jax.random.PRNGKey(0), c.env)
    assert keys.shape[0] == CONFIG.timeout_steps
    final = jax.jit(lambda s, k: handover_rollout.run(c.env, s, k, decide))(states, keys)
    out = handover_rollout.outcome(c.env, final)
    assert bool(final.done.all())
    np.testing.assert_array_equal(out["success"], [True, False])
    np.testing.assert_array_equal(out["timeout"], [False, True])
    assert not bool(out["hand_contact"].any() | out["drop"].any() | out["diverged"].any())
    # The grasp: 4 policy steps, 3 closing, then the retreat until the hand is within 0.15 m of the goal.
    assert CONFIG.env.horizon + c.env.close_steps < int(final.info["time_step"][0]) < CONFIG.timeout_steps
    np.testing.assert_allclose(out["exec_time"], final.info["time_step"] * CONFIG.env.control_dt)
    assert float(out["exec_time"][1]) == pytest.approx(CONFIG.timeout_steps * CONFIG.env.control_dt)
    np.testing.assert_array_equal(out["steps"], [CONFIG.env.horizon, CONFIG.env.horizon])
    with pytest.raises(ValueError, match="step keys"):
        handover_rollout.run(c.env, states, keys[:-1], decide)


def _scripted_tally(c, contacts, held=True, goal=None):
    """Runs `HandoverEnv._tally` over one env's physics steps with the contacts of each step given (dicts of
    `_contacts`' flags, False where unnamed) instead of read from the engine; `goal` moves the success goal (m).
    Returns the tally after each step."""
    env = copy.copy(c.env)
    if goal is not None:
        env.handover = dataclasses.replace(env.handover, goal=tuple(float(x) for x in goal))
    state = jax.tree.map(lambda x: x[0], c.static_hold(c.start(4)))
    tally = {k: state.info[k] for k in ("held", "pad_count", "passive_count", "success_count", "success",
                                        "hand_contact", "drop")}
    tally["held"] = jnp.asarray(held)
    names = ("left_pad", "right_pad", "robot", "human", "table")
    out = []
    for flags in contacts:
        env._contacts = lambda data, flags=flags: {n: jnp.asarray(n in flags) for n in names}
        _, tally = env._tally(env.model(state.info["object_id"]), state.data, tally, state.info, jnp.zeros(()))
        out.append(jax.tree.map(np.asarray, tally))
    return out, state


def test_the_release_needs_unbroken_pad_contact_or_robot_contact_without_the_pads_for_0_1_s(c):
    n = c.env.release_substeps
    assert n == round(CONFIG.release_time / 0.005) == 20
    both = {"left_pad", "right_pad", "robot"}
    # Both pads for n - 1 steps, one step apart, then n steps: released at the n-th unbroken step, not before.
    steps, _ = _scripted_tally(c, [both] * (n - 1) + [set()] + [both] * n)
    held = [bool(s["held"]) for s in steps]
    assert all(held[:2 * n - 1]) and not held[2 * n - 1]
    assert int(steps[n - 2]["pad_count"]) == n - 1 and int(steps[n - 1]["pad_count"]) == 0
    # The passive rule: the robot touching the object with neither pad, for n steps.
    steps, _ = _scripted_tally(c, [{"robot"}] * n)
    assert [bool(s["held"]) for s in steps] == [True] * (n - 1) + [False]
    # One pad is neither rule: the object stays in the human hand.
    steps, _ = _scripted_tally(c, [{"left_pad", "robot"}] * (2 * n))
    assert all(bool(s["held"]) for s in steps)
    assert not any(bool(s["success"]) or bool(s["drop"]) for s in steps)


def test_success_needs_both_pads_with_the_hand_within_the_goal_radius_for_0_1_s(c):
    n = c.env.success_substeps
    both = {"left_pad", "right_pad", "robot"}
    state = jax.tree.map(lambda x: x[0], c.static_hold(c.start(4)))
    hand = np.asarray(state.data.xpos[c.env.index.hand_body])
    inside = hand + np.array([CONFIG.goal_radius - 0.01, 0.0, 0.0])  # the goal 0.14 m from the hand
    outside = hand + np.array([CONFIG.goal_radius + 0.01, 0.0, 0.0])
    steps, _ = _scripted_tally(c, [both] * (n - 1) + [{"robot"}] + [both] * n, held=False, goal=inside)
    success = [bool(s["success"]) for s in steps]
    assert not any(success[:2 * n - 1]) and success[2 * n - 1]
    steps, _ = _scripted_tally(c, [both] * (2 * n), held=False, goal=outside)
    assert not any(bool(s["success"]) for s in steps)
    # Released, off both pads and on the table: a drop (and never a success).
    steps, _ = _scripted_tally(c, [{"table"}], held=False, goal=inside)
    assert bool(steps[0]["drop"]) and not bool(steps[0]["success"])


def test_the_hand_moves_smoothly_from_start_to_hold_then_sways_about_it_from_zero():
    traj = human_hand.Trajectory(
        start_pos=jnp.array([0.9, 0.1, 0.2]), hold_pos=jnp.array([0.5, -0.05, 0.3]), start_yaw=jnp.array(0.3),
        hold_yaw=jnp.array(0.1), approach_time=jnp.array(2.0), sway_amplitude=jnp.array([0.01, 0.01, 0.008, 0.05]),
        sway_frequency=jnp.array([0.2, 0.3, 0.4, 0.5]), sway_phase=jnp.array([0.5, 1.0, 2.0, 3.0]))
    times = jnp.linspace(0.0, 13.0, 2601)  # 5 ms apart
    pos, yaw = jax.vmap(lambda t: human_hand.grip_pose(traj, t))(times)
    np.testing.assert_allclose(pos[0], traj.start_pos, atol=1e-6)
    arrive = int(np.searchsorted(np.asarray(times), 2.0))
    np.testing.assert_allclose(pos[arrive], traj.hold_pos, atol=1e-6)
    np.testing.assert_allclose(yaw[arrive], traj.hold_yaw, atol=1e-6)
    # Minimum jerk: at rest at both ends of the move, no jump anywhere (its peak speed is 1.875 d / T = 0.40 m/s
    # for these 0.42 m in 2 s; the sway adds < 0.03 m/s).
    speed = np.linalg.norm(np.diff(np.asarray(pos), axis=0), axis=1) / 0.005
    assert speed[0] < 1e-3 and speed[arrive - 1] < 0.02 and speed.max() < 0.45
    # The sway: never beyond twice its amplitude from the hold pose, and it does move.
    after = np.asarray(pos[arrive:]) - np.asarray(traj.hold_pos)
    assert np.all(np.abs(after) <= 2 * np.asarray(traj.sway_amplitude[:3]) + 1e-6)
    assert np.all(np.ptp(after, axis=0) > 0.5 * np.asarray(traj.sway_amplitude[:3]))
    assert np.abs(np.asarray(yaw[arrive:]) - 0.1).max() <= 2 * 0.05 + 1e-6


def test_a_training_scene_holds_the_object_out_from_the_start_where_the_benchmark_would_hold_it(c):
    """`HandoverConfig.start_held` (`TrainConfig.scene` "handover"): the same draws, no approach; its policy phase
    fits `rollout.run`'s horizon, whose tail then runs to the timeout, which a scene that waits first cannot."""
    held = HandoverEnv(object_spec.TEST_BOX, dataclasses.replace(CONFIG, start_held=True))
    keys = jax.random.split(jax.random.PRNGKey(3), BATCH)
    benchmark, training = (jax.vmap(e.sample_trajectory)(keys) for e in (c.env, held))
    np.testing.assert_array_equal(training.hold_pos, benchmark.hold_pos)
    np.testing.assert_array_equal(training.hold_yaw, benchmark.hold_yaw)
    np.testing.assert_array_equal(training.start_pos, benchmark.hold_pos)
    assert np.all(np.asarray(training.approach_time) == 0.0)
    assert np.all(np.asarray(benchmark.approach_time) >= CONFIG.approach_time[0])
    pos, yaw = c.grip_pose(training, jnp.zeros(BATCH))
    np.testing.assert_allclose(pos, training.hold_pos, atol=1e-6)
    np.testing.assert_allclose(yaw, training.hold_yaw, atol=1e-6)
    later, _ = c.grip_pose(training, jnp.full(BATCH, 2.0))  # it sways about the hold pose, never beyond 2 amplitudes
    assert np.all(np.abs(np.asarray(later - training.hold_pos)) <= 2 * np.asarray(training.sway_amplitude[:, :3]))
    assert held.tail_steps == CONFIG.timeout_steps - CONFIG.env.horizon
    waiting = HandoverEnv(object_spec.TEST_BOX, dataclasses.replace(CONFIG, wait_time=3.0))
    with pytest.raises(ValueError, match="waits first"):
        waiting.tail_steps


def test_the_hold_variant_waits_at_the_initial_joints_whatever_the_action(c):
    """In the wait (`wait_time`, the "hold" variant) the action is ignored and the arm holds still; the policy
    phase starts after it."""
    env = copy.copy(c.env)
    env.wait_steps = 3
    step = jax.jit(jax.vmap(env.step))
    state = c.start(5)
    state = state.replace(info=dict(state.info, phase=jnp.full(BATCH, WAIT, jnp.int32)))
    start_pos, _ = c.hand_pose(state.data)
    push = jnp.tile(jnp.array([0.0, 0.0, 0.03, 0.0, 0.0, 0.0]), (BATCH, 1))  # 3 cm forward along the hand's z
    for i in range(3):
        assert bool((state.info["phase"] == WAIT).all())
        state = step(state, push)
    pos, _ = c.hand_pose(state.data)
    assert float(jnp.linalg.norm(pos - start_pos, axis=-1).max()) < 2e-3
    assert bool((state.info["phase"] == POLICY).all()) and int(state.info["step"].max()) == 0
    state = step(state, push)
    moved, _ = c.hand_pose(state.data)
    assert float(jnp.linalg.norm(moved - pos, axis=-1).min()) > 0.02
    assert int(state.info["step"].min()) == 1


@pytest.fixture(scope="module")
def expert(c):
    """The handover expert on the test box's grasp set; 3 approach steps, so that it arrives within the 4 policy
    steps of the test scene from its standoff."""
    poses = sample_grasps(object_spec.TEST_BOX).poses.astype(np.float32)
    return handover_expert.HandoverExpert(c.env, poses[None], np.ones((1, len(poses)), bool),
                                          ExpertConfig(approach_steps=3))


def test_the_expert_counts_a_grasp_through_the_human_fingers_as_not_clear_and_one_from_above_as_clear(c, expert):
    state = c.static_hold(c.start(1))  # grip yaw 0: the human fingers on the object's +x side
    top_pos, top_rot = top_down_grasp(c, state)
    obj_pos, _ = c.object_pose(state.data)
    # From the person's side: approach -x, fingers along y, the TCP at the object's centre.
    side_rot = jnp.tile(jnp.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), (BATCH, 1, 1))
    side_pos = obj_pos + jnp.array([TCP_OFFSET, 0.0, 0.0])
    assert np.allclose(np.linalg.det(np.asarray(side_rot)), 1.0)
    clearance = jax.jit(jax.vmap(lambda s, r, p: expert.hand_clearance(s, r[None], p[None])[0]))
    assert float(clearance(state, side_rot, side_pos).max()) < 0.0
    assert float(clearance(state, top_rot, top_pos).min()) > handover_expert.HAND_MARGIN


def test_the_expert_chooses_where_the_object_will_be_held_a_grasp_clear_of_the_human_hand(c, expert):
    tabletop = Expert(c.env, np.asarray(expert.grasp_poses), np.asarray(expert.grasp_valid), expert.config)
    hold_state = jax.jit(jax.vmap(lambda s: handover_expert.hold_state(c.env, s)))
    choose_at_hold = jax.jit(jax.vmap(expert.choose_at_hold))
    choose_anywhere = jax.jit(jax.vmap(tabletop.choose))
    clearance = jax.jit(jax.vmap(lambda s: expert.hand_clearance(s, *expert.world_grasps(s))))
    refused = 0
    for seed in range(6):
        state = c.start(10 + seed)  # the hand at the start of its approach, ~0.4 m from the hold
        hold = hold_state(state)
        held_at, _ = c.object_pose(hold.data)
        np.testing.assert_allclose(np.asarray(held_at), np.asarray(state.info["trajectory"].hold_pos), atol=1e-5)
        clear = np.asarray(clearance(hold)) > handover_expert.HAND_MARGIN  # (B, G)
        rows = np.arange(BATCH)
        # A clear grasp wherever there is one (a scene with none falls back to the whole set) ...
        np.testing.assert_array_equal(clear[rows, np.asarray(choose_at_hold(state))], clear.any(axis=1))
        # ... where the tabletop expert, choosing by distance alone, would reach through the human hand.
        refused += int((clear.any(axis=1) & ~clear[rows, np.asarray(choose_anywhere(hold))]).sum())
    assert refused > 0


def test_the_expert_grasps_the_held_object_and_hands_it_over(c, expert):
    state = c.static_hold(c.start(1))
    grasp = jax.jit(jax.vmap(expert.choose_at_hold))(state)
    rot, pos = jax.vmap(expert.world_grasps)(state, grasp)
    state = c.with_hand_pose(state, pos - expert.config.standoff * rot[:, :, 2], rot)
    assert bool(state.info["reset_ok"].all())
    act = jax.jit(jax.vmap(expert.act))
    step = jax.jit(jax.vmap(c.env.step))
    closed_at_grasp = np.zeros(BATCH, bool)
    for _ in range(CONFIG.env.horizon + c.env.close_steps + 12):
        action, _, at_grasp = act(state, grasp)
        closed_at_grasp |= np.asarray(at_grasp & (state.info["phase"] == POLICY))
        state = step(state, action, at_grasp, jnp.zeros(BATCH, bool))
    assert closed_at_grasp.all()
    assert bool(state.info["success"].all()), {k: np.asarray(state.info[k]) for k in handover_rollout.FAILURES}
