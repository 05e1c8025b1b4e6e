"""Different objects in one compiled batch: each env's physics and camera follow its own object."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.objects import procedural, surface, ycb
from gatac_jax.sim import control
from gatac_jax.sim.camera import CameraConfig
from gatac_jax.sim.scene import TABLE_TOP_Z

# One object of each procedural family plus three proxies of different layouts (box, can, bowl).
OBJECTS = procedural.generate(len(procedural.FAMILIES), seed=3) + tuple(
    o for o in ycb.proxies() if o.name.startswith(("004", "005", "024")))
CONFIG = EnvConfig(horizon=3, camera=CameraConfig(24, 24), grasp_trigger=False)


@pytest.fixture(scope="module")
def mixed():
    env = GraspEnv(OBJECTS, CONFIG)
    ids = jnp.arange(len(OBJECTS))
    keys = jax.random.split(jax.random.PRNGKey(0), len(OBJECTS))
    state = jax.jit(jax.vmap(env.reset))(keys, ids)
    step = jax.jit(jax.vmap(env.step))
    states = [state]
    for _ in range(CONFIG.horizon):
        states.append(step(states[-1], jnp.zeros((len(OBJECTS), 6))))
    return env, states


def test_each_env_holds_its_own_object(mixed):
    env, states = mixed
    np.testing.assert_array_equal(np.asarray(states[0].info["object_id"]), np.arange(len(OBJECTS)))


def test_objects_rest_on_the_table_at_their_own_height(mixed):
    """Each object starts on the table at its own rest height and stays there while the hand holds still: wrong
    per-env sizes, mass or inertia would drop, sink or tip it."""
    env, states = mixed
    start = np.asarray(states[0].info["object_start"])
    np.testing.assert_allclose(start[:, 2], [TABLE_TOP_Z + o.rest_height for o in OBJECTS], atol=1e-6)
    pos_end = np.asarray(states[-1].data.qpos[:, env.index.object_qpos: env.index.object_qpos + 3])
    quat_end = np.asarray(states[-1].data.qpos[:, env.index.object_qpos + 3: env.index.object_qpos + 7])
    assert np.all(np.isfinite(pos_end))
    drift = np.linalg.norm(pos_end - start, axis=-1)
    assert drift.max() < 3e-3, dict(zip([o.name for o in OBJECTS], drift.round(4)))
    tilt = 2 * np.arccos(np.clip(np.sqrt(quat_end[:, 0] ** 2 + quat_end[:, 3] ** 2), 0, 1))  # away from pure yaw
    assert np.degrees(tilt).max() < 2.0


def test_camera_points_lie_on_each_env_s_own_object(mixed):
    """Every observed point is within 1 mm of the surface of the env's object (and not of a shrunk slot)."""
    env, states = mixed
    seen = 0
    for state in states:
        pts = np.asarray(state.obs["points"])
        valid = np.asarray(state.obs["valid"])
        hand_pos, hand_rot = jax.vmap(lambda d: control.hand_pose(d, env.index))(state.data)
        obj_pos, obj_quat = jax.vmap(env.object_pose)(state.data)
        for i, obj in enumerate(OBJECTS):
            if not valid[i].any():
                continue
            world = np.asarray(hand_pos[i]) + pts[i][valid[i]] @ np.asarray(hand_rot[i]).T
            rot = np.asarray(_quat_matrix(obj_quat[i]))
            local = (world - np.asarray(obj_pos[i])) @ rot
            dist = np.abs(surface.signed_distance(obj, local))
            assert dist.max() < 1e-3, (obj.name, dist.max())
            seen += 1
    assert seen >= len(OBJECTS)  # the hand looks at the object at reset: most envs see it


def _quat_matrix(q):
    from gatac_jax.sim.object_spec import quat_to_matrix
    return quat_to_matrix(np.asarray(q, dtype=np.float64))
