"""The metrics log of a resumed run: rows after the checkpoint it resumes from are dropped and written again."""

import csv

from gatac_jax.training.logs import MetricsLog


def _write(run_dir, iterations, value, resume_after=None):
    log = MetricsLog(run_dir, resume_after=resume_after)
    for it in iterations:
        log.write(it, {"loss/bc": value + it, "success": 0.5})
    log.close()


def _table(run_dir):
    with (run_dir / "metrics.csv").open() as f:
        return [(int(r["iteration"]), float(r["loss/bc"])) for r in csv.DictReader(f)]


def test_a_resumed_log_drops_the_rows_after_its_checkpoint(tmp_path):
    # A run wrote iterations 1-5 and was killed after its checkpoint of iteration 3; the resumed run writes 4 and 5
    # again (other values here, to tell the rows apart).
    _write(tmp_path, range(1, 6), 0.0)
    _write(tmp_path, (4, 5), 100.0, resume_after=3)
    assert _table(tmp_path) == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 104.0), (5, 105.0)]
    with (tmp_path / "metrics.csv").open() as f:
        header = f.readline().strip().split(",")
    assert header[:3] == ["iteration", "loss/bc", "success"] and "eval/success" in header


def test_a_fresh_log_starts_a_new_table(tmp_path):
    _write(tmp_path, range(1, 4), 0.0)
    _write(tmp_path, (1,), 50.0)
    assert _table(tmp_path) == [(1, 51.0)]
