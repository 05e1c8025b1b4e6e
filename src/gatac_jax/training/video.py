"""Videos of episodes: recorded inside the compiled, batched rollout, rendered on the host afterwards.

`record_episodes` runs B episodes of the learner's deterministic policy (the evaluation's episodes: the reset
and step keys of `episodes.policy_episodes`, so its states, up to the float rounding of a program that also
records) or of the expert (the gate's: no DART, it closes at its grasp), through the one episode loop
(`rollout.run` with `record_tail`), and keeps every state's frame data (`env.frames.frame`), the step's action,
the learner's predicted goal and the expert's goal as the gripper's 6 control points in the hand frame.

On the host, `EpisodePainter` turns one recorded episode into RGB frames, side by side: an outside view from
MuJoCo's offscreen renderer (`mujoco.Renderer`, OpenGL through EGL on a headless machine: `jax_setup` sets
$MUJOCO_GL), the wrist camera's depth image with the object's pixels tinted, and the observed cloud in the hand
frame with the current hand, the predicted goal and the expert's goal drawn as grippers (matplotlib); a line of
text gives the step, phase, action, trigger and the episode's result. `write_video` writes them as MP4 (H.264,
through imageio-ffmpeg's own ffmpeg) and GIF.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.env import frames, rollout
from gatac_jax.env.grasp import CLOSE, LIFT, POLICY, GraspEnv
from gatac_jax.expert import episodes as expert_episodes
from gatac_jax.expert.policy import Expert
from gatac_jax.jax_setup import shard_batch
from gatac_jax.learn.losses import goal_control_points
from gatac_jax.sim.gripper import CONTROL_POINTS_ROTZ
from gatac_jax.training.episodes import ActFn, GoalFn, evaluation_step_keys, policy_controller


def record_episodes(env: GraspEnv, expert: Expert, keys: jax.Array, object_ids: jax.Array,
                    act: ActFn | None = None, predict_goal: GoalFn | None = None) -> dict[str, jax.Array]:
    """B recorded episodes (traceable; jit it): the policy `act` acts (the point-cloud trigger decides when to
    grasp), or without `act` the expert. keys (B, 2) reset keys, object_ids (B,).

    The expert's goal is the grasp it chose at the reset (`Expert.ensure_grasps`; with a predicted goal and a
    `follow_margin` the one nearest the prediction, as in training), in the hand frame of every state.

    Returns `rollout.outcome` (B,) per env and "frames": `env.frames.frame`'s entries over every state of the
    episodes, time-major (S, B, ...) with S = horizon + close_steps + lift_steps + 1, plus action (S, B, 6) the
    executed action from that state (m, rad; zeros in scripted steps), close (S, B) the expert's close,
    use_trigger (S, B), expert_points (S, B, 6, 3) and, with `predict_goal`, goal_points (S, B, 6, 3): the
    gripper's control points (`gripper.CONTROL_POINTS_ROTZ`) at the goal, m in the hand frame.
    """
    batch = keys.shape[0]
    keys, object_ids = shard_batch((keys, object_ids))
    state = jax.vmap(env.reset)(keys, object_ids)
    preferred = predict_goal(state.obs) if predict_goal is not None and expert.config.follow_margin > 0 else None
    grasp_ids = expert.ensure_grasps(state, jnp.full((batch,), -1, jnp.int32), preferred)
    if act is None:
        decide, step_keys = expert_episodes.controller(expert, grasp_ids), expert_episodes.step_keys(keys, env)
    else:
        decide, step_keys = policy_controller(act), evaluation_step_keys(keys, env)

    def record(state, decision, next_state):
        goal = jax.vmap(expert.act)(state, grasp_ids)[1]
        out = {**frames.frames(env, state), "action": decision.action, "close": decision.close,
               "use_trigger": decision.use_trigger, "expert_points": goal_control_points(goal)}
        if predict_goal is not None:
            out["goal_points"] = goal_control_points(predict_goal(state.obs))
        return out

    state, recorded = rollout.run(env, state, step_keys, decide, record, record_tail=True)
    return {**rollout.outcome(state), "frames": recorded}


def episode(recorded: dict, b: int) -> dict[str, np.ndarray]:
    """Env b's frames of a `record_episodes` result (host arrays), up to and including its first finished state
    (a finished env stays frozen, so later frames repeat it): each entry (S_b, ...)."""
    out = {k: np.asarray(v[:, b]) for k, v in recorded["frames"].items()}
    done = np.flatnonzero(out["done"])
    end = done[0] + 1 if done.size else len(out["done"])
    return {k: v[:end] for k, v in out.items()}


PHASES = {POLICY: "approach", CLOSE: "close", LIFT: "lift"}
# The gripper drawn through its control points: the fingers' U (tip, base, base, tip) and the stem to the palm.
GRIPPER_LINES = ((4, 2, 3, 5), (0, 6))


def gripper_polylines(points: np.ndarray) -> list[np.ndarray]:
    """The gripper's drawing through its 6 control points (6, 3): polylines (n, 3), m in their frame."""
    points = np.concatenate([points, 0.5 * (points[2:3] + points[3:4])])  # 6: between the finger bases
    return [points[list(line)] for line in GRIPPER_LINES]


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    width: int = 320  # px of the outside view; the figure's three panels are each about this big
    height: int = 240
    distance: float = 1.2  # m from the outside camera to its aim, 10 cm above the object's start (the lift in view)
    azimuth: float = 150.0  # deg, MuJoCo's free camera
    elevation: float = -20.0  # deg
    dpi: int = 80


class OutsideView:
    """MuJoCo's offscreen renderer for an env's objects: one host model per object (the scene with that object
    alone, whose qpos layout is the batched model's: robot, then the object's free joint), one renderer at a
    time. Close it when done."""

    def __init__(self, env: GraspEnv, view: ViewConfig = ViewConfig()):
        import mujoco

        from gatac_jax.sim.scene import build_model

        self._mujoco, self._build = mujoco, build_model
        self.env, self.view = env, view
        self._models: dict[int, tuple] = {}
        self._renderer, self._renderer_model = None, None
        self.camera = mujoco.MjvCamera()
        self.camera.distance, self.camera.azimuth, self.camera.elevation = view.distance, view.azimuth, view.elevation

    def _model(self, object_id: int):
        if object_id not in self._models:
            model = self._build(self.env.objects[object_id])[0]
            if model.nq != self.env.mj_model.nq:
                raise ValueError(f"object {object_id}: host model has nq {model.nq}, the env {self.env.mj_model.nq}")
            # The scene's own lights leave the table dark from outside; a brighter headlight, on the host only.
            model.vis.headlight.ambient[:] = 0.35
            model.vis.headlight.diffuse[:] = 0.6
            self._models[object_id] = (model, self._mujoco.MjData(model))
        return self._models[object_id]

    def render(self, object_id: int, qpos: np.ndarray, lookat: np.ndarray) -> np.ndarray:
        """(height, width, 3) uint8 image of the scene at `qpos` (nq,), the camera aimed at `lookat` (3,) m."""
        model, data = self._model(object_id)
        if self._renderer_model is not model:  # a renderer is bound to one model (its textures, its meshes)
            self.close()
            self._renderer = self._mujoco.Renderer(model, self.view.height, self.view.width)
            self._renderer_model = model
        data.qpos[:] = qpos
        self._mujoco.mj_kinematics(model, data)
        self.camera.lookat[:] = lookat
        self._renderer.update_scene(data, camera=self.camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer, self._renderer_model = None, None


class EpisodePainter:
    """The frames of one recorded episode (`episode`) as RGB images of one size, `size` = about 3 x width by 1.35
    x height pixels of its `ViewConfig` (both even): outside view, depth image and cloud side by side over a line
    of text. Close it when done (it holds a matplotlib figure)."""

    def __init__(self, outside: OutsideView, ep: dict[str, np.ndarray], title: str, success: bool):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.outside, self.ep, self.success = outside, ep, success
        env, view = outside.env, outside.view
        self.object_id = int(ep["object_id"][0])
        qpos0 = ep["qpos"][0]
        i = env.index.object_qpos
        # Above the object's start, fixed for the episode, so the hand's motion is seen against a still scene.
        self.lookat = qpos0[i:i + 3].astype(np.float64) + np.array([0.0, 0.0, 0.1])
        cfg = env.config
        self.horizon = cfg.horizon
        # Depth shades from the camera's near plane to 1 m (the table and object lie within it; its far plane,
        # 2 m, would leave the scene's shades nearly flat).
        self.near = cfg.camera.near if cfg.camera else 0.0
        self.far = min(cfg.camera.far, 1.0) if cfg.camera else 1.0

        # Even sides: H.264's 4:2:0 chroma needs them (an odd side would be padded or rescaled by the encoder).
        self.size = (2 * round(1.5 * view.width), 2 * round(0.675 * view.height))
        self.fig = plt.figure(figsize=(self.size[0] / view.dpi, self.size[1] / view.dpi), dpi=view.dpi)
        self.plt = plt
        self.ax_out = self.fig.add_axes((0.0, 0.12, 1 / 3, 0.70))
        self.ax_depth = self.fig.add_axes((1 / 3 + 0.01, 0.12, 1 / 3 - 0.02, 0.70))
        self.ax_cloud = self.fig.add_axes((2 / 3, 0.08, 1 / 3, 0.80), projection="3d")
        self.fig.text(0.5, 0.95, f"{title}: {'SUCCESS' if success else 'FAILURE'}", fontsize=11, ha="center",
                      color="green" if success else "red")
        self.text = self.fig.text(0.01, 0.02, "", fontsize=9, family="monospace")
        for ax, name in ((self.ax_out, "outside view"), (self.ax_depth, "wrist depth (object tinted)")):
            ax.set_axis_off()
            ax.set_title(name, fontsize=9)
        self.im_out = self.ax_out.imshow(np.zeros((view.height, view.width, 3), np.uint8))
        depth0 = ep["depth"][0]
        self.im_depth = self.ax_depth.imshow(np.zeros(depth0.shape + (3,)))
        self._setup_cloud()

    @staticmethod
    def _plotted(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand-frame points (..., 3) as the cloud panel's (x, y, z): seen as the wrist camera sees them, from
        behind the hand, image right = hand +y, up = hand +x, depth = hand z (the approach)."""
        return points[..., 1], points[..., 2], points[..., 0]

    def _setup_cloud(self) -> None:
        ax, ep = self.ax_cloud, self.ep
        ax.set_title("cloud, hand frame (m)", fontsize=9, pad=0)
        # One box for the whole episode (a still view): the cloud's 1-99 % range (a stray point would squash the
        # rest) and every gripper drawn whole, the hand's included.
        pts = ep["points"].astype(np.float32)[ep["valid"]].reshape(-1, 3)
        grippers = [np.asarray(CONTROL_POINTS_ROTZ), ep["expert_points"].reshape(-1, 3)]
        if "goal_points" in ep:
            grippers.append(ep["goal_points"].reshape(-1, 3))
        grippers = np.concatenate(grippers)
        grippers = np.stack(self._plotted(grippers[np.all(np.isfinite(grippers), axis=1)]), axis=-1)
        lo, hi = grippers.min(axis=0), grippers.max(axis=0)
        if len(pts):
            cloud = np.stack(self._plotted(pts), axis=-1)
            lo = np.minimum(lo, np.percentile(cloud, 1, axis=0))
            hi = np.maximum(hi, np.percentile(cloud, 99, axis=0))
        centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 0.05) * 1.05
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=20, azim=-70)  # from behind the hand, a little above and to the side
        ax.set_xlabel("y", fontsize=7, labelpad=-8)
        ax.set_ylabel("z (approach)", fontsize=7, labelpad=-8)
        ax.set_zlabel("x", fontsize=7, labelpad=-8)
        ax.tick_params(labelsize=5, pad=0)
        ax.locator_params(nbins=4)
        self.scatter = ax.scatter([], [], [], s=2, c="tab:orange", depthshade=False)
        labels = {"hand": ("hand", "0.4"), "expert": ("expert goal", "tab:green")}
        if "goal_points" in ep:
            labels["goal"] = ("predicted goal", "tab:blue")
        self.lines = {name: [ax.plot([], [], [], color=colour, lw=2, label=label if i == 0 else None)[0]
                             for i in range(len(GRIPPER_LINES))] for name, (label, colour) in labels.items()}
        ax.legend(loc="upper left", fontsize=7, framealpha=0.6)

    def _depth_rgb(self, depth: np.ndarray, on_object: np.ndarray) -> np.ndarray:
        """(H, W, 3) float: grey by depth (near white, far dark), no hit black, object pixels orange."""
        d = depth.astype(np.float32)
        grey = 1.0 - np.clip((d - self.near) / (self.far - self.near), 0.0, 1.0) * 0.85
        rgb = np.repeat(np.where(d < 0, 0.0, grey)[..., None], 3, axis=-1)
        tint = np.array([1.0, 0.5, 0.1])
        return np.where(on_object[..., None], 0.35 * rgb + 0.65 * tint * grey[..., None], rgb)

    def _status(self, t: int) -> str:
        ep = self.ep
        phase = int(ep["phase"][t])
        action = ep["action"][t]
        if phase == POLICY and not ep["done"][t]:
            act = (f"action dxyz {100 * action[0]:+5.1f} {100 * action[1]:+5.1f} {100 * action[2]:+5.1f} cm "
                   f"rxyz {np.degrees(action[3]):+5.1f} {np.degrees(action[4]):+5.1f} "
                   f"{np.degrees(action[5]):+5.1f} deg")
        else:
            act = "action (scripted)" if not ep["done"][t] else "episode over"
        if not ep["use_trigger"][t] and phase == POLICY:
            trigger = "trigger off" + (" | expert closes" if ep["close"][t] else "")
        else:
            trigger = "trigger " + ("FIRES" if ep["trigger"][t] else "waits") if phase == POLICY else ""
        points = "cloud ok" if ep["valid"][t].any() else "cloud EMPTY"
        result = ("success" if ep["success"][t] else "fell" if ep["fell"][t] else "failure") if ep["done"][t] else ""
        return (f"frame {t:2d}  step {int(ep['step'][t]):2d}/{self.horizon}  {PHASES.get(phase, '?'):8s} {act}  "
                f"{trigger}  {points}  {result}")

    def panels(self) -> dict[str, tuple[slice, slice]]:
        """Where each panel lies in a painted frame: {"outside" | "depth" | "cloud": (rows, columns)} pixel
        slices of the axes' boxes."""
        height = self.fig.canvas.get_width_height()[1]
        out = {}
        for name, ax in (("outside", self.ax_out), ("depth", self.ax_depth), ("cloud", self.ax_cloud)):
            box = ax.get_window_extent()  # pixels from the bottom left
            out[name] = (slice(int(height - box.y1) + 1, int(height - box.y0) - 1), slice(int(box.x0) + 1,
                                                                                          int(box.x1) - 1))
        return out

    def paint(self, t: int) -> np.ndarray:
        """Frame t (H, W, 3) uint8."""
        ep = self.ep
        self.im_out.set_data(self.outside.render(self.object_id, ep["qpos"][t], self.lookat))
        self.im_depth.set_data(self._depth_rgb(ep["depth"][t], ep["on_object"][t]))
        pts = ep["points"][t].astype(np.float32)[ep["valid"][t]]
        self.scatter._offsets3d = self._plotted(pts)
        drawn = {"hand": np.asarray(CONTROL_POINTS_ROTZ), "expert": ep["expert_points"][t]}
        if "goal_points" in ep:
            drawn["goal"] = ep["goal_points"][t]
        for name, lines in self.lines.items():
            for line, poly in zip(lines, gripper_polylines(drawn[name])):
                line.set_data_3d(*self._plotted(poly))
        self.text.set_text(self._status(t))
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def paint_all(self, frames_to_paint: range | None = None) -> list[np.ndarray]:
        return [self.paint(t) for t in (frames_to_paint or range(len(self.ep["done"])))]

    def close(self) -> None:
        self.plt.close(self.fig)


def write_video(images: list[np.ndarray], mp4: Path | None, gif: Path | None, fps: float = 4.0) -> None:
    """Writes frames (each (H, W, 3) uint8, one size, even sides as `EpisodePainter`'s) as an H.264 MP4 and / or
    a looping GIF at `fps`."""
    import warnings

    import imageio.v2 as imageio
    import imageio.v3 as iio

    if mp4 is not None:
        with warnings.catch_warnings():
            # imageio-ffmpeg starts ffmpeg by subprocess (fork and exec at once), which Python 3.12 warns about in
            # any process whose JAX runs threads; nothing runs between the fork and the exec, so nothing can hang.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            # macro_block_size 2 keeps an even size as it is (the default, 16, would rescale most frames).
            with imageio.get_writer(mp4, fps=fps, codec="libx264", quality=7, macro_block_size=2,
                                    ffmpeg_log_level="error") as writer:
                for image in images:
                    writer.append_data(image)
    if gif is not None:
        iio.imwrite(gif, np.stack(images), extension=".gif", duration=int(round(1000 / fps)), loop=0)
