"""The expert policy: choose a grasp from the object's grasp set, go around the object to its standoff, approach.

Batched and jittable, and usable from any state (so it can label states the learner visited: DAgger). Per env:

1. **Choice** (once per episode; `grasp_id` < 0 means "not chosen yet"): the grasp nearest by GA-DDPG's
   hand-point distance (mean L1 distance of the 6 gripper control points) within the best tier of
   `preferred_grasp`: reachable (IK from the current joints converges for grasp and standoff) and at most 90 deg
   of hand rotation away; else reachable; else any. The choice is kept, in the object frame, for the episode;
   `replan` chooses again from a visited state (for DAgger labels). With `follow_margin` > 0 and a preferred
   goal (the learner's own prediction), the choice is instead the grasp nearest that goal among those of the best
   tier within `follow_margin` of the nearest: from 20-50 cm away many grasps are nearly as near as the nearest,
   and a choice among them that the cloud cannot show is a target the learner can only average.
2. **Reach**: toward the standoff pose 8 cm behind the grasp along its approach axis, paced to arrive at step
   `reach_steps`, along a straight line in joint space to an IK solution of the standoff (so the joints stay
   within their limits); where IK finds none, along an arc around the object (direction slerped about the
   object's centre, radius interpolated), so a hand on the far side swings around the object, not through it.
3. **Approach**: once the hand is on the approach axis behind the grasp, straight in along it in
   `approach_steps` equal steps; at the grasp, `at_grasp` asks the environment to close.

Outputs per step: the expert action a* (6-D hand-frame delta to the next waypoint, within the action limits) and
the goal g = the grasp in the current hand frame, 7-D [qw, qx, qy, qz, tx, ty, tz].
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.env.grasp import GraspEnv
from gatac_jax.objects.grasps import APPROACH_STANDOFF
from gatac_jax.sim import control, geometry, panda_dh
from gatac_jax.sim.gripper import CONTROL_POINTS_ROTZ
from gatac_jax.sim.scene import ROBOT_BASE_POS


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    # m behind the grasp along its approach axis; the grasp sets are swept for collisions over this distance
    standoff: float = APPROACH_STANDOFF
    approach_steps: int = 5  # straight steps from the standoff to the grasp
    reach_steps: int = 14  # the standoff is reached at this step (or later, if the action limits bind)
    max_rotation: float = math.pi / 2  # rad: grasps further from the current hand rotation are not chosen
    line_tolerance: float = 0.02  # m off the approach axis that still counts as lined up
    angle_tolerance: float = 0.25  # rad (the approach keeps correcting the rest)
    grasp_tolerance: float = 0.004  # m short of the grasp that counts as arrived
    # m of hand-point distance: > 0 lets a preferred goal (`choose`) pick among the grasps this close to the nearest
    # of the best tier. At the resets of the training shapes a grasp more than 5 cm (hand-point distance) from the
    # nearest lies within 1 cm of its distance in 28 % of the episodes, within 2 cm in 46 % (docs/results.md).
    follow_margin: float = 0.0


def hand_point_distance(rot_a, pos_a, rot_b, pos_b) -> jax.Array:
    """GA-DDPG's distance between hand poses: mean over the 6 control points of the L1 distance (m)."""
    pa = pos_a + CONTROL_POINTS_ROTZ @ rot_a.T
    pb = pos_b + CONTROL_POINTS_ROTZ @ rot_b.T
    return jnp.mean(jnp.sum(jnp.abs(pa - pb), axis=-1))


def hand_point_distances(rot: jax.Array, pos: jax.Array, rots: jax.Array, poss: jax.Array) -> jax.Array:
    """`hand_point_distance` from one hand pose (rot (3, 3), pos (3,)) to each of G poses (rots (G, 3, 3),
    poss (G, 3)): (G,) m."""
    return jax.vmap(lambda r, p: hand_point_distance(rot, pos, r, p))(rots, poss)


def preferred_grasp(cost: jax.Array, valid: jax.Array, reachable: jax.Array, small_turn: jax.Array,
                    follow: jax.Array | None = None, margin: float = 0.0) -> jax.Array:
    """Index of the grasp to choose among G: the lowest `cost` (G,) within the best tier. Tiers: valid, reachable
    and within the rotation limit (`small_turn`); else valid and reachable; else valid; padding never.

    With `follow` (G,) (each grasp's distance to a preferred goal) and `margin` > 0: the lowest `follow` among the
    grasps of that tier whose cost is within `margin` of the tier's lowest."""
    tier = jnp.where(reachable, jnp.where(small_turn, 0.0, 1.0), 2.0) + 4.0 * ~valid
    ranked = cost + 1e3 * tier  # 1e3 m: far above any hand-point distance
    best = jnp.argmin(ranked).astype(jnp.int32)
    if follow is None or margin <= 0.0:
        return best
    near_enough = ranked <= ranked[best] + margin  # the same tier, since margin << 1e3
    return jnp.argmin(jnp.where(near_enough, follow, jnp.inf)).astype(jnp.int32)


def _slerp_direction(u: jax.Array, v: jax.Array, t: jax.Array) -> jax.Array:
    """Unit vector a fraction t along the great circle from unit u to unit v (straight when nearly antipodal)."""
    cos = jnp.clip(u @ v, -1.0, 1.0)
    angle = jnp.arccos(cos)
    sin = jnp.sin(angle)
    safe = sin > 1e-3
    w_u = jnp.where(safe, jnp.sin((1 - t) * angle) / jnp.where(safe, sin, 1.0), 1 - t)
    w_v = jnp.where(safe, jnp.sin(t * angle) / jnp.where(safe, sin, 1.0), t)
    out = w_u * u + w_v * v
    return out / jnp.maximum(jnp.linalg.norm(out), 1e-9)


def limit_action(delta: jax.Array, max_translation: float, max_rotation: float) -> jax.Array:
    """Scales a 6-D delta [t, euler] so it fits the per-step limits: translation per axis, rotation along its
    geodesic until no Euler angle exceeds the limit (direction kept)."""
    rotvec = geometry.rotation_error(geometry.euler_sxyz_to_matrix(delta[3:]), jnp.eye(3))
    return limit_delta(delta[:3], rotvec, max_translation, max_rotation)


def limit_delta(translation: jax.Array, rotvec: jax.Array, max_translation: float, max_rotation: float
                ) -> jax.Array:
    """The 6-D action [t, euler 'sxyz'] of a hand-frame translation (3,) m and rotation vector (3,) rad, scaled to
    fit the per-step limits as `limit_action` says."""
    t = translation * jnp.minimum(1.0, max_translation / (jnp.max(jnp.abs(translation)) + 1e-9))
    angle = jnp.linalg.norm(rotvec)
    rotvec = rotvec * jnp.minimum(1.0, max_rotation / (angle + 1e-9))
    euler = geometry.matrix_to_euler_sxyz(geometry.rotation_from_vector(rotvec))
    # Euler angles of a geodesic step can exceed its angle slightly; the env clips them anyway, but stay exact.
    euler = euler * jnp.minimum(1.0, max_rotation / (jnp.max(jnp.abs(euler)) + 1e-9))
    return jnp.concatenate([t, euler])


class Expert:
    """Grasp sets of an env's objects plus the policy above; methods act on one env (vmap over a batch)."""

    def __init__(self, env: GraspEnv, grasp_poses: np.ndarray, grasp_valid: np.ndarray,
                 config: ExpertConfig = ExpertConfig()):
        """grasp_poses (K, G, 4, 4): hand poses in the object frame per object, padded; grasp_valid (K, G)."""
        if grasp_poses.shape[0] != env.num_objects:
            raise ValueError(f"grasp sets for {grasp_poses.shape[0]} objects, env has {env.num_objects}")
        empty = ~grasp_valid.any(axis=1)
        if empty.any():
            names = [env.objects[i].name for i in np.flatnonzero(empty)]
            raise ValueError(f"objects without grasps cannot be used with the expert: {names[:5]}")
        self.env = env
        self.config = config
        self.grasp_poses = jnp.asarray(grasp_poses, jnp.float32)
        self.grasp_valid = jnp.asarray(grasp_valid)

    # ------------------------------------------------------------------ poses
    def world_grasps(self, state, grasp_id: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
        """Grasps of the env's object in the world: rotations (G, 3, 3) and hand positions (G, 3), or only grasp
        `grasp_id`'s ((3, 3), (3,)) when given (the per-step path needs just the chosen one)."""
        obj_pos, obj_quat = self.env.object_pose(state.data)
        obj_rot = geometry.quat_wxyz_to_matrix(obj_quat)
        local = self.grasp_poses[state.info["object_id"]]
        if grasp_id is not None:
            local = local[grasp_id]
        return obj_rot @ local[..., :3, :3], obj_pos + local[..., :3, 3] @ obj_rot.T

    def usable_grasps(self, state, rots: jax.Array, poss: jax.Array) -> jax.Array:
        """(G,) bool: which of the env's grasps (world rotations (G, 3, 3), positions (G, 3)) `choose` may pick:
        the object's grasp set; a scene with more obstacles than the table narrows it (`HandoverExpert`)."""
        del rots, poss
        return self.grasp_valid[state.info["object_id"]]

    def _hand_to_grasps(self, state):
        """The object's grasps in the world (rotations (G, 3, 3), positions (G, 3)), the hand pose (pos (3,),
        rot (3, 3)) and the hand-point distance (G,) m from the hand to each grasp."""
        rots, poss = self.world_grasps(state)
        hand_pos, hand_rot = control.hand_pose(state.data, self.env.index)
        return rots, poss, hand_pos, hand_rot, hand_point_distances(hand_rot, hand_pos, rots, poss)

    def choose(self, state, candidates: int | None = None, preferred_goal: jax.Array | None = None) -> jax.Array:
        """Index of the grasp to pursue from `state` (see the module docstring).

        `candidates`: check reachability (2 IK solves each) for only that many grasps, the nearest valid ones by
        hand-point distance, and choose among them; for choosing again at every step (`replan`), where all G
        would cost 2 G solves per env and step. `preferred_goal` (7,) [qw, qx, qy, qz, tx, ty, tz] in the hand
        frame (the learner's prediction): with `config.follow_margin` > 0, the choice among the near-nearest."""
        cfg, env = self.config, self.env
        rots, poss, hand_pos, hand_rot, cost = self._hand_to_grasps(state)
        valid = self.usable_grasps(state, rots, poss)
        order = None
        if candidates is not None and candidates < cost.shape[0]:
            order = jnp.argsort(cost + 1e3 * ~valid)[:candidates]  # 1e3 m: padding and invalid grasps last
            rots, poss, cost, valid = rots[order], poss[order], cost[order], valid[order]
        turn = jax.vmap(lambda r: geometry.rotation_angle(hand_rot, r))(rots)

        q_now = state.data.qpos[jnp.asarray(env.index.arm_qpos)]

        def reachable(rot, pos):
            # Seeded at the current joints: the per-step IK walks from there, so a pose it cannot reach from
            # here (a wrist joint at its limit) is unreachable for this episode even if another branch exists.
            _, e_pos, e_rot = env.solve_ik_dh(pos, rot, q_now)
            return (e_pos < 0.01) & (e_rot < math.radians(5.0))

        standoff = poss - cfg.standoff * rots[:, :, 2]
        reach = jax.vmap(reachable)(rots, poss) & jax.vmap(reachable)(rots, standoff)
        follow = None
        if preferred_goal is not None and cfg.follow_margin > 0.0:
            pref_rot = hand_rot @ geometry.quat_wxyz_to_matrix(preferred_goal[:4] / jnp.linalg.norm(preferred_goal[:4]))
            pref_pos = hand_pos + hand_rot @ preferred_goal[4:]
            follow = hand_point_distances(pref_rot, pref_pos, rots, poss)
        best = preferred_grasp(cost, valid, reach, turn <= cfg.max_rotation, follow, cfg.follow_margin)
        return best if order is None else order[best].astype(jnp.int32)

    def nearest_goal(self, state) -> jax.Array:
        """The valid grasp of the env's object nearest the hand, as a goal in the hand frame (7,) [qw, qx, qy,
        qz, tx, ty, tz]: a function of the visited state alone (no reachability check, no choice carried from the
        reset). Nearest by the hand-point distance that `choose` ranks with (L1 over control points in the world
        frame); GA-DDPG's `_get_nearest_goal_pose` takes the L1 in the hand frame, which can rank near-ties the
        other way."""
        rots, poss, hand_pos, hand_rot, cost = self._hand_to_grasps(state)
        best = jnp.argmin(jnp.where(self.grasp_valid[state.info["object_id"]], cost, jnp.inf))
        return self.goal(hand_pos, hand_rot, poss[best], rots[best])

    def replan(self, states, candidates: int = 8) -> jax.Array:
        """Batch-level: the grasp (B,) each env would choose now, among its `candidates` nearest valid grasps.

        What GA-DDPG's DAgger label asks of OMG: a plan from the visited state, whose goal-set projection picks
        the goal again from there, instead of the grasp chosen at the episode's start."""
        return jax.vmap(lambda s: self.choose(s, candidates))(states)

    # ----------------------------------------------------------------- action
    def ensure_grasps(self, states, grasp_ids: jax.Array, preferred_goals: jax.Array | None = None) -> jax.Array:
        """Batch-level: chooses a grasp for the envs whose `grasp_ids` (B,) are < 0, keeps the others;
        `preferred_goals` (B, 7) are passed on to `choose`.

        The choice (2 G inverse-kinematics solves per env) runs under a batch-level `lax.cond`, so steps where no
        env starts an episode do not pay for it (inside `vmap` it would run every step)."""
        need = grasp_ids < 0

        def chosen():
            if preferred_goals is None:
                return jax.vmap(self.choose)(states)
            return jax.vmap(lambda s, g: self.choose(s, preferred_goal=g))(states, preferred_goals)

        return jax.lax.cond(jnp.any(need), lambda: jnp.where(need, chosen(), grasp_ids), lambda: grasp_ids)

    def act(self, state, grasp_id: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """One expert step from `state` toward grasp `grasp_id` (>= 0, from `choose` / `ensure_grasps`).

        Returns (action (6,), goal (7,), at_grasp () bool).
        """
        cfg, ecfg = self.config, self.env.config
        g_rot, g_pos = self.world_grasps(state, grasp_id)
        hand_pos, hand_rot = control.hand_pose(state.data, self.env.index)
        approach = g_rot[:, 2]

        offset = hand_pos - g_pos
        along = offset @ approach  # < 0: behind the grasp
        lateral = jnp.linalg.norm(offset - along * approach)
        turn = geometry.rotation_angle(hand_rot, g_rot)
        lined_up = ((lateral < cfg.line_tolerance) & (turn < cfg.angle_tolerance)
                    & (along > -cfg.standoff - cfg.line_tolerance) & (along < cfg.line_tolerance))
        at_grasp = lined_up & (along > -cfg.grasp_tolerance)

        # Approach: the next point on the axis, standoff / approach_steps further in.
        step_len = cfg.standoff / cfg.approach_steps
        approach_pos = g_pos - jnp.maximum(0.0, -along - step_len) * approach
        # Reach: a fraction 1 / (steps left) of the way to the standoff, interpolated in joint space between the
        # current joints and an IK solution of the standoff found from them (closed-form kinematics). Both ends
        # lie within the joint limits, and so does every waypoint, so the path cannot run a joint into its limit
        # (stalled hands showed joints 4 or 7 at a limit; docs/results.md has what that fix did and did not show).
        standoff_pos = g_pos - cfg.standoff * approach
        steps_left = jnp.maximum(cfg.reach_steps - state.info["step"], 1).astype(jnp.float32)
        frac = 1.0 / steps_left
        q_now = state.data.qpos[jnp.asarray(self.env.index.arm_qpos)]
        q_goal, e_pos, e_rot = self.env.solve_ik_dh(standoff_pos, g_rot, q_now)
        joint_pos, joint_rot, _ = panda_dh.hand_pose_and_jacobian(q_now + frac * (q_goal - q_now),
                                                                  base_pos=ROBOT_BASE_POS)
        # Where IK finds no standoff solution, fall back to an arc around the object (direction slerped about
        # its centre, radius interpolated), so a hand on the far side swings around the object, not through it.
        centre = self.env.object_pose(state.data)[0]
        r_hand, r_goal = jnp.linalg.norm(hand_pos - centre), jnp.linalg.norm(standoff_pos - centre)
        direction = _slerp_direction((hand_pos - centre) / jnp.maximum(r_hand, 1e-6),
                                     (standoff_pos - centre) / jnp.maximum(r_goal, 1e-6), frac)
        arc_pos = centre + (r_hand + frac * (r_goal - r_hand)) * direction
        arc_rot = geometry.rotation_from_vector(frac * geometry.rotation_error(g_rot, hand_rot)) @ hand_rot
        solved = (e_pos < 0.01) & (e_rot < math.radians(5.0))
        reach_pos = jnp.where(solved, joint_pos, arc_pos)
        reach_rot = jnp.where(solved, joint_rot, arc_rot)

        target_pos = jnp.where(lined_up, approach_pos, reach_pos)
        target_rot = jnp.where(lined_up, g_rot, reach_rot)
        delta = geometry.relative_delta_pose(hand_pos, hand_rot, target_pos, target_rot)
        action = limit_action(delta, ecfg.max_translation, ecfg.max_rotation)
        action = jnp.where(at_grasp, jnp.zeros(6), action)
        return action, self.goal(hand_pos, hand_rot, g_pos, g_rot), at_grasp

    @staticmethod
    def goal(hand_pos, hand_rot, grasp_pos, grasp_rot) -> jax.Array:
        """The grasp in the hand frame as 7-D [qw, qx, qy, qz, tx, ty, tz]."""
        rel_rot = hand_rot.T @ grasp_rot
        return jnp.concatenate([geometry.matrix_to_quat_wxyz(rel_rot), hand_rot.T @ (grasp_pos - hand_pos)])

