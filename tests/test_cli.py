"""Command-line entry points reject bad arguments with one message and exit status 2 (no compilation needed)."""

import pytest

from gatac_jax import bench, cli, evaluate, train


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


def test_every_train_config_field_is_an_option_with_its_presets_default_in_the_help(capsys):
    import dataclasses

    from gatac_jax.training.config import TrainConfig, with_preset

    for preset, envs in (("cpu", 32), ("paper", 256)):
        with pytest.raises(SystemExit) as exc:
            train.parse_args(["--preset", preset, "--help"])
        assert exc.value.code == 0
        text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help lines
        for field in dataclasses.fields(TrainConfig):
            assert f"--{field.name.replace('_', '-')}" in text, field.name
        assert f"envs per rollout iteration (one episode each) (default {envs})" in text
    assert "--normalise, --no-normalise" in text and "(default yes)" in text


def test_train_options_reach_the_config():
    from gatac_jax.training.config import TrainConfig, with_preset

    _, config, given = train.parse_args([])
    assert config == TrainConfig() and given == {}
    argv = ["--preset", "paper", "--algo", "bc", "--no-normalise", "--dagger-steps", "2", "9", "--trigger-z", "0.05",
            "0.1", "--lr-schedule", "cosine", "--max-std", "0.3", "--seed", "4", "--updates-per-episode", "2.5",
            "--objects", "ycb", "--label-expert-init", "--critic-init-scale", "none"]
    _, config, given = train.parse_args(argv)
    expected = dict(algo="bc", normalise=False, dagger_steps=(2, 9), trigger_z=(0.05, 0.1), lr_schedule="cosine",
                    max_std=0.3, seed=4, updates_per_episode=2.5, objects="ycb", label_expert_init=True,
                    critic_init_scale=None)
    assert config == with_preset("paper", **expected)
    assert given == dict(expected, preset="paper")
    _, config, _ = train.parse_args(["--max-std", "None"])  # TAC's own bound
    assert config.max_std is None and config.agent_config().actor.log_std_max == 2.0


def test_resume_keeps_the_config_a_run_was_written_with(monkeypatch, tmp_path, capsys):
    # A run from before the later fields keeps their old values when resumed, though today's defaults differ; an
    # option given must agree with the stored config unless a resumed run may change it.
    import dataclasses

    from gatac_jax.training import checkpoint
    from gatac_jax.training.config import FIELDS_ADDED_LATER, TrainConfig

    older = TrainConfig.from_dict({k: v for k, v in TrainConfig().to_dict().items() if k not in FIELDS_ADDED_LATER})
    assert older != TrainConfig()
    monkeypatch.setattr(checkpoint, "load_config", lambda run_dir: (older, {}, 3))
    trained = []
    monkeypatch.setattr(train, "train_members", lambda members, **kwargs: trained.append(members[0].config) or 0)
    assert train.main(["--out", str(tmp_path), "--resume", "--updates", "9000", "--no-progress"]) == 0
    assert trained == [dataclasses.replace(older, updates=9000)]
    assert train.main(["--out", str(tmp_path), "--resume", "--tau", "0.5"]) == 2
    assert "tau: 0.0001 != 0.5" in capsys.readouterr().err


def _gate_main(argv):
    from gatac_jax.expert import __main__ as gate

    return gate.main(argv)


@pytest.mark.parametrize("main, argv, message", [
    (train.main, ["--num-envs", "0"], "--num-envs"),
    (train.main, ["--algo", "sac"], "--algo"),
    (train.main, ["--q", "0"], "q must be"),
    (train.main, ["--camera", "none"], "camera"),
    (train.main, ["--camera", "5"], "camera"),
    (train.main, ["--lam", "2"], "lam"),
    (train.main, ["--updates", "0"], "--updates"),
    (train.main, ["--aux-weight", "-1"], "aux-weight"),
    (train.main, ["--encoder-lr", "0"], "encoder-lr"),
    (train.main, ["--dagger-steps", "9", "3"], "dagger-steps"),
    (train.main, ["--dagger-prob", "1.5"], "dagger-prob"),
    (train.main, ["--expert-ratio", "-0.1"], "expert-ratio"),
    (train.main, ["--replan-candidates", "-1"], "replan-candidates"),
    (train.main, ["--expert-follow-margin", "-0.1"], "expert-follow-margin"),
    (evaluate.main, ["--checkpoint", "x", "--episodes", "0"], "--episodes"),
    (evaluate.main, [], "--checkpoint"),
    (_gate_main, ["--episodes", "0"], "--episodes"),
    (_gate_main, ["--num-envs", "0"], "--num-envs"),
    (_gate_main, ["--trigger-z", "0.06", "0.09"], "need --trigger"),
    (_gate_main, ["--trigger", "--trigger-z", "0.09", "0.06"], "--trigger-z"),
    (train.main, ["--trigger-z", "0.09", "0.06"], "trigger-z"),
    (train.main, ["--augment", "rotate"], "--augment"),
    (train.main, ["--policy-goals", "hindsight"], "--policy-goals"),
    (train.main, ["--expert-init-max", "-1"], "expert-init-max"),
    (train.main, ["--goal-set-margin", "-0.1"], "goal-set-margin"),
    (train.main, ["--teacher-forcing", "--no-goal-conditioned", "--dense-radius", "0"], "teacher-forcing needs"),
    (train.main, ["--goal-set-margin", "0.02", "--augment", "mirror", "--dense-radius", "0"], "augment none"),
    (train.main, ["--dense-radius", "0.03", "--no-goal-conditioned"], "needs --goal-conditioned"),
    (train.main, ["--augment", "mirror"], "dense-radius needs --augment none"),
    (train.main, ["--dense-radius", "-0.03", "--goal-conditioned"], "dense-radius"),
    (train.main, ["--dense-moments", "--dense-radius", "0"], "need --dense-radius"),
    (train.main, ["--teacher-forcing"], "teacher-forcing needs --dense-radius 0"),
    (train.main, ["--goal-set-margin", "0.02"], "goal-set-margin needs --dense-radius 0"),
    (evaluate.main, ["--checkpoint", "x", "--variant", "hold"], "--variant is an option of --benchmark handover"),
    (evaluate.main, ["--checkpoint", "x", "--benchmark", "handover", "--episodes", "0"], "--episodes"),
    (evaluate.main, ["--checkpoint", "x", "--expert"], "--expert is an option of --benchmark handover"),
    (evaluate.main, ["--checkpoint", "x", "--points", "view"], "--points is an option of --benchmark handover"),
    (evaluate.main, ["--checkpoint", "x", "--benchmark", "handover", "--points", "all"], "invalid choice"),
    (evaluate.main, ["--benchmark", "handover"], "required: --checkpoint (or --expert)"),
    (evaluate.main, [], "required: --checkpoint"),
    (evaluate.main, ["--checkpoint", "x", "--scale", "inf"], "--scale must be a positive finite number"),
    (evaluate.main, ["--checkpoint", "x", "--scale", "nan"], "--scale must be a positive finite number"),
    # --camera 5 makes the old code stop at once (exit 2 without SystemExit) instead of running the gate.
    (_gate_main, ["--objects", "ycb", "--scale", "inf", "--camera", "5"], "--scale must be a positive finite"),
    (_gate_main, ["--trigger", "--trigger-z", "0.06", "inf", "--camera", "5"], "--trigger-z needs finite"),
])
def test_entry_points_reject_bad_arguments(main, argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--q", "inf"], "q must be finite"),
    (["--alpha", "inf"], "alpha must be finite"),
    (["--updates-per-episode", "inf"], "updates-per-episode must be finite"),
    (["--lam", "nan"], "lam must be finite"),
    (["--max-std", "inf"], "max-std must be finite"),
    (["--trigger-z", "0.06", "inf"], "trigger-z must be finite"),
    (["--objects", "x.obj", "--scale", "inf"], "scale must be finite"),
    (["--encoder-lr", "inf"], "encoder-lr must be finite"),
])
def test_train_rejects_non_finite_values_before_writing_anything(argv, message, tmp_path, monkeypatch, capsys):
    # inf --updates-per-episode used to raise OverflowError after <out>/config.json was written. Training is
    # stubbed out, so a value that gets through fails this test at once instead of starting a run.
    def started(*args, **kwargs):
        raise AssertionError("training started")

    monkeypatch.setattr(train, "train_members", started)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        train.main(argv + ["--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err.splitlines()[-1] and err.splitlines()[-1].startswith("python -m gatac_jax.train: error: ")
    assert not out.exists()


@pytest.mark.parametrize("main, argv", [
    (train.main, ["--objects", "ycbb"]),
    (train.main, ["--eval-objects", "ycbb"]),
    (evaluate.main, ["--checkpoint", "x", "--objects", "ycbb"]),
    (_gate_main, ["--objects", "ycbb"]),
])
def test_a_misspelt_object_set_is_named_as_such_in_one_line(main, argv, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(argv + (["--out", str(out)] if main is train.main else [])) == 2
    assert capsys.readouterr().err == "error: objects 'ycbb': not train, ycb or an existing mesh file or folder\n"
    assert not out.exists()


def test_output_files_in_a_missing_folder_are_refused_before_any_work(tmp_path, capsys):
    # The gate and bench wrote their --json only after the whole run. --camera 5 / --steps 0 stop the old code at
    # once, with another message.
    missing = str(tmp_path / "missing" / "out.json")
    for main, argv in ((_gate_main, ["--camera", "5"]), (bench.main, ["env", "--steps", "0"]),
                       (bench.main, ["update", "--steps", "0"])):
        with pytest.raises(SystemExit) as exc:
            main(argv + ["--json", missing])
        assert exc.value.code == 2
        assert f"argument --json: folder {tmp_path / 'missing'} does not exist" in capsys.readouterr().err


def test_train_refuses_an_out_that_is_a_file(tmp_path, monkeypatch, capsys):
    def started(*args, **kwargs):
        raise AssertionError("training started")

    monkeypatch.setattr(train, "train_members", started)
    out = tmp_path / "notes.txt"
    out.write_text("mine\n")
    with pytest.raises(SystemExit) as exc:
        train.main(["--out", str(out)])
    assert exc.value.code == 2
    assert f"error: --out {out} is a file, not a run folder" in capsys.readouterr().err
    assert out.read_text() == "mine\n"


def test_a_mesh_with_a_nan_vertex_gets_one_line_and_exit_2_from_every_cli(tmp_path, monkeypatch, capsys):
    import numpy as np
    import trimesh

    from gatac_jax.objects import library

    def imported(*args, **kwargs):
        raise AssertionError("the mesh was imported")  # the old code dropped the NaN vertex, filled the hole, went on

    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(library, "compute_grasps", imported)
    box = trimesh.creation.box(extents=[50.0, 60.0, 80.0])
    mesh = tmp_path / "nan.obj"
    trimesh.Trimesh(np.where(np.arange(8)[:, None] == 0, np.nan, box.vertices), box.faces, process=False).export(mesh)
    out = tmp_path / "run"
    for main, argv in ((train.main, ["--out", str(out)]), (evaluate.main, ["--checkpoint", "x"]), (_gate_main, [])):
        assert main(argv + ["--objects", str(mesh), "--scale", "0.001"]) == 2
        assert capsys.readouterr().err == f"error: {mesh}: 1 of 8 vertices are not finite (NaN or inf)\n"
    assert not out.exists()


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


def test_training_can_be_interrupted_even_when_started_with_sigint_ignored():
    import signal

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a background job of a non-interactive shell
    try:
        cli.interruptible()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("argv, code", [
    (["gatac_jax.train", "--help"], 0),
    (["gatac_jax.bench", "env", "--help"], 0),
    (["gatac_jax.evaluate", "--checkpoint", "no-such-run"], 2),  # imports the env before it fails
    (["gatac_jax.expert", "--objects", "ycb", "--camera", "5"], 2),
])
def test_no_command_prints_the_warp_import_failure(argv, code, tmp_path):
    # mujoco-mjx prints "Failed to import warp: ..." (and mujoco_warp) when its optional warp backend is missing.
    import os
    import subprocess
    import sys
    from pathlib import Path

    import gatac_jax

    src = str(Path(gatac_jax.__file__).parents[1])
    env = dict(os.environ, PYTHONPATH=src, JAX_PLATFORMS="cpu", GATAC_JAX_CACHE=str(tmp_path))
    out = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=120)
    assert out.returncode == code, out.stderr
    assert "Failed to import" not in out.stdout + out.stderr
    if code == 2:
        assert out.stderr.startswith("error: ") and out.stderr.count("\n") == 1, out.stderr
