"""Arm control: damped-least-squares inverse kinematics on `mjx.jac`, and the 0.15 s physics of one action.

One action of the policy (or of the scripted close and lift) is realised the same way:
  1. IK turns the desired hand pose into a 7-D joint target (a few DLS iterations from the current joints);
  2. the joint position servos follow a smooth ramp (smoothstep) from the current joints to that target over the
     first `ramp_fraction` of the action, then hold it, for `n_substeps` physics steps.
The ramp keeps the commanded joint velocity bounded, which keeps contacts gentle; the hold lets the servos settle
so that the hand ends each action close to where it was sent.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from mujoco import mjx

from gatac_jax.sim.ik import Kinematics, dls_ik
from gatac_jax.sim.scene import READY_QPOS, SceneIndex


def hand_pose(data: mjx.Data, index: SceneIndex) -> tuple[jax.Array, jax.Array]:
    """World pose of the hand frame (`panda_hand`): position (3,) in m and world_from_hand rotation (3, 3)."""
    return data.xpos[index.hand_body], data.xmat[index.hand_body]


def mjx_kinematics(model: mjx.Model, data: mjx.Data, index: SceneIndex) -> Kinematics:
    """Hand pose and (6, 7) arm Jacobian from `mjx.jac` at arm joints q, other joints as in `data`."""
    qpos_idx = jnp.asarray(index.arm_qpos)
    dof_idx = jnp.asarray(index.arm_dof)

    def kinematics(q):
        d = data.replace(qpos=data.qpos.at[qpos_idx].set(q))
        d = mjx.com_pos(model, mjx.kinematics(model, d))
        pos, rot = hand_pose(d, index)
        jacp, jacr = mjx.jac(model, d, pos, index.hand_body)  # each (nv, 3)
        return pos, rot, jnp.concatenate([jacp[dof_idx].T, jacr[dof_idx].T], axis=0)

    return kinematics


def solve_ik(
    model: mjx.Model,
    data: mjx.Data,
    index: SceneIndex,
    target_pos: jax.Array,
    target_rot: jax.Array,
    iterations: int,
    damping: float = 0.05,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """DLS IK on `mjx.jac` from the arm joints of `data`; returns (q (7,), position err m, rotation err rad)."""
    q_init = data.qpos[jnp.asarray(index.arm_qpos)]
    return dls_ik(
        mjx_kinematics(model, data, index),
        target_pos,
        target_rot,
        q_init,
        jnp.asarray(index.arm_lower),
        jnp.asarray(index.arm_upper),
        iterations,
        damping,
        q_rest=jnp.asarray(READY_QPOS, jnp.float32),
    )


def simulate_action(
    model: mjx.Model,
    data: mjx.Data,
    index: SceneIndex,
    arm_target: jax.Array,
    gripper_target: jax.Array,
    n_substeps: int,
    ramp_fraction: float = 0.7,
) -> mjx.Data:
    """Runs `n_substeps` physics steps while the arm servos ramp to `arm_target` (7,) rad and hold it.

    The gripper servo is commanded `gripper_target` (half-opening in m: 0.04 open, 0 closed) for the whole action.
    """
    data, _ = simulate_action_with(model, data, index, arm_target, gripper_target, n_substeps, ramp_fraction,
                                   lambda d, carry, i: (d, carry), None)
    return data


# (data after physics step i, carry, i) -> (data for step i + 1, carry): what a scene moves kinematically between
# physics steps (the handover's hand and held object) and what it tallies per step (contacts).
SubstepHook = Callable[[mjx.Data, Any, jax.Array], tuple[mjx.Data, Any]]


def simulate_action_with(
    model: mjx.Model,
    data: mjx.Data,
    index: SceneIndex,
    arm_target: jax.Array,
    gripper_target: jax.Array,
    n_substeps: int,
    ramp_fraction: float,
    hook: SubstepHook,
    carry: Any,
) -> tuple[mjx.Data, Any]:
    """`simulate_action`, with `hook` run after every physics step; returns (data, the hook's final carry)."""
    arm_act = jnp.asarray(index.arm_actuators)
    q_start = data.qpos[jnp.asarray(index.arm_qpos)]
    g_start = data.ctrl[index.gripper_actuator]
    ramp_steps = max(1, int(round(ramp_fraction * n_substeps)))

    def substep(state, i):
        d, c = state
        # Smoothstep: the commanded joint velocity is zero at both ends, so the servos end the ramp without lag.
        t = jnp.minimum((i + 1) / ramp_steps, 1.0)
        alpha = t * t * (3.0 - 2.0 * t)
        ctrl = d.ctrl.at[arm_act].set(q_start + alpha * (arm_target - q_start))
        ctrl = ctrl.at[index.gripper_actuator].set(g_start + alpha * (gripper_target - g_start))
        return hook(mjx.step(model, d.replace(ctrl=ctrl)), c, i), None

    (data, carry), _ = jax.lax.scan(substep, (data, carry), jnp.arange(n_substeps))
    return data, carry
