"""EnvConfig: the environment's settings (GA-DDPG's protocol, and the simulation's own numbers).

The other config dataclasses live with the code they configure (TrainConfig in `training/config.py`, AgentConfig and
LossConfig in `learn/`, ...); docs/architecture.md, "Where defaults live", lists them and which of them a run sets.

Static configuration (shapes, step counts, horizons) is frozen and hashable, so it can be closed over by jitted
functions; numbers that vary inside a sweep (q, alpha, ...) belong in arrays, not here.
"""

from __future__ import annotations

import dataclasses
import math

from gatac_jax.sim.camera import CameraConfig


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Tabletop grasping environment (GA-DDPG's protocol, `ga_ddpg.md` §2)."""

    horizon: int = 30  # policy steps before the scripted grasp (GA-TAC paper: 30)
    control_dt: float = 0.15  # s of physics per action
    max_translation: float = 0.06  # m per action, each of dx, dy, dz
    max_rotation: float = math.pi / 6  # rad per action, each Euler angle
    ik_iterations: int = 6  # DLS iterations per action (from the current joints, so the error is small)
    ik_damping: float = 0.05
    ramp_fraction: float = 0.7  # share of an action over which joint targets ramp before holding
    gripper_open: float = 0.04  # m per finger
    # The gripper servo's target while grasping (m per finger; kp 2000 N/m): 0 squeezes with kp * opening / 2,
    # e.g. 50 N on a 5 cm box. Stronger squeezes (targets past closed) made MJX's box-box contacts give way.
    gripper_closed: float = 0.0
    # Object placement in the world frame (robot base at x = -0.05).
    object_x: tuple[float, float] = (0.40, 0.45)
    object_y: tuple[float, float] = (-0.125, 0.125)
    # Initial hand pose: a point on a sphere shell around the object, looking at it (GA-DDPG `_sample_ef`).
    hand_radius: tuple[float, float] = (0.2, 0.5)
    hand_polar: tuple[float, float] = (0.0, 2.0 * math.pi / 3.0)  # from world +z
    hand_azimuth: tuple[float, float] = (math.pi / 2.0, 3.0 * math.pi / 2.0)  # pi = behind the object, robot side
    hand_jitter: float = 0.03  # m, uniform per axis
    hand_box_low: tuple[float, float, float] = (0.0, -0.3, 0.2)  # robot-base frame clip of the hand position
    hand_box_high: tuple[float, float, float] = (0.5, 0.3, 0.6)
    reset_candidates: int = 8  # initial poses tried in parallel; the first reachable one is used
    reset_ik_iterations: int = 30
    reset_tolerance_m: float = 0.005  # an IK solution further than this from its sample is unreachable
    reset_tolerance_rad: float = math.radians(3.0)
    # Scripted grasp after the policy phase.
    close_steps: int = 2  # 0.15 s each: one is too short for the fingers to settle before the lift pulls
    lift_steps: int = 10
    lift_increment: float = 0.03  # m of world z per lift step
    success_height: float = 0.08  # m above the object's reset height after the lift
    # Observation: wrist camera -> accumulated target points -> exactly num_points in the hand frame.
    camera: CameraConfig | None = CameraConfig()  # None: no rays, an always-empty cloud
    num_points: int = 1024
    cloud_capacity: int = 4096  # world-frame accumulation buffer (points)
    point_keep_ratio: float = 0.95  # keep 0.95^t of step t's new points
    grasp_trigger: bool = True  # end the policy phase when the cage test fires
    trigger_min_points: int = 50
    # The cage box along the approach (hand z, m): Handover-Sim's is (0.06, 0.11); with this shallower one an
    # expert that closes on the trigger lifts 92 % of the YCB proxies instead of 66 % (TrainConfig.trigger_z).
    trigger_z_range: tuple[float, float] = (0.06, 0.09)

    def __post_init__(self):
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.control_dt <= 0:
            raise ValueError(f"control_dt must be positive, got {self.control_dt}")
        if self.num_points < 1 or self.cloud_capacity < 1:
            raise ValueError("num_points and cloud_capacity must be >= 1")
        if self.reset_candidates < 1:
            raise ValueError(f"reset_candidates must be >= 1, got {self.reset_candidates}")

    @property
    def action_limits(self) -> tuple[float, float, float, float, float, float]:
        """Per-step bounds of the 6-D action [dx, dy, dz, rx, ry, rz]: `max_translation` m thrice, then
        `max_rotation` rad thrice."""
        return (self.max_translation,) * 3 + (self.max_rotation,) * 3

    @property
    def steps_per_episode(self) -> int:
        """Env steps of the longest episode: the policy horizon, then the close, then the lift."""
        return self.horizon + self.close_steps + self.lift_steps


HANDOVER_POINTS = ("view", "accumulate")  # `HandoverConfig.points`


@dataclasses.dataclass(frozen=True)
class HandoverConfig:
    """Human-to-robot handover (Handover-Sim's rules, `ga_ddpg.md` §8) on the robot, camera and action of `env`.

    World frame as `EnvConfig`'s: robot base at (-0.05, 0, 0), table top z = 0, the person on the far side (+x).
    Handover-Sim's base faces its world +y with the goal 0.30 m ahead of it and 0.375 m above it; here the base
    faces +x, so the goal keeps that offset from the base. `env.horizon` is the policy's step budget (the
    observation's remaining_steps) before the gripper closes, as in `GraspEnv`.
    """

    env: EnvConfig = EnvConfig()
    wait_time: float = 0.0  # s at the initial configuration before the policy acts: 3.0 is the "hold" variant
    close_time: float = 0.45  # s closing the gripper (Handover-Sim: 0.5 s; whole 0.15 s steps)
    retreat_step: float = 0.03  # m toward the goal per 0.15 s step after the close (Handover-Sim's)
    goal: tuple[float, float, float] = (0.25, 0.0, 0.375)  # m, world: base + (0.30, 0, 0.375)
    goal_radius: float = 0.15  # m: the hand within this of the goal counts for success
    release_time: float = 0.1  # s of pad (or non-pad robot) contact that releases the object
    success_time: float = 0.1  # s the success condition must hold
    timeout: float = 13.0  # s from the episode's start
    # Handover-Sim's initial joints (`ga_ddpg.md` §8.1): the hand ahead of the base, pointing forward and down.
    initial_qpos: tuple[float, ...] = (0.0, -1.285, 0.0, -2.356, 0.0, 1.571, 0.785)
    # The grip frame's start (human side) and hold (in reach) positions, world, uniform per axis between low and high.
    start_low: tuple[float, float, float] = (0.85, -0.15, 0.15)
    start_high: tuple[float, float, float] = (0.95, 0.15, 0.25)
    hold_low: tuple[float, float, float] = (0.48, -0.12, 0.20)
    hold_high: tuple[float, float, float] = (0.58, 0.12, 0.32)
    grip_yaw: float = 0.4  # rad: the grip yaw (which way the person's side faces) ~ U(-grip_yaw, grip_yaw) about +x
    approach_time: tuple[float, float] = (1.5, 2.5)  # s of the minimum-jerk move
    sway_amplitude: tuple[float, float, float, float] = (0.01, 0.01, 0.008, 0.05)  # m (x, y, z), rad (yaw)
    sway_frequency: tuple[float, float] = (0.2, 0.5)  # Hz, per axis
    # Training in the scene (`TrainConfig.scene`): the person already holds the object out at its hold pose from the
    # first step (no approach), so that a policy phase starting at step 0 sees what the "hold" variant's policy sees
    # after its wait.
    start_held: bool = False
    # The observation's points (`ga_ddpg.md` §8.4): "view" is Handover-Sim's, whose agent wrapper clears its
    # accumulated points whenever a new view arrives, so each step sees the current view alone; "accumulate" keeps
    # `GraspEnv`'s world-frame accumulation, which leaves a moving object's past points along its path.
    points: str = "view"

    def __post_init__(self):
        for name in ("wait_time", "close_time", "release_time", "success_time"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.timeout <= self.wait_time:
            raise ValueError(f"timeout {self.timeout} s leaves no time after the wait {self.wait_time} s")
        if self.points not in HANDOVER_POINTS:
            raise ValueError(f"points must be one of {', '.join(HANDOVER_POINTS)}, got {self.points!r}")
        if self.approach_time[0] < 0 or self.approach_time[1] < self.approach_time[0]:
            raise ValueError(f"approach_time must be an ordered range >= 0, got {self.approach_time}")

    def steps(self, seconds: float) -> int:
        """Whole 0.15 s env steps covering `seconds` (rounded to the nearest step)."""
        return int(round(seconds / self.env.control_dt))

    @property
    def timeout_steps(self) -> int:
        """Env steps before the timeout: the first step that ends at or after `timeout` s."""
        return int(math.ceil(self.timeout / self.env.control_dt - 1e-9))
