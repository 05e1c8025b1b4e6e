"""Tabletop 6-DoF grasping environment: pure `reset(key)` / `step(state, action)` on a batched MJX scene.

Episode (GA-DDPG, `ga_ddpg.md` §2): up to `horizon` policy actions (6-D hand-frame delta poses, 0.15 s each), then
a scripted grasp: `close_steps` 0.15 s steps closing the fingers and `lift_steps` lifts of 3 cm. Success: after the lift the
object is more than 8 cm above its reset height; reward 1 on the final step of a successful episode, else 0.

The policy phase also ends early when the wrist camera's accumulated point cloud passes Handover-Sim's cage test
(enough target points between the fingers), or when the object falls off the table (done, no grasp).

The scripted grasp runs as ordinary env steps (phases CLOSE and LIFT, during which the action is ignored), so
every `step` costs the same 0.15 s of physics. This is what keeps the batch efficient under `vmap`: a scripted
close-and-lift inside one step would be paid by every env at every step, since `lax.cond` becomes a select.
`info["policy_step"]` marks the steps whose action was executed (the transitions a learner stores).

A finished episode is frozen (stepping it returns it unchanged); `autoreset.AutoReset` starts a new one instead.
Whole batched episodes run in `rollout.run`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
from mujoco import mjx

from gatac_jax.config import EnvConfig
from gatac_jax.env import pointcloud
from gatac_jax.sim import camera, control, geometry, object_table, panda_dh
from gatac_jax.sim.ik import dls_ik
from gatac_jax.sim.object_spec import ObjectSpec
from gatac_jax.sim.scene import READY_QPOS, ROBOT_BASE_POS, TABLE_TOP_Z, build_model, put_model

POLICY, CLOSE, LIFT = 0, 1, 2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """One environment's state (add a leading batch axis under vmap).

    data: MJX physics state. obs: observation dict. reward: () float32. done: () bool.
    metrics: dict of () float32 for logging. info: dict with
      object_id (index into the env's objects), step (policy actions taken), phase (POLICY / CLOSE / LIFT),
      scripted_count (close and lift steps taken), policy_step (bool: this step
      executed the action), success (bool, set at the end of the lift), fell (bool), diverged (bool: the
      physics turned non-finite and the episode ended at its last finite state), object_start (3,) m,
      reset_ok (bool: the initial hand pose passed the reachability check), key (PRNG key), cloud (the
      world-frame accumulation buffer: points (C, 3), valid (C,)).
    obs: points (N, 3) target points in the hand frame (m), valid (N,), empty (), remaining_steps ().
    """

    data: mjx.Data
    obs: dict[str, jax.Array]
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]

    def replace(self, **changes) -> "State":
        return dataclasses.replace(self, **changes)


class GraspEnv:
    """Panda + table + one target object per env. Methods are pure and jit/vmap-able; the instance holds constants.

    `objects` is one object or several; with several, each episode draws one (or is given one), and a vmapped
    batch holds different objects in one compiled program through per-env model fields (`sim/object_table.py`).
    """

    def __init__(self, objects: ObjectSpec | Sequence[ObjectSpec], config: EnvConfig = EnvConfig()):
        self.config = config
        self.objects = (objects,) if isinstance(objects, ObjectSpec) else tuple(objects)
        if not self.objects:
            raise ValueError("GraspEnv needs at least one object")
        self.mj_model, index = self._build_scene(object_table.template_object(self.objects))
        self.index = object_table.mark_mesh_slots(self.mj_model, index, len(self.objects))
        self.mjx_model = put_model(self.mj_model)
        self.table = object_table.build_table(self.objects)
        timestep = float(self.mj_model.opt.timestep)
        self.n_substeps = int(round(config.control_dt / timestep))
        if abs(self.n_substeps * timestep - config.control_dt) > 1e-9:
            raise ValueError(f"control_dt {config.control_dt} is not a multiple of the timestep {timestep}")
        self._data_template = mjx.make_data(self.mjx_model)

    def _build_scene(self, template: ObjectSpec):
        """The compiled MjModel and its SceneIndex, with `template` as the object (a subclass adds to the scene)."""
        return build_model(template)

    @property
    def tail_steps(self) -> int:
        """Env steps after the first `horizon` that an episode may still need, all scripted (the close and the
        lift): `rollout.scripted_tail` runs them without the camera."""
        return self.config.close_steps + self.config.lift_steps

    @property
    def num_objects(self) -> int:
        return len(self.objects)

    def model(self, object_id: jax.Array) -> mjx.Model:
        """The MJX model holding object `object_id` (the shared model when there is one object)."""
        idx = self.index
        return object_table.model_for(self.mjx_model, self.table, idx.object_geoms, idx.object_body,
                                      idx.object_dof, object_id)

    # ------------------------------------------------------------------ reset
    def reset(self, key: jax.Array, object_id: jax.Array | None = None) -> State:
        """Places an object (`object_id`, or one drawn uniformly) at a random pose on the table and the hand at a
        random reachable pose looking at it."""
        cfg = self.config
        key, k_xy, k_yaw, k_hand, k_obj = jax.random.split(key, 5)
        if object_id is None:
            object_id = jax.random.randint(k_obj, (), 0, self.num_objects)
        object_id = jnp.asarray(object_id, jnp.int32)
        xy = jax.random.uniform(
            k_xy, (2,), minval=jnp.array([cfg.object_x[0], cfg.object_y[0]]),
            maxval=jnp.array([cfg.object_x[1], cfg.object_y[1]]),
        )
        obj_pos = jnp.array([xy[0], xy[1], TABLE_TOP_Z + self.table.rest_height[object_id]])
        obj_quat = geometry.yaw_quat_wxyz(jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi))
        q_arm, reset_ok = self._sample_arm_configuration(k_hand, obj_pos)
        return self._initial_state(key, object_id, q_arm, obj_pos, obj_quat, reset_ok)

    def with_hand_pose(self, state: State, hand_pos: jax.Array, hand_rot: jax.Array) -> State:
        """Restarts `state`'s episode with the object where it started and the hand at a given world pose.

        For scripted tests and demonstrations; `info["reset_ok"]` tells whether IK reached the pose. The pose may be
        far from the ready pose, so IK gets four times the iterations of a random reset.
        """
        idx = self.index
        q_arm, pos_err, rot_err = self._solve_from_ready(hand_pos, hand_rot, 4 * self.config.reset_ik_iterations)
        ok = (pos_err < self.config.reset_tolerance_m) & (rot_err < self.config.reset_tolerance_rad)
        obj_quat = state.data.qpos[idx.object_qpos + 3 : idx.object_qpos + 7]
        return self._initial_state(state.info["key"], state.info["object_id"], q_arm, state.info["object_start"],
                                   obj_quat, ok)

    def _initial_data(self, q_arm: jax.Array, obj_pos: jax.Array, obj_quat: jax.Array) -> mjx.Data:
        """Data at rest with the arm at `q_arm` (7,) rad, the gripper open and the object at (obj_pos (3,) m,
        obj_quat (4,) wxyz); not yet forwarded."""
        cfg, idx = self.config, self.index
        qpos = jnp.asarray(self.mj_model.qpos0, dtype=jnp.float32)
        qpos = qpos.at[jnp.asarray(idx.arm_qpos)].set(q_arm)
        qpos = qpos.at[jnp.asarray(idx.finger_qpos)].set(cfg.gripper_open)
        qpos = qpos.at[idx.object_qpos : idx.object_qpos + 3].set(obj_pos)
        qpos = qpos.at[idx.object_qpos + 3 : idx.object_qpos + 7].set(obj_quat)
        ctrl = jnp.zeros(self.mj_model.nu).at[jnp.asarray(idx.arm_actuators)].set(q_arm)
        ctrl = ctrl.at[idx.gripper_actuator].set(cfg.gripper_open)
        return self._data_template.replace(qpos=qpos, ctrl=ctrl)

    def _initial_state(self, key, object_id, q_arm, obj_pos, obj_quat, reset_ok) -> State:
        cfg = self.config
        data = self._initial_data(q_arm, obj_pos, obj_quat)
        model = self.model(object_id)
        data = mjx.forward(model, data)

        key, k_obs = jax.random.split(key)
        info = {
            "object_id": object_id,
            "step": jnp.zeros((), jnp.int32),
            "phase": jnp.full((), POLICY, jnp.int32),
            "scripted_count": jnp.zeros((), jnp.int32),
            "policy_step": jnp.zeros((), bool),
            "success": jnp.zeros((), bool),
            "fell": jnp.zeros((), bool),
            "diverged": jnp.zeros((), bool),
            "object_start": obj_pos,
            "reset_ok": reset_ok,
            "key": key,
            "cloud": pointcloud.init_buffer(cfg.cloud_capacity),
        }
        info, obs = self._observe(model, data, info, k_obs)
        zero = jnp.zeros((), jnp.float32)
        return State(
            data=data,
            obs=obs,
            reward=zero,
            done=jnp.zeros((), bool),
            metrics={"success": zero, "fell": zero, "diverged": zero},
            info=info,
        )

    def _solve_from_ready(self, pos: jax.Array, rot: jax.Array,
                          iterations: int | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
        """IK (closed-form DH kinematics) from the ready pose; returns (q (7,), position err m, rotation err rad)."""
        return self.solve_ik_dh(pos, rot, jnp.asarray(READY_QPOS, jnp.float32), iterations)

    def solve_ik_dh(self, pos: jax.Array, rot: jax.Array, q_init: jax.Array,
                    iterations: int | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
        """IK for a world hand pose from joints `q_init` (7,) with the closed-form DH kinematics (cheaper than
        MJX's); returns (q (7,), position err m, rotation err rad)."""
        kinematics = functools.partial(panda_dh.hand_pose_and_jacobian, base_pos=ROBOT_BASE_POS)
        return dls_ik(kinematics, pos, rot, q_init, jnp.asarray(self.index.arm_lower),
                      jnp.asarray(self.index.arm_upper), iterations or self.config.reset_ik_iterations,
                      self.config.ik_damping, q_rest=jnp.asarray(READY_QPOS, jnp.float32))

    def _sample_arm_configuration(self, key: jax.Array, obj_pos: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Samples `reset_candidates` hand poses around the object and returns the joints of the first reachable.

        Returns (q (7,), ok ()); if no candidate is reachable, the best-fitting one is used and ok is False.
        """
        cfg = self.config
        keys = jax.random.split(key, cfg.reset_candidates)
        targets_pos, targets_rot = jax.vmap(functools.partial(self._sample_hand_pose, obj_pos=obj_pos))(keys)
        qs, pos_err, rot_err = jax.vmap(self._solve_from_ready)(targets_pos, targets_rot)
        ok = (pos_err < cfg.reset_tolerance_m) & (rot_err < cfg.reset_tolerance_rad)
        score = jnp.where(ok, -jnp.arange(cfg.reset_candidates), -1e6 - pos_err - rot_err)
        best = jnp.argmax(score)
        return qs[best], ok[best]

    def _sample_hand_pose(self, key: jax.Array, obj_pos: jax.Array) -> tuple[jax.Array, jax.Array]:
        """One initial hand pose: position on a shell around the object, approach axis at the object."""
        cfg = self.config
        k_r, k_pol, k_az, k_j = jax.random.split(key, 4)
        r = jax.random.uniform(k_r, (), minval=cfg.hand_radius[0], maxval=cfg.hand_radius[1])
        polar = jax.random.uniform(k_pol, (), minval=cfg.hand_polar[0], maxval=cfg.hand_polar[1])
        azimuth = jax.random.uniform(k_az, (), minval=cfg.hand_azimuth[0], maxval=cfg.hand_azimuth[1])
        direction = jnp.array(
            [jnp.sin(polar) * jnp.cos(azimuth), jnp.sin(polar) * jnp.sin(azimuth), jnp.cos(polar)]
        )
        jitter = jax.random.uniform(k_j, (3,), minval=-cfg.hand_jitter, maxval=cfg.hand_jitter)
        base = jnp.asarray(ROBOT_BASE_POS)
        pos_base = jnp.clip(obj_pos + r * direction + jitter - base, jnp.asarray(cfg.hand_box_low),
                            jnp.asarray(cfg.hand_box_high))
        pos = pos_base + base
        return pos, geometry.look_at_rotation(obj_pos - pos)

    # ------------------------------------------------------------------- step
    def object_pose(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """World position (3,) m and wxyz quaternion (4,) of the object."""
        i = self.index.object_qpos
        return data.qpos[i : i + 3], data.qpos[i + 3 : i + 7]

    def object_in_hand(self, data: mjx.Data) -> jax.Array:
        """The object's pose in the hand frame, (7,) [qw, qx, qy, qz, tx, ty, tz] (m)."""
        obj_pos, obj_quat = self.object_pose(data)
        hand_pos, hand_rot = control.hand_pose(data, self.index)
        rot = hand_rot.T @ geometry.quat_wxyz_to_matrix(obj_quat)
        return jnp.concatenate([geometry.matrix_to_quat_wxyz(rot), hand_rot.T @ (obj_pos - hand_pos)])

    def step(self, state: State, action: jax.Array, close: jax.Array | bool = False,
             use_trigger: jax.Array | bool = True, observe: bool = True) -> State:
        """Advances one 0.15 s action. `action` (6,) = [dx, dy, dz, rx, ry, rz] in the hand frame (m, rad, 'sxyz');
        it is clipped to the limits, and ignored during the scripted close and lift.

        `close` (a scripted expert at its grasp) ends the policy phase after this action; `use_trigger` False
        ignores the point-cloud grasp trigger for this step (an expert decides when to close itself).
        `observe` (static) False skips the wrist camera and keeps the last observation, for steps known to be
        scripted (no policy reads them, and the trigger acts only in the policy phase): `rollout.scripted_tail`
        steps the batch's close-and-lift tail so."""
        cfg, idx = self.config, self.index
        data, info = state.data, state.info
        model = self.model(info["object_id"])
        phase = info["phase"]
        in_policy, in_close, in_lift = phase == POLICY, phase == CLOSE, phase == LIFT

        limits = jnp.array(cfg.action_limits)
        action = jnp.clip(jnp.nan_to_num(action), -limits, limits)
        pos, rot = control.hand_pose(data, idx)
        policy_pos, policy_rot = geometry.apply_delta_pose(pos, rot, action)
        lift_pos = pos + jnp.array([0.0, 0.0, cfg.lift_increment])
        target_pos = jnp.where(in_lift, lift_pos, policy_pos)
        target_rot = jnp.where(in_lift, rot, policy_rot)
        q_ik, _, _ = control.solve_ik(model, data, idx, target_pos, target_rot, cfg.ik_iterations,
                                      cfg.ik_damping)
        q_now = data.qpos[jnp.asarray(idx.arm_qpos)]
        q_target = jnp.where(in_close, q_now, q_ik)
        gripper = jnp.where(in_policy, cfg.gripper_open, cfg.gripper_closed)
        new_data = control.simulate_action(model, data, idx, q_target, gripper, self.n_substeps,
                                           cfg.ramp_fraction)
        # A diverged simulation (rare: an object ejected by a contact, then NaN) ends the episode as a failure and
        # keeps the last finite state, so no NaN reaches observations, labels or the replay.
        unstable = ~(jnp.all(jnp.isfinite(new_data.qpos)) & jnp.all(jnp.isfinite(new_data.qvel)))
        new_data = jax.tree.map(lambda new, old: jnp.where(unstable, old, new), new_data, data)

        obj_z = new_data.qpos[idx.object_qpos + 2]
        fell = in_policy & (obj_z < TABLE_TOP_Z)
        step_count = info["step"] + in_policy.astype(jnp.int32)
        obs_info, obs, trigger = self._observe_step(model, new_data, info, step_count, state.obs, use_trigger, observe)
        policy_over = in_policy & ~fell & ((step_count >= cfg.horizon) | trigger | close)
        scripted_count = info["scripted_count"] + (in_close | in_lift).astype(jnp.int32)
        lift_done = in_lift & (scripted_count >= cfg.close_steps + cfg.lift_steps)
        success = lift_done & (obj_z > info["object_start"][2] + cfg.success_height)
        success = success & ~unstable
        done = fell | lift_done | unstable
        closed = in_close & (scripted_count >= cfg.close_steps)
        next_phase = jnp.where(policy_over, CLOSE, jnp.where(closed, LIFT, phase))

        new_info = dict(obs_info, phase=next_phase, scripted_count=scripted_count, policy_step=in_policy, success=success,
                        fell=fell, diverged=unstable)
        new_state = State(
            data=new_data,
            obs=obs,
            reward=success.astype(jnp.float32),
            done=done,
            metrics={"success": success.astype(jnp.float32), "fell": fell.astype(jnp.float32),
                     "diverged": unstable.astype(jnp.float32)},
            info=new_info,
        )
        # A finished episode stays as it ended, except that it executed no action: an episode that ended in its
        # policy phase (a fall, a diverged simulation) would otherwise keep policy_step True, and every later
        # step of the batch's episode loop would count as one more transition of it.
        frozen = jax.tree.map(lambda old, new: jnp.where(state.done, old, new), state, new_state)
        return frozen.replace(info=dict(frozen.info, policy_step=in_policy & ~state.done))

    def _observe_step(self, model: mjx.Model, data: mjx.Data, info: dict[str, Any], step_count: jax.Array,
                      last_obs: dict[str, jax.Array], use_trigger, observe: bool):
        """After a step's physics: (info with the step count, the next key and the new cloud; the observation;
        whether the cage trigger fires). Without `observe` the last observation stays and the trigger is off."""
        cfg = self.config
        key, k_obs = jax.random.split(info["key"])
        if not observe:
            return dict(info, step=step_count, key=key), last_obs, False
        obs_info, obs = self._observe(model, data, dict(info, step=step_count, key=key), k_obs)
        trigger = cfg.grasp_trigger & use_trigger & pointcloud.cage_trigger(
            obs["points"], obs["valid"], cfg.trigger_min_points, cfg.trigger_z_range)
        return obs_info, obs, trigger

    def _accumulate(self, cloud: dict[str, jax.Array], hits_world: jax.Array, hit: jax.Array, step: jax.Array,
                    key: jax.Array) -> dict[str, jax.Array]:
        """The world-frame point buffer after a view's hits (R, 3) (mask (R,)) at policy step `step`: GA-DDPG's
        accumulation (`pointcloud.accumulate`)."""
        return pointcloud.accumulate(cloud, hits_world, hit, step, key, self.config.point_keep_ratio)

    def _observe(self, model: mjx.Model, data: mjx.Data, info: dict[str, Any], key: jax.Array):
        """Casts the wrist camera, accumulates the target points and builds the observation.

        Returns (info with the updated world-frame point buffer, obs) where obs holds
        points (N, 3) hand frame m, valid (N,), empty () (no target point seen yet) and remaining_steps ().
        """
        cfg = self.config
        k_keep, k_reg = jax.random.split(key)
        if cfg.camera is None:  # no camera: an always-empty cloud (benchmarks of the physics alone)
            hits_hand, hit = jnp.zeros((1, 3)), jnp.zeros((1,), bool)
        else:
            hits_hand, hit = camera.capture(model, data, self.index, cfg.camera)
        pos, rot = control.hand_pose(data, self.index)
        cloud = self._accumulate(info["cloud"], pos + hits_hand @ rot.T, hit, info["step"], k_keep)
        points, valid = pointcloud.regularise(pointcloud.to_frame(cloud["points"], pos, rot), cloud["valid"],
                                              cfg.num_points, k_reg)
        remaining = jnp.maximum(cfg.horizon - info["step"], 0).astype(jnp.float32)
        obs = {"points": points, "valid": valid, "empty": ~valid[0], "remaining_steps": remaining}
        return dict(info, cloud=cloud), obs
