"""Table 1 from synthetic member results (no JAX, no training): grouping, column order, mean ± Student-t 95 % CI
over training seeds, and the Markdown, CSV, JSON and PNG outputs."""

import csv
import json
import math

import numpy as np
import pytest

from gatac_jax.training import table1

OBJECTS = ("mug", "bottle", "box")
# Two-sided 95 % Student t quantiles from the standard t table: t_{0.975, 2} and t_{0.975, 1}.
T_2DOF, T_1DOF = 4.303, 12.706


def _member(algo, q, seed, successes):
    successes = dict(zip(OBJECTS, successes))
    return {"objects": {n: {"success": s, "std": 0.01, "episodes": 40} for n, s in successes.items()},
            "overall": float(np.mean(list(successes.values()))), "overall_std": 0.02, "algo": algo, "q": q,
            "seed": seed, "checkpoint": f"runs/{algo}_q{q}_s{seed}", "step": 100}


# Per agent, per seed: success on (mug, bottle, box).
SUCCESS = {
    ("tac", 1.0): {0: (0.50, 0.60, 0.40), 1: (0.55, 0.70, 0.45), 2: (0.60, 0.50, 0.35)},
    ("tac", 2.0): {0: (0.70, 0.80, 0.60), 1: (0.75, 0.85, 0.50), 2: (0.65, 0.90, 0.40)},
    ("ddpg", 2.0): {0: (0.30, 0.40, 0.20), 1: (0.35, 0.45, 0.30)},  # q is ignored for ddpg and bc
    ("bc", 1.0): {0: (0.20, 0.25, 0.10)},
}


def _results():
    members = [_member(algo, q, seed, s) for (algo, q), per_seed in SUCCESS.items() for seed, s in per_seed.items()]
    # An order unlike the table's (bc first, q=2 before q=1, seeds reversed): the order must come from summarise.
    return members[::-1]


def _ci(values, t):
    x = np.array(values)
    return t * math.sqrt(((x - x.mean()) ** 2).sum() / (len(x) - 1)) / math.sqrt(len(x))


@pytest.fixture(scope="module")
def summary():
    return table1.summarise(_results())


def test_labels():
    assert table1.agent_label("tac", 1.5) == "GA-TAC q=1.5"
    assert table1.agent_label("tac", 2.0) == "GA-TAC q=2"
    assert table1.agent_label("ddpg", 2.0) == "GA-DDPG"
    assert table1.agent_label("bc", 0.0) == "BC"
    with pytest.raises(ValueError, match="unknown algo"):
        table1.agent_label("sac", 1.0)


def test_agents_are_ordered_tac_by_q_then_ddpg_then_bc(summary):
    assert [a["label"] for a in summary["agents"]] == ["GA-TAC q=1", "GA-TAC q=2", "GA-DDPG", "BC"]
    assert [a["q"] for a in summary["agents"]] == [1.0, 2.0, None, None]
    assert [a["seeds"] for a in summary["agents"]] == [[0, 1, 2], [0, 1, 2], [0, 1], [0]]
    assert [a["n"] for a in summary["agents"]] == [3, 3, 2, 1]
    assert summary["objects"] == list(OBJECTS)


def test_means_and_half_widths_over_seeds(summary):
    for agent, (key, t) in zip(summary["agents"], ((("tac", 1.0), T_2DOF), (("tac", 2.0), T_2DOF),
                                                   (("ddpg", 2.0), T_1DOF))):
        per_seed = SUCCESS[key]
        for i, name in enumerate(OBJECTS):
            values = [per_seed[s][i] for s in sorted(per_seed)]
            assert agent["rows"][name]["mean"] == pytest.approx(np.mean(values), abs=1e-12)
            # 3-decimal t table values: equal to within their rounding
            assert agent["rows"][name]["ci95"] == pytest.approx(_ci(values, t), rel=2e-4)
        overall = [float(np.mean(per_seed[s])) for s in sorted(per_seed)]
        assert agent["per_seed_overall"] == pytest.approx(overall, abs=1e-12)
        assert agent["rows"]["mean"]["mean"] == pytest.approx(np.mean(overall), abs=1e-12)
        assert agent["rows"]["mean"]["ci95"] == pytest.approx(_ci(overall, t), rel=2e-4)


def test_one_seed_has_no_interval(summary):
    bc = summary["agents"][-1]
    assert bc["per_seed_overall"] == pytest.approx([np.mean(SUCCESS[("bc", 1.0)][0])])
    for row in list(OBJECTS) + ["mean"]:
        assert bc["rows"][row]["ci95"] is None
    assert bc["rows"]["mug"]["mean"] == pytest.approx(0.20)


def test_markdown(summary):
    text = table1.markdown(summary)
    lines = text.splitlines()
    assert lines[0] == "| object | GA-TAC q=1 | GA-TAC q=2 | GA-DDPG | BC |"
    mug = [0.50, 0.55, 0.60]
    cell = f"{np.mean(mug):.3f} ± {_ci(mug, T_2DOF):.3f}"
    assert cell == "0.550 ± 0.124"
    mug_row = next(line for line in lines if line.startswith("| mug |"))
    assert mug_row.split(" | ")[1] == cell
    assert mug_row.endswith("| 0.200 |")  # BC: one seed, mean only
    table_rows = [line for line in lines if line.startswith("| ")]
    assert [r.split(" | ")[0] for r in table_rows[2:]] == ["| mug", "| bottle", "| box", "| mean"]
    assert "mean ± 95 % CI over N training seeds (Student t)" in text
    assert "GA-TAC q=1: N=3" in text and "GA-DDPG: N=2" in text and "BC: N=1" in text


def test_csv(summary, tmp_path):
    path = tmp_path / "t.csv"
    table1.write_csv(summary, path)
    with path.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["object", "GA-TAC q=1 mean", "GA-TAC q=1 ci95", "GA-TAC q=2 mean", "GA-TAC q=2 ci95",
                       "GA-DDPG mean", "GA-DDPG ci95", "BC mean", "BC ci95"]
    assert [r[0] for r in rows[1:]] == ["mug", "bottle", "box", "mean"]
    bottle = rows[2]
    ddpg_bottle = [0.40, 0.45]
    assert float(bottle[5]) == pytest.approx(np.mean(ddpg_bottle))
    assert float(bottle[6]) == pytest.approx(_ci(ddpg_bottle, T_1DOF), rel=2e-4)
    assert float(bottle[7]) == pytest.approx(0.25) and bottle[8] == ""


def test_write_all(tmp_path):
    out = tmp_path / "table"
    summary = table1.write_all(_results(), out)
    assert sorted(p.name for p in out.iterdir()) == ["success_vs_q.png", "table1.csv", "table1.json", "table1.md"]
    assert not list(out.glob("*.tmp"))
    assert json.loads((out / "table1.json").read_text()) == summary
    assert (out / "table1.md").read_text() == table1.markdown(summary)
    assert (out / "success_vs_q.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "success_vs_q.png").stat().st_size > 1000


def test_no_tac_agent_plots_nothing(tmp_path):
    summary = table1.summarise([m for m in _results() if m["algo"] != "tac"])
    assert not table1.plot_success_vs_q(summary, tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()


def test_mismatched_objects_raise():
    results = _results()
    del results[2]["objects"]["box"]
    with pytest.raises(ValueError, match="different objects"):
        table1.summarise(results)
    results = _results()
    # An extra object on a later member (the first one is the reference): it has every object the first has.
    results[3]["objects"]["can"] = {"success": 0.5, "std": 0.0, "episodes": 40}
    with pytest.raises(ValueError, match="different objects"):
        table1.summarise(results)


def test_a_seed_twice_raises():
    results = _results() + [_member("ddpg", 2.0, 1, (0.1, 0.1, 0.1))]
    with pytest.raises(ValueError, match="more than once"):
        table1.summarise(results)
