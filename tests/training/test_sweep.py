"""`python -m gatac_jax.sweep` on the tiny configuration of test_training: a population of 4 GA-TAC members
(q x seed) in one compiled program. Member i equals the solo run with its seed, q and schedule seed, cell for cell of
metrics.csv; the members share the kind of every iteration; the sweep writes per-member runs that evaluate and
resume loads, and Table 1."""

import csv
import json

import jax
import numpy as np
import pytest

from gatac_jax import sweep, train
from gatac_jax.objects import library
from gatac_jax.training import checkpoint, evaluation, loop
from gatac_jax.training.logs import MetricsLog
from gatac_jax.training.trainer import init_carry

from tests.training.test_training import TINY, UPDATES_SHORT

# The schedule draws expert, policy, policy for the 3 iterations, so that members whose own seeds drew other kinds
# would show it (seeds 0 and 1 draw the same three: expert, expert, policy). Members keep the average of their
# actors from iteration 2 (`--actor-average-from`), so that these runs test it too.
SCHEDULE_SEED = 2
KINDS = [1.0, 0.0, 0.0]
AVERAGE = ["--actor-average-from", "2"]
POPULATION = ["--algo", "tac", "--q", "1.2,2.0", "--seeds", "0,1", "--vectorise", "no", "--updates",
              str(UPDATES_SHORT), "--table-episodes", "1", "--table-seeds", "1",
              "--schedule-seed", str(SCHEDULE_SEED)] + AVERAGE


def text(path):
    return path.read_text().splitlines()


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    assert sweep.main(TINY + POPULATION + ["--out", str(out)]) == 0
    return out


def test_a_member_equals_the_solo_run_with_its_seed_q_and_schedule(swept, tmp_path):
    # Member (q 2.0, seed 1) of the population, against train with the same values: the whole metrics.csv, the
    # evaluations included, is the same text.
    solo = tmp_path / "solo"
    assert train.main(TINY + ["--updates", str(UPDATES_SHORT), "--q", "2.0", "--seed", "1", "--schedule-seed",
                              str(SCHEDULE_SEED), "--out", str(solo)] + AVERAGE) == 0
    member = swept / "tac-q2-seed1"
    assert text(member / "metrics.csv") == text(solo / "metrics.csv")
    assert json.loads((member / "config.json").read_text()) == json.loads((solo / "config.json").read_text())


def test_members_share_the_iteration_kinds_and_differ_in_what_they_learn(swept):
    names = ["tac-q1.2-seed0", "tac-q1.2-seed1", "tac-q2-seed0", "tac-q2-seed1"]
    tables = {}
    for name in names:
        with (swept / name / "metrics.csv").open() as f:
            tables[name] = list(csv.DictReader(f))
    kinds = {name: [float(r["expert_iteration"]) for r in rows] for name, rows in tables.items()}
    assert all(k == KINDS for k in kinds.values()), kinds
    # Different seeds or q: different losses in every trained iteration.
    for a in names:
        for b in names:
            if a < b:
                assert all(ra["loss/actor_loss"] != rb["loss/actor_loss"]
                           for ra, rb in zip(tables[a][1:], tables[b][1:])), (a, b)
    for name in names:
        config, _, step = checkpoint.load_config(swept / name)
        assert step == 3 and config.schedule_seed == SCHEDULE_SEED
        assert (config.q, config.seed) == ({"1.2": 1.2, "2": 2.0}[name.split("-")[1][1:]], int(name[-1]))


def test_a_member_keeps_the_uniform_average_of_its_actor_over_the_iterations_from_the_start(swept):
    # Checkpoints 2 and 3 (--checkpoint-every 2, and the end): from iteration 2 on, the average is the online actor
    # at iteration 2, then the mean of the actors at iterations 2 and 3.
    run = swept / "tac-q2-seed1"
    config, _, _ = checkpoint.load_config(run)
    at = {step: checkpoint.restore_carry(run, init_carry(config), step) for step in (2, 3)}
    for average, online in zip(jax.tree.leaves(at[2].actor_average), jax.tree.leaves(at[2].agent.actor_params)):
        np.testing.assert_allclose(average, online, rtol=1e-5, atol=1e-9)  # a + (p - a) / 1: p up to rounding
    leaves = zip(jax.tree.leaves(at[3].actor_average), jax.tree.leaves(at[2].agent.actor_params),
                 jax.tree.leaves(at[3].agent.actor_params))
    changed = 0
    for average, first, second in leaves:
        np.testing.assert_allclose(average, (first + second) / 2, rtol=1e-5, atol=1e-7)
        changed += not np.array_equal(first, second)
    assert changed > 0  # the two actors differ, so the average is neither of them
    result = evaluation.evaluate_run(run, None, library.object_set("ycb", None), 1, 1, None, "average")
    assert result["actor"] == "average" and 0.0 <= result["overall"] <= 1.0


def test_the_sweep_writes_table1(swept):
    summary = json.loads((swept / "table1.json").read_text())
    assert [a["label"] for a in summary["agents"]] == ["GA-TAC q=1.2", "GA-TAC q=2"]
    assert all(a["seeds"] == [0, 1] for a in summary["agents"])
    assert len(summary["objects"]) == 9
    for agent in summary["agents"]:
        per_member = [json.loads((swept / f"tac-q{agent['q']:g}-seed{s}" / "table_eval.json").read_text())["overall"]
                      for s in (0, 1)]
        assert agent["rows"]["mean"]["mean"] == pytest.approx(np.mean(per_member))
    assert "GA-TAC q=1.2" in (swept / "table1.md").read_text()
    assert (swept / "table1.csv").exists() and (swept / "success_vs_q.png").stat().st_size > 1000


def test_resume_of_a_finished_sweep_does_nothing_new_and_a_changed_one_is_refused(swept, capsys, monkeypatch):
    before = {p: p.stat().st_mtime_ns for p in swept.rglob("table_eval.json")}

    def no_trainer(config):
        raise AssertionError("a finished population builds no trainer")

    with monkeypatch.context() as m:  # only the table is written: no env, expert or compile
        m.setattr(loop, "trainer_for", no_trainer)
        assert sweep.main(TINY + POPULATION + ["--out", str(swept), "--resume"]) == 0
    assert {p: p.stat().st_mtime_ns for p in swept.rglob("table_eval.json")} == before  # kept, not evaluated again
    capsys.readouterr()
    assert sweep.main(TINY + POPULATION + ["--out", str(swept), "--resume", "--lam", "0.5"]) == 2
    assert "lam: 0.9 != 0.5" in capsys.readouterr().err
    assert sweep.main(TINY + POPULATION + ["--out", str(swept)]) == 2
    assert "--resume" in capsys.readouterr().err


@pytest.mark.parametrize("bad, message", [(["--algo", "tac,sac"], "--algo"), (["--q", "1.5,x"], "--q"),
                                          (["--seeds", "0,0"], "--seeds"), (["--schedule-seed", "none"], "schedule"),
                                          (["--table-num-envs", "0"], "--table-num-envs must be >= 1"),
                                          (["--scene", "handover"], "--scene handover is not for the sweep")])
def test_bad_sweep_options_are_one_error_line(bad, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        sweep.main(TINY + POPULATION + bad + ["--out", str(tmp_path / "bad")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "error:" in err
    assert not (tmp_path / "bad").exists()


def test_a_bad_table_object_set_fails_before_any_training(tmp_path, capsys):
    assert sweep.main(TINY + POPULATION + ["--table-objects", "ycbb", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: objects 'ycbb'") and not (tmp_path / "bad").exists()


@pytest.fixture(scope="module")
def vmapped(tmp_path_factory):
    """The population of `swept` as one vmapped batch, 4 iterations (the warm-up and 3 with 4 updates each), run with
    `--profile`: (the sweep's folder, the events in order: ("row", iteration) for each member's metrics row,
    ("start", folder) and ("stop",) for the profiler's calls). The profiler itself is a recorder here: a real CPU
    trace of one iteration of this tiny population took 290 MB (every XLA thunk is an event); a real trace ran on
    a GPU (docs/benchmarks.md, "where a population iteration's time goes")."""
    out, trace = tmp_path_factory.mktemp("vmapped"), tmp_path_factory.mktemp("trace")
    events = []
    write = MetricsLog.write

    def recorded_write(self, iteration, metrics):
        events.append(("row", iteration))
        write(self, iteration, metrics)

    with pytest.MonkeyPatch.context() as m:
        m.setattr(MetricsLog, "write", recorded_write)
        m.setattr(jax.profiler, "start_trace", lambda folder, **kw: events.append(("start", folder, kw)))
        m.setattr(jax.profiler, "stop_trace", lambda: events.append(("stop",)))
        assert sweep.main(TINY + ["--algo", "tac", "--q", "1.2,2.0", "--seeds", "0,1", "--vectorise", "yes",
                                  "--updates", "12", "--eval-every", "0", "--no-table", "--schedule-seed",
                                  str(SCHEDULE_SEED), "--profile", str(trace), "--out", str(out)] + AVERAGE) == 0
    return out, trace, events


def test_the_vmapped_population_matches_the_solo_runs_to_float_rounding(swept, vmapped):
    # vmap batches reductions and matrix products, so its float rounding differs from a solo run's. Over the warm-up
    # iteration (rollouts only) and one with 4 updates, its members stay within 1 % of the members run in turn,
    # which are their solo runs (above; measured: 0.17 % at most, the actor's gradient norm); members swapped or
    # mixed would differ by far more (their q, 1.2 and 2.0, and seeds differ). The folders are written as in turn.
    out = vmapped[0]
    for name in ("tac-q1.2-seed0", "tac-q1.2-seed1", "tac-q2-seed0", "tac-q2-seed1"):
        with (out / name / "metrics.csv").open() as f:
            vmapped_rows = list(csv.DictReader(f))
        with (swept / name / "metrics.csv").open() as f:
            in_turn = list(csv.DictReader(f))[:2]
        assert len(vmapped_rows) == 4 and checkpoint.latest_step(out / name) == 4
        for a, b in zip(vmapped_rows[:2], in_turn):
            for column, value in a.items():
                if not column.startswith("eval/"):
                    np.testing.assert_allclose(float(value), float(b[column]), rtol=1e-2, atol=1e-6,
                                               err_msg=f"{name} {column}")


def test_profile_traces_the_third_and_fourth_population_iterations(vmapped):
    # Each of the 4 members writes its row of an iteration after the iteration ran: the trace starts after the
    # rows of iterations 1 and 2 and stops before those of iteration 4, so it holds iterations 3 and 4 and nothing
    # else; with the Perfetto JSON that trace_summary.py reads.
    _, trace, events = vmapped
    rows = {i: [("row", i)] * 4 for i in (1, 2, 3, 4)}
    assert events == rows[1] + rows[2] + [("start", str(trace), {"create_perfetto_trace": True})] + rows[3] \
        + [("stop",)] + rows[4]
