"""Losses, the update step (all three algorithms), vmap over q, replay."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.learn import agent, losses, pointnet2, replay
from gatac_jax.learn.losses import Hyper, LossConfig
from gatac_jax.learn.networks import ACTION_SCALE
from gatac_jax.sim import gripper

from synthetic import NUM_POINTS, synthetic_batch

HYPER = Hyper(q=jnp.asarray(1.5), alpha=jnp.asarray(0.01), lam=jnp.asarray(0.9))


def test_point_matching_is_zero_for_equal_poses_and_l1_otherwise():
    a = jnp.array([[0.01, -0.02, 0.03, 0.1, -0.2, 0.3]])
    pts = losses.action_control_points(a)
    assert float(losses.point_matching(pts, pts, jnp.ones(1, bool))) == 0.0
    shifted = losses.action_control_points(a.at[0, 0].add(0.01))
    np.testing.assert_allclose(losses.point_matching(pts, shifted, jnp.ones(1, bool)), 0.01, rtol=1e-5)


def test_rotz_control_points_lie_on_the_finger_axis():
    np.testing.assert_allclose(gripper.CONTROL_POINTS_ROTZ[2], [0.0, -0.053, 0.075], atol=1e-7)
    identity_goal = jnp.array([[1.0, 0, 0, 0, 0, 0, 0]])
    np.testing.assert_allclose(losses.goal_control_points(identity_goal)[0], gripper.CONTROL_POINTS_ROTZ, atol=1e-7)


def test_unknown_algorithm_is_rejected():
    with pytest.raises(ValueError, match="algo"):
        LossConfig(algo="sac")


@pytest.mark.parametrize("algo", ["bc", "tac"])
def test_aux_weight_scales_only_the_goal_terms(batch, algo):
    """loss(w) = loss(0) + w * aux for actor and critic; the logged aux metric is the unweighted loss."""
    config = agent.AgentConfig(preset="cpu")
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    key = jax.random.PRNGKey(2)
    groups, next_groups = agent.batch_groups(config, batch)
    grouped = dict(batch, groups=groups, next_groups=next_groups)

    def both(weight):
        loss_config, hyper = LossConfig(algo=algo), HYPER._replace(aux_weight=jnp.float32(weight))
        actor = losses.actor_loss(state.actor_params, state.critic_params, grouped, key, hyper, jnp.float32(1.0),
                                  loss_config, config.actor.apply, config.critic.apply)
        critic = losses.critic_loss(state.critic_params, state.critic_target, state.actor_params,
                                    state.actor_target, grouped, key, hyper, loss_config, config.actor.apply,
                                    config.critic.apply)
        return actor, critic

    (a0, am0), (c0, cm0) = both(0.0)
    (a1, am1), (c1, cm1) = both(0.25)
    assert float(am1["actor_aux"]) > 0 and float(cm1["critic_aux"]) > 0
    np.testing.assert_allclose(am1["actor_aux"], am0["actor_aux"], rtol=1e-6)
    np.testing.assert_allclose(a1, a0 + 0.25 * am1["actor_aux"], rtol=1e-5)
    np.testing.assert_allclose(c1, c0 + 0.25 * cm1["critic_aux"], rtol=1e-5)


def test_aux_on_policy_rows_adds_the_failed_policy_rows_to_the_goal_mask(batch):
    """GA-DDPG's goal-aux mask is the successful episodes; `aux_on_policy_rows` adds every policy-iteration row,
    and no failed expert-iteration row. The actor's aux loss is the goal loss over that mask."""
    success, expert_episode = np.asarray(batch["success"]), np.asarray(batch["expert_episode"])
    assert (~success & ~expert_episode).any() and (~success & expert_episode).any()  # both kinds of failed row
    np.testing.assert_array_equal(losses.goal_mask(batch, LossConfig()), success)
    np.testing.assert_array_equal(losses.goal_mask(batch, LossConfig(aux_on_policy_rows=True)),
                                  success | ~expert_episode)

    config = agent.AgentConfig(preset="cpu", loss=LossConfig(algo="bc", aux_on_policy_rows=True))
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    _, metrics = losses.actor_loss(state.actor_params, state.critic_params, batch, jax.random.PRNGKey(2), HYPER,
                                   jnp.float32(1.0), config.loss, config.actor.apply, config.critic.apply)
    goal_pred = config.actor.apply(state.actor_params, batch["points"], batch["valid"], batch["remaining"])[2]
    expected = losses.goal_loss(goal_pred, batch["goal"], jnp.asarray(success | ~expert_episode), False)
    np.testing.assert_allclose(metrics["actor_aux"], expected, rtol=1e-5)


@pytest.fixture(scope="module")
def compiled():
    """Jitted updates for each algorithm on the cpu preset (compiled once per module)."""
    out = {}
    for algo in losses.ALGOS:
        config = agent.AgentConfig(preset="cpu", loss=LossConfig(algo=algo))
        out[algo] = (config, jax.jit(lambda s, b, k, h, c=config: agent.update(c, s, b, k, h)))
    return out


@pytest.mark.parametrize("algo", losses.ALGOS)
def test_updates_change_parameters_and_stay_finite(compiled, batch, algo):
    config, update = compiled[algo]
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    new, metrics = update(state, batch, jax.random.PRNGKey(1), HYPER)
    assert all(bool(jnp.isfinite(v)) for v in metrics.values()), metrics
    moved = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), state.actor_params, new.actor_params)
    assert max(jax.tree.leaves(moved)) > 0
    assert int(new.step) == 1
    if algo != "bc":
        assert "td" in metrics


def fit_one_batch(config, update, batch, steps=80):
    """`steps` updates on one fixed batch from a fresh state: (final state, the BC loss of each update)."""
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    losses_seen = []
    for i in range(steps):
        state, metrics = update(state, batch, jax.random.PRNGKey(i), HYPER)
        losses_seen.append(float(metrics["bc"]))
    return state, losses_seen


def test_bc_loss_falls_when_fitting_one_batch(compiled, batch):
    _, losses_seen = fit_one_batch(*compiled["bc"], batch)
    assert losses_seen[-1] < 0.85 * losses_seen[0]


def test_bf16_encoders_fit_one_batch_too(batch):
    """The bf16 precision (GPU-oriented) still learns: the BC loss falls on a fixed batch as in float32, and the
    parameters and Adam's state stay float32."""
    config = agent.AgentConfig(preset="cpu", loss=LossConfig(algo="bc"), precision="bf16")
    state, losses_seen = fit_one_batch(config, jax.jit(lambda s, b, k, h: agent.update(config, s, b, k, h)), batch)
    assert losses_seen[-1] < 0.85 * losses_seen[0]
    leaves = jax.tree.leaves((state.actor_params, state.actor_opt))
    assert {x.dtype for x in leaves if jnp.issubdtype(x.dtype, jnp.floating)} == {jnp.dtype(jnp.float32)}


def test_update_vmaps_over_q_and_matches_separate_runs(compiled, batch):
    config, update = compiled["tac"]
    # From step 1, so that this update (the second) applies the delayed RL term, through the batched cond.
    state = dataclasses.replace(agent.init(jax.random.PRNGKey(0), config, NUM_POINTS), step=jnp.int32(1))
    qs = jnp.array([1.0, 2.0])
    members = [Hyper(qs[i], jnp.asarray(0.05), jnp.asarray(0.5)) for i in range(2)]
    hyper = jax.tree.map(lambda *values: jnp.stack([jnp.asarray(v, jnp.float32) for v in values]), *members)
    states = jax.tree.map(lambda x: jnp.stack([x, x]), state)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    vmapped = jax.jit(jax.vmap(lambda s, k, h: agent.update(config, s, batch, k, h)))
    pop, pop_metrics = vmapped(states, keys, hyper)
    for i in range(2):
        single, metrics = update(state, batch, keys[i], members[i])
        np.testing.assert_allclose(pop_metrics["actor_loss"][i], metrics["actor_loss"], rtol=2e-4)
        for a, b in zip(jax.tree.leaves(single.actor_params), jax.tree.leaves(pop.actor_params)):
            np.testing.assert_allclose(b[i], a, rtol=2e-4, atol=1e-6)
    assert float(pop_metrics["lnq"][0]) != pytest.approx(float(pop_metrics["lnq"][1]))


def test_skipping_the_unapplied_rl_term_is_the_same_update_and_its_metrics_average_over_the_applied(compiled,
                                                                                                      batch):
    """`LossConfig.skip_unapplied_rl`: the delayed RL term in a `lax.cond`, computed on every second update only.
    The parameters follow the masked form's to float rounding; `rl` and `lnq` are 0 where it is skipped, and their
    means run over the updates that applied it."""
    masked_config, masked_update = compiled["tac"]
    config = dataclasses.replace(masked_config, loss=LossConfig(algo="tac", skip_unapplied_rl=True))
    update = jax.jit(lambda s, b, k, h: agent.update(config, s, b, k, h))
    state = masked = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    seen = []
    for i in range(4):
        state, metrics = update(state, batch, jax.random.PRNGKey(i), HYPER)
        masked, masked_metrics = masked_update(masked, batch, jax.random.PRNGKey(i), HYPER)
        seen.append(metrics)
        for a, b in zip(jax.tree.leaves(state.actor_params), jax.tree.leaves(masked.actor_params)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
        if i % 2:
            np.testing.assert_allclose(metrics["rl"], masked_metrics["rl"], rtol=1e-4)
    assert [float(m["rl_applied"]) for m in seen] == [0.0, 1.0, 0.0, 1.0]
    assert all(float(seen[i]["rl"]) == 0.0 == float(seen[i]["lnq"]) for i in (0, 2))
    assert all(float(seen[i]["rl"]) != 0.0 != float(seen[i]["lnq"]) for i in (1, 3))
    stacked = jax.tree.map(lambda *v: jnp.stack(v), *seen)
    means = losses.delayed_metric_means(stacked)
    assert "rl_applied" not in means
    np.testing.assert_allclose(means["rl"], (seen[1]["rl"] + seen[3]["rl"]) / 2, rtol=1e-6)
    np.testing.assert_allclose(means["lnq"], (seen[1]["lnq"] + seen[3]["lnq"]) / 2, rtol=1e-6)
    np.testing.assert_allclose(means["bc"], np.mean([m["bc"] for m in seen]), rtol=1e-6)


def test_ddpg_target_noise_is_zero_mean():
    # The critic target's smoothing noise: symmetric, clipped, unlike GA-DDPG's [-6 sigma, -3 sigma] draw.
    config = LossConfig(algo="ddpg")
    noise = losses.target_smoothing_noise(jax.random.PRNGKey(0), (100_000, 6), config)
    limit = config.target_noise_clip * np.asarray(ACTION_SCALE)
    np.testing.assert_allclose(jnp.mean(noise, axis=0) / limit, 0.0, atol=4e-3)
    assert np.all(np.abs(noise) <= limit * (1 + 1e-6)) and np.all(np.max(np.abs(noise), axis=0) > 0.99 * limit)
    # Its std: a Gaussian of std 0.1 limits clipped at 0.25 limits (2.5 sigma) keeps 98.9 % of its std.
    np.testing.assert_allclose(np.std(noise, axis=0) / np.asarray(ACTION_SCALE), 0.0989, rtol=0.01)


def test_replay_wraps_around_and_stores_points_compactly():
    buf = replay.init(capacity=10, num_points=NUM_POINTS)
    assert buf.data["points"].dtype == jnp.float16
    rows = synthetic_batch(jax.random.PRNGKey(5), batch_size=6)
    add = jax.jit(replay.add)
    buf = add(buf, rows)
    buf = add(buf, rows, jnp.array([True, False, True, True, False, True]))
    assert int(buf.size) == 10 and int(buf.insert) == 0
    np.testing.assert_allclose(np.asarray(buf.data["action"][6:10]), np.asarray(rows["action"][jnp.array([0, 2, 3, 5])]))
    buf = add(buf, rows)
    assert int(buf.insert) == 6 and int(buf.size) == 10
    np.testing.assert_allclose(np.asarray(buf.data["points"][:6], np.float32), np.asarray(rows["points"]), atol=1e-3)
    sample = jax.jit(replay.sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 32)
    assert sample["points"].dtype == jnp.float32 and sample["points"].shape == (32, NUM_POINTS, 3)
    assert replay.transition_bytes(1024) == pytest.approx(14_460, abs=200)


def test_replay_mixture_is_half_expert_half_online():
    expert = replay.add(replay.init(8, NUM_POINTS), synthetic_batch(jax.random.PRNGKey(1), 8))
    online = replay.init(8, NUM_POINTS)
    mixed = replay.sample_mixture(expert, online, jax.random.PRNGKey(0), 16)
    assert mixed["points"].shape[0] == 16
    rows = synthetic_batch(jax.random.PRNGKey(2), 8)
    rows["reward"] = jnp.full(8, 7.0)  # mark the online rows
    online = replay.add(online, rows)
    mixed = replay.sample_mixture(expert, online, jax.random.PRNGKey(0), 16)
    assert int(jnp.sum(mixed["reward"] == 7.0)) == 8


def test_stored_grouping_round_trips_through_replay_and_gives_the_same_update(compiled, batch):
    """Rows that carry their grouping (the cpu preset's replay) update exactly as rows whose grouping the update
    computes: the grouping of float16-stored points is what both see."""
    config, update = compiled["tac"]
    encoder = pointnet2.PRESETS[config.preset]
    rows = dict(batch, points=batch["points"].astype(jnp.float16), next_points=batch["next_points"].astype(jnp.float16))
    rows.update(agent.grouping_rows(config, rows))
    n = rows["points"].shape[0]
    buf = replay.add(replay.init(n, NUM_POINTS, encoder), rows)
    assert buf.data["groups_balls1"].dtype == jnp.int16
    stored = replay.sample(buf, jax.random.PRNGKey(3), n)
    plain = {k: v for k, v in stored.items() if "groups_" not in k}
    assert set(stored) - set(plain) == {f"{p}groups_{f}" for p in ("", "next_") for f in pointnet2.Groups._fields}
    state = agent.init(jax.random.PRNGKey(0), config, NUM_POINTS)
    with_groups, m1 = update(state, stored, jax.random.PRNGKey(1), HYPER)
    without, m2 = update(state, plain, jax.random.PRNGKey(1), HYPER)
    for key in m1:
        np.testing.assert_allclose(m1[key], m2[key], rtol=1e-5, atol=1e-6, err_msg=key)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), with_groups.actor_params,
                 without.actor_params)
    assert replay.transition_bytes(1024, encoder) - replay.transition_bytes(1024) == 2 * 1200


@pytest.mark.parametrize("tau, interval", [(1e-4, 3000), (0.25, 4)])
def test_targets_follow_at_tau_and_the_q2_head_is_copied_every_interval(tau, interval):
    config = agent.AgentConfig(hard_update_interval=interval)
    zeros, ones = {"kernel": jnp.zeros(3)}, {"kernel": jnp.ones(3)}
    state = agent.TrainState(actor_params=None, critic_params=None, actor_target={"params": {"mean": zeros}},
                             critic_target={"params": {"q1_0": zeros, "q2_0": zeros}}, actor_opt=None,
                             critic_opt=None, step=jnp.zeros((), jnp.int32))
    for step, copied in ((interval - 1, False), (interval, True)):
        actor, critic = agent.update_targets(config, state, {"params": {"mean": ones}},
                                              {"params": {"q1_0": ones, "q2_0": ones}}, jnp.asarray(step), tau)
        np.testing.assert_allclose(actor["params"]["mean"]["kernel"], tau)  # t + tau (o - t), t = 0, o = 1
        np.testing.assert_allclose(critic["params"]["q1_0"]["kernel"], tau)
        np.testing.assert_allclose(critic["params"]["q2_0"]["kernel"], 1.0 if copied else 0.0)


@pytest.mark.parametrize("schedule", ["ga-ddpg", "cosine", "wsd"])
def test_adams_steps_follow_the_lr_schedule(schedule):
    # Under a constant gradient Adam's bias-corrected step is the learning rate itself, so the parameters' change
    # per update reads the schedule off the optimiser as the update step runs it.
    config = agent.AgentConfig(lr_schedule=schedule, total_updates=8)
    params = {"params": {"encoder": {"w": jnp.zeros(2)}, "mean": {"w": jnp.zeros(2)}}}
    grads = jax.tree.map(jnp.ones_like, params)
    opt = agent.optimizer(config, HYPER._replace(encoder_lr=jnp.float32(1e-2), head_lr=jnp.float32(4e-3)))
    state = opt.init(params)
    steps = []
    for _ in range(9):
        updates, state = opt.update(grads, state, params)
        steps.append([-float(updates["params"][k]["w"][0]) for k in ("encoder", "mean")])
    t = np.arange(9)
    factor = {"cosine": 0.5 * (1 + np.cos(np.pi * t / 8)),
              "wsd": np.clip((8 - t) / round(agent.WSD_DECAY_FRACTION * 8), 0, 1),  # held to 6, then 0 at 8
              "ga-ddpg": np.ones(9)}[schedule]
    np.testing.assert_allclose(np.asarray(steps), np.stack([1e-2 * factor, 4e-3 * factor], 1), rtol=1e-3, atol=1e-7)


def test_critic_init_scale_starts_q_near_zero_and_keeps_the_parameter_layout():
    obs = (jax.random.uniform(jax.random.PRNGKey(1), (8, NUM_POINTS, 3)) * 0.1, jnp.ones((8, NUM_POINTS), bool),
           jnp.full((8,), 20.0), jax.random.uniform(jax.random.PRNGKey(2), (8, 6), minval=-0.05, maxval=0.05))
    q_sizes, layouts = {}, []
    for scale in (None, 3e-3):
        critic = agent.AgentConfig(critic_init_scale=scale).critic
        params = critic.init(jax.random.PRNGKey(0), *obs)
        q1, q2, _ = critic.apply(params, *obs)
        q_sizes[scale] = float(jnp.max(jnp.abs(jnp.concatenate([q1, q2]))))
        layouts.append(jax.tree.map(jnp.shape, params))
        if scale is not None:
            assert float(jnp.max(jnp.abs(params["params"]["q1_out"]["kernel"]))) <= scale
    assert layouts[0] == layouts[1]  # checkpoints of either restore into the other
    assert q_sizes[3e-3] < 0.05 < q_sizes[None]
