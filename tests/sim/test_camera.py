"""Wrist camera and point-cloud observation: surfaces, occlusion, accumulation and regularisation invariants."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from gatac_jax.config import EnvConfig
from gatac_jax.env import pointcloud
from gatac_jax.env.grasp import CLOSE, POLICY, GraspEnv
from gatac_jax.sim import camera, geometry, object_spec, scene
from gatac_jax.sim.camera import CameraConfig

from helpers import oracle

CAM = CameraConfig(48, 48)
HALF = np.array(object_spec.TEST_BOX.parts[0].size)


@pytest.fixture(scope="module")
def box_env():
    return GraspEnv(object_spec.TEST_BOX, EnvConfig(horizon=4, camera=CAM))


def looking_state(env, hand_offset, key=0):
    """A reset state with the hand at object + hand_offset (m), its approach axis at the object."""
    state = jax.jit(env.reset)(jax.random.PRNGKey(key))
    obj_pos, _ = env.object_pose(state.data)
    pos = obj_pos + jnp.asarray(hand_offset)
    return jax.jit(env.with_hand_pose)(state, pos, geometry.look_at_rotation(obj_pos - pos))


def in_object_frame(env, data, points_hand):
    hand_pos, hand_rot = data.xpos[env.index.hand_body], data.xmat[env.index.hand_body]
    obj_pos, obj_quat = env.object_pose(data)
    world = hand_pos + points_hand @ hand_rot.T
    return np.asarray((world - obj_pos) @ geometry.quat_wxyz_to_matrix(obj_quat)), np.asarray(
        (hand_pos + hand_rot @ jnp.asarray(camera.CAMERA_OFFSET) - obj_pos) @ geometry.quat_wxyz_to_matrix(obj_quat))


@pytest.mark.parametrize("offset", [(-0.15, 0.05, 0.25), (-0.25, -0.1, 0.1)])
def test_box_points_lie_on_its_visible_faces(box_env, offset):
    state = looking_state(box_env, offset)
    assert bool(state.info["reset_ok"])
    points, hit = jax.jit(lambda d: camera.capture(box_env.mjx_model, d, box_env.index, CAM))(state.data)
    pts, cam_pos = in_object_frame(box_env, state.data, points[hit])
    assert len(pts) > 20
    gap = np.abs(np.abs(pts) - HALF)  # distance to each face plane
    face_axis = np.argmin(gap, axis=1)
    assert np.all(gap[np.arange(len(pts)), face_axis] < 1e-3)  # on the surface
    assert np.all(np.abs(pts) <= HALF + 1e-3)
    normals = np.zeros_like(pts)
    normals[np.arange(len(pts)), face_axis] = np.sign(pts[np.arange(len(pts)), face_axis])
    assert np.all(np.einsum("ij,ij->i", normals, cam_pos - pts) > 0)  # only faces turned toward the camera
    assert not np.any((face_axis == 2) & (pts[:, 2] < 0))  # never the bottom face, which rests on the table


def test_an_interposed_geom_occludes_the_object(box_env):
    state = looking_state(box_env, (-0.15, 0.0, 0.25))
    obj_pos, _ = box_env.object_pose(state.data)
    spec = scene.build_spec(object_spec.TEST_BOX)
    # A plate halfway between camera and object, visible to rays (group 0), colliding with nothing.
    hand_pos = np.asarray(state.data.xpos[box_env.index.hand_body])
    centre = 0.5 * (hand_pos + np.asarray(obj_pos))
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.08, 0.08, 0.002], pos=centre.tolist(),
                            contype=0, conaffinity=0, group=0, rgba=[0.5, 0.5, 0.5, 1])
    model = spec.compile()
    index = scene.index_model(model)
    mx = scene.put_model(model)
    data = mjx.forward(mx, mjx.make_data(mx).replace(qpos=state.data.qpos))
    _, hit_clear = camera.capture(box_env.mjx_model, state.data, box_env.index, CAM)
    _, hit_blocked = jax.jit(lambda d: camera.capture(mx, d, index, CAM))(data)
    assert int(hit_clear.sum()) > 20
    assert int(hit_blocked.sum()) < 0.2 * int(hit_clear.sum())


def test_accumulation_keeps_a_shrinking_fraction_and_regularises_to_n():
    key = jax.random.PRNGKey(0)
    buf = pointcloud.init_buffer(300)
    new = jax.random.normal(key, (100, 3))
    valid = jnp.arange(100) < 80
    buf = pointcloud.accumulate(buf, new, valid, jnp.asarray(0), key)
    assert int(buf["valid"].sum()) == 80  # 0.95^0 keeps all
    buf = pointcloud.accumulate(buf, new + 10.0, valid, jnp.asarray(10), jax.random.PRNGKey(1))
    assert int(buf["valid"].sum()) == 80 + int(np.floor(0.95**10 * 80))
    newest = np.asarray(buf["points"][: int(np.floor(0.95**10 * 80))])
    assert np.all(newest > 5.0)  # prepended: the newest points come first
    valid_old = np.asarray(new[:80])
    kept = np.asarray(buf["points"][buf["valid"]])
    in_sources = [np.any(np.all(np.isclose(p, valid_old, atol=1e-5), -1))
                  or np.any(np.all(np.isclose(p - 10, valid_old, atol=1e-5), -1))
                  for p in kept]
    assert all(in_sources)  # nothing but observed points
    for capacity_points in (50, 2000):  # fewer and more than stored
        pts, ok = pointcloud.regularise(buf["points"], buf["valid"], capacity_points, jax.random.PRNGKey(2))
        assert pts.shape == (capacity_points, 3) and bool(ok.all())
        assert all(np.any(np.all(np.isclose(p, kept), -1)) for p in np.asarray(pts)[:200])
    empty_pts, empty_ok = pointcloud.regularise(jnp.zeros((10, 3)), jnp.zeros(10, bool), 16, key)
    assert not bool(empty_ok.any()) and bool(jnp.isfinite(empty_pts).all())


def test_a_view_with_points_replaces_the_buffer_and_one_without_keeps_it():
    """`pointcloud.current_view`, Handover-Sim's rule: min(floor(0.95^step * cap), n) points of the new view
    alone; an empty view leaves the last points in place."""
    key = jax.random.PRNGKey(0)
    old = pointcloud.accumulate(pointcloud.init_buffer(300), jnp.zeros((100, 3)), jnp.arange(100) < 90,
                                jnp.asarray(0), key)
    new = jax.random.normal(key, (100, 3)) + 10.0
    for step, n, expected in ((0, 80, 50), (10, 80, 29), (10, 20, 20)):  # floor(0.95^10 * 50) = 29
        buf = pointcloud.current_view(old, new, jnp.arange(100) < n, jnp.asarray(step), key, cap=50)
        kept = np.asarray(buf["points"][buf["valid"]])
        assert len(kept) == expected and np.all(kept > 5.0)  # the view's points only
        assert all(np.any(np.all(np.isclose(p, np.asarray(new[:n]), atol=1e-6), -1)) for p in kept)
    unchanged = pointcloud.current_view(old, new, jnp.zeros(100, bool), jnp.asarray(3), key, cap=50)
    for name in ("points", "valid"):
        np.testing.assert_array_equal(unchanged[name], old[name])


def test_cage_trigger_counts_points_between_the_fingers():
    between = jnp.tile(jnp.array([[0.0, 0.01, 0.09]]), (60, 1))
    outside = jnp.tile(jnp.array([[0.05, 0.0, 0.09]]), (60, 1))
    assert bool(pointcloud.cage_trigger(between, jnp.ones(60, bool)))
    assert not bool(pointcloud.cage_trigger(between[:50], jnp.ones(50, bool)))
    assert not bool(pointcloud.cage_trigger(outside, jnp.ones(60, bool)))
    assert not bool(pointcloud.cage_trigger(between, jnp.zeros(60, bool)))


def test_cage_box_depth_along_the_approach_is_configurable():
    at_fingertips = jnp.tile(jnp.array([[0.0, 0.0, 0.10]]), (60, 1))  # hand z 0.10 m: between the fingertips
    assert bool(pointcloud.cage_trigger(at_fingertips, jnp.ones(60, bool), z_range=(0.06, 0.11)))  # Handover-Sim
    assert not bool(pointcloud.cage_trigger(at_fingertips, jnp.ones(60, bool), z_range=(0.06, 0.09)))
    assert EnvConfig().trigger_z_range == (0.06, 0.09)


def test_observation_has_exactly_n_points_on_the_object(box_env):
    state = looking_state(box_env, (-0.15, 0.05, 0.25))
    obs = state.obs
    assert obs["points"].shape == (1024, 3) and bool(obs["valid"].all()) and not bool(obs["empty"])
    pts, _ = in_object_frame(box_env, state.data, obs["points"])
    assert np.all(np.abs(np.abs(pts) - HALF).min(axis=1) < 1e-3)
    step = jax.jit(box_env.step)
    state = step(state, jnp.array([0.0, 0.02, 0.02, 0.0, 0.1, 0.0]))
    pts, _ = in_object_frame(box_env, state.data, state.obs["points"])
    assert np.all(np.abs(np.abs(pts) - HALF).min(axis=1) < 2e-3)  # accumulated points still on the box


def test_cage_trigger_ends_the_policy_phase_when_the_box_is_between_the_fingers(box_env):
    state = jax.jit(box_env.reset)(jax.random.PRNGKey(3))
    obj_pos, obj_quat = box_env.object_pose(state.data)
    grasp_pos, grasp_rot = oracle.top_down_grasp(obj_pos, oracle.object_yaw(obj_quat), obj_pos[2] + 0.025)
    state = jax.jit(box_env.with_hand_pose)(state, *oracle.standoff_pose(grasp_pos, grasp_rot))
    step = jax.jit(box_env.step)
    assert int(state.info["phase"]) == POLICY
    for _ in range(3):  # horizon is 4: the trigger, not the horizon, must end the approach
        hand_pos, hand_rot = state.data.xpos[box_env.index.hand_body], state.data.xmat[box_env.index.hand_body]
        state = step(state, oracle.oracle_action(hand_pos, hand_rot, grasp_pos, grasp_rot))
        if int(state.info["phase"]) == CLOSE:
            break
    assert int(state.info["phase"]) == CLOSE and int(state.info["step"]) < box_env.config.horizon
