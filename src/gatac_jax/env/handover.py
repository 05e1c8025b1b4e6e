"""Human-to-robot handover (Handover-Sim's benchmark, `ga_ddpg.md` §8) on `GraspEnv`'s robot, camera and action.

A kinematic human hand (`sim/human_hand.py`) carries the object from the person's side into the robot's reach on
a smooth randomised trajectory, then holds it there with a small sway. The robot acts as in `GraspEnv`: 6-D
hand-frame delta poses, one per 0.15 s, the same observation (target points in the hand frame, remaining steps)
and the same point-cloud trigger, so a policy trained on the tabletop runs here unchanged.

Episode (phases, one 0.15 s env step each):
  WAIT     `HandoverConfig.wait_time` at the initial joints, action ignored ("hold" variant: 3 s; "w/o hold": 0).
  POLICY   the policy's actions, until the trigger fires, `close` is passed, or `env.horizon` actions were taken.
  CLOSE    the gripper closes, the arm holds still (`close_time`).
  RETREAT  the hand moves toward the goal point, `retreat_step` m per step, orientation held, until the end.

Handover-Sim's rules, evaluated at every 5 ms physics step (`_tally`, the substep hook of `simulate_action_with`):
  - release: while the hand holds it, the object is driven along the grip by a force-limited spring (Handover-Sim's
    position control of the object, `_grip_wrench`), which the fingers can push a few mm; it is released (the
    drive stops) after `release_time` of continuous contact by both finger pads (Handover-Sim's pad box in each
    finger's frame, `_contacts`), or of robot contact by neither pad (Handover-Sim's "passive" counter);
  - hand contact: any contact between the human hand and the robot's hand or fingers (failure);
  - drop: after the release, the object is not touching both pads and touches the table or is below its top
    (failure);
  - success: after the release, both pads touch the object and the hand is within `goal_radius` of the goal,
    continuously for `success_time`;
  - timeout: no success within `timeout` s of the episode's start (failure).
The episode ends at the first success or failure; a finished episode is frozen, as in `GraspEnv`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from gatac_jax.config import HandoverConfig
from gatac_jax.env import pointcloud
from gatac_jax.env.grasp import CLOSE, POLICY, GraspEnv, State
from gatac_jax.sim import control, geometry, human_hand
from gatac_jax.sim.object_spec import ObjectSpec
from gatac_jax.sim.scene import TABLE_TOP_Z, build_spec, index_model

RETREAT, WAIT = 2, 3  # POLICY 0 and CLOSE 1 as in GraspEnv; RETREAT takes the place of its LIFT
# The held object's drive (`HandoverEnv._grip_wrench`): Handover-Sim drives it with force <= 50 N and torque <= 5 N m.
GRIP_FREQUENCY = 5.0  # Hz, of the critically damped spring toward the grip pose (~1 mm lag on the approach)
GRIP_MAX_FORCE = 50.0  # N
GRIP_MAX_TORQUE = 5.0  # N m
# Handover-Sim's finger-pad box in the finger link's frame (x +-0.011, y +-0.009, z 0-0.055 m; `ga_ddpg.md` §8.1).
# In this MJCF's finger frames the inner face is y = 0 and the base z = 0 (the pad geom spans y 0-15, z 36-55 mm).
PAD_BOX_CENTRE = np.array([0.0, 0.0, 0.0275])
PAD_BOX_HALF = np.array([0.011, 0.009, 0.0275])


class HandoverEnv(GraspEnv):
    """Panda + table + a human hand holding one object per env; methods pure and jit/vmap-able, as `GraspEnv`'s.

    `self.config` is the robot's `EnvConfig` (`handover.env`), so every inherited method (IK, camera, observation)
    behaves as in `GraspEnv`; `self.handover` holds the handover's own settings.
    """

    def __init__(self, objects: ObjectSpec | Sequence[ObjectSpec], config: HandoverConfig = HandoverConfig()):
        self.handover = config
        super().__init__(objects, config.env)
        m = self.mj_model
        self.mocap = human_hand.mocap_ids(m)
        self.human_geoms = human_hand.geoms(m)
        name = lambda g: m.geom(g).name  # noqa: E731
        robot = [g for g in range(m.ngeom) if m.geom_bodyid[g] in self._robot_bodies()
                 and m.geom_contype[g] & human_hand.HUMAN_CONAFFINITY]
        self.robot_geoms = tuple(robot)
        # Each finger's colliding geoms and its body, for Handover-Sim's finger-pad box test (`_contacts`).
        self.fingers = tuple((tuple(g for g in robot if m.geom_bodyid[g] == int(m.body(b).id)), int(m.body(b).id))
                             for b in ("left_finger", "right_finger"))
        self.table_geom = (int(m.geom("table").id),)
        # Per-object extents (radius, depth, height) for placing the hand's parts (`human_hand.part_offsets`).
        self.extents = jnp.asarray(np.array([human_hand.object_extents(o) for o in self.objects]), jnp.float32)
        dt = float(m.opt.timestep)
        self.release_substeps = int(round(config.release_time / dt))
        self.success_substeps = int(round(config.success_time / dt))
        self.wait_steps = config.steps(config.wait_time)
        self.close_steps = max(1, config.steps(config.close_time))

    @property
    def tail_steps(self) -> int:
        """Env steps after the first `horizon` until the timeout (the close, the retreat, the success window), for
        `rollout.run`'s scripted tail: training episodes (`TrainConfig.scene`). Their policy phase must fit in the
        first `horizon` steps, so the scene must not wait (`HandoverConfig.wait_time` 0)."""
        if self.wait_steps:
            raise ValueError("a handover that waits first has policy steps after the horizon: rollout.run cannot "
                             "run it (handover_rollout.run can)")
        return max(0, self.handover.timeout_steps - self.config.horizon)

    def _build_scene(self, template: ObjectSpec):
        spec = build_spec(template)
        human_hand.add_to_spec(spec)
        model = spec.compile()
        return model, index_model(model)

    def _robot_bodies(self) -> set[int]:
        """Body ids of the hand and its fingers (the robot's colliding bodies)."""
        m = self.mj_model
        return {int(m.body(n).id) for n in ("hand", "left_finger", "right_finger")}

    # ------------------------------------------------------------------ reset
    def reset(self, key: jax.Array, object_id: jax.Array | None = None) -> State:
        """Draws an object (or takes `object_id`) and a hand trajectory; the robot starts at Handover-Sim's joints."""
        cfg = self.handover
        key, k_obj, k_traj, k_yaw = jax.random.split(key, 4)
        if object_id is None:
            object_id = jax.random.randint(k_obj, (), 0, self.num_objects)
        yaw_offset = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        q_arm = jnp.asarray(cfg.initial_qpos, jnp.float32)
        return self._start(key, jnp.asarray(object_id, jnp.int32), q_arm, jnp.ones((), bool),
                           self.sample_trajectory(k_traj), yaw_offset)

    def sample_trajectory(self, key: jax.Array) -> human_hand.Trajectory:
        """One randomised hand motion: start and hold positions uniform in their boxes, a grip yaw turned by up to
        0.2 rad on the way, approach time uniform, sway per axis of a random phase and frequency; with
        `HandoverConfig.start_held`, no approach: held at the hold pose (with its sway) from the start."""
        cfg = self.handover
        k = jax.random.split(key, 8)
        uniform = lambda k_, lo, hi, shape=(): jax.random.uniform(k_, shape, minval=jnp.asarray(lo),  # noqa: E731
                                                                  maxval=jnp.asarray(hi))
        yaw = uniform(k[2], -cfg.grip_yaw, cfg.grip_yaw)
        hold_pos = uniform(k[1], cfg.hold_low, cfg.hold_high, (3,))
        start_pos, start_yaw = uniform(k[0], cfg.start_low, cfg.start_high, (3,)), yaw + uniform(k[3], -0.2, 0.2)
        approach_time = uniform(k[4], cfg.approach_time[0], cfg.approach_time[1])
        if cfg.start_held:  # at the hold pose from the start (the same draws, so the hold poses are the same)
            start_pos, start_yaw, approach_time = hold_pos, yaw, jnp.zeros_like(approach_time)
        return human_hand.Trajectory(
            start_pos=start_pos,
            hold_pos=hold_pos,
            start_yaw=start_yaw,
            hold_yaw=yaw,
            approach_time=approach_time,
            sway_amplitude=jnp.asarray(cfg.sway_amplitude) * uniform(k[5], 0.5, 1.0, (4,)),
            sway_frequency=uniform(k[6], cfg.sway_frequency[0], cfg.sway_frequency[1], (4,)),
            sway_phase=uniform(k[7], 0.0, 2.0 * jnp.pi, (4,)),
        )

    def restart(self, state: State, trajectory: human_hand.Trajectory | None = None,
                q_arm: jax.Array | None = None) -> State:
        """Restarts `state`'s episode (same object, same grip) with another trajectory and/or arm joints (7,) rad,
        for scripted tests and demonstrations."""
        info = state.info
        trajectory = info["trajectory"] if trajectory is None else trajectory
        q_arm = state.data.qpos[jnp.asarray(self.index.arm_qpos)] if q_arm is None else q_arm
        return self._start(info["key"], info["object_id"], q_arm, info["reset_ok"], trajectory, info["yaw_offset"])

    def with_hand_pose(self, state: State, hand_pos: jax.Array, hand_rot: jax.Array) -> State:
        """Restarts `state`'s episode with the robot's hand at a world pose (IK from the ready pose, as `GraspEnv`'s);
        `info["reset_ok"]` tells whether IK reached it."""
        q_arm, pos_err, rot_err = self._solve_from_ready(hand_pos, hand_rot, 4 * self.config.reset_ik_iterations)
        ok = (pos_err < self.config.reset_tolerance_m) & (rot_err < self.config.reset_tolerance_rad)
        restarted = self.restart(state, q_arm=q_arm)
        return restarted.replace(info=dict(restarted.info, reset_ok=ok))

    def held_pose(self, info: dict[str, Any], t: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """At time t (s): the held object's position (3,) and wxyz quaternion (4,), and the hand's mocap positions
        (2, 3) and quaternions (2, 4) in mocap order."""
        pos, yaw = human_hand.grip_pose(info["trajectory"], t)
        offsets = human_hand.part_offsets(self.extents[info["object_id"]])
        body_pos, body_quat = human_hand.body_poses(pos, yaw, offsets)
        order = jnp.asarray(np.argsort(self.mocap))  # body_poses rows are (palm, fingers)
        return pos, geometry.yaw_quat_wxyz(yaw + info["yaw_offset"]), body_pos[order], body_quat[order]

    def _start(self, key, object_id, q_arm, reset_ok, trajectory, yaw_offset) -> State:
        cfg = self.config
        info = {"object_id": object_id, "trajectory": trajectory, "yaw_offset": yaw_offset}
        obj_pos, obj_quat, mocap_pos, mocap_quat = self.held_pose(info, jnp.zeros(()))
        data = self._initial_data(q_arm, obj_pos, obj_quat).replace(mocap_pos=mocap_pos, mocap_quat=mocap_quat)
        model = self.model(object_id)
        data = mjx.forward(model, data)
        data = data.replace(xfrc_applied=data.xfrc_applied.at[self.index.object_body].set(
            self._grip_wrench(model, data, info, jnp.zeros(()))))
        key, k_obs = jax.random.split(key)
        zero_i, false = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
        info = dict(
            info,
            step=zero_i,
            phase=jnp.full((), WAIT if self.wait_steps > 0 else POLICY, jnp.int32),
            scripted_count=zero_i,
            time_step=zero_i,  # env steps since the start (0.15 s each)
            policy_step=false,
            success=false,
            hand_contact=false,
            drop=false,
            fell=false,  # = drop; GraspEnv's name, for code that reads it
            timeout=false,
            diverged=false,
            held=jnp.ones((), bool),
            pad_count=zero_i,  # physics steps of continuous contact by both pads (while held)
            passive_count=zero_i,  # ... by the robot without either pad (while held)
            success_count=zero_i,  # ... of the success condition (after the release)
            object_start=obj_pos,
            reset_ok=reset_ok,
            key=key,
            cloud=pointcloud.init_buffer(cfg.cloud_capacity),
        )
        info, obs = self._observe(model, data, info, k_obs)
        zero = jnp.zeros((), jnp.float32)
        return State(data=data, obs=obs, reward=zero, done=false, info=info,
                     metrics={k: zero for k in ("success", "hand_contact", "drop", "timeout", "diverged")})

    def _accumulate(self, cloud: dict[str, jax.Array], hits_world: jax.Array, hit: jax.Array, step: jax.Array,
                    key: jax.Array) -> dict[str, jax.Array]:
        """`GraspEnv._accumulate`, or with `HandoverConfig.points` "view" Handover-Sim's current view
        (`pointcloud.current_view`): the object's earlier positions (its approach, its sway) leave no points."""
        if self.handover.points == "accumulate":
            return super()._accumulate(cloud, hits_world, hit, step, key)
        return pointcloud.current_view(cloud, hits_world, hit, step, key, self.config.point_keep_ratio,
                                       self.config.num_points)

    # ------------------------------------------------------------------- step
    def step(self, state: State, action: jax.Array, close: jax.Array | bool = False,
             use_trigger: jax.Array | bool = True, observe: bool = True) -> State:
        """Advances one 0.15 s step; arguments as `GraspEnv.step`'s (the action is ignored outside the POLICY
        phase)."""
        cfg, hcfg, idx = self.config, self.handover, self.index
        data, info = state.data, state.info
        model = self.model(info["object_id"])
        phase = info["phase"]
        in_wait, in_policy = phase == WAIT, phase == POLICY
        in_close, in_retreat = phase == CLOSE, phase == RETREAT

        limits = jnp.array(cfg.action_limits)
        action = jnp.clip(jnp.nan_to_num(action), -limits, limits)
        pos, rot = control.hand_pose(data, idx)
        policy_pos, policy_rot = geometry.apply_delta_pose(pos, rot, action)
        to_goal = jnp.asarray(hcfg.goal) - pos
        dist = jnp.linalg.norm(to_goal)
        retreat_pos = pos + to_goal * jnp.minimum(1.0, hcfg.retreat_step / jnp.maximum(dist, 1e-6))
        target_pos = jnp.where(in_retreat, retreat_pos, policy_pos)
        target_rot = jnp.where(in_retreat, rot, policy_rot)
        q_ik, _, _ = control.solve_ik(model, data, idx, target_pos, target_rot, cfg.ik_iterations, cfg.ik_damping)
        q_now = data.qpos[jnp.asarray(idx.arm_qpos)]
        q_target = jnp.where(in_close | in_wait, q_now, q_ik)
        gripper = jnp.where(in_close | in_retreat, cfg.gripper_closed, cfg.gripper_open)
        tally = {k: info[k] for k in ("held", "pad_count", "passive_count", "success_count", "success",
                                      "hand_contact", "drop")}
        t0 = info["time_step"].astype(jnp.float32) * cfg.control_dt
        new_data, tally = control.simulate_action_with(
            model, data, idx, q_target, gripper, self.n_substeps, cfg.ramp_fraction,
            lambda d, c, i: self._tally(model, d, c, info, t0 + (i + 1) * model.opt.timestep), tally)
        unstable = ~(jnp.all(jnp.isfinite(new_data.qpos)) & jnp.all(jnp.isfinite(new_data.qvel)))
        new_data = jax.tree.map(lambda new, old: jnp.where(unstable, old, new), new_data, data)

        time_step = info["time_step"] + 1
        step_count = info["step"] + in_policy.astype(jnp.int32)
        obs_info, obs, trigger = self._observe_step(model, new_data, info, step_count, state.obs, use_trigger, observe)

        failed = tally["hand_contact"] | tally["drop"] | unstable
        success = tally["success"] & ~failed
        timeout = ~success & ~failed & (time_step >= hcfg.timeout_steps)
        done = success | failed | timeout
        waited = in_wait & (time_step >= self.wait_steps)
        policy_over = in_policy & ((step_count >= cfg.horizon) | trigger | close)
        scripted_count = info["scripted_count"] + in_close.astype(jnp.int32)
        closed = in_close & (scripted_count >= self.close_steps)
        next_phase = jnp.where(waited, POLICY, jnp.where(policy_over, CLOSE, jnp.where(closed, RETREAT, phase)))

        new_info = dict(obs_info, **dict(tally, success=success), phase=next_phase, scripted_count=scripted_count,
                        time_step=time_step, policy_step=in_policy, fell=tally["drop"], timeout=timeout,
                        diverged=unstable)
        f32 = lambda x: x.astype(jnp.float32)  # noqa: E731
        new_state = State(
            data=new_data, obs=obs, reward=f32(success), done=done, info=new_info,
            metrics={"success": f32(success), "hand_contact": f32(tally["hand_contact"]), "drop": f32(tally["drop"]),
                     "timeout": f32(timeout), "diverged": f32(unstable)},
        )
        # Frozen once finished, and no action executed after that (see GraspEnv.step).
        frozen = jax.tree.map(lambda old, new: jnp.where(state.done, old, new), state, new_state)
        return frozen.replace(info=dict(frozen.info, policy_step=in_policy & ~state.done))

    def _contacts(self, data: mjx.Data) -> dict[str, jax.Array]:
        """Which touching geom pairs the current contacts hold: () bools left_pad, right_pad (each finger's pad
        region on the object, below), robot (any robot hand or finger geom on the object), human (human hand on
        robot) and table (object on table).

        A pad contact is Handover-Sim's: a contact between the object and the finger whose point lies in the box
        |x| <= 11 mm, |y| <= 9 mm, 0 <= z <= 55 mm of the finger's frame (the inner face, base to tip), so the
        inner face of the finger body counts as well as the pad geom (a grasp deep in the fingers touches both)."""
        contact = data._impl.contact  # the JAX impl's contact list (`mjx_notes.md` §2)
        touching = contact.dist < 0.0
        g1, g2 = contact.geom[:, 0], contact.geom[:, 1]

        def pairs(a, b):
            a, b = jnp.asarray(a), jnp.asarray(b)
            return touching & ((jnp.isin(g1, a) & jnp.isin(g2, b)) | (jnp.isin(g1, b) & jnp.isin(g2, a)))

        def pad(geoms, body):
            local = (contact.pos - data.xpos[body]) @ data.xmat[body]  # (C, 3): R^T (p - x), finger frame
            inside = jnp.all(jnp.abs(local[:, :2] - PAD_BOX_CENTRE[:2]) <= PAD_BOX_HALF[:2], axis=-1)
            inside &= jnp.abs(local[:, 2] - PAD_BOX_CENTRE[2]) <= PAD_BOX_HALF[2]
            return jnp.any(pairs(geoms, obj) & inside)

        obj = self.index.object_geoms
        (left, left_body), (right, right_body) = self.fingers
        return {"left_pad": pad(left, left_body), "right_pad": pad(right, right_body),
                "robot": jnp.any(pairs(self.robot_geoms, obj)),
                "human": jnp.any(pairs(self.human_geoms, self.robot_geoms)),
                "table": jnp.any(pairs(self.table_geom, obj))}

    def _grip_wrench(self, model: mjx.Model, data: mjx.Data, info: dict[str, Any], t: jax.Array) -> jax.Array:
        """The held object's drive toward its grip pose at time t (s): the world wrench (6,) [force N, torque N m]
        at its centre of mass for the next physics step, as Handover-Sim's position control of the object (force
        <= 50 N, torque <= 5 N m): a critically damped spring at `GRIP_FREQUENCY` with the trajectory's velocity fed
        forward and gravity compensated. The fingers can push it a few mm (a spring, not a weld), so a grip that is
        off-centre centres it between the pads, as a person's hand gives."""
        idx, dt = self.index, model.opt.timestep
        target_pos, target_quat, _, _ = self.held_pose(info, t)
        next_pos, next_quat, _, _ = self.held_pose(info, t + dt)
        target_rot, next_rot = geometry.quat_wxyz_to_matrix(target_quat), geometry.quat_wxyz_to_matrix(next_quat)
        i, j, body = idx.object_qpos, idx.object_dof, idx.object_body
        pos, rot = data.qpos[i:i + 3], geometry.quat_wxyz_to_matrix(data.qpos[i + 3:i + 7])
        vel, spin = data.qvel[j:j + 3], rot @ data.qvel[j + 3:j + 6]  # a free joint's angular velocity is local
        w = 2.0 * jnp.pi * GRIP_FREQUENCY
        mass, inertia = model.body_mass[body], jnp.mean(model.body_inertia[body])
        accel = w * w * (target_pos - pos) + 2.0 * w * ((next_pos - target_pos) / dt - vel)
        force = mass * (accel - model.opt.gravity)
        alpha = (w * w * geometry.rotation_error(target_rot, rot)
                 + 2.0 * w * (geometry.rotation_error(next_rot, target_rot) / dt - spin))
        torque = inertia * alpha
        clip = lambda v, limit: v * jnp.minimum(1.0, limit / jnp.maximum(jnp.linalg.norm(v), 1e-9))  # noqa: E731
        return jnp.concatenate([clip(force, GRIP_MAX_FORCE), clip(torque, GRIP_MAX_TORQUE)])

    def _tally(self, model: mjx.Model, data: mjx.Data, tally: dict[str, jax.Array], info: dict[str, Any],
               t: jax.Array) -> tuple[mjx.Data, dict[str, jax.Array]]:
        """After one physics step: updates the release, success and failure tallies from its contacts, then moves
        the hand to its pose at time t (s) and sets the held object's drive toward its own (`_grip_wrench`; none
        once released) for the next physics step."""
        idx, hcfg = self.index, self.handover
        c = self._contacts(data)
        both = c["left_pad"] & c["right_pad"]
        held = tally["held"]
        pad_count = jnp.where(held & both, tally["pad_count"] + 1, 0)
        passive_count = jnp.where(held & c["robot"] & ~c["left_pad"] & ~c["right_pad"], tally["passive_count"] + 1, 0)
        released = held & ((pad_count >= self.release_substeps) | (passive_count >= self.release_substeps))
        free = ~held  # released before this physics step: the contacts of a dynamic object
        hand_pos = data.xpos[idx.hand_body]
        near = jnp.linalg.norm(hand_pos - jnp.asarray(hcfg.goal)) < hcfg.goal_radius
        success_count = jnp.where(free & both & near, tally["success_count"] + 1, 0)
        obj_z = data.qpos[idx.object_qpos + 2]
        drop = tally["drop"] | (free & ~both & (c["table"] | (obj_z < TABLE_TOP_Z)))
        held = held & ~released
        new_tally = dict(held=held, pad_count=pad_count, passive_count=passive_count, success_count=success_count,
                         success=tally["success"] | (success_count >= self.success_substeps),
                         hand_contact=tally["hand_contact"] | c["human"], drop=drop)

        _, _, mocap_pos, mocap_quat = self.held_pose(info, t)
        wrench = jnp.where(held, self._grip_wrench(model, data, info, t), 0.0)
        xfrc = data.xfrc_applied.at[idx.object_body].set(wrench)
        return data.replace(xfrc_applied=xfrc, mocap_pos=mocap_pos, mocap_quat=mocap_quat), new_tally
