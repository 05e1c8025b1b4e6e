"""R4: every row of the bad-input table in docs/reliability.md, run as written: its error line, its stderr line count,
its exit status, and that it wrote nothing. The table is the test's data, so it cannot drift from what the commands
print. Everything that would do real work (the trainer, an evaluation, the gate's env, a benchmark) is stubbed to
fail the test, so a bad input that got through fails at once instead of starting a run.

`GATAC_JAX_RECORD_BAD_INPUTS=FILE` appends what each row measured to FILE (JSON lines) instead of asserting: how
the table's error, lines and exit columns were filled in (see docs/reliability.md).
"""

import json
import os
import re
import shlex
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from gatac_jax import bench, evaluate, render, train
from gatac_jax.training import checkpoint
from gatac_jax.training.config import with_preset

DOC = Path(__file__).parents[1] / "docs" / "reliability.md"
ROW = re.compile(r"^\| (\d+) \| ([^|]+?) \| `([^`]+)` \| `([^`]*)` \| (\d+) \| (\d+) \|$")


def _gate(argv):
    from gatac_jax.expert import __main__ as gate

    return gate.main(argv)


MAINS = {"gatac_jax.train": train.main, "gatac_jax.evaluate": evaluate.main, "gatac_jax.expert": _gate,
         "gatac_jax.bench": bench.main, "gatac_jax.render": render.main}


def table_rows() -> list[tuple]:
    rows = [m.groups() for m in map(ROW.match, DOC.read_text().splitlines()) if m]
    assert len(rows) >= 25
    return rows


def _save_run(path: Path, config_edit=None) -> None:
    """A run folder keeping checkpoints 10 and 20 of a two-number carry, its config the cpu preset's; config_edit
    rewrites checkpoint 20's stored config text."""
    for step in (10, 20):
        checkpoint.save(path, step, {"a": jnp.zeros(2)}, with_preset("cpu"), {"iteration": step})
    if config_edit is not None:
        stored = path / "checkpoints" / "20" / "config" / "metadata"
        stored.write_text(config_edit(stored.read_text()))


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """The folder the table's commands run in: bad meshes, runs with good and bad checkpoints, a file, a folder."""
    root = tmp_path_factory.mktemp("bad-inputs")
    bad = root / "bad"
    bad.mkdir()
    box = trimesh.creation.box(extents=[50.0, 60.0, 80.0])  # mm
    trimesh.Trimesh(np.where(np.arange(8)[:, None] == 0, np.nan, box.vertices), box.faces,
                    process=False).export(bad / "nan.obj")
    tube = trimesh.creation.cylinder(radius=20.0, height=60.0, sections=16)
    tube.update_faces(np.abs(tube.face_normals[:, 2]) < 0.5)  # open at both ends: 16-sided holes
    tube.export(bad / "tube.obj")
    box.export(bad / "box_mm.obj")
    (bad / "text.obj").write_text("this is not a mesh\n")
    (bad / "notes.txt").write_text("not a mesh suffix\n")
    (root / "empty").mkdir()
    (root / "results").mkdir()
    (root / "notes.txt").write_text("a file\n")
    _save_run(root / "run")
    _save_run(root / "inf_run", lambda text: text.replace('"q": 1.5', '"q": Infinity'))
    _save_run(root / "odd_run", lambda text: text.replace('"q": 1.5', '"q": 1.5, "gamma": 0.9'))
    _save_run(root / "cut_run", lambda text: text[:12])  # inside its first string, whatever the fields after it
    return root


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if "cache" not in p.relative_to(root).parts}


@pytest.fixture()
def no_real_work(monkeypatch):
    """Whatever would train, evaluate, roll out or benchmark fails the test instead."""
    from gatac_jax.env import grasp
    from gatac_jax.training import trainer

    def reached(*args, **kwargs):
        raise AssertionError("a bad input got through to real work")

    for module, name in ((trainer, "Trainer"), (evaluate, "evaluate_run"), (grasp, "GraspEnv"),
                         (bench, "bench_env"), (bench, "bench_update"), (bench, "bench_faults")):
        monkeypatch.setattr(module, name, reached)


@pytest.mark.parametrize("number, kind, command, line, lines, code", table_rows())
def test_bad_input(number, kind, command, line, lines, code, workdir, no_real_work, monkeypatch, capsys):
    monkeypatch.chdir(workdir)
    monkeypatch.setenv("GATAC_JAX_CACHE", str(workdir / "cache"))
    python, dash_m, module, *argv = shlex.split(command)
    assert (python, dash_m) == ("python", "-m")
    before = _files(workdir)
    try:
        status = MAINS[module](argv)
    except SystemExit as exc:
        status = exc.code
    err = capsys.readouterr().err.replace(f"{workdir}/", "")
    got = {"number": int(number), "line": err.splitlines()[-1] if err else "", "lines": err.count("\n"),
           "code": status}
    if os.environ.get("GATAC_JAX_RECORD_BAD_INPUTS"):
        with open(os.environ["GATAC_JAX_RECORD_BAD_INPUTS"], "a") as f:
            f.write(json.dumps(got) + "\n")
    else:
        assert (got["line"], got["lines"], got["code"]) == (line, int(lines), int(code))
    assert status == 2 and re.match(r"^(python -m gatac_jax\.[\w ]+: )?error: ", got["line"]), err
    assert _files(workdir) == before  # nothing written, half or whole
