"""Actor and critic networks (GA-DDPG `ga_ddpg.md` §6, with TAC's tanh-Gaussian policy `tac.md` §2.1).

Both take the observation as target points in the hand frame, xyz (B, N, 3) m with a validity mask (B, N), plus
the remaining-steps scalar (B,), and optionally the clouds' precomputed `pointnet2.Groups`. They have separate
PointNet++ encoders (of the same configuration, so one grouping serves both).
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from gatac_jax.learn.pointnet2 import CLOUD_SCALE, Groups, PointNet2, PointNetConfig, cloud_centroid
from gatac_jax.sim.geometry import quat_wxyz_to_matrix

ACTION_DIM = 6
GOAL_DIM = 7  # [qw, qx, qy, qz, tx, ty, tz]
ACTION_SCALE = (0.06, 0.06, 0.06, math.pi / 6, math.pi / 6, math.pi / 6)  # m, rad
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # TAC's range, reached through a tanh

TIME_SCALE = 30.0  # steps: the remaining-steps input of the goal-conditioned action head is divided by this

_xavier = nn.initializers.xavier_uniform()  # GA-DDPG and TAC initialise their Linear layers this way


def _mlp(x, widths, prefix):
    for i, w in enumerate(widths):
        x = nn.relu(nn.Dense(w, kernel_init=_xavier, name=f"{prefix}{i}")(x))
    return x


def goal_output(raw: jax.Array, encoder: PointNetConfig, xyz: jax.Array, valid: jax.Array) -> jax.Array:
    """A goal head's (B, 7) output -> goal: unit quaternion and translation. With a `normalise` encoder the
    translation is predicted about the cloud's centroid (the encoder's features no longer hold absolute positions,
    and the grasp lies on the object)."""
    if encoder.normalise:
        raw = raw.at[..., 4:].add(cloud_centroid(xyz, valid))
    return normalise_goal(raw)


def normalise_goal(raw: jax.Array) -> jax.Array:
    """(..., 7) -> unit quaternion (first 4) + translation (last 3)."""
    quat = raw[..., :4] / (jnp.linalg.norm(raw[..., :4], axis=-1, keepdims=True) + 1e-8)
    return jnp.concatenate([quat, raw[..., 4:]], axis=-1)


class Actor(nn.Module):
    """pi(a | s): tanh-squashed Gaussian over the 6-D action, plus a goal head.

    Returns (mean (B, 6) pre-tanh, log_std (B, 6), goal (B, 7)); the deterministic action is
    `ACTION_SCALE * tanh(mean)`.

    `goal_conditioned` (a change beyond GA-DDPG): the mean also reads the goal head's own prediction, through an
    MLP of (rotation matrix, translation / CLOUD_SCALE, remaining steps / TIME_SCALE); the expert's action is
    mostly a function of its goal and the time (docs/results.md). The prediction enters without its gradient, so
    the goal head is trained by the goal-aux loss alone and keeps its meaning. `goal_in` (B, 7), when given,
    replaces the prediction as that input (teacher forcing: the BC loss feeds the expert's own goal); without
    `goal_conditioned` it is ignored.
    """

    encoder: PointNetConfig
    hidden: tuple[int, ...] = (256, 256)
    goal_conditioned: bool = False

    @nn.compact
    def __call__(self, xyz, valid, remaining, groups: Groups | None = None, goal_in: jax.Array | None = None):
        feat = PointNet2(self.encoder, name="encoder")(xyz, jnp.zeros(xyz.shape[:-1] + (0,)), valid, groups)
        h = _mlp(jnp.concatenate([feat, remaining[:, None]], axis=-1), self.hidden, "trunk")
        goal = goal_output(nn.Dense(GOAL_DIM, kernel_init=_xavier, name="goal")(h), self.encoder, xyz, valid)
        action_in = h
        if self.goal_conditioned:
            g = jax.lax.stop_gradient(goal if goal_in is None else goal_in)
            rot = quat_wxyz_to_matrix(g[:, :4]).reshape(g.shape[0], 9)
            g_in = jnp.concatenate([rot, g[:, 4:] / CLOUD_SCALE, remaining[:, None] / TIME_SCALE], axis=-1)
            action_in = jnp.concatenate([h, _mlp(g_in, self.hidden, "goal_cond")], axis=-1)
        mean = nn.Dense(ACTION_DIM, kernel_init=_xavier, name="mean")(action_in)
        t = jnp.tanh(nn.Dense(ACTION_DIM, kernel_init=_xavier, name="log_std")(h))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (t + 1.0)
        return mean, log_std, goal


class Critic(nn.Module):
    """Twin Q(s, a) and a goal head. The scaled action is broadcast to every point as 6 extra channels (GA-DDPG's
    `sa_channel_concat`; appended after grouping, see `PointNet2`), so the action enters through the encoder. Returns (q1 (B,), q2 (B,), goal (B, 7))."""

    encoder: PointNetConfig
    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, xyz, valid, remaining, action, groups: Groups | None = None):
        feat = PointNet2(self.encoder, name="encoder")(xyz, jnp.zeros(xyz.shape[:-1] + (0,)), valid, groups,
                                                       shared=action)
        x = jnp.concatenate([feat, remaining[:, None]], axis=-1)
        q1 = nn.Dense(1, kernel_init=_xavier, name="q1_out")(_mlp(x, self.hidden, "q1_"))[:, 0]
        q2 = nn.Dense(1, kernel_init=_xavier, name="q2_out")(_mlp(x, self.hidden, "q2_"))[:, 0]
        goal = goal_output(nn.Dense(GOAL_DIM, kernel_init=_xavier, name="goal_out")(_mlp(x, self.hidden, "goal_")),
                           self.encoder, xyz, valid)
        return q1, q2, goal


def squash(mean_or_sample: jax.Array) -> jax.Array:
    """Pre-tanh value (..., 6) -> action in the env's units."""
    return jnp.tanh(mean_or_sample) * jnp.asarray(ACTION_SCALE)
