"""The expert adapted to the handover (`env/handover.py`): Table 2's reference row.

Handover-Sim's expert is OMG-Planner, which plans to grasps that clear the human hand and replans as the object
moves (`ga_ddpg.md` §8). Here the tabletop expert (`policy.Expert`) does the same in two changes:

- **Which grasp**: the object's grasp set, less the grasps whose open hand, at the grasp or anywhere along its
  standoff approach, would come within `hand_margin` of the human hand's parts (`human_hand.signed_distance`). The
  choice is made once per episode, where the person will hold the object: on a copy of the reset state with the
  hand at the end of its approach, without its sway (`hold_state`). That is where a hold-variant episode's policy
  starts; in the w/o-hold variant the expert heads for the pose the object is being carried to.
- **Following the object**: the grasp is kept in the object frame and every step reads the object's current pose,
  so the reach and the approach track the carried, swaying object (the tabletop expert does this already).

It closes when it arrives at its grasp (the point-cloud trigger is off), and `HandoverEnv` scripts the close and
the retreat to the goal, as for every policy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.env import rollout
from gatac_jax.env.grasp import State
from gatac_jax.env.handover import HandoverEnv
from gatac_jax.expert import episodes
from gatac_jax.expert.policy import Expert, ExpertConfig
from gatac_jax.objects.grasps import hand_samples
from gatac_jax.sim import human_hand

HAND_MARGIN = 0.02  # m between the open hand's samples (plus their radii) and the human hand's parts
APPROACH_SAMPLES = 5  # poses from the grasp back to its standoff at which the clearance is checked


def hold_state(env: HandoverEnv, state: State) -> State:
    """`state`'s episode restarted with the human hand at the end of its approach from the start, without sway:
    the object where the person will hold it (same object, grip and robot joints)."""
    traj = state.info["trajectory"]
    static = traj._replace(start_pos=traj.hold_pos, start_yaw=traj.hold_yaw,
                           approach_time=jnp.zeros_like(traj.approach_time),
                           sway_amplitude=jnp.zeros_like(traj.sway_amplitude))
    return env.restart(state, static)


class HandoverExpert(Expert):
    """`Expert` on a `HandoverEnv`, choosing only grasps clear of the human hand; methods act on one env."""

    def __init__(self, env: HandoverEnv, grasp_poses: np.ndarray, grasp_valid: np.ndarray,
                 config: ExpertConfig = ExpertConfig(), hand_margin: float = HAND_MARGIN):
        super().__init__(env, grasp_poses, grasp_valid, config)
        self.hand_margin = hand_margin
        points, radii = hand_samples()
        self._hand_points = jnp.asarray(points, jnp.float32)  # (N, 3) hand frame
        self._hand_radii = jnp.asarray(radii, jnp.float32)  # (N,)

    def hand_clearance(self, state: State, rots: jax.Array, poss: jax.Array) -> jax.Array:
        """(G,) m: for each grasp (world rotations (G, 3, 3), positions (G, 3)), the least distance between the
        open hand's samples (less their radii) and the human hand's parts at `state`'s time, over the grasp and
        `APPROACH_SAMPLES` poses back along its approach to the standoff."""
        env, info = self.env, state.info
        t = info["time_step"].astype(jnp.float32) * env.config.control_dt
        grip_pos, grip_yaw = human_hand.grip_pose(info["trajectory"], t)
        offsets = human_hand.part_offsets(env.extents[info["object_id"]])
        backs = jnp.linspace(0.0, self.config.standoff, APPROACH_SAMPLES)  # (S,) m behind the grasp

        def one(rot, pos):
            origins = pos - backs[:, None] * rot[:, 2]  # (S, 3)
            points = (origins[:, None, :] + self._hand_points @ rot.T).reshape(-1, 3)
            gap = human_hand.signed_distance(points, grip_pos, grip_yaw, offsets)
            return jnp.min(gap - jnp.tile(self._hand_radii, APPROACH_SAMPLES))

        return jax.vmap(one)(rots, poss)

    def usable_grasps(self, state: State, rots: jax.Array, poss: jax.Array) -> jax.Array:
        """The grasp set less the grasps that are not clear of the human hand (all of the set if none is)."""
        valid = super().usable_grasps(state, rots, poss)
        clear = valid & (self.hand_clearance(state, rots, poss) > self.hand_margin)
        return jnp.where(jnp.any(clear), clear, valid)

    def choose_at_hold(self, state: State) -> jax.Array:
        """The grasp (index, ()) to pursue in `state`'s episode: chosen where the person will hold the object."""
        return self.choose(hold_state(self.env, state))


def controller(expert: HandoverExpert, grasp_ids: jax.Array) -> rollout.Controller:
    """The expert acting toward `grasp_ids` (B,) (`HandoverExpert.choose_at_hold`), closing at its grasp; the
    point-cloud trigger is off."""
    return episodes.controller(expert, grasp_ids)
