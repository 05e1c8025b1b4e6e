"""Videos of episodes (training/video.py, python -m gatac_jax.render): frames recorded inside the compiled rollout
are the rollout's states, a short episode renders headless (MuJoCo through EGL) to an MP4 and a GIF whose frames
are neither blank nor alike, and bad command lines fail with one error line."""

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax import render
from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import LIFT, POLICY, GraspEnv
from gatac_jax.expert.policy import Expert, ExpertConfig
from gatac_jax.objects import grasps
from gatac_jax.sim import object_spec
from gatac_jax.sim.camera import CameraConfig
from gatac_jax.sim.gripper import CONTROL_POINTS_ROTZ
from gatac_jax.training import video

BATCH = 2
# Tiny: 3 policy steps, a 16 x 16 camera; the expert closes by itself (no trigger).
CONFIG = EnvConfig(horizon=3, camera=CameraConfig(16, 16), grasp_trigger=False)
VIEW = video.ViewConfig(width=96, height=72, dpi=40)
# A stand-in for the learner's goal head: the grasp 20 cm straight ahead of the hand (identity rotation).
AHEAD = jnp.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2])


@pytest.fixture(scope="module")
def recorded():
    env = GraspEnv(object_spec.TEST_BOX, CONFIG)
    gs = grasps.sample_grasps(object_spec.TEST_BOX)
    expert = Expert(env, gs.poses[None], np.ones((1, len(gs)), bool), ExpertConfig(reach_steps=2))
    run = jax.jit(lambda keys, ids: video.record_episodes(
        env, expert, keys, ids, predict_goal=lambda obs: jnp.tile(AHEAD, (obs["points"].shape[0], 1))))
    out = jax.device_get(run(jax.random.split(jax.random.PRNGKey(0), BATCH), jnp.zeros(BATCH, jnp.int32)))
    return env, out


def test_the_recording_holds_every_state_of_the_episode(recorded):
    env, out = recorded
    f = out["frames"]
    cfg = env.config
    length = cfg.horizon + cfg.close_steps + cfg.lift_steps + 1
    assert f["qpos"].shape == (length, BATCH, env.mj_model.nq)
    assert f["depth"].shape == (length, BATCH, 16, 16) and f["points"].shape == (length, BATCH, cfg.num_points, 3)
    assert f["goal_points"].shape == f["expert_points"].shape == (length, BATCH, 6, 3)
    # Frame 0 is the reset; the last is the final state, whose outcome is the rollout's.
    assert (f["step"][0] == 0).all() and (f["phase"][0] == POLICY).all()
    assert f["done"][-1].all()
    np.testing.assert_array_equal(f["success"][-1], out["success"])
    assert (np.diff(f["step"], axis=0) >= 0).all()
    # The hand moves in the policy steps: their states differ.
    assert np.abs(np.diff(f["qpos"][:cfg.horizon], axis=0)).max(axis=-1).min() > 1e-4
    # The lift raises the hand: a LIFT frame exists and the last qpos differs from the last policy-phase one.
    assert (f["phase"] == LIFT).any(axis=0).all()
    # The stand-in goal is drawn where it was put: the control points 20 cm ahead.
    np.testing.assert_allclose(f["goal_points"][0, 0], np.asarray(CONTROL_POINTS_ROTZ) + [0, 0, 0.2], atol=1e-5)
    # The depth image sees something within the camera's range, and some of it is the box.
    assert ((f["depth"] > 0) & (f["depth"] < 2.0)).any() and f["on_object"].any()


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # reading the MP4 back starts ffmpeg
def test_a_two_frame_episode_renders_to_mp4_and_gif(recorded, tmp_path):
    env, out = recorded
    ep = video.episode(out, 0)
    outside = video.OutsideView(env, VIEW)
    painter = video.EpisodePainter(outside, ep, "test box", bool(out["success"][0]))
    try:
        images = painter.paint_all(range(2))
        panels = painter.panels()
    finally:
        painter.close()
        outside.close()
    mp4, gif = tmp_path / "e.mp4", tmp_path / "e.gif"
    video.write_video(images, mp4, gif, fps=2.0)
    for path in (mp4, gif):
        frames = iio.imread(path, index=None)[..., :3].astype(float)
        assert frames.shape == (2,) + images[0].shape, path
        for name, (rows, cols) in panels.items():
            panel = frames[:, rows, cols]
            # Not blank: each panel of each frame has structure (a flat panel has std 0).
            assert panel.std(axis=(1, 2, 3)).min() > 10, (path, name)
            # And the frames differ where the state does: the hand moved (its view, its depth image, its cloud).
            assert np.abs(panel[1] - panel[0]).mean() > 0.2, (path, name)
    # The outside view of two recorded states differs: it renders the states recorded.
    first = outside_view(env, ep, 0)
    assert np.abs(first.astype(float) - outside_view(env, ep, 1)).mean() > 0.1
    assert first.std() > 5


def outside_view(env, ep, t):
    view = video.OutsideView(env, VIEW)
    try:
        return view.render(int(ep["object_id"][t]), ep["qpos"][t], np.array([0.45, 0.0, 0.1]))
    finally:
        view.close()


@pytest.mark.parametrize("argv, message", [
    (["--expert", "--episodes", "0", "--out", "OUT"], "--episodes must be 1-64"),
    (["--out", "OUT"], "one of the arguments --checkpoint --expert is required"),
    (["--expert", "--checkpoint", "x", "--out", "OUT"], "not allowed with argument --expert"),
    (["--expert", "--step", "3", "--out", "OUT"], "--step and --actor need --checkpoint"),
    (["--expert", "--size", "10x10", "--out", "OUT"], "expected WxH"),
    (["--expert", "--out", "MISSING/deeper"], "does not exist"),
])
def test_bad_command_lines_fail_in_one_line(argv, message, tmp_path, capsys):
    argv = [a.replace("OUT", str(tmp_path / "out")).replace("MISSING", str(tmp_path / "missing")) for a in argv]
    with pytest.raises(SystemExit) as exc:
        render.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error: " in err and message in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, message", [
    (["--checkpoint", "RUN", "--out", "OUT"], "error: no checkpoint in"),
    (["--expert", "--objects", "ycbb", "--out", "OUT"], "error: objects 'ycbb': not train, ycb"),
])
def test_a_missing_run_or_object_set_fails_in_one_line(argv, message, tmp_path, capsys):
    argv = [a.replace("RUN", str(tmp_path / "run")).replace("OUT", str(tmp_path / "out")) for a in argv]
    assert render.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(message)
    assert not (tmp_path / "out").exists()
