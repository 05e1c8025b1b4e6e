"""A kinematic human hand of primitive parts for the handover scene, and the smooth trajectory it carries the object on.

The hand is two mocap bodies (their poses are written into `data.mocap_pos` / `mocap_quat`, so the physics never
moves them):
  - "human_palm": one flat box under the object (the object rests on the palm);
  - "human_fingers": three upright capsules against the object's human side (grip +x), like fingers wrapped
    around it from the person's side.
Both are placed in the *grip frame*: origin at the object's origin, z up, x pointing from the object toward the
person (away from the robot), rotated about z by the grip yaw. The object's own yaw is the grip yaw plus a fixed
offset drawn per episode, so the parts are placed from the object's rotation-invariant extents (`object_extents`).

Collision bits: the hand's geoms are contype 16, conaffinity 4: they touch the robot's hand and fingers (contype 4;
the arm links collide with nothing, `assets/panda_mjcf/panda.xml`) and neither the object nor the table. The
object is kinematic while the hand holds it (`env/handover.py` writes its pose), and Handover-Sim turns the
hand-object collision off at the release, so hand-object contacts would only cost time. Only boxes and capsules:
MJX has no cylinder-box collisions and no cylinder rays (`mjx_notes.md` §4-5).

The trajectory (`grip_pose`): a minimum-jerk move from a start pose on the human side to a hold pose in the robot's
reach, then a small sinusoidal sway about the hold pose, like a person's arm holding still.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gatac_jax.sim.object_spec import ObjectSpec, quat_to_matrix

HUMAN_CONTYPE = 16
HUMAN_CONAFFINITY = 4  # the robot's hand and fingers (contype 4)
PALM_HALF = (0.05, 0.045, 0.01)  # m, box half extents along grip x, y, z
FINGER_RADIUS = 0.01  # m
FINGER_HALF_LENGTH = 0.03  # m, half the capsule's segment, upright
FINGER_SPACING = 0.025  # m between neighbouring fingers along grip y
CLEARANCE = 0.003  # m between a part and the object's bounding cylinder (they do not collide; this is visual)
PALM_BODY, FINGERS_BODY = "human_palm", "human_fingers"
_SKIN = (0.87, 0.72, 0.6, 1.0)


def add_to_spec(spec: mujoco.MjSpec) -> None:
    """Adds the two mocap bodies of the hand (parts in their own frames; `part_offsets` places the bodies)."""
    palm = spec.worldbody.add_body(name=PALM_BODY, mocap=True, pos=[1.0, 0.0, 0.3])
    palm.add_geom(name="human_palm", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PALM_HALF),
                  contype=HUMAN_CONTYPE, conaffinity=HUMAN_CONAFFINITY, condim=3, rgba=list(_SKIN), group=0)
    fingers = spec.worldbody.add_body(name=FINGERS_BODY, mocap=True, pos=[1.0, 0.0, 0.35])
    for i, y in enumerate((-FINGER_SPACING, 0.0, FINGER_SPACING)):
        fingers.add_geom(name=f"human_finger{i}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                         size=[FINGER_RADIUS, FINGER_HALF_LENGTH, 0.0], pos=[0.0, y, 0.0],
                         contype=HUMAN_CONTYPE, conaffinity=HUMAN_CONAFFINITY, condim=3, rgba=list(_SKIN), group=0)


def object_extents(obj: ObjectSpec) -> tuple[float, float, float]:
    """(xy radius, depth below the origin, height above the origin) of `obj` in its own frame, m.

    The radius is that of the smallest upright cylinder about the object's z axis that holds every part, so a part
    placed outside it clears the object at any yaw.
    """
    radius, low, high = 0.0, np.inf, -np.inf
    for part in obj.parts:
        rot = quat_to_matrix(np.asarray(part.quat, dtype=np.float64))
        pos = np.asarray(part.pos, dtype=np.float64)
        s = np.asarray(part.size, dtype=np.float64)
        if part.kind == "box":
            corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * s
            points, pad = corners @ rot.T + pos, 0.0
        elif part.kind == "capsule":
            points, pad = np.array([pos - s[1] * rot[:, 2], pos + s[1] * rot[:, 2]]), s[0]
        elif part.kind == "mesh":
            points, pad = np.asarray(part.vertices, dtype=np.float64) @ rot.T + pos, 0.0
        else:  # sphere
            points, pad = pos[None], s[0]
        radius = max(radius, float(np.max(np.linalg.norm(points[:, :2], axis=1))) + pad)
        low, high = min(low, float(points[:, 2].min()) - pad), max(high, float(points[:, 2].max()) + pad)
    return radius, -low, high


def part_offsets(extents: jax.Array) -> jax.Array:
    """Positions (2, 3) of the palm and finger bodies in the grip frame (m), for object extents (3,) as
    `object_extents` returns them: the palm just under the object, the fingers just outside it on the human side,
    their lower ends on the palm."""
    radius, depth = extents[0], extents[1]
    palm_z = -depth - CLEARANCE - PALM_HALF[2]
    palm = jnp.stack([radius - PALM_HALF[0] + 0.02, 0.0, palm_z])
    fingers = jnp.stack([radius + CLEARANCE + FINGER_RADIUS, 0.0,
                         palm_z + PALM_HALF[2] + FINGER_RADIUS + FINGER_HALF_LENGTH])
    return jnp.stack([palm, fingers])


class Trajectory(NamedTuple):
    """One episode's hand motion (a pytree; a leading batch axis under vmap). Positions are of the grip frame's
    origin (= the object's origin) in the world, m; yaws in rad; times in s; frequencies in Hz."""

    start_pos: jax.Array  # (3,)
    hold_pos: jax.Array  # (3,)
    start_yaw: jax.Array  # ()
    hold_yaw: jax.Array  # ()
    approach_time: jax.Array  # (): duration of the move; 0 = the hand is at the hold pose from the start
    sway_amplitude: jax.Array  # (4,): x, y, z in m, yaw in rad
    sway_frequency: jax.Array  # (4,)
    sway_phase: jax.Array  # (4,) rad


def minimum_jerk(s: jax.Array) -> jax.Array:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s clipped to [0, 1]: zero velocity and acceleration at both
    ends, which is how people move their arms between two rest poses (Flash & Hogan 1985)."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def grip_pose(traj: Trajectory, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The grip frame at time t (s since the episode began): position (3,) m and yaw () rad.

    The sway starts from zero when the approach ends (sin of the time since then, offset so that it is 0 there), so
    the position stays continuous.
    """
    s = minimum_jerk(t / jnp.maximum(traj.approach_time, 1e-6))
    pos = traj.start_pos + s * (traj.hold_pos - traj.start_pos)
    yaw = traj.start_yaw + s * (traj.hold_yaw - traj.start_yaw)
    since = jnp.maximum(t - traj.approach_time, 0.0)
    angle = 2.0 * jnp.pi * traj.sway_frequency * since + traj.sway_phase
    sway = traj.sway_amplitude * (jnp.sin(angle) - jnp.sin(traj.sway_phase))
    return pos + sway[:3], yaw + sway[3]


def body_poses(pos: jax.Array, yaw: jax.Array, offsets: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World poses of the hand's bodies for grip pose (pos (3,), yaw ()) and `part_offsets` (2, 3): positions (2, 3) m
    and wxyz quaternions (2, 4), the values of `data.mocap_pos` / `mocap_quat` (mocap order = body order)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rot = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    quat = jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
    return pos + offsets @ rot.T, jnp.tile(quat, (2, 1))


def mocap_ids(model: mujoco.MjModel) -> tuple[int, int]:
    """Mocap indices of the palm and finger bodies (so `body_poses` rows can be written in the model's order)."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) for name in (PALM_BODY, FINGERS_BODY)]
    return tuple(int(model.body_mocapid[i]) for i in ids)


def geoms(model: mujoco.MjModel) -> tuple[int, ...]:
    """Geom ids of the hand's parts."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) for name in (PALM_BODY, FINGERS_BODY)]
    return tuple(int(g) for g in np.flatnonzero(np.isin(model.geom_bodyid, ids)))


def signed_distance(points: jax.Array, pos: jax.Array, yaw: jax.Array, offsets: jax.Array) -> jax.Array:
    """Signed distance (N,) m from world points (N, 3) to the hand's parts (< 0 inside), for grip pose (pos (3,),
    yaw ()) and `part_offsets` (2, 3): the palm box and the three upright finger capsules, as `add_to_spec` builds
    them."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rot = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    local = (points - pos) @ rot  # grip frame
    q = jnp.abs(local - offsets[0]) - jnp.asarray(PALM_HALF)
    palm = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1) + jnp.minimum(jnp.max(q, axis=-1), 0.0)
    centres = offsets[1] + jnp.array([[0.0, y, 0.0] for y in (-FINGER_SPACING, 0.0, FINGER_SPACING)])  # (3, 3)
    rel = local[:, None, :] - centres  # (N, 3, 3)
    along = jnp.clip(rel[..., 2], -FINGER_HALF_LENGTH, FINGER_HALF_LENGTH)
    axis_point = jnp.stack([jnp.zeros_like(along), jnp.zeros_like(along), along], axis=-1)
    fingers = jnp.min(jnp.linalg.norm(rel - axis_point, axis=-1), axis=-1) - FINGER_RADIUS
    return jnp.minimum(palm, fingers)
