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

from gatac_jax.config import EnvConfig
from gatac_jax.learn.pointnet2 import CLOUD_SCALE, Centres, Groups, PointNet2, PointNetConfig, cloud_centroid
from gatac_jax.sim.geometry import quat_wxyz_to_matrix
from gatac_jax.sim.gripper import CONTROL_POINTS_ROTZ

ACTION_DIM = 6
GOAL_DIM = 7  # [qw, qx, qy, qz, tx, ty, tz]
# m, rad: the squashed action spans the default env's per-step limits (no TrainConfig changes them).
ACTION_SCALE = EnvConfig().action_limits
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # TAC's range, reached through a tanh


def log_std_upper(max_std: float | None) -> float:
    """The upper end of the actor's log-std range for an upper bound `max_std` on its std (None: TAC's)."""
    if max_std is None:
        return LOG_STD_MAX
    if not math.exp(LOG_STD_MIN) < max_std <= math.exp(LOG_STD_MAX):
        raise ValueError(f"max-std must be in (e^{LOG_STD_MIN:g}, e^{LOG_STD_MAX:g}], got {max_std}")
    return math.log(max_std)

TIME_SCALE = 30.0  # steps: the remaining-steps input of the goal-conditioned action head is divided by this

# A grasp's contact point: between the fingertips, the mean of the 4 finger control points (m along the approach).
GRASP_DEPTH = 0.09
DENSE_OFFSET_SCALE = 0.05  # m: a dense head's raw offset output of 1 moves its contact point this far from its centre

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


def pose_control_points(pose: jax.Array) -> jax.Array:
    """Hand poses (..., 7) [quat wxyz, t] -> their rotz control points (..., 6, 3) m."""
    rot = quat_wxyz_to_matrix(pose[..., :4])
    return jnp.einsum("...ij,pj->...pi", rot, CONTROL_POINTS_ROTZ) + pose[..., None, 4:]


def hand_distance(points: jax.Array) -> jax.Array:
    """GA-DDPG's hand-point distance (mean L1 over the 6 control points, m) from the hand, the frame's origin, to
    grasps given by their rotz control points (..., 6, 3) -> (...)."""
    return jnp.mean(jnp.sum(jnp.abs(points - CONTROL_POINTS_ROTZ), axis=-1), axis=-1)


def select_dense_grasp(grasps: jax.Array, logits: jax.Array, valid: jax.Array, fallback: jax.Array) -> jax.Array:
    """The dense head's goal: of the grasps (B, M, 7) whose centre is valid (B, M) and whose score logit (B, M) is
    positive, the one nearest the hand (hand-point distance), as the expert chooses; `fallback` (B, 7) where
    there is none. -> (B, 7)."""
    ok = valid & (logits > 0.0)
    dist = jnp.where(ok, hand_distance(pose_control_points(grasps)), jnp.inf)
    best = jnp.take_along_axis(grasps, jnp.argmin(dist, axis=1)[:, None, None], axis=1)[:, 0]
    return jnp.where(jnp.any(ok, axis=1)[:, None], best, fallback)


def normalise_goal(raw: jax.Array) -> jax.Array:
    """(..., 7) -> unit quaternion (first 4) + translation (last 3); the identity rotation where the raw quaternion
    is (numerically) zero."""
    # A zero raw quaternion is not hypothetical: the goal head's bias starts at 0, a row whose trunk units are all
    # inactive gives raw = bias, and a run whose goal-aux loss has not yet seen a goal (a GA-TAC q = 2 member of the
    # tiny test population) gave 0 / 1e-8 = 0, a NaN rotation in the action head and a NaN action. The double
    # `where` keeps the norm's NaN gradient at 0 out of the backward pass.
    quat = raw[..., :4]
    degenerate = jnp.sum(quat**2, axis=-1, keepdims=True) < 1e-24
    quat = jnp.where(degenerate, jnp.array([1.0, 0.0, 0.0, 0.0], quat.dtype), quat)
    quat = quat / (jnp.linalg.norm(quat, axis=-1, keepdims=True) + 1e-8)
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

    `dense_goals` (a change beyond GA-DDPG, after Contact-GraspNet's per-point grasps): each SA1 centre of the
    encoder also predicts a grasp near it (its contact point offset from the centre, and a rotation) and a score
    logit (is any grasp of the object near this centre); the goal-conditioned action head then reads the scored
    grasp nearest the hand (`select_dense_grasp`) instead of the global goal head's. A local target is what a
    small encoder can learn: the global head's goal stays ~5 cm from the expert's (docs/results.md). The
    per-centre outputs are sown as intermediates "dense_grasps": (grasps (B, M1, 7), logits (B, M1), centre xyz
    (B, M1, 3), centre valid (B, M1)) for the dense loss (`losses.dense_grasp_loss`).
    """

    encoder: PointNetConfig
    hidden: tuple[int, ...] = (256, 256)
    goal_conditioned: bool = False
    dense_goals: bool = False
    dense_hidden: tuple[int, ...] = (128, 128)
    # What each centre's dense head reads besides its ball's pooled feature, its position and the global feature:
    # SA2's features interpolated at the centre (`Centres.context`, the 4 cm neighbourhood), and the ball's
    # moments (`Centres.moments`, the local surface orientation). Changes beyond Contact-GraspNet's layout.
    dense_context: bool = False
    dense_moments: bool = False
    # The upper end of log_std's range (TAC's LOG_STD_MAX, 2, unless `AgentConfig.max_std` lowers it). With the
    # sparse reward the critic hardly pulls the std down, so the entropy term drives it to the squashed
    # Gaussian's near-uniform maximum (std ~0.8) whatever this bound, unless it lies below that.
    log_std_max: float = LOG_STD_MAX

    @nn.compact
    def __call__(self, xyz, valid, remaining, groups: Groups | None = None, goal_in: jax.Array | None = None):
        encoder = PointNet2(self.encoder, name="encoder")
        no_features = jnp.zeros(xyz.shape[:-1] + (0,))
        if self.dense_goals:
            feat, centres = encoder(xyz, no_features, valid, groups, centres=True)
        else:
            feat = encoder(xyz, no_features, valid, groups)
        h = _mlp(jnp.concatenate([feat, remaining[:, None]], axis=-1), self.hidden, "trunk")
        goal = goal_output(nn.Dense(GOAL_DIM, kernel_init=_xavier, name="goal")(h), self.encoder, xyz, valid)
        action_in = h
        if self.goal_conditioned:
            chosen = goal
            if self.dense_goals:
                grasps, logits = self._dense(feat, centres)
                self.sow("intermediates", "dense_grasps", (grasps, logits, centres.xyz, centres.valid))
                chosen = select_dense_grasp(grasps, logits, centres.valid, goal)
            g = jax.lax.stop_gradient(chosen if goal_in is None else goal_in)
            rot = quat_wxyz_to_matrix(g[:, :4]).reshape(g.shape[0], 9)
            g_in = jnp.concatenate([rot, g[:, 4:] / CLOUD_SCALE, remaining[:, None] / TIME_SCALE], axis=-1)
            action_in = jnp.concatenate([h, _mlp(g_in, self.hidden, "goal_cond")], axis=-1)
        mean = nn.Dense(ACTION_DIM, kernel_init=_xavier, name="mean")(action_in)
        t = jnp.tanh(nn.Dense(ACTION_DIM, kernel_init=_xavier, name="log_std")(h))
        log_std = LOG_STD_MIN + 0.5 * (self.log_std_max - LOG_STD_MIN) * (t + 1.0)
        return mean, log_std, goal

    def _dense(self, feat: jax.Array, centres: Centres) -> tuple[jax.Array, jax.Array]:
        """Per SA1 centre: a grasp (B, M1, 7) [quat, t] in the hand frame and a score logit (B, M1), from the
        centre's local feature, its position and the cloud's global feature `feat` (B, F); with `dense_context`
        and `dense_moments` also SA2's features at the centre and its ball's moments."""
        b, m, _ = centres.xyz.shape
        inputs = [centres.features, centres.xyz / CLOUD_SCALE,
                  jnp.broadcast_to(feat[:, None, :], (b, m, feat.shape[-1]))]
        if self.dense_context:
            inputs.append(centres.context)
        if self.dense_moments:
            inputs.append(centres.moments)
        x = jnp.concatenate(inputs, axis=-1)
        raw = nn.Dense(8, kernel_init=_xavier, name="dense_out")(_mlp(x, self.dense_hidden, "dense"))
        # About the hand's own rotation: an empty cloud's centres give raw = 0 exactly (zero features, zero
        # biases at init), and a norm's gradient at 0 is NaN, which the masked loss's zero weight keeps (0 * NaN).
        quat = raw[..., :4] + jnp.array([1.0, 0.0, 0.0, 0.0])
        quat = quat / jnp.sqrt(jnp.sum(quat**2, axis=-1, keepdims=True) + 1e-12)
        approach = quat_wxyz_to_matrix(quat.reshape(-1, 4))[:, :, 2].reshape(b, m, 3)  # the grasp's z axis
        contact = centres.xyz + DENSE_OFFSET_SCALE * raw[..., 4:7]
        return jnp.concatenate([quat, contact - GRASP_DEPTH * approach], axis=-1), raw[..., 7]


class Critic(nn.Module):
    """Twin Q(s, a) and a goal head. The scaled action is broadcast to every point as 6 extra channels (GA-DDPG's
    `sa_channel_concat`; appended after grouping, see `PointNet2`), so the action enters through the encoder. Returns (q1 (B,), q2 (B,), goal (B, 7))."""

    encoder: PointNetConfig
    hidden: tuple[int, ...] = (256, 256)
    # None: the Q output layers start Xavier-uniform, as GA-DDPG's; s: uniform in [-s, s] (DDPG's 3e-3), so Q
    # starts near 0 everywhere instead of as a random function of (s, a) of size ~1 that the bootstrapped targets
    # carry on for thousands of updates, against a reward of 0 or 1.
    critic_init_scale: float | None = None

    @nn.compact
    def __call__(self, xyz, valid, remaining, action, groups: Groups | None = None):
        feat = PointNet2(self.encoder, name="encoder")(xyz, jnp.zeros(xyz.shape[:-1] + (0,)), valid, groups,
                                                       shared=action)
        x = jnp.concatenate([feat, remaining[:, None]], axis=-1)
        q_out_init = _xavier if self.critic_init_scale is None else _symmetric_uniform(self.critic_init_scale)
        q1 = nn.Dense(1, kernel_init=q_out_init, name="q1_out")(_mlp(x, self.hidden, "q1_"))[:, 0]
        q2 = nn.Dense(1, kernel_init=q_out_init, name="q2_out")(_mlp(x, self.hidden, "q2_"))[:, 0]
        goal = goal_output(nn.Dense(GOAL_DIM, kernel_init=_xavier, name="goal_out")(_mlp(x, self.hidden, "goal_")),
                           self.encoder, xyz, valid)
        return q1, q2, goal


def _symmetric_uniform(scale: float):
    """A kernel initialiser: uniform in [-scale, scale]."""
    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -scale, scale)

    return init


def squash(mean_or_sample: jax.Array) -> jax.Array:
    """Pre-tanh value (..., 6) -> action in the env's units."""
    return jnp.tanh(mean_or_sample) * jnp.asarray(ACTION_SCALE)
