"""The report figures: the learning curve's panels (training/logs.py) and evaluate's per-object bar chart with 95 %
intervals (training/evaluation.py, `evaluate --plot`)."""

import numpy as np
import pytest

from gatac_jax.training import logs
from gatac_jax.training.evaluation import plot_success, success_figure, wilson_interval


def _metrics_csv(run_dir, iterations=12):
    """A metrics.csv as MetricsLog writes it: two warm-up expert iterations without losses, then alternating
    expert and policy iterations, evaluations every 4."""
    log = logs.MetricsLog(run_dir)
    for it in range(1, iterations + 1):
        warm = it <= 2
        row = {"expert_iteration": float(warm or it % 2), "success": 0.9 if it % 2 else 0.1 * it / 4,
               "updates_done": 0.0 if warm else 100.0 * (it - 2), "loss/critic_loss": 0.0 if warm else 1 / it,
               "loss/td": 0.0 if warm else 0.5 / it, "loss/actor_loss": 0.0 if warm else 0.2,
               "loss/bc": 0.0 if warm else 0.1, "loss/rl": 0.0 if warm else -0.3,
               "loss/log_std": 0.0 if warm else -2.0 - 0.01 * it, "loss/actor_aux": 0.0 if warm else 0.3 / it}
        if it % 4 == 0:
            row.update({"eval/success": 0.05 * it, "eval/std": 0.02})
        log.write(it, row)
    log.close()
    return run_dir / "metrics.csv"


def test_the_learning_curve_has_panels_for_losses_log_std_goal_error_and_policy_success(tmp_path):
    import csv

    import matplotlib.pyplot as plt

    path = _metrics_csv(tmp_path)
    with path.open() as f:
        fig = logs.learning_curve_figure(list(csv.DictReader(f)), "test")
    try:
        titles = {ax.get_title(): ax for ax in fig.axes}
        assert set(titles) == {"success", "policy-iteration success", "critic losses", "actor losses", "log-std",
                               "goal error"}
        # Every panel draws its curves; the loss panels skip the warm-up iterations, whose losses are zeros.
        labels = {name: [line.get_label() for line in ax.lines] for name, ax in titles.items()}
        assert labels["critic losses"] == ["critic", "TD"]  # critic_aux is not in this run's CSV
        assert labels["actor losses"] == ["actor", "BC", "RL (-Q)"]
        log_std = titles["log-std"].lines[0].get_ydata()
        assert len(log_std) == 10 and np.all(np.asarray(log_std) < -2)
        goal = titles["goal error"].lines[0]
        np.testing.assert_allclose(goal.get_ydata(), 0.3 / np.arange(3, 13))
        # Policy iterations alone (the even ones past warm-up), their running mean and the evaluations.
        policy = titles["policy-iteration success"]
        assert [line.get_label() for line in policy.lines] == ["policy iterations", "running mean of 5", "eval"]
        np.testing.assert_allclose(policy.lines[0].get_ydata(), [0.1 * it / 4 for it in (4, 6, 8, 10, 12)])
        np.testing.assert_allclose(policy.lines[1].get_ydata(), np.cumsum(policy.lines[0].get_ydata())
                                   / np.arange(1, 6))
        np.testing.assert_allclose(policy.lines[2].get_ydata(), [0.2, 0.4, 0.6])
    finally:
        plt.close(fig)
    png = tmp_path / "learning_curve.png"
    assert logs.plot_learning_curve(path, png, "test") and png.stat().st_size > 20_000


def test_wilson_intervals_hold_the_rate_and_stay_in_bounds():
    rate = np.array([0.0, 0.5, 1.0, 0.9])
    low, high = wilson_interval(rate, np.array([30, 30, 30, 1000]))
    assert np.all((0 <= low) & (low <= rate) & (rate <= high) & (high <= 1))
    assert high[0] > 0.05 and low[2] < 0.95  # not empty at 0 % and 100 %
    # 15 of 30: the textbook Wilson interval, 0.332-0.668; 900 of 1000 is much narrower.
    np.testing.assert_allclose([low[1], high[1]], [0.3315, 0.6685], atol=1e-3)
    assert high[3] - low[3] < 0.04


def _result(rates, episodes=90):
    objects = {f"obj{i}": {"success": r, "std": 0.05, "episodes": episodes} for i, r in enumerate(rates)}
    return {"objects": objects, "overall": float(np.mean(rates)), "overall_std": 0.02}


@pytest.mark.parametrize("runs", [1, 2])
def test_the_bar_chart_has_a_bar_and_an_interval_per_object_and_run(tmp_path, runs):
    import matplotlib.pyplot as plt

    results = {f"run{j}": _result([0.2 + 0.1 * j, 0.9, 0.0, 1.0]) for j in range(runs)}
    fig = success_figure(results, "test")
    try:
        (ax,) = fig.axes
        assert len(ax.patches) == 5 * runs  # 4 objects and the mean, per run
        assert [t.get_text() for t in ax.get_xticklabels()] == ["obj0", "obj1", "obj2", "obj3", "mean"]
        heights = [p.get_height() for p in ax.patches[:5]]
        np.testing.assert_allclose(heights, [0.2, 0.9, 0.0, 1.0, 0.525])
        # One error bar (a line collection of 5 segments) per run, each around its bar, none empty.
        bars = [c for c in ax.collections if len(c.get_segments()) == 5]
        assert len(bars) == runs
        for segment, h in zip(bars[0].get_segments(), heights):
            assert segment[0][1] <= h <= segment[1][1] and segment[1][1] - segment[0][1] > 0.01
    finally:
        plt.close(fig)
    png = tmp_path / "success.png"
    plot_success(results, png, "test")
    assert png.stat().st_size > 10_000


def test_evaluate_writes_its_bar_chart_beside_its_json_or_where_plot_says(tmp_path, monkeypatch, capsys):
    import jax.numpy as jnp

    from gatac_jax import evaluate
    from gatac_jax.training import checkpoint
    from gatac_jax.training.config import with_preset

    run = tmp_path / "run"
    checkpoint.save(run, 10, {"a": jnp.zeros(2)}, with_preset("cpu"), {"iteration": 10})  # only its config is read
    names = [f"obj{i}" for i in range(9)]
    fake = _result([0.1 * i for i in range(9)], episodes=90)
    fake["objects"] = dict(zip(names, fake["objects"].values()))
    monkeypatch.setattr(evaluate, "evaluate_run", lambda *args: fake)
    assert evaluate.main(["--checkpoint", str(run), "--json", str(tmp_path / "table.json")]) == 0
    assert (tmp_path / "table.png").stat().st_size > 10_000
    assert evaluate.main(["--checkpoint", str(run), "--plot", str(tmp_path / "bars.png")]) == 0
    assert (tmp_path / "bars.png").stat().st_size > 10_000
    assert "bar chart: " in capsys.readouterr().out
