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


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "0"], "--episodes"),
    (["--num-envs", "0"], "--num-envs"),
])
def test_expert_gate_rejects_bad_arguments(argv, message, capsys):
    from gatac_jax.expert import __main__ as gate

    with pytest.raises(SystemExit) as exc:
        gate.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_expert_gate_reports_a_bad_mesh_or_camera_in_one_line(tmp_path, capsys):
    from gatac_jax.expert import __main__ as gate

    bad = tmp_path / "broken.obj"
    bad.write_text("not a mesh\n")
    assert gate.main(["--objects", str(bad), "--scale", "1.0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(bad) in err and err.count("\n") == 1
    assert gate.main(["--objects", str(bad)]) == 2  # a mesh path without --scale
    assert "--scale" in capsys.readouterr().err
    assert gate.main(["--objects", "ycb", "--camera", "5"]) == 2
    assert "camera" in capsys.readouterr().err
