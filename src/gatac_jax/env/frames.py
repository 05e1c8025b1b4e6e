"""What a video of an episode shows of one env's state, computed inside the compiled episode (`rollout.run` with
`record_tail`), so that the host renders the very states of the batched, jitted rollout afterwards.

The outside view is rendered on the host from `qpos` (MuJoCo's offscreen renderer needs no more); the wrist
camera's whole depth image is cast again here (`camera.depth_image`), since the env keeps only the object points
of its casts; the observation is the cloud the policy reads.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gatac_jax.env import pointcloud
from gatac_jax.env.grasp import POLICY, GraspEnv, State
from gatac_jax.sim import camera


def frame(env: GraspEnv, state: State) -> dict[str, jax.Array]:
    """One env's state (vmap for a batch) as a video frame's data:

    qpos (nq,) physics positions (rad, m; the object's free joint xyz + wxyz at `env.index.object_qpos`);
    depth (H, W) float16 m along the hand's z to the first geom, -1 where none (the camera's H x W; (1, 1) of -1
    without a camera); on_object (H, W) bool, the pixels that become object points; points (N, 3) float16 m, the
    observation's cloud in the hand frame, valid (N,); trigger () bool: the cage trigger holds on this
    observation (`pointcloud.cage_trigger`, whether or not this step heeds it); step () policy actions taken,
    phase () POLICY / CLOSE / LIFT, done, success, fell, reset_ok () bool; object_id () int32.
    """
    cfg, info = env.config, state.info
    if cfg.camera is None:
        depth, on_object = jnp.full((1, 1), -1.0), jnp.zeros((1, 1), bool)
    else:
        depth, on_object = camera.depth_image(env.model(info["object_id"]), state.data, env.index, cfg.camera)
    obs = state.obs
    trigger = (info["phase"] == POLICY) & pointcloud.cage_trigger(obs["points"], obs["valid"],
                                                                   cfg.trigger_min_points, cfg.trigger_z_range)
    return {"qpos": state.data.qpos, "depth": depth.astype(jnp.float16), "on_object": on_object,
            "points": obs["points"].astype(jnp.float16), "valid": obs["valid"], "trigger": trigger,
            "step": info["step"], "phase": info["phase"], "done": state.done, "success": info["success"],
            "fell": info["fell"], "reset_ok": info["reset_ok"], "object_id": info["object_id"]}


def frames(env: GraspEnv, states: State) -> dict[str, jax.Array]:
    """`frame` of a batch of B states: every entry gains a leading axis B."""
    return jax.vmap(lambda s: frame(env, s))(states)
