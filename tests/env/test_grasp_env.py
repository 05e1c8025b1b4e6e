"""The batched grasping environment: placement, control accuracy, physics that grasps, vmap, robustness."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.config import EnvConfig
from gatac_jax.env.autoreset import AutoReset
from gatac_jax.env.faults import fault_episodes
from gatac_jax.env.grasp import CLOSE, LIFT, POLICY, GraspEnv
from gatac_jax.env.rollout import scripted_tail
from gatac_jax.sim import control, geometry, object_spec
from gatac_jax.sim.camera import CameraConfig
from gatac_jax.sim.scene import TABLE_TOP_Z

from helpers import oracle

BATCH = 4
# A short policy phase keeps the tests cheap: 4 actions, then close (1) and lift (10): 15 env steps in all.
# A 24 x 24 camera keeps ray casting cheap on the CPU. The grasp trigger is off: these tests close the gripper at
# the oracle's grasp pose, not where the cage test would fire (tests/sim/test_camera.py covers the trigger).
CONFIG = EnvConfig(horizon=4, camera=CameraConfig(24, 24), grasp_trigger=False)


class Compiled:
    """One env with its jitted, batched functions, compiled once per module (and cached across runs)."""

    def __init__(self, obj):
        self.env = GraspEnv(obj, CONFIG)
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step))
        self.with_hand_pose = jax.jit(jax.vmap(self.env.with_hand_pose))
        self.hand_pose = jax.jit(jax.vmap(lambda d: control.hand_pose(d, self.env.index)))
        self.object_pose = jax.jit(jax.vmap(self.env.object_pose))

    def keys(self, seed, n=BATCH):
        return jax.random.split(jax.random.PRNGKey(seed), n)


@pytest.fixture(scope="module")
def box():
    return Compiled(object_spec.TEST_BOX)


@pytest.fixture(scope="module")
def can():
    return Compiled(object_spec.TEST_CAN)


def run_oracle(c: Compiled, state, grasp_fn):
    """Starts each env at the standoff of its grasp and lets the oracle finish the episode."""
    grasp_pos, grasp_rot = jax.vmap(grasp_fn)(*c.object_pose(state.data))
    state = c.with_hand_pose(state, *jax.vmap(oracle.standoff_pose)(grasp_pos, grasp_rot))
    assert bool(state.info["reset_ok"].all())
    act = jax.jit(jax.vmap(oracle.oracle_action))
    for _ in range(CONFIG.steps_per_episode):
        hand_pos, hand_rot = c.hand_pose(state.data)
        state = c.step(state, act(hand_pos, hand_rot, grasp_pos, grasp_rot))
    return state


def test_reset_places_object_on_table_and_hand_looking_at_it(box):
    state = box.reset(box.keys(0, BATCH))
    obj_pos, obj_quat = box.object_pose(state.data)
    obj_pos, obj_quat = np.asarray(obj_pos), np.asarray(obj_quat)
    assert np.all((obj_pos[:, 0] >= 0.40) & (obj_pos[:, 0] <= 0.45))
    assert np.all(np.abs(obj_pos[:, 1]) <= 0.125)
    np.testing.assert_allclose(obj_pos[:, 2], TABLE_TOP_Z + object_spec.TEST_BOX.rest_height, atol=1e-6)
    np.testing.assert_allclose(np.abs(obj_quat[:, 1:3]), 0.0, atol=1e-6)  # yaw only
    assert bool(state.info["reset_ok"].all())
    hand_pos, hand_rot = map(np.asarray, box.hand_pose(state.data))
    to_object = obj_pos - hand_pos
    dist = np.linalg.norm(to_object, axis=-1)
    cos = np.einsum("bi,bi->b", hand_rot[:, :, 2], to_object) / dist
    assert np.all(cos > np.cos(np.radians(5.0)))
    assert np.all((dist > 0.15) & (dist < 0.6))
    assert np.all(hand_pos[:, 2] >= 0.2 - 1e-3)
    assert not bool(state.done.any())


def test_object_at_rest_drifts_less_than_2mm_in_2s(box):
    state = box.reset(box.keys(1))
    start, _ = box.object_pose(state.data)
    for _ in range(14):  # 14 x 0.15 s = 2.1 s with the hand held still, far from the object
        state = box.step(state, jnp.zeros((BATCH, 6)))
    end, _ = box.object_pose(state.data)
    assert float(jnp.linalg.norm(end - start, axis=-1).max()) < 2e-3


def test_free_space_delta_pose_is_reached_within_1cm_and_5deg(box):
    state = box.reset(box.keys(2))
    # Hand 35 cm above the table, pointing down, well away from the object.
    start_pos = jnp.tile(jnp.array([0.35, 0.0, 0.35]), (BATCH, 1))
    start_rot = jnp.tile(geometry.look_at_rotation(jnp.array([0.0, 0.0, -1.0])), (BATCH, 1, 1))
    state = box.with_hand_pose(state, start_pos, start_rot)
    actions = jnp.array([
        [0.06, -0.06, 0.06, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, np.pi / 6, -np.pi / 6, np.pi / 6],
        [-0.04, 0.05, -0.03, -0.3, 0.2, -0.4],
        [0.03, 0.02, -0.05, 0.25, 0.3, 0.1],
    ])
    pos, rot = box.hand_pose(state.data)
    target_pos, target_rot = jax.vmap(geometry.apply_delta_pose)(pos, rot, actions)
    state = box.step(state, actions)
    pos, rot = box.hand_pose(state.data)
    assert float(jnp.linalg.norm(pos - target_pos, axis=-1).max()) < 0.01
    assert float(jnp.degrees(geometry.rotation_angle(rot, target_rot)).max()) < 5.0


def test_top_down_grasp_lifts_the_box(box):
    def grasp(obj_pos, obj_quat):  # TCP 2.5 cm below the top of the 10 cm box
        return oracle.top_down_grasp(obj_pos, oracle.object_yaw(obj_quat), obj_pos[2] + 0.025)

    state = run_oracle(box, box.reset(box.keys(3)), grasp)
    assert bool(state.done.all())
    assert bool(state.info["success"].all()), np.asarray(box.object_pose(state.data)[0])
    assert float(state.reward.min()) == 1.0


def test_side_grasp_lifts_the_can(can):
    def grasp(obj_pos, obj_quat):  # TCP on the can's axis, 1 cm above its middle
        del obj_quat
        return oracle.side_grasp(obj_pos, obj_pos[2] + 0.01)

    state = run_oracle(can, can.reset(can.keys(4)), grasp)
    assert bool(state.done.all())
    assert bool(state.info["success"].all()), np.asarray(can.object_pose(state.data)[0])


def test_the_scripted_tail_without_the_camera_equals_stepping_on_with_it(can):
    """After the horizon steps, `scripted_tail` (no camera, actions ignored) ends every episode as the ordinary
    steps do: same physics, same success; only the observation keeps its last value."""
    def grasp(obj_pos, obj_quat):
        del obj_quat
        return oracle.side_grasp(obj_pos, obj_pos[2] + 0.01)

    state = can.reset(can.keys(4))
    grasp_pos, grasp_rot = jax.vmap(grasp)(*can.object_pose(state.data))
    state = can.with_hand_pose(state, *jax.vmap(oracle.standoff_pose)(grasp_pos, grasp_rot))
    act = jax.jit(jax.vmap(oracle.oracle_action))
    for _ in range(CONFIG.horizon):
        state = can.step(state, act(*can.hand_pose(state.data), grasp_pos, grasp_rot))
    assert not bool((state.info["phase"] == POLICY).any())
    stepped = state
    for _ in range(CONFIG.close_steps + CONFIG.lift_steps):
        stepped = can.step(stepped, jnp.ones((BATCH, 6)))  # actions are ignored in the scripted phases
    tail = jax.jit(lambda s: scripted_tail(can.env, s))(state)
    assert bool(tail.done.all()) and bool(tail.info["success"].all())
    np.testing.assert_array_equal(np.asarray(tail.info["success"]), np.asarray(stepped.info["success"]))
    np.testing.assert_allclose(np.asarray(tail.data.qpos), np.asarray(stepped.data.qpos), atol=1e-3)
    np.testing.assert_array_equal(np.asarray(tail.obs["points"]), np.asarray(state.obs["points"]))


def test_episode_phases_and_no_success_without_a_grasp(box):
    state = box.reset(box.keys(5))
    phases = []
    for _ in range(CONFIG.steps_per_episode):
        phases.append(np.asarray(state.info["phase"][0]))
        state = box.step(state, jnp.zeros((BATCH, 6)))
    assert phases == [POLICY] * 4 + [CLOSE] * CONFIG.close_steps + [LIFT] * CONFIG.lift_steps
    assert bool(state.done.all()) and not bool(state.info["success"].any())
    assert float(state.reward.max()) == 0.0
    frozen = box.step(state, jnp.ones((BATCH, 6)))  # a finished episode stays as it ended
    np.testing.assert_array_equal(np.asarray(frozen.data.qpos), np.asarray(state.data.qpos))


def test_a_diverged_simulation_ends_the_episode_as_a_failure(box):
    """An env whose physics turns non-finite (here: a NaN velocity injected into env 0) is done at once, without
    success, and keeps its last finite positions; the other envs are untouched."""
    state = box.reset(box.keys(6))
    broken = state.replace(data=state.data.replace(
        qvel=state.data.qvel.at[0, box.env.index.object_dof].set(jnp.nan)))
    out = box.step(broken, jnp.zeros((BATCH, 6)))
    assert bool(out.done[0]) and not bool(out.info["success"][0])
    np.testing.assert_array_equal(np.asarray(out.info["diverged"]), [True] + [False] * (BATCH - 1))
    np.testing.assert_array_equal(np.asarray(out.data.qpos[0]), np.asarray(state.data.qpos[0]))
    assert np.isfinite(np.asarray(out.obs["points"])).all()
    assert not bool(out.done[1:].any())
    # The diverging step executed its action; the frozen env's later steps execute none, so the episode loop
    # (`rollout.run`) stores no further transition of it.
    assert bool(out.info["policy_step"].all())
    after = box.step(out, jnp.zeros((BATCH, 6)))
    assert not bool(after.info["policy_step"][0]) and bool(after.info["policy_step"][1:].all())
    np.testing.assert_array_equal(np.asarray(after.data.qpos[0]), np.asarray(out.data.qpos[0]))


def test_vmapped_batch_equals_single_runs(box):
    keys = box.keys(6)
    actions = jax.random.uniform(jax.random.PRNGKey(7), (3, BATCH, 6), minval=-1.0, maxval=1.0)
    actions = actions * jnp.array([0.06] * 3 + [np.pi / 6] * 3)
    batched = box.reset(keys)
    for a in actions:
        batched = box.step(batched, a)
    reset_one, step_one = jax.jit(box.env.reset), jax.jit(box.env.step)
    for i in range(BATCH):
        single = reset_one(keys[i])
        for a in actions:
            single = step_one(single, a[i])
        np.testing.assert_allclose(np.asarray(single.data.qpos), np.asarray(batched.data.qpos[i]), atol=2e-4)


def test_autoreset_starts_a_new_episode_and_reports_the_old_one(box):
    env = AutoReset(box.env)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(box.keys(8))
    first_start = np.asarray(state.info["object_start"])
    dones = []
    for _ in range(CONFIG.steps_per_episode):
        state = step(state, jnp.zeros((BATCH, 6)))
        dones.append(bool(state.done.all()))
    assert dones == [False] * (CONFIG.steps_per_episode - 1) + [True]
    assert np.all(np.asarray(state.info["step"]) == 0)  # already the next episode
    assert np.all(np.asarray(state.info["phase"]) == POLICY)
    assert not np.allclose(np.asarray(state.info["object_start"]), first_start)
    state = step(state, jnp.zeros((BATCH, 6)))
    assert not bool(state.done.any()) and np.all(np.asarray(state.info["step"]) == 1)


def test_random_and_malformed_actions_reach_neither_the_physics_nor_the_observations(box):
    """200 episodes of random actions over the whole action range, 5 % of their components NaN or inf
    (`env/faults.py`, the R3 stress of `python -m gatac_jax.bench faults`). In 10 of them a NaN velocity is
    injected at the reset: exactly those diverge, end as failures at their first step and are counted; no non-finite
    value reaches an observation, nor the final physics state of any other episode."""
    dof = box.env.index.object_dof

    def inject(states, broken):
        qvel = states.data.qvel.at[:, dof].set(jnp.where(broken, jnp.nan, states.data.qvel[:, dof]))
        return states.replace(data=states.data.replace(qvel=qvel))

    run = jax.jit(lambda keys, broken: fault_episodes(box.env, keys, jnp.zeros((BATCH,), jnp.int32), 0.05,
                                                      start=lambda s: inject(s, broken)))
    injected, diverged = [], []
    for round_ in range(200 // BATCH):
        broken = (np.arange(BATCH) == round_ % BATCH) & (round_ % 5 == 0)
        out = jax.device_get(run(box.keys(100 + round_), jnp.asarray(broken)))
        assert int(np.sum(out["nonfinite_obs"])) == 0
        # An injected env's last finite state is its start, whose velocity the test made NaN: it ends at its first
        # step. Every other env ends finite.
        assert not np.any(out["nonfinite_state"] & ~broken)
        assert np.all(out["steps"][broken] == 1)
        assert not np.any(out["success"] & out["diverged"])
        injected.append(broken)
        diverged.append(out["diverged"])
    np.testing.assert_array_equal(np.concatenate(diverged), np.concatenate(injected))
    assert int(np.sum(injected)) == 10


def test_non_multiple_control_period_is_rejected():
    with pytest.raises(ValueError, match="not a multiple"):
        GraspEnv(object_spec.TEST_BOX, EnvConfig(control_dt=0.1234, camera=None))
