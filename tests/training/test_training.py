"""Training end to end on a tiny configuration: the CLI trains, checkpoints, resumes exactly, refuses a changed
config; evaluate loads what train wrote. Every run here shares one compiled iteration (the persistent cache)."""

import csv
import dataclasses
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax import evaluate, train
from gatac_jax.env.handover import HandoverEnv
from gatac_jax.expert.handover import HandoverExpert
from gatac_jax.training import checkpoint, evaluation, handover_eval, loop
from gatac_jax.training.config import TrainConfig
from gatac_jax.training.trainer import init_carry, run_key, schedule_key

# 3 training shapes (the 4th has no grasp), 4 envs, an 8x8 camera, 6 policy steps: one iteration is ~1 s.
TINY = ["--objects", "train", "--object-count", "4", "--num-envs", "4", "--camera", "8x8", "--horizon", "6",
        "--batch-size", "16", "--updates-per-episode", "1", "--replay-capacity", "300", "--eval-every", "2",
        "--eval-episodes", "9", "--checkpoint-every", "2", "--no-progress",
        # GA-DDPG's step schedule, constant over these runs: the tests extend runs with --resume and more --updates
        # and compare them with runs of that length in one go, which a schedule that ends at the run's last update
        # (the cpu default wsd) cannot repeat; and the tests' runs of different lengths share one compile.
        "--lr-schedule", "ga-ddpg"]
UPDATES_SHORT, UPDATES_LONG = 8, 16  # 4 updates per iteration after 1 warm-up iteration: 3 and 5 iterations


def rows(run_dir):
    with (run_dir / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def comparable(row):
    """A metrics row without its evaluation columns (a run also evaluates at its last iteration, so the
    interrupted run has one evaluation more, at the iteration where it stopped)."""
    return {k: v for k, v in row.items() if not k.startswith("eval/")}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """`interrupted`: a short run, then --resume to the long length; `straight`: the long run in one go."""
    base = tmp_path_factory.mktemp("runs")
    interrupted, straight = base / "interrupted", base / "straight"
    assert train.main(TINY + ["--updates", str(UPDATES_SHORT), "--out", str(interrupted)]) == 0
    short_rows = rows(interrupted)
    assert train.main(TINY + ["--updates", str(UPDATES_LONG), "--out", str(interrupted), "--resume"]) == 0
    assert train.main(TINY + ["--updates", str(UPDATES_LONG), "--out", str(straight)]) == 0
    return {"interrupted": interrupted, "straight": straight, "short_rows": short_rows}


def test_a_run_writes_metrics_checkpoints_curve_and_events(runs):
    run = runs["straight"]
    table = rows(run)
    assert [int(r["iteration"]) for r in table] == [1, 2, 3, 4, 5]
    assert float(table[0]["expert_iteration"]) == 1.0  # the warm-up iteration is an expert one, without updates
    assert float(table[0]["updates_done"]) == 0 and float(table[-1]["updates_done"]) == UPDATES_LONG
    assert all(float(r["transitions"]) > 0 for r in table)
    assert all(float(r["diverged"]) == 0 for r in table)  # counted per iteration (tests/env inject one)
    assert not any(k.startswith("time/") for k in table[0])  # wall-clock columns go to timing.csv
    assert table[1]["eval/success"] != "" and table[0]["eval/success"] == ""  # --eval-every 2 (and at the end)
    assert checkpoint.latest_step(run) == 5
    assert (run / "learning_curve.png").stat().st_size > 1000
    assert any((run / "tensorboard").iterdir())
    assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())).num_envs == 4


def test_training_changes_the_parameters_and_fills_both_buffers(runs):
    config, _, step = checkpoint.load_config(runs["straight"])
    fresh = init_carry(config)
    trained = checkpoint.restore_carry(runs["straight"], fresh, step)
    changed = jax.tree.map(lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))),
                           fresh.agent.actor_params, trained.agent.actor_params)
    # Every actor parameter moved, except the goal head's: its loss counts successful episodes only, and this tiny
    # setting (6 policy steps) has none, so only AdamW's weight decay (~1e-9 relative per update) touches it.
    del changed["params"]["goal"]
    assert all(jax.tree.leaves(changed)) and len(jax.tree.leaves(changed)) > 10
    assert int(trained.agent.step) == UPDATES_LONG and int(trained.iteration) == 5
    table = rows(runs["straight"])
    expert_rows = sum(float(r["transitions"]) for r in table if float(r["expert_iteration"]) == 1.0)
    assert int(trained.expert_buffer.size) == min(300, expert_rows)
    assert int(trained.expert_buffer.size) + int(trained.online_buffer.size) > 0


def test_rows_that_act_nan_stay_out_of_the_replay(runs):
    # An actor whose parameters are all NaN acts NaN: the trainer's row filter must keep those rows out of the
    # online buffer (one of them would turn every parameter into NaN at its first update). Without the filter every
    # row gets in. The iteration is the runs' own, already compiled.
    config, _, step = checkpoint.load_config(runs["straight"])
    trainer = loop.trainer_for(run_key(config))
    trained = checkpoint.restore_carry(runs["straight"], init_carry(config), step)
    nan_actor = jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), trained.agent.actor_params)
    before = int(trained.online_buffer.size)
    # An iteration is an expert one with probability expert_ratio, and a policy one may be expert-acted throughout
    # (the expert prefix): draw until the policy acted a row.
    for seed in range(20):
        carry = dataclasses.replace(trained, key=jax.random.PRNGKey(seed),
                                    agent=dataclasses.replace(trained.agent, actor_params=nan_actor))
        kinds = schedule_key(dataclasses.replace(config, seed=seed))
        carry, metrics = trainer.iteration(jax.tree.map(jnp.copy, carry), config.hyper(), kinds)
        added = int(carry.online_buffer.size) - before
        if float(metrics["expert_iteration"]) == 0.0 and added < float(metrics["transitions"]):
            break
    assert float(metrics["expert_iteration"]) == 0.0 and added < float(metrics["transitions"])
    for name, value in carry.online_buffer.data.items():
        if jnp.issubdtype(value.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(value[:int(carry.online_buffer.size)], np.float32))), name


def test_resume_continues_exactly_like_an_uninterrupted_run(runs):
    resumed, straight = rows(runs["interrupted"]), rows(runs["straight"])
    assert len(resumed) == len(straight) == 5
    assert [comparable(r) for r in resumed] == [comparable(r) for r in straight]
    for i in (1, 3, 4):  # iterations 2, 4 (--eval-every 2) and 5 (the end) evaluate in both
        assert resumed[i]["eval/success"] == straight[i]["eval/success"] != ""
    # Same seed twice gives the same metrics (the first three rows were written by separate runs).
    assert [comparable(r) for r in runs["short_rows"]] == [comparable(r) for r in straight[:3]]


def test_a_second_process_with_the_same_seed_writes_the_same_metrics(runs, tmp_path):
    """R1 (docs/reliability.md): the straight run again, in a process of its own. Its evaluations are off (their
    program would cost this test another ~75 s of tracing; they use keys of their own and leave the training
    untouched); every other cell of metrics.csv must be the same text. The wall-clock columns live in timing.csv.
    `experiments/kill_resume.py` compares whole files, evaluations included, between separate processes."""
    out = subprocess.run([sys.executable, "-m", "gatac_jax.train", *TINY, "--updates", str(UPDATES_LONG),
                          "--eval-every", "0", "--out", str(tmp_path / "again")],
                         capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-3000:]
    header = lambda run: (run / "metrics.csv").read_text().splitlines()[0]  # noqa: E731
    assert header(tmp_path / "again") == header(runs["straight"])
    assert [comparable(r) for r in rows(tmp_path / "again")] == [comparable(r) for r in rows(runs["straight"])]
    timing = (tmp_path / "again" / "timing.csv").read_text().splitlines()
    assert timing[0].startswith("iteration,time/") and len(timing) == 1 + 5


def test_another_seed_writes_other_metrics(runs, tmp_path):
    assert train.main(TINY + ["--updates", str(UPDATES_SHORT), "--seed", "1", "--out", str(tmp_path / "s1")]) == 0
    other = [comparable(r) for r in rows(tmp_path / "s1")]
    same_seed = [comparable(r) for r in rows(runs["straight"])[:3]]
    assert len(other) == len(same_seed) == 3
    for a, b in zip(other[1:], same_seed[1:]):  # the losses, success and counts of each trained iteration differ
        assert a["loss/bc"] != b["loss/bc"] and a["loss/critic_loss"] != b["loss/critic_loss"]


def test_resume_refuses_a_changed_config_and_a_fresh_run_refuses_an_existing_folder(runs, capsys):
    run = str(runs["straight"])
    assert train.main(TINY + ["--updates", str(UPDATES_LONG), "--out", run, "--resume", "--q", "1.2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --resume") and "q: 1.5 != 1.2" in err
    assert train.main(TINY + ["--updates", str(UPDATES_LONG), "--out", run]) == 2
    assert "--resume" in capsys.readouterr().err


def test_resume_without_a_checkpoint_is_an_error(tmp_path, capsys):
    assert train.main(TINY + ["--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_evaluate_loads_a_checkpoint_and_prints_the_table(runs, tmp_path, capsys):
    out_json, out_csv = tmp_path / "eval.json", tmp_path / "eval.csv"
    code = evaluate.main(["--checkpoint", str(runs["straight"]), str(runs["interrupted"]), "--episodes", "1",
                          "--seeds", "2", "--json", str(out_json), "--csv", str(out_csv)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "| object | straight | interrupted |" in printed and "003_cracker_box_proxy" in printed
    result = json.loads(out_json.read_text())["checkpoints"]
    assert set(result) == {"straight", "interrupted"}
    for one in result.values():
        assert len(one["objects"]) == 9
        assert all(0.0 <= o["success"] <= 1.0 and o["std"] >= 0.0 and o["episodes"] == 2
                   for o in one["objects"].values())
    # Identical parameters (the resumed run equals the straight one) give identical evaluations.
    assert result["straight"]["objects"] == result["interrupted"]["objects"]
    with out_csv.open() as f:
        table = list(csv.reader(f))
    assert table[0][:3] == ["object", "straight success", "straight std"] and len(table) == 11


def test_evaluate_actor_target_runs_the_polyak_average(runs, monkeypatch):
    """--actor target hands the evaluator the checkpoint's actor_target, which differs from the trained actor."""
    config, _, step = checkpoint.load_config(runs["straight"], None)
    agent = checkpoint.restore_carry(runs["straight"], init_carry(config), step).agent
    seen = []

    class Recorder:
        names = ["a", "b"]

        def run(self, params, episodes, seed):
            seen.append(params)
            return {"success": np.zeros(2)}

    monkeypatch.setattr(evaluation, "evaluator_for", lambda config, objects: Recorder())
    for actor in ("online", "target"):
        assert evaluate.evaluate_run(runs["straight"], None, (), 1, 1, None, actor)["actor"] == actor
    online, target = (jax.tree.leaves(p) for p in seen)
    assert all(np.array_equal(a, b) for a, b in zip(online, jax.tree.leaves(agent.actor_params)))
    assert all(np.array_equal(a, b) for a, b in zip(target, jax.tree.leaves(agent.actor_target)))
    assert not all(np.array_equal(a, b) for a, b in zip(online, target))


def test_evaluate_actor_average_needs_a_run_that_keeps_one(runs, capsys):
    assert evaluate.main(["--checkpoint", str(runs["straight"]), "--actor", "average"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "--actor-average-from" in err and len(err.splitlines()) == 1


def test_evaluate_rejects_a_folder_without_checkpoints(tmp_path, capsys):
    assert evaluate.main(["--checkpoint", str(tmp_path)]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_a_run_that_turns_non_finite_stops_before_saving_it(tmp_path, capsys):
    # An entropy weight of 1e38 overflows the soft target at the first update (alpha is traced: the same program).
    run = tmp_path / "diverged"
    assert train.main(TINY + ["--updates", str(UPDATES_SHORT), "--alpha", "1e38", "--out", str(run)]) == 1
    err = capsys.readouterr().err
    assert "error: iteration 2 turned non-finite" in err and "the last checkpoint is none" in err
    assert not (run / "checkpoints").exists() or checkpoint.latest_step(run) is None
    assert len(rows(run)) == 1  # the warm-up iteration's row; the non-finite one is not written


def test_evaluate_handover_prints_table_2_and_writes_it(runs, tmp_path, capsys):
    """`evaluate --benchmark handover --expert`: the trained checkpoint acts in the handover scene unchanged, beside
    the expert's reference column; 9 scenes per seed (one per YCB proxy) in batches of 4, so the last batch's extra
    envs are dropped. The default hold variant: its program is also the periodic evaluation of the fine-tuning test
    below, which then finds it in the persistent cache."""
    out_json, out_md, out_csv = tmp_path / "t2.json", tmp_path / "t2.md", tmp_path / "t2.csv"
    argv = ["--benchmark", "handover", "--checkpoint", str(runs["straight"]), "--episodes", "1", "--seeds", "2",
            "--expert", "--json", str(out_json), "--markdown", str(out_md),
            "--csv", str(out_csv)]
    assert evaluate.main(argv) == 0
    printed = capsys.readouterr().out
    assert "Handover (hold, points: view) on ycb: 1 scenes x 2 seeds" in printed
    assert "failure: hand contact (%)" in printed
    results = json.loads(out_json.read_text())["checkpoints"]
    assert list(results) == ["expert", "straight"]
    expert = results["expert"]
    assert expert["algo"] == "expert" and expert["seconds_per_episode"] > 0.0 and len(expert["seeds"]) == 2
    assert all(row["episodes"] == 9 for row in expert["seeds"])
    result = results["straight"]
    assert result["seconds_per_episode"] == 0.0
    assert result["variant"] == "hold" and len(result["seeds"]) == 2
    assert set(result["metrics"]) == {key for key, _, _ in handover_eval.METRICS}
    for row in result["seeds"]:
        assert row["episodes"] == 9  # the last batch's 3 extra envs are not counted
        rates = [row[k] for k in ("success", "hand_contact", "drop", "timeout")]
        assert all(0.0 <= r <= 1.0 for r in rates)
        # Every episode ended by a success or a failure (flags can coincide), in multiples of 1/9.
        assert sum(rates) >= 1.0 - 1e-9
        assert all(abs(9 * r - round(9 * r)) < 1e-6 for r in rates)
    assert len(result["objects"]) == 9 and {o["episodes"] for o in result["objects"].values()} == {2}
    lines = out_md.read_text().splitlines()
    assert len(lines) == 2 + len(handover_eval.METRICS) and "| expert | straight |" in lines[0]
    assert len(out_csv.read_text().splitlines()) == 1 + len(handover_eval.METRICS)


def test_fine_tuning_in_the_handover_scene_starts_from_the_runs_networks(runs, tmp_path):
    """`--scene handover --init-from RUN`: the handover scene's episodes with its expert, the run's networks and
    targets as the start (fresh optimiser states and update count), and the periodic evaluation on the handover."""
    out = tmp_path / "handover"
    argv = TINY + ["--scene", "handover", "--init-from", str(runs["straight"]), "--updates", "4",
                   "--checkpoint-every", "1", "--out", str(out)]
    assert train.main(argv) == 0
    table = rows(out)
    assert [int(r["iteration"]) for r in table] == [1, 2] and all(float(r["transitions"]) > 0 for r in table)
    assert table[-1]["eval/success"] != ""
    source_config, _, source_step = checkpoint.load_config(runs["straight"])
    source = checkpoint.restore_carry(runs["straight"], init_carry(source_config), source_step)
    config, _, _ = checkpoint.load_config(out)
    assert config.scene == "handover" and config.init_from == str(runs["straight"])
    trainer = loop.trainer_for(run_key(config))  # the run's own, still cached
    assert isinstance(trainer.env, HandoverEnv) and isinstance(trainer.expert, HandoverExpert)
    assert isinstance(trainer.evaluator, handover_eval.HandoverEvaluator)
    names = ("actor_params", "critic_params", "actor_target", "critic_target")
    same = lambda a, b: all(jax.tree.leaves(jax.tree.map(np.array_equal, a, b)))  # noqa: E731
    warm_up = checkpoint.restore_carry(out, init_carry(config), 1)  # the expert-only first iteration: no update
    assert all(same(getattr(warm_up.agent, n), getattr(source.agent, n)) for n in names)
    assert int(warm_up.agent.step) == 0 and int(warm_up.expert_buffer.size) > 0
    assert int(warm_up.online_buffer.size) == 0
    tuned = checkpoint.restore_carry(out, init_carry(config), 2)
    assert int(tuned.agent.step) == 4 and not same(tuned.agent.actor_params, source.agent.actor_params)


def test_init_from_needs_a_run_with_a_checkpoint_and_networks_of_the_same_shapes(runs, tmp_path, capsys):
    assert train.main(TINY + ["--init-from", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "error: --init-from: no checkpoint in" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    _, other, _ = train.parse_args(TINY + ["--no-goal-conditioned", "--dense-radius", "0"])
    with pytest.raises(checkpoint.CheckpointError, match="other layers or shapes"):
        loop.with_networks_of(init_carry(other), runs["straight"])
