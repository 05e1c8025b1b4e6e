"""Command-line entry points reject bad arguments with one message and exit status 2 (no compilation needed)."""

import pytest

from gatac_jax import bench, train


@pytest.mark.parametrize("argv", [
    ["env", "--batch", "16,abc"],
    ["env", "--batch", "0"],
    ["env", "--camera", "56by56"],
    ["env", "--steps", "0"],
    ["update", "--preset", "huge"],
    ["nothing"],
])
def test_bench_rejects_bad_arguments(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


def test_train_rejects_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exc:
        train.main(["--num-envs", "0"])
    assert exc.value.code == 2
    assert "--num-envs" in capsys.readouterr().err
