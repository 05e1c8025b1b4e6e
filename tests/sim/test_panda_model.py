"""The hand-authored Panda MJCF: kinematics against Franka's DH table, inertials, MJX compatibility."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gatac_jax.sim import gripper, object_spec, panda_dh, scene


@pytest.fixture(scope="module")
def model_and_index():
    return scene.build_model(object_spec.TEST_BOX)


def test_forward_kinematics_matches_dh_table(model_and_index):
    model, index = model_and_index
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    lower, upper = np.array(index.arm_lower), np.array(index.arm_upper)
    worst_pos, worst_rot = 0.0, 0.0
    for _ in range(128):
        q = rng.uniform(lower, upper)
        data.qpos[list(index.arm_qpos)] = q
        mujoco.mj_kinematics(model, data)
        _, hand = panda_dh.joint_frames(jnp.asarray(q), scene.ROBOT_BASE_POS)
        hand = np.asarray(hand, dtype=np.float64)
        worst_pos = max(worst_pos, np.abs(hand[:3, 3] - data.xpos[index.hand_body]).max())
        worst_rot = max(worst_rot, np.abs(hand[:3, :3] - data.xmat[index.hand_body].reshape(3, 3)).max())
    assert worst_pos < 1e-4
    assert worst_rot < 1e-4


def test_dh_jacobian_matches_finite_differences():
    q = jnp.array([0.3, -0.5, 0.2, -2.0, 0.4, 1.8, -0.6])
    _, _, jac = panda_dh.hand_pose_and_jacobian(q)
    eps = 1e-3
    for j in range(7):
        dq = jnp.zeros(7).at[j].set(eps)
        p_plus, _, _ = panda_dh.hand_pose_and_jacobian(q + dq)
        p_minus, _, _ = panda_dh.hand_pose_and_jacobian(q - dq)
        np.testing.assert_allclose((p_plus - p_minus) / (2 * eps), jac[:3, j], atol=2e-3)


def test_inertials_and_limits_follow_franka(model_and_index):
    model, index = model_and_index
    robot_mass = model.body_subtreemass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "link0")]
    assert robot_mass == pytest.approx(17.45, abs=0.01)
    np.testing.assert_allclose(index.arm_lower, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(index.arm_upper, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    finger = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "finger_joint1")
    np.testing.assert_allclose(model.jnt_range[finger], [0.0, 0.04])


def test_scene_loads_in_mjx_with_implicitfast_and_a_material(model_and_index):
    model, _ = model_and_index
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.nmat >= 1  # mjx.ray needs a declared material under jit
    scene.put_model(model)  # raises NotImplementedError on unsupported collision pairs


def test_wrist_camera_looks_along_hand_z(model_and_index):
    model, index = model_and_index
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # camera frames come from mj_camlight, inside mj_forward
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "wrist")
    hand_rot = data.xmat[index.hand_body].reshape(3, 3)
    cam_rot = data.cam_xmat[cam].reshape(3, 3)
    # MuJoCo cameras look along their -z; that must be the hand's +z (approach) axis.
    np.testing.assert_allclose(-cam_rot[:, 2], hand_rot[:, 2], atol=1e-6)
    offset = hand_rot.T @ (data.cam_xpos[cam] - data.xpos[index.hand_body])
    np.testing.assert_allclose(offset, [0.036, 0.0, 0.036], atol=1e-6)
    assert model.cam_fovy[cam] == pytest.approx(90.0)


def test_tcp_offset_is_the_mjcf_tcp_site(model_and_index):
    model, index = model_and_index
    assert model.site_bodyid[index.tcp_site] == index.hand_body
    np.testing.assert_allclose(model.site_pos[index.tcp_site], [0.0, 0.0, gripper.TCP_OFFSET], atol=1e-9)
