"""The handover results from synthetic episode outcomes (no env, no compile): the success per object, and the
files: a seed or a checkpoint with no success has no time to average, which the JSON writes as null (strict JSON
has no NaN), the CSV as an empty cell and the markdown as "-"."""

import csv
import json
import types

import numpy as np
import pytest

from gatac_jax import evaluate
from gatac_jax.training import handover_eval

TIMES = ("exec", "plan", "total")


def _outcome(success):
    """`HandoverEvaluator.run`'s fields for episodes (E,) with these successes; the failures are timeouts."""
    success = np.asarray(success, bool)
    return {"success": success, "hand_contact": np.zeros_like(success), "drop": np.zeros_like(success),
            "timeout": ~success, "exec_time": np.full(success.shape, 4.0, np.float32),
            "steps": np.full(success.shape, 20), "object": np.arange(success.size) % 2}


def _result(per_seed_success):
    seeds = [handover_eval.summarise(_outcome(s), seconds_per_action=0.01) for s in per_seed_success]
    return {"metrics": handover_eval.metrics_over_seeds(seeds), "seeds": seeds}


def _strict(text):
    def reject(name):
        raise ValueError(f"{name} is not JSON")
    return json.loads(text, parse_constant=reject)


def test_a_time_with_no_success_is_null_in_the_json_empty_in_the_csv_and_a_dash_in_markdown(tmp_path):
    # "failed": no success under either seed, so no time at all; "mixed": a success under the second seed only.
    results = {"failed": _result([[0, 0], [0, 0]]), "mixed": _result([[0, 0], [1, 0]])}
    assert np.isnan(results["failed"]["metrics"]["exec"]["mean"])  # NaN inside, for the tables' test
    args = types.SimpleNamespace(json=tmp_path / "t2.json", csv=tmp_path / "t2.csv", markdown=tmp_path / "t2.md",
                                 variant="hold", points="view", objects="synthetic", episodes=2, seeds=2)
    evaluate.write_handover(args, results)
    text = args.json.read_text()
    assert "NaN" not in text and "Infinity" not in text
    written = _strict(text)["checkpoints"]
    for key in TIMES:
        assert written["failed"]["metrics"][key] == {"mean": None, "std": None}
        assert all(row[key] is None for row in written["failed"]["seeds"])
        assert written["mixed"]["seeds"][0][key] is None and written["mixed"]["seeds"][1][key] is not None
    assert written["mixed"]["metrics"]["exec"] == {"mean": pytest.approx(4.0), "std": 0.0}  # the one seed's
    assert written["mixed"]["metrics"]["plan"]["mean"] == pytest.approx(0.2)  # 20 steps x 0.01 s
    assert written["failed"]["metrics"]["success"] == {"mean": 0.0, "std": 0.0}  # a rate is 0, not null
    rows = {row[0]: row[1:] for row in csv.reader(args.csv.open())}
    assert rows["mean accumulated time: exec (s)"] == ["", "", "4.0000", "0.0000"]
    assert rows["success rate (%)"][:2] == ["0.0000", "0.0000"]
    exec_line = next(line for line in args.markdown.read_text().splitlines() if "time: exec" in line)
    assert exec_line == "| mean accumulated time: exec (s) | - | 4.00 ± 0.00 |"


def test_json_text_writes_every_non_finite_float_as_null_and_keeps_the_rest():
    payload = {"a": [1.0, float("inf"), (2, float("-inf"))], "b": {"c": float("nan"), "d": "text", "e": None}}
    assert _strict(evaluate.json_text(payload)) == {"a": [1.0, None, [2, None]], "b": {"c": None, "d": "text",
                                                                                         "e": None}}


def test_object_success_is_each_objects_share_of_its_own_episodes():
    out = {"success": np.array([1, 0, 1, 1, 0, 0, 1]), "object": np.array([0, 1, 2, 0, 1, 2, 0])}
    np.testing.assert_allclose(handover_eval.object_success(out, 3), [1.0, 0.0, 0.5])
