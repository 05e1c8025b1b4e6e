"""Checkpoint and output-path errors of the CLIs: one line, exit status 2, before any work (no compilation: the
checkpoints hold a two-number carry; no run is evaluated)."""

import jax.numpy as jnp
import pytest

from gatac_jax import evaluate
from gatac_jax.training import checkpoint
from gatac_jax.training.config import TrainConfig


@pytest.fixture()
def run(tmp_path):
    """A run folder keeping checkpoints 10 and 20 of a tiny carry."""
    path = tmp_path / "run"
    for step in (10, 20):
        checkpoint.save(path, step, {"a": jnp.zeros(2)}, TrainConfig(), {"iteration": step})
    return path


def test_a_missing_step_is_named_with_the_steps_the_run_keeps(run, capsys):
    with pytest.raises(checkpoint.CheckpointError) as err:
        checkpoint.load_config(run, 7)
    assert str(err.value) == f"no checkpoint 7 in {run / 'checkpoints'} (it keeps 10, 20)"
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint 7 in .* keeps 10, 20"):
        checkpoint.restore_carry(run, {"a": jnp.zeros(2)}, 7)
    assert checkpoint.load_config(run, 10)[2] == 10 and checkpoint.load_config(run)[2] == 20
    assert checkpoint.all_steps(run) == [10, 20]
    assert evaluate.main(["--checkpoint", str(run), "--step", "7"]) == 2
    assert capsys.readouterr().err == f"error: no checkpoint 7 in {run / 'checkpoints'} (it keeps 10, 20)\n"


def _corrupt_arrays(run, step):
    """Overwrites every data file of checkpoint `step`'s carry with bytes that are no OCDBT node."""
    files = [f for f in (run / "checkpoints" / str(step) / "carry").rglob("*") if f.is_file() and f.parent.name == "d"]
    assert files
    for f in files:
        f.write_bytes(b"\x00not-a-checkpoint" * 8)


def test_an_unreadable_checkpoint_is_one_line_and_the_older_one_is_used(run, capsys):
    _corrupt_arrays(run, 20)
    with pytest.raises(checkpoint.CheckpointError) as err:
        checkpoint.restore_carry(run, {"a": jnp.zeros(2)}, 20)
    message = str(err.value)
    prefix = f"cannot restore checkpoint {run / 'checkpoints' / '20'}: "
    assert message.startswith(prefix) and len(message) - len(prefix) <= 300  # orbax's part: one short line
    assert "\n" not in message and "tensorstore_spec" not in message
    config, progress, step, carry = checkpoint.restore_latest(run, lambda config: {"a": jnp.ones(2)})
    assert (step, progress, carry["a"].tolist()) == (10, {"iteration": 10}, [0.0, 0.0])
    assert isinstance(config, TrainConfig)
    assert capsys.readouterr().err == f"warning: {message}; using checkpoint 10 instead\n"


def test_when_no_checkpoint_can_be_read_the_latest_error_is_raised(run, capsys):
    for step in (10, 20):
        _corrupt_arrays(run, step)
    with pytest.raises(checkpoint.CheckpointError, match="cannot restore checkpoint .*20: "):
        checkpoint.restore_latest(run, lambda config: {"a": jnp.zeros(2)})
    assert capsys.readouterr().err == ""


def test_evaluate_checks_every_run_before_evaluating_the_first(run, tmp_path, monkeypatch, capsys):
    def evaluated(*args):
        raise AssertionError("a run was evaluated before every run was checked")

    monkeypatch.setattr(evaluate, "evaluate_run", evaluated)
    empty = tmp_path / "empty"
    assert evaluate.main(["--checkpoint", str(run), str(empty)]) == 2
    assert capsys.readouterr().err == f"error: no checkpoint in {empty.absolute() / 'checkpoints'}\n"


@pytest.mark.parametrize("flag", ["--json", "--csv", "--markdown"])
def test_evaluate_refuses_an_output_file_in_a_missing_folder_before_writing_any(flag, tmp_path, capsys):
    # --json into a missing folder used to raise (a traceback) after the markdown table had been written.
    written = tmp_path / "table.md" if flag != "--markdown" else tmp_path / "table.csv"
    other = "--markdown" if flag != "--markdown" else "--csv"
    missing = tmp_path / "missing" / "out"
    with pytest.raises(SystemExit) as exc:
        evaluate.main(["--checkpoint", "x", other, str(written), flag, str(missing)])
    assert exc.value.code == 2
    assert f"argument {flag}: folder {missing.parent} does not exist" in capsys.readouterr().err
    assert not written.exists()
    with pytest.raises(SystemExit):
        evaluate.main(["--checkpoint", "x", flag, str(tmp_path)])  # a folder, not a file
    assert f"argument {flag}: {tmp_path} is a folder, not a file" in capsys.readouterr().err


_SAVE = """
import jax, jax.numpy as jnp, numpy as np, sys
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from gatac_jax.training import checkpoint
from gatac_jax.training.config import TrainConfig
assert len(jax.devices()) == 2
sharded = jax.device_put(jnp.arange(8.0), NamedSharding(Mesh(np.array(jax.devices()), ("d",)), PartitionSpec("d")))
checkpoint.save(sys.argv[1], 3, {"a": sharded, "b": jnp.ones(3)}, TrainConfig(), {"iteration": 3})
"""
_RESTORE = """
import jax, jax.numpy as jnp, sys
from gatac_jax.training import checkpoint
assert len(jax.devices()) == 1
carry = checkpoint.restore_carry(sys.argv[1], {"a": jnp.zeros(8), "b": jnp.zeros(3)}, 3)
print(float(carry["a"].sum()), float(carry["b"].sum()))
"""


def test_a_checkpoint_saved_on_two_devices_restores_on_one(tmp_path):
    """A run trained on 2 CPU devices (one per core) is evaluated on a machine with another device count (one
    GPU): the arrays come back onto this process's device, whatever sharding they were saved with."""
    import os
    import subprocess
    import sys

    def python(code, devices):
        env = dict(os.environ, JAX_PLATFORMS="cpu",
                   XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
        return subprocess.run([sys.executable, "-c", code, str(tmp_path / "run")], env=env, capture_output=True,
                              text=True, timeout=300)

    saved = python(_SAVE, 2)
    assert saved.returncode == 0, saved.stderr[-2000:]
    restored = python(_RESTORE, 1)
    assert restored.returncode == 0, restored.stderr[-2000:]
    assert restored.stdout.split() == ["28.0", "3.0"]
