"""TrainConfig: presets, derived counts, the checkpoint round trip and the resume comparison (no compilation)."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.training.config import HYPER_FIELDS, TrainConfig, with_preset
from gatac_jax.training.episodes import last_policy_step
from gatac_jax.training.trainer import run_key


def test_presets_and_derived_counts():
    cpu, paper = with_preset("cpu"), with_preset("paper", num_envs=7)
    assert TrainConfig() == cpu  # the dataclass's defaults are the default run
    assert (cpu.num_envs, cpu.camera, cpu.preset) == (32, "56x56", "cpu")
    assert (paper.num_envs, paper.camera, paper.batch_size, paper.preset) == (7, "112x112", 256, "paper")
    assert paper.updates_per_iteration == 20  # GA-DDPG: 20 updates per 7 episodes
    assert (cpu.updates, cpu.updates_per_iteration, cpu.iterations) == (7500, 137, 56)  # 1.5x GA-DDPG's ratio
    assert cpu.iterations == cpu.warmup_iterations + -(-cpu.updates // cpu.updates_per_iteration)
    with pytest.raises(ValueError, match="preset"):
        with_preset("tpu")


def test_learning_rates_and_aux_weight_reach_the_traced_hyper_parameters():
    cpu, paper = with_preset("cpu").hyper(), with_preset("paper").hyper()
    close = lambda a, b: np.testing.assert_allclose(np.asarray(a, np.float64), b, rtol=1e-6)  # noqa: E731
    close((cpu.encoder_lr, cpu.head_lr, cpu.aux_weight, cpu.tau), (3e-3, 9e-4, 0.1, 5e-3))
    close((paper.encoder_lr, paper.head_lr, paper.aux_weight, paper.tau), (1e-3, 3e-4, 1.0, 1e-4))  # GA-DDPG's
    mine = with_preset("cpu", aux_weight=0.5, encoder_lr=1e-4, explore_noise=0.2, dagger_prob=0.3, algo="ddpg")
    close((mine.hyper().encoder_lr, mine.hyper().aux_weight, mine.hyper().explore_noise, mine.hyper().dagger_prob),
          (1e-4, 0.5, 0.2, 0.3))
    assert mine.hyper()._fields == HYPER_FIELDS and all(np.shape(v) == () for v in mine.hyper())
    # None of them reaches the static configuration, so runs that differ in them share one compiled program.
    assert run_key(mine) == run_key(with_preset("cpu", algo="ddpg", seed=3, schedule_seed=4))
    with pytest.raises(ValueError, match="aux-weight"):
        with_preset("cpu", aux_weight=-0.1)
    with pytest.raises(ValueError, match="lr"):
        with_preset("cpu", head_lr=0.0)


def test_round_trip_and_mismatches():
    config = with_preset("cpu", q=1.2, dagger_steps=(5, 9))
    assert TrainConfig.from_dict(config.to_dict()) == config
    assert config.mismatches(with_preset("cpu", q=1.2, dagger_steps=(5, 9), updates=10, eval_every=3)) == []
    assert config.mismatches(with_preset("cpu", q=2.0, dagger_steps=(5, 9), seed=4)) == [
        "q: 1.2 != 2.0", "seed: 0 != 4"]
    with pytest.raises(ValueError, match="unknown config fields"):
        TrainConfig.from_dict({**config.to_dict(), "gamma": 0.9})
    # A checkpoint's config from before a field existed loads with that field's default (GA-DDPG's behaviour).
    older = {k: v for k, v in config.to_dict().items() if k not in ("label_expert_init", "replan_candidates")}
    assert TrainConfig.from_dict(older) == config
    with pytest.raises(ValueError, match="dagger-steps"):
        with_preset("cpu", dagger_steps=(9, 3))
    # Checkpoints from before the trigger box was configurable ran with Handover-Sim's box, not today's default.
    before_trigger = {k: v for k, v in config.to_dict().items() if k != "trigger_z"}
    assert TrainConfig.from_dict(before_trigger).env_config().trigger_z_range == (0.06, 0.11)
    assert config.env_config().trigger_z_range == (0.06, 0.09)
    with pytest.raises(ValueError, match="trigger-z"):
        with_preset("cpu", trigger_z=(0.09, 0.06))


def test_the_terminal_row_is_the_last_step_that_executed_an_action():
    # (T=5, B=3): env 0 acts for 3 steps, env 1 for all 5, env 2 never (a fall at reset would look like this).
    policy_step = jnp.array([[1, 1, 0], [1, 1, 0], [1, 1, 0], [0, 1, 0], [0, 1, 0]], bool)
    last = last_policy_step(policy_step)
    assert last.astype(int).tolist() == [[0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 1, 0]]


def test_learner_options_reach_the_agent_and_older_checkpoints_load_without_them():
    mine = with_preset("cpu", normalise=True, augment="mirror", aux_symmetric=True, goal_conditioned=True,
                       dense_radius=0.0)
    agent_config = mine.agent_config()
    assert agent_config.encoder.normalise and agent_config.actor.encoder.normalise
    assert (agent_config.augment, agent_config.loss.aux_symmetric, agent_config.actor.goal_conditioned) == (
        "mirror", True, True)
    assert TrainConfig.from_dict(mine.to_dict()) == mine
    new_fields = ("normalise", "augment", "aux_symmetric", "goal_conditioned")
    older = TrainConfig.from_dict({k: v for k, v in mine.to_dict().items() if k not in new_fields})
    assert (older.normalise, older.augment, older.aux_symmetric, older.goal_conditioned) == (
        False, "none", False, False)
    with pytest.raises(ValueError, match="augment"):
        with_preset("cpu", augment="rotate")


def test_nearest_policy_goals_switch_the_goal_mask_and_older_checkpoints_keep_the_experts():
    assert not with_preset("cpu").agent_config().loss.aux_on_policy_rows
    mine = with_preset("cpu", policy_goals="nearest")
    assert mine.agent_config().loss.aux_on_policy_rows
    older = TrainConfig.from_dict({k: v for k, v in mine.to_dict().items() if k != "policy_goals"})
    assert older.policy_goals == "expert" and not older.agent_config().loss.aux_on_policy_rows
    with pytest.raises(ValueError, match="policy-goals"):
        with_preset("cpu", policy_goals="hindsight")


def test_older_checkpoints_keep_the_expert_prefix_of_their_algorithm():
    # Before `explore` existed, every config stored expert_init_max 15 and bc used 0 regardless.
    for algo, steps in (("bc", 0), ("tac", 15)):
        later = ("explore", "store_objects", "goal_set_margin", "teacher_forcing", "dense_radius", "dense_weight")
        stored = {k: v for k, v in with_preset("cpu", algo=algo).to_dict().items() if k not in later}
        for stored_max in (15, 7):
            older = TrainConfig.from_dict(dict(stored, expert_init_max=stored_max))
            assert older.expert_init_steps == (0 if algo == "bc" else {15: steps, 7: 7}[stored_max])
            assert not older.store_objects and older.explore  # their buffers hold no objects
    mine = with_preset("cpu", explore=False, expert_init_max=4)
    assert TrainConfig.from_dict(mine.to_dict()) == mine


def test_the_dense_head_reaches_the_actor_and_the_loss_and_older_checkpoints_have_none():
    default = with_preset("cpu").agent_config()  # the default learner: the dense head, scale-free inputs
    assert default.actor.dense_goals and default.actor.goal_conditioned and default.encoder.normalise
    assert not (default.actor.dense_context or default.actor.dense_moments)
    mine = with_preset("cpu", dense_radius=0.05, dense_weight=2.0, dense_context=True)
    agent_config = mine.agent_config()
    assert agent_config.actor.dense_goals and agent_config.actor.dense_context
    assert agent_config.loss.dense_radius == 0.05
    assert agent_config.loss.dense_weight == 2.0 and agent_config.loss.needs_goal_sets
    older = TrainConfig.from_dict({k: v for k, v in mine.to_dict().items()
                                   if k not in ("dense_radius", "dense_weight", "dense_context", "dense_moments")})
    assert older.dense_radius == 0.0 and not older.agent_config().actor.dense_goals
    assert not (older.dense_context or older.dense_moments)


def test_max_std_reaches_the_actor_and_older_runs_keep_tacs_bound():
    assert abs(with_preset("cpu").agent_config().actor.log_std_max - math.log(0.1)) < 1e-12  # the default bound
    tacs = dataclasses.replace(with_preset("cpu"), max_std=None)
    assert tacs.agent_config().actor.log_std_max == 2.0  # TAC's LOG_STD_MAX
    mine = with_preset("cpu", max_std=0.2)
    assert abs(mine.agent_config().actor.log_std_max - math.log(0.2)) < 1e-12
    assert TrainConfig.from_dict(mine.to_dict()) == mine
    older = TrainConfig.from_dict({k: v for k, v in mine.to_dict().items() if k != "max_std"})
    assert older.max_std is None and older.agent_config().actor.log_std_max == 2.0
    for bad in (0.0, -1.0, 8.0):
        with pytest.raises(ValueError, match="max-std"):
            with_preset("cpu", max_std=bad)


def test_critic_defaults_are_the_short_runs_and_older_runs_keep_ga_ddpgs():
    cpu, paper = with_preset("cpu").agent_config(), with_preset("paper").agent_config()
    assert (with_preset("cpu").tau, cpu.hard_update_interval) == (5e-3, 200)  # the cpu preset's short run
    assert (with_preset("paper").tau, paper.hard_update_interval) == (1e-4, 3000)  # GA-DDPG's, at its length
    assert cpu.critic_init_scale == paper.critic_init_scale == 3e-3
    assert not cpu.loss.entropy_in_target
    mine = with_preset("cpu", tau=2e-3, hard_update_interval=250)
    assert (float(mine.hyper().tau), mine.agent_config().hard_update_interval) == (np.float32(2e-3), 250)
    changed = ("tau", "hard_update_interval", "critic_init_scale", "entropy_in_target")
    older = TrainConfig.from_dict({k: v for k, v in mine.to_dict().items() if k not in changed})
    assert (older.tau, older.hard_update_interval) == (1e-4, 3000)  # GA-DDPG's, which every earlier run used
    assert older.critic_init_scale is None and older.entropy_in_target
    for bad in ({"tau": 0.0}, {"tau": 1.5}, {"hard_update_interval": 0}):
        with pytest.raises(ValueError, match="tau|hard-update-interval"):
            with_preset("cpu", **bad)


FLOAT_FIELDS = [f.name for f in dataclasses.fields(TrainConfig) if "float" in f.type]


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
@pytest.mark.parametrize("name", FLOAT_FIELDS)
def test_every_float_field_must_be_finite(name, bad):
    # Every float field, whatever its other checks (several are one-sided, e.g. q > 0, and pass inf). The list
    # comes from the dataclass, so a float field added later is covered too.
    value = (0.06, bad) if name == "trigger_z" else bad
    with pytest.raises(ValueError, match=f"{name.replace('_', '-')} must be finite"):
        with_preset("cpu", **{name: value})
    stored = {**with_preset("cpu").to_dict(), name: list(value) if name == "trigger_z" else value}
    with pytest.raises(ValueError, match="must be finite"):  # a config.json or checkpoint holding one
        TrainConfig.from_dict(stored)


def test_float_fields_are_found():
    assert {"q", "alpha", "lam", "updates_per_episode", "scale", "trigger_z", "explore_noise"} <= set(FLOAT_FIELDS)


def test_scale_and_the_exploration_noise_must_not_be_negative():
    for name, bad, message in (("scale", 0.0, "scale must be > 0"), ("scale", -1.0, "scale must be > 0"),
                               ("explore_noise", -0.1, "explore-noise"), ("explore_noise_clip", -0.1, "explore-noise")):
        with pytest.raises(ValueError, match=message):
            with_preset("cpu", **{name: bad})
    assert with_preset("cpu", scale=0.001).scale == 0.001


def test_eval_objects_from_a_mesh_path_use_the_runs_scale(tmp_path, monkeypatch):
    # `--eval-objects MESH` always failed: the eval set was loaded with scale None. Loading the training objects
    # (and their grasps) is stubbed out; only the eval set is imported, into a fresh cache.
    import trimesh

    from gatac_jax.training import loop
    from gatac_jax.objects import library

    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(library, "load", lambda *args, **kwargs: "training objects")
    mesh = tmp_path / "mug.obj"
    trimesh.creation.box(extents=[50.0, 60.0, 80.0]).export(str(mesh))  # mm
    config = with_preset("cpu", objects="ycb", eval_objects=str(mesh), scale=0.001)
    lib, eval_objects = loop.load_objects(config)
    assert lib == "training objects" and [o.name for o in eval_objects] == ["mug"]


def test_runs_that_differ_only_in_traced_or_schedule_fields_share_one_program_key():
    # The key of `loop.trainer_for` and of evaluate's evaluator: a q sweep, another seed or a longer run must reuse
    # the traced and compiled iteration; anything static must not.
    from gatac_jax.training.trainer import evaluator_key, run_key

    base = with_preset("cpu", lr_schedule="ga-ddpg")  # a schedule that does not end at the run's last update
    same = dataclasses.replace(base, seed=3, schedule_seed=5, q=1.8, alpha=1e38, lam=0.5, tau=0.5, aux_weight=2.0,
                               encoder_lr=1e-5, head_lr=1e-5, explore_noise=0.3, dagger_prob=0.1, updates=7,
                               eval_episodes=2, checkpoint_every=9)
    assert run_key(same) == run_key(base)
    for static in ({"num_envs": base.num_envs + 1}, {"algo": "ddpg"}, {"batch_size": 8},
                   {"hard_update_interval": 7}, {"expert_ratio": 0.3}):
        assert run_key(dataclasses.replace(base, **static)) != run_key(base), static
    # The cosine and wsd schedules end at the run's last update, so there the length is part of the program.
    for schedule in ("cosine", "wsd"):
        ending = dataclasses.replace(base, lr_schedule=schedule)
        assert run_key(dataclasses.replace(ending, updates=7)) != run_key(ending)
        assert run_key(dataclasses.replace(ending, seed=3, q=1.8)) == run_key(ending)
        assert run_key(ending).agent_config().total_updates == ending.updates_in_run == 55 * 137
        assert evaluator_key(dataclasses.replace(ending, updates=7)) == evaluator_key(base)  # the policy reads no rate


def test_the_wsd_schedule_holds_the_rate_then_decays_it_linearly_to_zero_over_the_last_fifth():
    from gatac_jax.learn.agent import learning_rates

    config = dataclasses.replace(with_preset("cpu", lr_schedule="wsd", updates=1000).agent_config(),
                                 total_updates=1000)
    encoder, head = learning_rates(config, 3e-3, 9e-4)
    for count, fraction in ((0, 1.0), (500, 1.0), (800, 1.0), (900, 0.5), (950, 0.25), (1000, 0.0)):
        assert float(encoder(count)) == pytest.approx(3e-3 * fraction, rel=1e-6, abs=1e-12), count
        assert float(head(count)) == pytest.approx(9e-4 * fraction, rel=1e-6, abs=1e-12), count


def test_the_lr_schedule_reaches_the_agent_and_older_runs_keep_ga_ddpgs():
    mine = with_preset("cpu", lr_schedule="cosine", updates=1234)  # 10 iterations of 137 updates
    assert (mine.agent_config().lr_schedule, mine.agent_config().total_updates) == ("cosine", 10 * 137)
    assert (with_preset("cpu").lr_schedule, with_preset("paper").lr_schedule) == ("wsd", "ga-ddpg")
    older = TrainConfig.from_dict({k: v for k, v in mine.to_dict().items() if k != "lr_schedule"})
    assert older.lr_schedule == "ga-ddpg"
    with pytest.raises(ValueError, match="lr-schedule"):
        with_preset("cpu", lr_schedule="linear")


def test_precision_and_point_norm_reach_the_encoder_and_older_runs_keep_their_presets():
    assert (with_preset("cpu").point_norm, with_preset("paper").point_norm) == (False, True)
    mine = with_preset("paper", precision="bf16", point_norm=False)
    encoder = mine.agent_config().encoder
    assert (encoder.precision, encoder.point_norm, encoder.sa2_uses_pairs) == ("bf16", False, True)
    assert mine.agent_config().actor.encoder == mine.agent_config().critic.encoder == encoder
    for preset, norm in (("cpu", False), ("paper", True)):
        older = TrainConfig.from_dict({k: v for k, v in with_preset(preset).to_dict().items()
                                       if k not in ("precision", "point_norm")})
        assert (older.precision, older.point_norm) == ("fp32", norm)
    with pytest.raises(ValueError, match="precision"):
        with_preset("cpu", precision="fp16")
