"""A screen of Handover-Sim's cage-trigger timing: `evaluate --benchmark handover` with the trigger tested as
Handover-Sim's GA-DDPG wrapper tests it.

Here (`GraspEnv._observe_step`) the cage test runs on the observation taken after the step's action, in the hand
pose after it. Handover-Sim tests it on the points of the view from before the action, expressed in the hand pose
after it (`docs/environment.md`, the handover env's differences from Handover-Sim). This script patches
`HandoverEnv._observe_step` to do the latter and then runs `gatac_jax.evaluate` with the given arguments, so its
numbers compare with an unpatched `evaluate` on the same scenes. It does not copy Handover-Sim's other
difference, holding the start pose until the first point is seen. docs/results.md reports its output.

    python experiments/handover_trigger_timing.py --benchmark handover --variant hold --checkpoint RUN \
        --episodes 16 --seeds 3 --json out.json
"""

from __future__ import annotations

import runpy
import sys

from gatac_jax.env import pointcloud
from gatac_jax.env.handover import HandoverEnv
from gatac_jax.sim import control

_observe_step = HandoverEnv._observe_step


def _observe_step_on_the_previous_view(self, model, data, info, step_count, last_obs, use_trigger, observe):
    """`GraspEnv._observe_step` (same observation and keys), with the cage trigger on the point buffer from
    before this step's view (`info["cloud"]`, world frame (N, 3)) in the hand pose after the step."""
    obs_info, obs, _ = _observe_step(self, model, data, info, step_count, last_obs, use_trigger, observe)
    if not observe:
        return obs_info, obs, False
    cfg = self.config
    pos, rot = control.hand_pose(data, self.index)
    previous = info["cloud"]
    trigger = cfg.grasp_trigger & use_trigger & pointcloud.cage_trigger(
        pointcloud.to_frame(previous["points"], pos, rot), previous["valid"], cfg.trigger_min_points,
        cfg.trigger_z_range)
    return obs_info, obs, trigger


if __name__ == "__main__":
    HandoverEnv._observe_step = _observe_step_on_the_previous_view
    sys.argv = ["gatac_jax.evaluate", *sys.argv[1:]]
    runpy.run_module("gatac_jax.evaluate", run_name="__main__")
