"""A scripted oracle for the tests: it grasps with a known hand pose, straight to a standoff behind the grasp, then in.

It is no planner (that is the expert of `expert/policy.py`, which chooses among many grasps and plans around the
object): it exists to show that the physics grasps (`tests/env`, `tests/sim/test_camera.py`). Given a grasp pose of
the hand in the world, each call returns the 6-D hand-frame delta toward the standoff pose 8 cm behind the grasp
along its approach axis, or toward the grasp itself once the hand is lined up on that axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gatac_jax.config import EnvConfig
from gatac_jax.expert.policy import limit_delta
from gatac_jax.objects.grasps import APPROACH_STANDOFF
from gatac_jax.sim import geometry
from gatac_jax.sim.gripper import TCP_OFFSET
from gatac_jax.sim.scene import ROBOT_BASE_POS


def oracle_action(
    hand_pos: jax.Array,
    hand_rot: jax.Array,
    grasp_pos: jax.Array,
    grasp_rot: jax.Array,
    max_translation: float = EnvConfig.max_translation,
    max_rotation: float = EnvConfig.max_rotation,
    standoff: float = APPROACH_STANDOFF,
    hover: float = 0.1,
) -> jax.Array:
    """6-D action [dx, dy, dz, rx, ry, rz] toward the grasp (hand frame), within the per-step limits.

    Args:
      hand_pos, hand_rot: current hand pose in the world, (3,) m and (3, 3).
      grasp_pos, grasp_rot: hand pose at the grasp, (3,) m and (3, 3).
    """
    approach = grasp_rot[:, 2]
    standoff_pos = grasp_pos - standoff * approach
    hover_pos = standoff_pos + jnp.array([0.0, 0.0, hover])
    offset = hand_pos - grasp_pos
    along = offset @ approach  # < 0 behind the grasp
    lateral = jnp.linalg.norm(offset - along * approach)
    oriented = geometry.rotation_angle(hand_rot, grasp_rot) < 0.25
    lined_up = (lateral < 0.01) & oriented & (along > -standoff - 0.02)
    above_standoff = (jnp.linalg.norm(hand_pos[:2] - standoff_pos[:2]) < 0.02) & oriented
    target = jnp.where(lined_up, grasp_pos, jnp.where(above_standoff, standoff_pos, hover_pos))

    rotvec = geometry.rotation_error(hand_rot.T @ grasp_rot, jnp.eye(3))
    return limit_delta(hand_rot.T @ (target - hand_pos), rotvec, max_translation, max_rotation)


def top_down_grasp(object_pos: jax.Array, object_yaw: jax.Array,
                   grasp_height: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Vertical grasp with the fingers along one of the object's horizontal axes and the TCP at `grasp_height` (m,
    world z) above the object's xy. Returns the hand (pos (3,), rot (3, 3)).

    Of the four finger directions (object x/y, both signs) it takes the one closest to the hand pointing radially
    away from the robot base, which is where joint 7 sits mid-range; choosing by closeness to the current hand
    instead walks joint 7 into its limit after a few objects.
    """
    down = jnp.array([0.0, 0.0, -1.0])

    def rot_for(finger):  # hand y along `finger`, hand z down
        return jnp.stack([jnp.cross(finger, down), finger, down], axis=-1)

    radial = object_pos[:2] - jnp.asarray(ROBOT_BASE_POS[:2])
    radial = jnp.concatenate([radial / jnp.linalg.norm(radial), jnp.zeros(1)])
    reference = rot_for(jnp.cross(down, radial))  # hand x = radial
    yaws = object_yaw + jnp.arange(4) * (jnp.pi / 2)
    rots = jax.vmap(lambda yaw: rot_for(jnp.array([jnp.cos(yaw), jnp.sin(yaw), 0.0])))(yaws)
    rot = rots[jnp.argmin(jax.vmap(lambda r: geometry.rotation_angle(reference, r))(rots))]
    tcp = jnp.array([object_pos[0], object_pos[1], grasp_height])
    return tcp - TCP_OFFSET * rot[:, 2], rot


def side_grasp(object_pos: jax.Array, grasp_height: jax.Array, depth: float = 0.0) -> tuple[jax.Array, jax.Array]:
    """Horizontal grasp approaching along world y, from the robot's midline outward, fingers horizontal, hand x down,
    the TCP `depth` m past the object's axis at `grasp_height` (m, world z). Returns the hand (pos (3,), rot (3, 3)).

    Approaching along y keeps the hand 0.4-0.5 m from the base, where the Panda reaches low horizontal poses; a
    radial approach puts the standoff 0.3 m from the base at table height, which the arm cannot reach.
    """
    side = jnp.where(object_pos[1] < 0.0, -1.0, 1.0)
    approach = jnp.array([0.0, 1.0, 0.0]) * side
    down = jnp.array([0.0, 0.0, -1.0])
    rot = jnp.stack([down, jnp.cross(approach, down), approach], axis=-1)
    tcp = jnp.array([object_pos[0], object_pos[1], grasp_height]) + depth * approach
    return tcp - TCP_OFFSET * approach, rot


def object_yaw(quat_wxyz: jax.Array) -> jax.Array:
    """Yaw (rad) of an object that stands upright, from its wxyz quaternion."""
    return 2.0 * jnp.arctan2(quat_wxyz[3], quat_wxyz[0])


def standoff_pose(grasp_pos: jax.Array, grasp_rot: jax.Array,
                  standoff: float = APPROACH_STANDOFF) -> tuple[jax.Array, jax.Array]:
    """The hand pose `standoff` m behind a grasp along its approach axis (hand z)."""
    return grasp_pos - standoff * grasp_rot[:, 2], grasp_rot
