"""Points of the Panda gripper in the hand frame (MJCF body `hand`: z = approach, y = finger travel), in metres.

Shared by the grasp sets (`objects/grasps.py`), the expert's hand-point distance (`expert/policy.py`) and the
learner's point-matching losses (`learn/losses.py`), which must agree on them.
"""

from __future__ import annotations

import jax.numpy as jnp

TCP_OFFSET = 0.1034  # m along hand z: the tool centre point between the finger pads (MJCF site "tcp")

# GA-DDPG's 6 gripper control points in the hand frame (`ga_ddpg.md` §5.1), metres.
CONTROL_POINTS = jnp.array(
    [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.053, 0.0, 0.075], [-0.053, 0.0, 0.075], [0.053, 0.0, 0.105],
     [-0.053, 0.0, 0.105]]
)
# The 'rotz' variant for the goal losses: p -> Rz(-pi/2) p, fingers along hand +-y (where Franka's fingers slide).
CONTROL_POINTS_ROTZ = CONTROL_POINTS @ jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
