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


def test_a_resumed_log_keeps_its_rows_on_disk_before_its_first_new_row(tmp_path):
    # A resumed run may spend minutes (an evaluation's compile) before its first new row; a kill -9 in that window
    # must not lose the rows it kept (docs/reliability.md, R2: rewriting the file in place lost all of them).
    _write(tmp_path, range(1, 6), 0.0)
    log = MetricsLog(tmp_path, resume_after=3)  # not written to, not closed: as a killed process leaves it
    assert _table(tmp_path) == [(1, 1.0), (2, 2.0), (3, 3.0)]
    assert not (tmp_path / "metrics.csv.tmp").exists()
    log.write(4, {"loss/bc": 104.0, "success": 0.5})
    assert _table(tmp_path) == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 104.0)]
    log.close()


def test_wall_clock_columns_go_to_timing_csv(tmp_path):
    log = MetricsLog(tmp_path)
    log.write(1, {"loss/bc": 1.0, "time/iteration_s": 2.5})
    log.write(2, {"loss/bc": 2.0, "time/iteration_s": 2.6, "time/eval_s": 9.0})
    log.close()
    with (tmp_path / "metrics.csv").open() as f:
        assert not any(k.startswith("time/") for k in next(csv.reader(f)))
    with (tmp_path / "timing.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [r["time/iteration_s"] for r in table] == ["2.5", "2.6"] and table[1]["time/eval_s"] == "9.0"
