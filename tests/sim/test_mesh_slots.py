"""Mesh slots: a convex mesh in a shared batch's slot collides and is seen exactly as the same mesh compiled alone."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import trimesh
from mujoco import mjx

from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.sim import camera, mesh_slots, object_table
from gatac_jax.sim.camera import CameraConfig
from gatac_jax.sim.object_spec import ObjectSpec, Part, box, prism_vertices
from gatac_jax.sim.scene import READY_QPOS


def _hull(seed: int, radius: float, count: int, offset=(0.0, 0.0, 0.0)) -> Part:
    """A mesh part: the hull of `count` random points (m), at least 8 vertices (see docs/environment.md)."""
    points = np.random.default_rng(seed).normal(size=(count, 3)) * radius
    vertices = trimesh.convex.convex_hull(points).vertices + np.asarray(offset)
    assert len(vertices) >= 8
    return Part("mesh", vertices=tuple(map(tuple, vertices.astype(float))))


# Hulls of different vertex, face, face-width and edge counts, so that each is padded in the shared model: one
# mesh, two meshes (an octagonal prism, whose caps are 8-gons, and a hull beside it), and a primitive box.
MESH_ONE = ObjectSpec("hull_one", (_hull(0, 0.015, 14),), mass=0.2)
PRISM = Part("mesh", vertices=prism_vertices(0.018, 0.03, sides=8))
MESH_TWO = ObjectSpec("prism_and_hull", (PRISM, _hull(1, 0.012, 20, offset=(0.0, 0.0, 0.04))), mass=0.3)
SHARED = (MESH_ONE, box("box", (0.02, 0.03, 0.04), mass=0.2), MESH_TWO)
CAM = CameraConfig(16, 16)
CONFIG = EnvConfig(horizon=2, camera=CAM)


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _poses(env: GraspEnv, obj: ObjectSpec) -> np.ndarray:
    """(4, nq) qpos: the arm at the ready pose, the object (1) and (2) between the open fingers, (3) sunk 2 mm
    into the table and tilted, (4) 12 cm in front of the hand."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[list(env.index.arm_qpos)] = READY_QPOS
    d.qpos[list(env.index.finger_qpos)] = 0.04
    mujoco.mj_kinematics(m, d)
    tcp, hand_z = d.site_xpos[env.index.tcp_site], d.xmat[env.index.hand_body].reshape(3, 3)[:, 2]
    placements = [(tcp, _quat([1, 2, 3], 0.7)), (tcp + [0.0, 0.005, -0.01], _quat([0, 1, 1], 2.0)),
                  ((0.45, 0.05, obj.rest_height - 0.002), _quat([1, 0, 0], 0.05)),
                  (d.xpos[env.index.hand_body] + 0.12 * hand_z, _quat([3, -1, 2], 1.1))]
    rows = []
    for pos, quat in placements:
        q = d.qpos.copy()
        q[env.index.object_qpos: env.index.object_qpos + 7] = np.concatenate([pos, quat])
        rows.append(q)
    return np.asarray(rows, np.float32)


def _sense(env: GraspEnv, ids: np.ndarray, qpos: np.ndarray):
    """Contacts (dist, pos, frame, geom pairs) and camera (points, hit) of each (object id, qpos), vmapped."""
    def one(object_id, q):
        model = env.model(object_id)
        data = mjx.collision(model, mjx.kinematics(model, env._data_template.replace(qpos=q)))
        contact = data._impl.contact
        points, hit = camera.capture(model, data, env.index, CAM)
        return contact.dist, contact.pos, contact.frame, contact.geom, points, hit

    return jax.tree.map(np.asarray, jax.jit(jax.vmap(one))(jnp.asarray(ids), jnp.asarray(qpos)))


@pytest.fixture(scope="module")
def sensed():
    shared = GraspEnv(SHARED, CONFIG)
    out = {}
    for object_id, obj in ((0, MESH_ONE), (2, MESH_TWO)):
        alone = GraspEnv(obj, CONFIG)
        qpos = _poses(alone, obj)
        # The shared model's qpos has the same layout: the object body and its free joint come last in both.
        out[obj.name] = (alone, _sense(alone, np.zeros(len(qpos), int), qpos), _sense(shared, np.full(
            len(qpos), object_id), qpos), object_table.assign_slots(obj, object_table.slot_layout(SHARED)))
    return shared, out


def test_mesh_slots_are_padded_and_left_out_of_mjx_ray(sensed):
    shared, _ = sensed
    assert object_table.slot_layout(SHARED) == ("box", "mesh", "mesh")
    assert len(shared.index.mesh_slots) == 2
    assert all(shared.mj_model.geom_group[g] == mesh_slots.MESH_SLOT_GROUP for g in shared.index.mesh_slots)
    counts = {mesh_slots.hull_of(object_table.compile_alone(o), i).counts
              for o in (MESH_ONE, MESH_TWO) for i in range(len(o.parts))}
    assert len(counts) == 3 and shared.table.mesh_vert.shape[1:] == (2, max(c[0] for c in counts), 3)


@pytest.mark.parametrize("name", [MESH_ONE.name, MESH_TWO.name])
def test_a_mesh_in_a_slot_gives_the_contacts_of_the_mesh_alone(sensed, name):
    shared, out = sensed
    alone, (dist_a, pos_a, frame_a, geom_a, _, _), (dist_s, pos_s, frame_s, geom_s, _, _), slot_of = out[name]
    # Part i is geom object_geoms[i] alone and the geom of its slot in the shared model; other geoms keep their ids.
    to_shared = {alone.index.object_geoms[part]: shared.index.object_geoms[slot]
                 for slot, part in enumerate(slot_of) if part is not None}
    touching = 0
    for pose in range(len(dist_a)):
        # Only touching rows: the scene keeps the 12 deepest contacts of all pairs (max_contact_points), so the
        # shared model, whose unused slots add candidate rows, may keep other non-touching rows.
        for pair in {tuple(p) for p, d in zip(geom_a[pose], dist_a[pose]) if d < 0 and set(p) & set(to_shared)}:
            mine = np.all(geom_a[pose] == pair, axis=1) & (dist_a[pose] < 0)
            theirs = np.all(geom_s[pose] == [to_shared.get(g, g) for g in pair], axis=1) & (dist_s[pose] < 0)
            assert mine.sum() == theirs.sum(), (pose, pair)
            for d, x, f in zip(dist_a[pose][mine], pos_a[pose][mine], frame_a[pose][mine]):
                j = np.argmin(np.linalg.norm(pos_s[pose][theirs] - x, axis=1) + np.abs(dist_s[pose][theirs] - d))
                np.testing.assert_allclose(dist_s[pose][theirs][j], d, atol=1e-6, err_msg=f"{pose} {pair}")
                # 8 um seen once (prism, pose 0, a finger box), not explained by the padding: see docs/environment.md.
                np.testing.assert_allclose(pos_s[pose][theirs][j], x, atol=2e-5, err_msg=f"{pose} {pair}")
                # 3.7e-4 seen for the same contact's frame (its normal turned by ~0.02 deg), see docs/environment.md.
                np.testing.assert_allclose(frame_s[pose][theirs][j], f, atol=1e-3, err_msg=f"{pose} {pair}")
            touching += mine.sum()
    assert touching >= 4  # fingers, palm or table touch the object in the first three poses


@pytest.mark.parametrize("name", [MESH_ONE.name, MESH_TWO.name])
def test_a_mesh_in_a_slot_gives_the_rays_of_the_mesh_alone(sensed, name):
    _, out = sensed
    _, (*_, points_a, hit_a), (*_, points_s, hit_s), _ = out[name]
    np.testing.assert_array_equal(hit_s, hit_a)
    np.testing.assert_allclose(points_s, points_a, atol=1e-5)
    assert hit_a.sum() >= 10  # the camera sees the object (between the fingers, and in front of it)
