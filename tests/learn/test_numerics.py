"""Numerics against independent NumPy (float64) computations: the Tsallis caps and floors at q in [1, 3] and sigma
down to 1e-4 (`tac.md` §2.2), and the value and sign of every loss term (BC, goal-aux, TD target, the actor's RL
term alpha * LNQ - min Q for tac, -min Q for ddpg). The losses run on stub networks (linear in their inputs), so
nothing is compiled and each term can be written out by hand."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gatac_jax.learn import losses, tsallis
from gatac_jax.learn.losses import Hyper, LossConfig
from gatac_jax.learn.networks import ACTION_SCALE, normalise_goal
from gatac_jax.sim.geometry import quat_wxyz_to_matrix
from gatac_jax.sim.gripper import CONTROL_POINTS, CONTROL_POINTS_ROTZ

from synthetic import synthetic_batch


# ------------------------------------------------------------------------------------------------ Tsallis LNQ
def np_lnq_per_dimension(z, mean, log_std, q):
    """TAC's per-dimension ln_q of the squashed Gaussian's density, clamped as `tac.md` §2.2 writes it: the density
    x capped at 10^(8/(q-1)) for q >= 2, floored at 1e-6; (..., A) -> (..., A), in float64."""
    z, mean, log_std = (np.asarray(a, np.float64) for a in (z, mean, log_std))
    log_normal = -0.5 * (((z - mean) / (np.exp(log_std) + 1e-8)) ** 2 + 2.0 * log_std + np.log(2.0 * np.pi))
    x = np.exp(log_normal) / (np.clip(1.0 - np.tanh(z) ** 2, 0.0, 1.0) + 1e-6)
    if q >= 2.0:
        x = np.minimum(x, 10.0 ** (8.0 / (q - 1.0)))
    x = np.maximum(x, 1e-6)
    return np.log(x) if q == 1.0 else (x ** (q - 1.0) - 1.0) / (q - 1.0)


QS = [1.0, 1.2, 1.5, 1.99, 2.0, 2.5, 3.0]
SIGMAS = [1.0, 0.1, 1e-2, 1e-3, 1e-4]
# Per case, (mean, z - mean in sigmas): the peak; the peak where tanh saturates (Jacobian ~1.8e-4 and ~4.5e-7:
# densities past the q >= 2 caps at small sigma); one sigma off; the far tail (the 1e-6 floor).
STATES = [(0.0, 0.0), (5.0, 0.0), (8.0, 0.0), (-0.7, 1.0), (0.3, 12.0), (0.3, -40.0)]


def _grid(sigma):
    """(S, 1) float32 z, mean, log_std of STATES at one sigma (float32 first, so NumPy sees the same values)."""
    mean = np.array([[m] for m, _ in STATES], np.float32)
    z = (mean + np.float32(sigma) * np.array([[k] for _, k in STATES], np.float32)).astype(np.float32)
    return z, mean, np.full_like(mean, np.log(np.float32(sigma)))


@pytest.mark.parametrize("q", QS)
def test_lnq_caps_and_floors_match_numpy_down_to_sigma_1e_4(q):
    cap = (1e8 - 1.0) / (q - 1.0) if q >= 2 else math.inf  # ln_q of the cap 10^(8/(q-1))
    floor = math.log(1e-6) if q == 1 else (1e-6 ** (q - 1.0) - 1.0) / (q - 1.0)
    capped = 0
    for sigma in SIGMAS:
        z, mean, log_std = _grid(sigma)
        got = np.asarray(tsallis.lnq_per_dimension(jnp.asarray(z), jnp.asarray(mean), jnp.asarray(log_std), q))
        want = np_lnq_per_dimension(z, mean, log_std, q)[:, 0]
        assert np.all(np.isfinite(got)), (sigma, got)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5, err_msg=f"sigma {sigma}")
        assert np.all(got <= cap * (1 + 1e-6)) and np.all(got >= floor - 1e-5)
        np.testing.assert_allclose(got[-2:], floor, rtol=1e-5)  # the tails sit on the floor
        capped += int(np.sum(np.isclose(got, cap, rtol=1e-5)))
    # At sigma 1e-4 the saturated peaks exceed the cap for q >= 2 (q = 2: 2.7e9 > 1e8) and none is capped below 2.
    assert (capped > 0) == (q >= 2)


@pytest.mark.parametrize("q", [1.0, 1.5, 2.0, 3.0])
def test_clamped_dimensions_pass_no_gradient_and_the_others_do(q):
    # TAC clamps with min / max, so a dimension on the floor or at the cap gets no gradient (`tac.md` §2.2, fact 4).
    z, mean, log_std = _grid(1e-4)
    grad = jax.grad(lambda m: jnp.sum(tsallis.lnq_per_dimension(jnp.asarray(z), m, jnp.asarray(log_std), q)))(
        jnp.asarray(mean))
    assert np.all(np.isfinite(grad))
    want = np_lnq_per_dimension(z, mean, log_std, q)[:, 0]
    floor_or_cap = np.isclose(want, np_lnq_per_dimension(0 * z + 40, 0 * mean, log_std, q)[:, 0]) | (
        (q >= 2) & np.isclose(want, (1e8 - 1.0) / max(q - 1.0, 1.0), rtol=1e-9))
    assert floor_or_cap[-2:].all()
    np.testing.assert_array_equal(np.asarray(grad)[floor_or_cap], 0.0)
    assert np.all(np.asarray(grad)[3] != 0.0)  # one sigma off the mean, unclamped: a gradient toward z


# ---------------------------------------------------------------------------------------------------- losses
B = 16
SCALE = np.asarray(ACTION_SCALE)


def _params(key, heads):
    """Stub parameters in the networks' layout ({"params": {"encoder": ..., heads...}}), small random values."""
    keys = jax.random.split(key, len(heads) + 1)
    tree = {name: jax.random.normal(k, shape) * 0.3 for k, (name, shape) in zip(keys[1:], heads.items())}
    return {"params": {"encoder": {"e": jax.random.normal(keys[0], ())}, **tree}}


ACTOR_HEADS = {"mean": (B, 6), "w": (6,), "log_std": (B, 6), "goal": (B, 7)}
CRITIC_HEADS = {"w1": (6,), "w2": (6,), "b1": (), "b2": (), "goal": (B, 7)}


def actor_apply(params, points, valid, remaining, groups=None, goal_in=None):
    """A stub actor: mean, log_std (B, 6) and goal (B, 7) depend on `remaining` (so s and s' differ) and the encoder."""
    p = params["params"]
    shift = remaining[:, None] / 30.0 + p["encoder"]["e"]
    return p["mean"] + p["w"] * shift, jnp.log(0.3) + 0.5 * p["log_std"] + 0.1 * shift, p["goal"] + 0.1 * shift[:, :1]


def critic_apply(params, points, valid, remaining, action, groups=None):
    """A stub critic: q1, q2 (B,) linear in the action (scaled back to ~[-1, 1]) and `remaining`; goal (B, 7)."""
    p = params["params"]
    base = 0.05 * remaining + p["encoder"]["e"]
    return (action / SCALE) @ p["w1"] + p["b1"] * base, (action / SCALE) @ p["w2"] + p["b2"] * base, p["goal"]


def np_actor(params, remaining):
    p = jax.tree.map(lambda a: np.asarray(a, np.float64), params["params"])
    shift = np.asarray(remaining, np.float64)[:, None] / 30.0 + p["encoder"]["e"]
    return p["mean"] + p["w"] * shift, np.log(0.3) + 0.5 * p["log_std"] + 0.1 * shift, p["goal"] + 0.1 * shift[:, :1]


def np_critic(params, remaining, action):
    p = jax.tree.map(lambda a: np.asarray(a, np.float64), params["params"])
    base = 0.05 * np.asarray(remaining, np.float64) + p["encoder"]["e"]
    return (action / SCALE) @ p["w1"] + p["b1"] * base, (action / SCALE) @ p["w2"] + p["b2"] * base


def heads_on(target, online):
    """Target heads on the online encoder (GA-DDPG keeps no target encoders)."""
    return {"params": {**target["params"], "encoder": online["params"]["encoder"]}}


def np_masked_mean(x, mask):
    mask = np.asarray(mask, np.float64)
    return np.sum(x * mask) / max(np.sum(mask), 1.0)


def np_point_matching(a, b, mask):
    """GA-DDPG's point matching: L1 over xyz, mean over the 6 points, masked mean over rows; (B, 6, 3) twice."""
    return np_masked_mean(np.mean(np.sum(np.abs(a - b), axis=-1), axis=-1), mask)


def np_action_points(action):
    """(B, 6) [t, euler sxyz] -> (B, 6, 3): scipy's extrinsic 'xyz' is sxyz."""
    rot = Rotation.from_euler("xyz", np.asarray(action, np.float64)[:, 3:]).as_matrix()
    return np.einsum("bij,pj->bpi", rot, np.asarray(CONTROL_POINTS, np.float64)) + action[:, None, :3]


def np_goal_points(goal):
    """(B, 7) [quat wxyz, t] -> (B, 6, 3) rotz control points."""
    goal = np.asarray(goal, np.float64)
    rot = Rotation.from_quat(goal[:, [1, 2, 3, 0]]).as_matrix()  # scipy wants xyzw; it normalises
    return np.einsum("bij,pj->bpi", rot, np.asarray(CONTROL_POINTS_ROTZ, np.float64)) + goal[:, None, 4:]


def np_huber(x):
    return np.where(np.abs(x) <= 1.0, 0.5 * x**2, np.abs(x) - 0.5)


@pytest.fixture(scope="module")
def setup():
    keys = jax.random.split(jax.random.PRNGKey(7), 5)
    batch = synthetic_batch(keys[0], batch_size=B)
    nets = {"actor": _params(keys[1], ACTOR_HEADS), "actor_target": _params(keys[2], ACTOR_HEADS),
            "critic": _params(keys[3], CRITIC_HEADS), "critic_target": _params(keys[4], CRITIC_HEADS)}
    np_batch = {k: np.asarray(v, np.float64) if v.dtype != bool else np.asarray(v) for k, v in batch.items()}
    return batch, np_batch, nets


KEY = jax.random.PRNGKey(11)
EPS = np.asarray(jax.random.normal(KEY, (B, 6)), np.float64)  # the noise each loss draws from its key


def _actor_loss(setup, algo, hyper, apply_rl, aux_weight=0.3):
    batch, _, nets = setup
    return losses.actor_loss(nets["actor"], nets["critic"], batch, KEY, hyper._replace(aux_weight=aux_weight),
                             jnp.float32(apply_rl), LossConfig(algo=algo), actor_apply, critic_apply)


def np_bc_and_aux(np_batch, mean, goal_pred):
    squash = np.tanh(mean) * SCALE
    bc = np_point_matching(np_action_points(squash), np_action_points(np_batch["expert_action"]),
                           np_batch["expert"])
    aux = np_point_matching(np_goal_points(goal_pred), np_goal_points(np_batch["goal"]), np_batch["success"])
    return bc, aux


@pytest.mark.parametrize("algo", losses.ALGOS)
@pytest.mark.parametrize("q", [1.0, 2.0])
def test_actor_loss_terms_and_signs_match_numpy(setup, algo, q):
    """actor = lam * BC + (1 - lam) * apply_rl * RL + w * aux (bc: BC + w * aux), RL = mean over the rl rows of
    alpha * LNQ(s, a~) - min Q(s, a~) (tac) or -min Q(s, tanh(mean)) (ddpg). With apply_rl = 1, as on every
    second update: the first update has apply_rl = 0, so a flipped RL sign passed every test that ran one update."""
    _, np_batch, nets = setup
    hyper = Hyper(q=jnp.float32(q), alpha=jnp.float32(0.5), lam=jnp.float32(0.6))
    loss, metrics = _actor_loss(setup, algo, hyper, 1.0)
    mean, log_std, goal_pred = np_actor(nets["actor"], np_batch["remaining"])
    bc, aux = np_bc_and_aux(np_batch, mean, goal_pred)
    np.testing.assert_allclose(metrics["bc"], bc, rtol=1e-5)
    np.testing.assert_allclose(metrics["actor_aux"], aux, rtol=1e-5)
    if algo == "bc":
        np.testing.assert_allclose(loss, bc + 0.3 * aux, rtol=1e-5)
        return
    rl_rows = ~(np_batch["expert_episode"] & np_batch["success"])
    if algo == "ddpg":
        q1, q2 = np_critic(nets["critic"], np_batch["remaining"], np.tanh(mean) * SCALE)
        rl, entropy = np_masked_mean(-np.minimum(q1, q2), rl_rows), 0.0
    else:
        z = mean + np.exp(log_std) * EPS
        q1, q2 = np_critic(nets["critic"], np_batch["remaining"], np.tanh(z) * SCALE)
        lnq = np_lnq_per_dimension(z, mean, log_std, q).sum(-1)
        rl = np_masked_mean(0.5 * lnq - np.minimum(q1, q2), rl_rows)
        entropy = np_masked_mean(0.5 * lnq, rl_rows)
        np.testing.assert_allclose(metrics["lnq"], lnq.mean(), rtol=1e-4)
        assert abs(entropy) > 0.05  # the term whose sign is checked is not negligible here
    np.testing.assert_allclose(metrics["rl"], rl, rtol=1e-4)
    np.testing.assert_allclose(loss, 0.6 * bc + 0.4 * rl + 0.3 * aux, rtol=1e-4)
    flipped = 0.6 * bc + 0.4 * (rl - 2 * entropy) + 0.3 * aux  # alpha * LNQ with the wrong sign
    assert algo == "ddpg" or abs(float(loss) - flipped) > 100 * 1e-4 * abs(flipped)
    # The delayed RL term is off with apply_rl = 0: BC and aux only.
    np.testing.assert_allclose(_actor_loss(setup, algo, hyper, 0.0)[0], 0.6 * bc + 0.3 * aux, rtol=1e-5)


@pytest.mark.parametrize("algo", ["ddpg", "tac"])
def test_the_actor_loss_falls_as_q_rises_and_rises_with_alpha_times_lnq(setup, algo):
    """Signs by derivative, apply_rl = 1: adding c to both critics moves the loss by -(1 - lam) c; alpha moves it
    by (1 - lam) times the mean LNQ of the rl rows (tac; positive here, so a higher alpha costs more)."""
    batch, np_batch, nets = setup

    def loss(alpha, c):
        def shifted(*args, **kwargs):
            q1, q2, goal = critic_apply(*args, **kwargs)
            return q1 + c, q2 + c, goal

        hyper = Hyper(q=jnp.float32(1.5), alpha=alpha, lam=jnp.float32(0.6))
        return losses.actor_loss(nets["actor"], nets["critic"], batch, KEY, hyper, jnp.float32(1.0),
                                 LossConfig(algo=algo), actor_apply, shifted)[0]

    d_alpha, d_c = jax.grad(loss, argnums=(0, 1))(jnp.float32(0.5), jnp.float32(0.0))
    np.testing.assert_allclose(d_c, -0.4, rtol=1e-5)
    if algo == "ddpg":
        assert float(d_alpha) == 0.0
        return
    mean, log_std, _ = np_actor(nets["actor"], np_batch["remaining"])
    lnq = np_lnq_per_dimension(mean + np.exp(log_std) * EPS, mean, log_std, 1.5).sum(-1)
    expected = 0.4 * np_masked_mean(lnq, ~(np_batch["expert_episode"] & np_batch["success"]))
    assert expected > 0.05
    np.testing.assert_allclose(d_alpha, expected, rtol=1e-4)


@pytest.mark.parametrize("algo, entropy_in_target", [("bc", True), ("ddpg", True), ("tac", True), ("tac", False)])
def test_critic_loss_td_target_and_aux_match_numpy(setup, algo, entropy_in_target):
    """critic = Huber(q1, y) + Huber(q2, y) over the non-DART rows + w * aux, with y = r + gamma (1 - d) V(s'):
    V = min Q'(s', a~') - alpha * LNQ(s', a~'), a~' ~ pi(.|s') (tac; without the LNQ term if not
    `entropy_in_target`); min Q'(s', tanh(mean'(s')) + noise) with the target actor (ddpg). Target heads read the
    online encoder. bc: w * aux only."""
    batch, np_batch, nets = setup
    config = LossConfig(algo=algo, entropy_in_target=entropy_in_target)
    hyper = Hyper(q=jnp.float32(1.5), alpha=jnp.float32(0.5), lam=jnp.float32(0.6), aux_weight=0.3)
    loss, metrics = losses.critic_loss(nets["critic"], nets["critic_target"], nets["actor"], nets["actor_target"],
                                       batch, KEY, hyper, config, actor_apply, critic_apply)
    goal_pred = np.asarray(nets["critic"]["params"]["goal"], np.float64)
    aux = np_point_matching(np_goal_points(goal_pred), np_goal_points(np_batch["goal"]), np_batch["success"])
    np.testing.assert_allclose(metrics["critic_aux"], aux, rtol=1e-5)
    if algo == "bc":
        np.testing.assert_allclose(loss, 0.3 * aux, rtol=1e-5)
        return
    target = heads_on(nets["critic_target"], nets["critic"])
    if algo == "ddpg":
        mean, _, _ = np_actor(heads_on(nets["actor_target"], nets["actor"]), np_batch["next_remaining"])
        noise = np.clip(EPS * config.target_noise, -config.target_noise_clip, config.target_noise_clip) * SCALE
        next_value = np.minimum(*np_critic(target, np_batch["next_remaining"], np.tanh(mean) * SCALE + noise))
    else:
        mean, log_std, _ = np_actor(nets["actor"], np_batch["next_remaining"])
        z = mean + np.exp(log_std) * EPS
        lnq = np_lnq_per_dimension(z, mean, log_std, 1.5).sum(-1)
        next_value = np.minimum(*np_critic(target, np_batch["next_remaining"], np.tanh(z) * SCALE))
        next_value = next_value - (0.5 * lnq if entropy_in_target else 0.0)
        np.testing.assert_allclose(metrics["next_lnq"], lnq.mean(), rtol=1e-4)
    y = np_batch["reward"] + config.gamma * (1.0 - np_batch["terminal"]) * next_value
    q1, q2 = np_critic(nets["critic"], np_batch["remaining"], np_batch["action"])
    td = np_masked_mean(np_huber(q1 - y) + np_huber(q2 - y), ~np_batch["dart"])
    np.testing.assert_allclose(metrics["target"], y.mean(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(metrics["td"], td, rtol=1e-4)
    np.testing.assert_allclose(loss, td + 0.3 * aux, rtol=1e-4)


# ------------------------------------------------------------------------------------------------ goal quaternions
def test_a_zero_goal_quaternion_becomes_the_identity_with_finite_gradients():
    # The goal head's bias starts at 0, so a row whose trunk units are all inactive predicts raw = 0; its rotation
    # feeds the goal-conditioned action head, where a NaN rotation makes a NaN action.
    raw = jnp.array([[0.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3], [0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    goal = normalise_goal(raw)
    np.testing.assert_allclose(goal[0], [1.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(goal[1, :4], [0.0, 1.0, 0.0, 0.0], rtol=1e-6)
    rotations = quat_wxyz_to_matrix(goal[:, :4])
    np.testing.assert_allclose(rotations[0], np.eye(3), atol=1e-7)
    grad = jax.grad(lambda r: jnp.sum(quat_wxyz_to_matrix(normalise_goal(r)[:, :4]) ** 3))(raw)
    assert np.all(np.isfinite(grad))
