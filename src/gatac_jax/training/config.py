"""TrainConfig: every default of a training run, its presets, and its round trip through a checkpoint.

Defaults follow GA-DDPG's protocol (`ga_ddpg.md` §4.3, §5.5) except where a 2-core CPU forces smaller numbers
(those are the `cpu` preset's values and say so, among them the target rates of its short run) and for changes
beyond GA-DDPG that the measurements of docs/results.md put in: scale-free encoder inputs, a goal-conditioned
action head and a dense grasp head (`TrainConfig.normalise`, `goal_conditioned`, `dense_radius`), Q output layers
that start near 0 (`critic_init_scale`) and, for GA-TAC, a reward-only critic target and a bounded policy std
(`entropy_in_target`, `max_std`). Everything here is static (shapes,
counts, switches) except the fields of `losses.Hyper` (`HYPER_FIELDS`: q, alpha, lam, the goal-aux weight, the
learning rates, tau, ddpg's exploration noise and the DAgger probability), which enter the compiled programs as
traced arrays (`TrainConfig.hyper`), and the seeds, which enter as PRNG keys: a population over any of them
(`python -m gatac_jax.sweep`) shares one compile.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from gatac_jax.config import EnvConfig, HandoverConfig
from gatac_jax.learn.agent import LR_SCHEDULES, AgentConfig
from gatac_jax.learn.augment import MODES as AUGMENT_MODES
from gatac_jax.learn.losses import ALGOS, Hyper, LossConfig
from gatac_jax.learn.networks import log_std_upper
from gatac_jax.learn.pointnet2 import PRECISIONS, PRESETS
from gatac_jax.learn.replay import LAYOUTS as REPLAY_LAYOUTS
from gatac_jax.sim.camera import parse_camera

POLICY_GOALS = ("expert", "nearest")  # TrainConfig.policy_goals
SCENES = ("tabletop", "handover")  # TrainConfig.scene
# Env steps a handover training episode keeps after its policy steps: the 3-step close, at most 12 retreat steps of
# 3 cm (from the farthest hold to the goal's 0.15 m ball) and the 0.1 s success window, with a few to spare. An
# episode not done by then counts as a timeout; the benchmark's 13 s timeout would triple the physics of a
# training episode for steps in which nothing can change any more.
HANDOVER_TAIL_STEPS = 20
# The most expert-acted first steps of a policy iteration unless --expert-init-max says otherwise (bc: 0).
EXPERT_INIT_STEPS = 15

# GA-DDPG's values (`ga_ddpg.md` §4.3, §5.5) of the fields where the cpu preset departs from them: the paper preset
# takes them from here, and their --help names them (`_ga_ddpg`). GA-DDPG runs 20 updates per iteration of 7
# one-episode workers.
GA_DDPG_UPDATES, GA_DDPG_WORKERS = 20, 7
GA_DDPG: dict[str, Any] = {"updates_per_episode": GA_DDPG_UPDATES / GA_DDPG_WORKERS, "aux_weight": 1.0,
                           "encoder_lr": 1e-3, "head_lr": 3e-4, "tau": 1e-4, "hard_update_interval": 3000}


def _ga_ddpg(name: str) -> str:
    """A help string's note of GA-DDPG's value of field `name`."""
    return f"(GA-DDPG: {GA_DDPG[name]:g})"

# Per-preset defaults. TrainConfig's own defaults are the `cpu` preset, the default run: ~30 minutes on 2 cores
# (docs/results.md), a small encoder, a 56x56 camera (a quarter of the rays; on the tabletop the cloud accumulates
# over steps, while the handover's holds the current view alone), 32 envs per iteration and buffers of 30k
# transitions each. Its replay also stores each cloud's PointNet++ grouping (recomputing it per update cost more
# than the networks). Its learning rates are 3x GA-DDPG's and its goal-aux weight a tenth (see
# TrainConfig.aux_weight). It runs 1.5x GA-DDPG's updates per
# episode (30 per 7). With 6500 updates in 49 iterations: with GA-DDPG's network 24.0 % YCB success in 26 min,
# with the default learner and critic 57.9 % and 41.5 % (seeds 0, 1; docs/results.md, 30 x 3 episodes) in 36 min
# on one CPU device. Spreading the env and update batches over one device per core (`jax_setup.shard_batch`) made
# an iteration ~15-25 % faster, and the run spends that on 7500 updates in 56 iterations (53.5 % and 45.8 %, no
# measurable change; 26 min on 2026-12-19's machine). More episodes helped earlier
# (with Handover-Sim's trigger box, TrainConfig.trigger_z, 10.4 % against 8.6 % with 40/7 and 6000 updates in 34
# iterations), more updates on the same ones did not (60/7 and 9000 updates in 34 iterations). The rollouts, not
# the updates, are most of a CPU iteration. Its target networks follow 50x faster than GA-DDPG's (tau 5e-3, the Q2
# head copied every 200 updates): with GA-DDPG's rates a 6.5k-update run keeps its targets near their
# initialisation, and the critics' mean Q ended at -1.1 to -1.6 against rewards in [0, 1] (docs/results.md, "The
# critic of a short run").
# Another preset lists the fields where it differs from those.
PRESET_DEFAULTS: dict[str, dict[str, Any]] = {
    "cpu": {},
    # GA-DDPG's scale: its encoder, 112x112 camera, batch 256, 500k-transition buffers, 80k updates.
    # A GPU groups a batch in well under a millisecond, so its 2 x 500k rows do not store the grouping (+37 KB each).
    "paper": {"num_envs": 256, "batch_size": 256, "camera": "112x112", "replay_capacity": 500_000,
              "updates": 80_000, "store_groups": False, "lr_schedule": "ga-ddpg",
              "point_norm": PRESETS["paper"].point_norm, **GA_DDPG},
}

# The fields that are traced (`losses.Hyper`, every one a TrainConfig field of the same name).
HYPER_FIELDS: tuple[str, ...] = Hyper._fields

# Fields that may change when a run is resumed; every other field must match the checkpoint's.
RESUMABLE_CHANGES = ("updates", "eval_every", "eval_episodes", "checkpoint_every")


# Fields added after checkpoints were first written, with the value those older runs used.
FIELDS_ADDED_LATER: dict[str, Any] = {"trigger_z": [0.06, 0.11], "normalise": False, "augment": "none",
                                       "aux_symmetric": False, "goal_conditioned": False,
                                       "expert_follow_margin": 0.0, "policy_goals": "expert",
                                       "explore": True, "goal_set_margin": 0.0, "teacher_forcing": False,
                                       "store_objects": False, "dense_radius": 0.0, "dense_weight": 1.0,
                                       "dense_context": False, "dense_moments": False, "max_std": None,
                                       "tau": 1e-4, "hard_update_interval": 3000,
                                       "entropy_in_target": True, "critic_init_scale": None,
                                       "lr_schedule": "ga-ddpg", "schedule_seed": None, "replay_layout": "copy",
                                       "precision": "fp32", "scene": "tabletop", "init_from": None}


def option(default: Any, help: str, **cli: Any) -> Any:
    """A TrainConfig field: its default and its command-line help, and in `cli` what else the option needs
    (argparse's `choices`, `metavar`; `default_text` where --help should say more than the value)."""
    return dataclasses.field(default=default, metadata={"help": help, **cli})


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Every setting of a training run. The defaults are the `cpu` preset's run; `with_preset` gives another
    preset's. Each field's `help` (`option`) is its command-line help (`python -m gatac_jax.train --help`,
    generated from these fields by `cli.add_config_options`); the comments say why a value is what it is."""

    algo: str = option("tac", "bc, ddpg (GA-DDPG) or tac (GA-TAC)", choices=ALGOS)
    q: float = option(1.5, "Tsallis entropic index, tac only")
    # TAC's constant default is 0.2, for dense locomotion rewards; with this task's sparse reward (1 per successful
    # episode) 0.2 drove the policy's std to its maximum within two iterations (a near-uniform exploration that never
    # succeeded), so the default here is 0.01.
    alpha: float = option(0.01, "entropy weight, tac only")
    lam: float = option(0.9, "BC weight; the RL term gets 1 - lam (GA-DDPG: 1 - mix_policy_ratio 0.1)")
    # The critic of the sparse reward hardly pulls the std down, so the entropy term holds it at the bound or at the
    # squashed Gaussian's near-uniform maximum (std ~0.8), whichever is lower (`Actor.log_std_max`). The default
    # 0.1 is the scale of GA-DDPG's exploration noise: at std ~0.8 GA-TAC's policy iterations grasped 4 % of the time
    # and its critic learned the value of that policy; bounded at 0.1, 26-42 % (docs/results.md). Beyond the paper.
    # None: TAC's bound, e^2.
    max_std: float | None = option(0.1, "upper bound of the policy's std before the tanh, tac only (none: TAC's "
                                        "own, e^2)")
    # False: the paper's Eq. (7) as printed, whose target is reward-only, so Q estimates the task's value in [0, 1]
    # rather than entropy terms of several units early in a run (`LossConfig.entropy_in_target`).
    entropy_in_target: bool = option(False, "tac: the critic target carries the entropy term, as TAC's soft "
                                            "target (no: reward-only, the paper's Eq. (7) as printed)")
    # Goal-aux weight (GA-DDPG: 1) and Adam learning rates of the encoders and the MLP heads (GA-DDPG: 1e-3, 3e-4).
    # The cpu preset uses 0.1, 3e-3 and 9e-4: offline BC on the expert buffer of a default run (15k rows, 3000
    # updates) reached a held-out point-matching loss of 1.78 cm with them and ~2.0 cm with GA-DDPG's values; the
    # aux loss (3x the BC loss in size) dominated the small shared encoder's gradient (docs/results.md).
    aux_weight: float = option(0.1, f"goal-aux loss weight {_ga_ddpg('aux_weight')}")
    encoder_lr: float = option(3e-3, f"Adam learning rate of the PointNet++ encoders {_ga_ddpg('encoder_lr')}")
    head_lr: float = option(9e-4, f"AdamW learning rate of the MLP heads {_ga_ddpg('head_lr')}")
    # "ga-ddpg": its step decays at fixed update counts (8k, 16k, ... for the encoders; 20k, 40k, ... for the heads),
    # which a 7.5k-update run never reaches (the paper preset's); "cosine": from the rates above to 0 over
    # `updates` (worse in a cpu run: it halves the mean rate); "wsd", the cpu default: held, then linearly to 0 over
    # the last 20 % of `updates` (`agent.WSD_DECAY_FRACTION`). Against GA-DDPG's steps, the same two runs up to the
    # decay's start, it lifted YCB success from 64.7 % / 55.7 % to 67.2 % / 62.6 % (seeds 0 / 1; docs/results.md).
    # Beyond GA-DDPG.
    lr_schedule: str = option("wsd", "learning-rate decay of both networks: ga-ddpg (its steps: the encoders' "
                                         "at 8k, 16k, ... updates, the heads' at 20k, 40k, ...), cosine (to 0 "
                                         "at the run's last update) or wsd (held, then linearly to 0 over the "
                                         "run's last 20 %); a resumed run with other --updates changes the last "
                                         "two", choices=LR_SCHEDULES)
    # GA-DDPG: the actor and Q1 heads Polyak-averaged with tau 1e-4 every update, the Q2 head copied every 3000
    # updates, over 80k updates: ~8 time constants and ~27 copies per run; the paper preset's. The cpu preset's 5e-3
    # and 200 give its 6.5k updates ~33 time constants and ~32 copies.
    tau: float = option(5e-3, f"Polyak rate of the actor and Q1 target heads {_ga_ddpg('tau')}")
    hard_update_interval: int = option(200, "updates between copies of the Q2 head to its target "
                                            f"{_ga_ddpg('hard_update_interval')}")
    # So that Q starts near 0 and the bootstrapped targets carry no random initial function (`Critic`).
    critic_init_scale: float | None = option(3e-3, "the Q output layers start uniform in [-S, S], DDPG's (none: "
                                                   "Xavier, GA-DDPG's)", metavar="S")
    # Learner changes beyond GA-DDPG, for every algorithm (docs/results.md measures them): scale-free encoder
    # inputs (`PointNetConfig.normalise`), mirror augmentation of the batches (`learn/augment.py`), and goal-aux
    # losses blind to a grasp's half turn about its approach axis (`LossConfig.aux_symmetric`), and an action head
    # that reads the predicted goal (`Actor.goal_conditioned`). The default has the scale-free inputs and the
    # goal-conditioned action head, fed by the dense grasp head below: over two training seeds they lift the cpu
    # default from 23.0 % to 42.0 % YCB success (the GA-DDPG network: --no-normalise --no-goal-conditioned
    # --dense-radius 0; docs/results.md, the ablation table).
    normalise: bool = option(True, "scale-free encoder inputs: ball xyz / radius, cloud xyz about its centroid / "
                                   "0.1 m, goals about the centroid (beyond GA-DDPG)")
    augment: str = option("none", "mirror augmentation of every batch: mirror (left-right) or all (the gripper's "
                                  "four symmetries); beyond GA-DDPG", choices=AUGMENT_MODES)
    aux_symmetric: bool = option(False, "goal-aux loss blind to the grasp's half turn about its approach axis "
                                        "(beyond GA-DDPG)")
    goal_conditioned: bool = option(True, "the actor's action head also reads its own goal prediction (beyond "
                                          "GA-DDPG)")
    # A set-valued goal target (`LossConfig.goal_set_margin`) and teacher forcing of the goal-conditioned action head
    # (`LossConfig.teacher_forcing`), beyond GA-DDPG: together the goal head may pick any grasp the cloud cannot tell
    # from the expert's choice, and the action head turns it into an action.
    goal_set_margin: float = option(0.0, "set-valued goal target: the goal-aux loss matches the grasp nearest the "
                                         "prediction among those at most this far (m of hand-point distance) "
                                         "further from the hand than the expert's (0: the expert's grasp alone, "
                                         "as GA-DDPG)")
    teacher_forcing: bool = option(False, "the goal-conditioned action head reads the expert's goal in the BC loss, "
                                          "its own prediction when acting (needs --goal-conditioned; beyond "
                                          "GA-DDPG)")
    # Beyond GA-DDPG (`LossConfig.dense_radius`).
    dense_radius: float = option(0.03, "> 0: a dense grasp head (each encoder centre predicts the grasp nearest "
                                       "the hand among those whose contact point is within this many m of it) "
                                       "feeds the goal-conditioned action head (needs --goal-conditioned; 0: off, "
                                       "as GA-DDPG)")
    dense_weight: float = option(1.0, "weight of the dense grasp loss")
    dense_context: bool = option(False, "the dense head also reads the encoder's second-layer features at its "
                                        "centre (needs --dense-radius; `Actor.dense_context`)")
    dense_moments: bool = option(False, "the dense head also reads the mean and covariance of its ball's points "
                                        "(needs --dense-radius; `Actor.dense_moments`)")
    # The policy still swings between checkpoints late in a run (evaluations 10-20 points apart 9 iterations
    # apart); a uniform average of the actor's parameters over the run's last iterations, as SWA averages along one
    # run, is a policy that swings less (docs/results.md). Acting in training keeps the online actor; the average
    # is what `evaluate --actor average` evaluates.
    actor_average_from: int | None = option(None, "from this iteration (1-based) on, keep the uniform average of "
                                                  "the actor's parameters at the end of every iteration "
                                                  "(`evaluate --actor average`; none: off)", metavar="ITER")
    seed: int = option(0, "PRNG seed")
    # A population (`python -m gatac_jax.sweep`) shares one schedule, so that the kind of every iteration is the same
    # for all its members and its branches stay real conditionals under vmap; its members record it, and a solo
    # run with the same --schedule-seed repeats one of them exactly.
    schedule_seed: int | None = option(None, "seed of the draw of each iteration's kind, expert or policy "
                                             "(none: --seed)")
    preset: str = option("cpu", "cpu (small encoder, sized for 2 cores) or paper (GA-DDPG's sizes, for a GPU); "
                                "sets the defaults shown here", choices=tuple(PRESET_DEFAULTS), default_text="cpu")
    # bf16 halves the encoder's memory traffic and runs its matrix products on a GPU's bf16 tensor cores; the
    # parameters, Adam's state, the losses and everything after the pooling stay float32 (docs/benchmarks.md).
    precision: str = option("fp32", "compute precision of the PointNet++ encoders' MLPs: fp32, or bf16 (bfloat16 "
                                    "products and activations, float32 parameters and optimiser state)",
                            choices=tuple(PRECISIONS))
    # The encoder presets say whether their point-wise MLPs have LayerNorm (`PointNetConfig.point_norm`: the cpu
    # preset not, GA-DDPG's network yes, in place of its BatchNorm); off, the paper update runs ~1.5x faster on an
    # H100 in bf16 (docs/benchmarks.md).
    point_norm: bool = option(PRESETS["cpu"].point_norm, "LayerNorm in the encoders' point-wise MLPs (SA1, SA2); "
                                                         "the paper preset's default is on")
    # Beyond the paper, which evaluates its tabletop agents on the handover without further training: the handover
    # benchmark's scene (`env/handover.py`) for fine-tuning a tabletop run (--init-from) on it, with the handover
    # expert (`expert/handover.py`). Its episodes start with the object already held out, so that their policy
    # phase is the "hold" variant's; the periodic evaluation runs that variant of the benchmark.
    scene: str = option("tabletop", "tabletop (GA-DDPG's task) or handover (the handover benchmark's scene, the "
                                    "object held out from the first step, with the handover expert)",
                        choices=SCENES)
    init_from: str | None = option(None, "start from the networks of this run's latest checkpoint (parameters and "
                                         "targets; fresh optimiser states, buffers and update count): "
                                         "fine-tuning; the networks must have the same shapes (none: a fresh "
                                         "initialisation)", metavar="RUN_DIR")
    objects: str = option("train", "train (procedural shapes), ycb, a mesh file / folder (needs --scale), or a "
                                   "comma-separated list of these (train,meshes/: both in one batch)")
    scale: float | None = option(None, "mesh units -> metres, for mesh paths (of --objects and --eval-objects)")
    object_count: int = option(500, "procedural training shapes (--objects train)")
    eval_objects: str = option("ycb", "objects of the periodic evaluation (as --objects)")
    num_envs: int = option(32, "envs per rollout iteration (one episode each)")
    batch_size: int = option(128, "transitions per update: half expert buffer, half online buffer")
    updates: int = option(7_500, "gradient updates in all (the run's length)")
    # GA-DDPG: 20 updates per iteration of 7 one-episode workers, the paper preset's; the cpu preset's 1.5x that.
    updates_per_episode: float = option(30 / 7, "gradient updates per collected episode (GA-DDPG's: "
                                                f"{GA_DDPG_UPDATES} per {GA_DDPG_WORKERS})")
    replay_capacity: int = option(30_000, "transitions per buffer (expert and online)")
    replay_layout: str = option("copy", "copy (each row stores its next observation) or linked (a reference to the "
                                        "next row's cloud: half the bytes, the same batches; `learn/replay.py`)",
                                choices=REPLAY_LAYOUTS)
    store_groups: bool = option(True, "rows keep both clouds' PointNet++ grouping, computed once "
                                      "(`replay.group_spec`)")
    store_objects: bool = option(True, "rows keep their object's id and pose in the hand frame "
                                       "(`replay.OBJECT_FIELDS`; the dense head needs them)")
    warmup_iterations: int = option(1, "first iterations: expert episodes only, no updates (GA-DDPG fills for 10)")
    expert_ratio: float = option(0.5, "probability that an iteration is an expert (DART) iteration")
    # None is the algorithm's own, EXPERT_INIT_STEPS, or 0 for bc (GA-DDPG's BC acts from the first step). See
    # `expert_init_steps`.
    expert_init_max: int | None = option(None, "policy iterations: the expert acts for the first k ~ U{0..MAX} "
                                               "steps", default_text=f"none: {EXPERT_INIT_STEPS}, bc 0, as GA-DDPG",
                                               metavar="MAX")
    # False: they act with tanh(mean), as bc always does (its exploration is the expert's DART and DAgger labels).
    explore: bool = option(True, "policy iterations explore: tac samples from its policy, ddpg adds clipped "
                                 "Gaussian noise to tanh(mean) (no: tanh(mean), as bc)")
    dagger_steps: tuple[int, int] = option((6, 18), "policy steps [START, STOP) whose states may get the expert's "
                                                    "label (GA-DDPG's 6 18)", metavar=("START", "STOP"))
    dagger_prob: float = option(0.5, "probability that a step in the DAgger window is labelled")
    # GA-DDPG keeps them unlabelled (`expert_flag` 0).
    label_expert_init: bool = option(False, "policy iterations: label the expert-acted first steps too")
    # As GA-DDPG's DAgger replans with OMG (whose goal-set projection chooses the goal again); `Expert.replan`.
    replan_candidates: int = option(0, "label the learner's steps toward the grasp the expert would choose at the "
                                       "visited state, among this many nearest; 0: toward the episode's first "
                                       "choice")
    # Among the grasps of the best tier (`ExpertConfig.follow_margin`); GA-DDPG's choice is OMG's, from the start
    # configuration.
    expert_follow_margin: float = option(0.0, "the expert's grasp of a training episode: among grasps this close "
                                              "(m of hand-point distance) to the nearest, the one nearest the "
                                              "actor's predicted goal at the reset; 0: the nearest")
    # "nearest" is GA-DDPG's goal for explore episodes without DAgger; with it the goal-aux losses train on every
    # policy row (`LossConfig.aux_on_policy_rows`), so the goal heads also learn the learner's own states.
    policy_goals: str = option("expert", "goal of the policy iterations' rows: expert (the grasp of the DAgger "
                                         "labels; goal-aux on successful episodes only, as GA-DDPG) or nearest "
                                         "(the grasp nearest the hand at each state; goal-aux on every row)",
                               choices=POLICY_GOALS)
    explore_noise: float = option(0.1, "ddpg: exploration noise, Gaussian std as a fraction of each action limit")
    explore_noise_clip: float = option(0.25, "ddpg: the exploration noise is clipped at this fraction of each "
                                             "action limit")
    horizon: int = option(EnvConfig.horizon, "policy steps per episode")
    camera: str = option("56x56", "wrist camera HxW")
    # Handover-Sim's box reaches 0.11 m (the fingertips) and fires about one 1.6 cm approach step before the
    # expert's grasp: the expert itself, closing on it, lifts 66 % of the YCB proxies; with 0.09 m, 92 %
    # (docs/results.md). GA-DDPG's own tabletop trigger is stricter still (object pixels closer than 4.5 cm to the
    # camera: hand z < 0.081 m).
    trigger_z: tuple[float, float] = option(EnvConfig.trigger_z_range, "the grasp trigger's cage box along the "
                                                                       "approach, m in the hand frame "
                                                                       "(Handover-Sim's: 0.06 0.11)",
                                            metavar=("MIN", "MAX"))
    # An evaluation of the cpu run takes ~45 s of its ~30 minutes on 2 cores (its first ~3 minutes, building the
    # evaluator), so the default evaluates at iteration 28 and at the end.
    eval_every: int = option(28, "iterations between evaluations, 0 for none (a run also evaluates at its end)")
    eval_episodes: int = option(36, "episodes per evaluation, spread over the eval objects")
    checkpoint_every: int = option(10, "iterations between checkpoints; one is also written at the end")

    def __post_init__(self):
        def need(ok: bool, message: str):
            if not ok:
                raise ValueError(message)

        # First, so that no later check sees an inf or a NaN: one-sided checks (q > 0) let inf through, and inf
        # updates-per-episode only failed (OverflowError) once the run folder had been written.
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            floats = [v for v in (value if isinstance(value, tuple) else (value,)) if isinstance(v, float)]
            need(all(math.isfinite(v) for v in floats), f"{field.name.replace('_', '-')} must be finite, got {value}")
        need(self.algo in ALGOS, f"algo must be one of {', '.join(ALGOS)}; got {self.algo!r}")
        need(self.preset in PRESETS, f"preset must be one of {sorted(PRESETS)}; got {self.preset!r}")
        need(self.precision in PRECISIONS, f"precision must be one of {', '.join(PRECISIONS)}; got {self.precision!r}")
        need(self.q > 0, f"q must be > 0, got {self.q}")
        need(self.alpha >= 0, f"alpha must be >= 0, got {self.alpha}")
        log_std_upper(self.max_std)  # raises ValueError for a bound outside TAC's range
        need(0.0 <= self.lam <= 1.0, f"lam must be in [0, 1], got {self.lam}")
        need(self.aux_weight >= 0, f"aux-weight must be >= 0, got {self.aux_weight}")
        need(self.encoder_lr > 0 and self.head_lr > 0, "encoder-lr and head-lr must be > 0")
        need(0.0 < self.tau <= 1.0, f"tau must be in (0, 1], got {self.tau}")
        need(self.lr_schedule in LR_SCHEDULES,
             f"lr-schedule must be one of {', '.join(LR_SCHEDULES)}; got {self.lr_schedule!r}")
        need(self.critic_init_scale is None or self.critic_init_scale > 0,
             f"critic-init-scale must be > 0, got {self.critic_init_scale}")
        for name in ("num_envs", "batch_size", "updates", "replay_capacity", "horizon", "eval_episodes",
                     "hard_update_interval", "object_count", "checkpoint_every"):
            need(getattr(self, name) >= 1, f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        need(self.updates_per_episode > 0, f"updates-per-episode must be > 0, got {self.updates_per_episode}")
        need(self.eval_every >= 0 and self.warmup_iterations >= 0, "eval-every and warmup must be >= 0")
        need(0.0 <= self.expert_ratio <= 1.0 and 0.0 <= self.dagger_prob <= 1.0,
             "expert-ratio and dagger-prob must be in [0, 1]")
        need(self.expert_init_max is None or self.expert_init_max >= 0, "expert-init-max must be >= 0")
        need(self.actor_average_from is None or self.actor_average_from >= 1,
             f"actor-average-from must be >= 1, got {self.actor_average_from}")
        need(self.replan_candidates >= 0, f"replan-candidates must be >= 0, got {self.replan_candidates}")
        need(self.scale is None or self.scale > 0, f"scale must be > 0, got {self.scale}")
        need(self.explore_noise >= 0 and self.explore_noise_clip >= 0,
             "explore-noise and explore-noise-clip must be >= 0")
        need(self.expert_follow_margin >= 0,
             f"expert-follow-margin must be >= 0, got {self.expert_follow_margin}")
        need(len(self.dagger_steps) == 2 and 0 <= self.dagger_steps[0] <= self.dagger_steps[1],
             f"dagger-steps must be START STOP with 0 <= START <= STOP, got {self.dagger_steps}")
        need(len(self.trigger_z) == 2 and 0.0 <= self.trigger_z[0] < self.trigger_z[1],
             f"trigger-z must be MIN MAX with 0 <= MIN < MAX, got {self.trigger_z}")
        need(self.policy_goals in POLICY_GOALS,
             f"policy-goals must be one of {', '.join(POLICY_GOALS)}; got {self.policy_goals!r}")
        need(self.scene in SCENES, f"scene must be one of {', '.join(SCENES)}; got {self.scene!r}")
        need(self.replay_layout in REPLAY_LAYOUTS,
             f"replay-layout must be one of {', '.join(REPLAY_LAYOUTS)}; got {self.replay_layout!r}")
        need(self.augment in AUGMENT_MODES, f"augment must be one of {', '.join(AUGMENT_MODES)}; got {self.augment!r}")
        need(self.goal_set_margin >= 0, f"goal-set-margin must be >= 0, got {self.goal_set_margin}")
        need(not self.teacher_forcing or self.goal_conditioned, "teacher-forcing needs --goal-conditioned")
        # Both act on the global goal head, which the dense head replaces as the action head's input.
        need(not self.teacher_forcing or self.dense_radius == 0, "teacher-forcing needs --dense-radius 0")
        need(self.goal_set_margin == 0 or self.dense_radius == 0, "goal-set-margin needs --dense-radius 0")
        need(self.goal_set_margin == 0 or self.augment == "none", "goal-set-margin needs --augment none")
        need(self.goal_set_margin == 0 or not self.aux_symmetric, "goal-set-margin replaces --aux-symmetric "
             "(the grasp sets hold both half turns)")
        need(self.goal_set_margin == 0 or self.store_objects, "goal-set-margin needs rows that store their object")
        need(self.dense_radius >= 0 and self.dense_weight >= 0, "dense-radius and dense-weight must be >= 0")
        need(self.dense_radius == 0 or self.goal_conditioned,
             "dense-radius needs --goal-conditioned (the action head reads the dense grasp), or use --dense-radius 0")
        need(self.dense_radius == 0 or self.augment == "none",
             "dense-radius needs --augment none (its grasp sets are not mirrored), or use --dense-radius 0")
        need(self.dense_radius == 0 or self.store_objects, "dense-radius needs rows that store their object")
        need(self.dense_radius > 0 or not (self.dense_context or self.dense_moments),
             "dense-context and dense-moments need --dense-radius")
        need(not self.teacher_forcing or self.policy_goals == "expert",
             "teacher-forcing needs --policy-goals expert (the goal its action labels point at)")
        parse_camera(self.camera)  # raises ValueError on a bad value
        need(self.camera != "none", "training needs the camera: the policy observes point clouds")

    # ----------------------------------------------------------------- derived
    @property
    def expert_init_steps(self) -> int:
        """The most expert-acted first steps of a policy iteration (`expert_init_max`, or the algorithm's own)."""
        if self.expert_init_max is not None:
            return self.expert_init_max
        return 0 if self.algo == "bc" else EXPERT_INIT_STEPS

    @property
    def updates_per_iteration(self) -> int:
        return max(1, round(self.updates_per_episode * self.num_envs))

    @property
    def updates_in_run(self) -> int:
        """The updates a run does: `updates` rounded up to whole iterations (the cosine and wsd schedules end there)."""
        return (self.iterations - self.warmup_iterations) * self.updates_per_iteration

    @property
    def iterations(self) -> int:
        """Rollout iterations to reach `updates` (warm-up iterations do no updates)."""
        return self.warmup_iterations + math.ceil(self.updates / self.updates_per_iteration)

    def env_config(self) -> EnvConfig:
        return EnvConfig(horizon=self.horizon, camera=parse_camera(self.camera),
                         trigger_z_range=tuple(self.trigger_z))

    def handover_config(self) -> HandoverConfig:
        """The training episodes' handover scene (`scene` "handover"): the robot and camera of `env_config`, the
        object held out from the start, no wait, and `HANDOVER_TAIL_STEPS` after the policy's steps."""
        return HandoverConfig(env=self.env_config(), start_held=True,
                              timeout=(self.horizon + HANDOVER_TAIL_STEPS) * self.env_config().control_dt)

    def agent_config(self) -> AgentConfig:
        return AgentConfig(preset=self.preset, loss=LossConfig(algo=self.algo, aux_symmetric=self.aux_symmetric,
                                                               aux_on_policy_rows=self.policy_goals == "nearest",
                                                               goal_set_margin=self.goal_set_margin,
                                                               teacher_forcing=self.teacher_forcing,
                                                               dense_radius=self.dense_radius,
                                                               dense_weight=self.dense_weight,
                                                               entropy_in_target=self.entropy_in_target),
                           normalise=self.normalise, precision=self.precision, point_norm=self.point_norm,
                           augment=self.augment, goal_conditioned=self.goal_conditioned,
                           dense_context=self.dense_context, dense_moments=self.dense_moments,
                           max_std=self.max_std, hard_update_interval=self.hard_update_interval,
                           critic_init_scale=self.critic_init_scale, lr_schedule=self.lr_schedule,
                           total_updates=self.updates_in_run)

    def hyper(self) -> Hyper:
        """The traced hyper-parameters of the run, arrays of shape () float32 (`HYPER_FIELDS`)."""
        import jax.numpy as jnp

        return Hyper(**{name: jnp.float32(getattr(self, name)) for name in HYPER_FIELDS})

    @property
    def schedule_key_seed(self) -> int:
        """The seed of the iteration-kind schedule (`schedule_seed`, or the run's seed)."""
        return self.seed if self.schedule_seed is None else self.schedule_seed

    # ------------------------------------------------------------ round trips
    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ValueError(f"unknown config fields {unknown}")
        if "explore" not in data:  # older runs stored 15 for every algorithm, and bc used 0 whatever it stored
            data = dict(data, expert_init_max=None if data.get("algo") == "bc" else data.get("expert_init_max"))
            if data["expert_init_max"] == 15:
                data["expert_init_max"] = None
        if "point_norm" not in data:  # older runs had their encoder preset's
            data = dict(data, point_norm=PRESETS[data.get("preset", "cpu")].point_norm)
        data = {**FIELDS_ADDED_LATER, **data}
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})

    def mismatches(self, other: "TrainConfig") -> list[str]:
        """Fields (other than RESUMABLE_CHANGES) where `other` differs, as 'name: mine != other' strings."""
        a, b = self.to_dict(), other.to_dict()
        return [f"{k}: {a[k]!r} != {b[k]!r}" for k in a if k not in RESUMABLE_CHANGES and a[k] != b[k]]


def with_preset(preset: str, **overrides: Any) -> TrainConfig:
    """A config with `preset`'s defaults, then `overrides`."""
    if preset not in PRESET_DEFAULTS:
        raise ValueError(f"preset must be one of {sorted(PRESET_DEFAULTS)}; got {preset!r}")
    return TrainConfig(**dict(PRESET_DEFAULTS[preset], preset=preset, **overrides))


def defaults_for_argv(argv: list[str]) -> TrainConfig:
    """The defaults of the preset a command line names (`--preset P`), else the cpu preset's: what its --help shows
    and what its options override. A bad preset gets the cpu preset's here and is the full parser's to report."""
    import argparse

    preset = argparse.ArgumentParser(add_help=False)
    preset.add_argument("--preset", nargs="?")
    chosen = preset.parse_known_args(argv)[0].preset
    return with_preset(chosen) if chosen in PRESET_DEFAULTS else TrainConfig()
