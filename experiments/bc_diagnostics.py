"""What limits the default run's behaviour cloning: offline studies on the replay buffers of a finished run.

Each study loads the final checkpoint of RUN (its expert buffer holds every expert-iteration transition, up to the
buffer's capacity), splits the expert rows 80/20 in insertion order (so the held-out rows come from later episodes)
and reports the BC point-matching loss (m, mean L1 over the 6 control points, as in training) on the held-out rows.

  features  the run's own actor, baselines (constant actions) and a 256x256 MLP from summary features of each row (the goal, the
            cloud's centroid and bounding box, the remaining steps) to the expert action and the goal: how much of
            the expert's action the goal explains, and how much simple cloud statistics do.
  offline   the cpu-preset actor trained from scratch on the expert rows alone (BC + weighted goal-aux, the agent's
            optimiser with its rates scaled), then its closed-loop success on the YCB proxies (10 episodes each, deterministic policy).
            With --teacher-forcing (and --set goal_conditioned=true) the action head reads the row's true goal in
            training and its own prediction when it acts: the privileged study's goal -> action map, fed the
            goal head's estimate. --train-fraction trains on the earliest part of the training rows only (a data
            scaling curve with the same held-out rows). Reports held-out BC and goal-aux point matching.
  failures  how the run's deterministic policy fails on the YCB proxies (10 episodes each): how often the trigger
            (not the horizon) closed the hand, at which step, and how far the hand then was from the object's
            nearest grasp (GA-DDPG's hand-point distance, m).
  privileged  an upper bound for a learner that knows the goal: a 256x256 MLP from (goal, remaining steps) to
            the expert action, trained on the expert rows, then driven closed loop on the YCB proxies (10 episodes
            each) with the true goal of every step (the expert's grasp in the current hand frame) and the env's
            point-cloud trigger deciding when to close, as for the real policy.
  goal_error  the actor's goal-head error per episode step on the YCB proxies (held out from training): along
            the expert's episodes against its goal, and along the policy's against the nearest grasp of the set.
  choice    how ambiguous the expert's grasp choice is at the resets of the run's training objects (128 resets,
            all grasps): how often the choice is the nearest grasp by hand-point distance (else an IK or rotation
            tier overruled it), and how much further the nearest clearly different grasp (> 5 cm from the nearest)
            is: a near-tie the cloud cannot show is a target a regression can only average.
  nearest   how often the expert's goal label is the object's grasp nearest the hand, by step, and what MLPs
            from the K grasps nearest the hand (K = 1, 8; privileged: from the rows' object poses) predict of the
            expert's goal and action (a run whose rows store their objects).
  dense     the dense grasp head alone (its loss only), trained from scratch on the expert rows of a run that
            stores its objects: held-out per-centre point matching beside trivial heads, for other encoders
            (--set normalise=true, --sa1) and denser grasp sets (--max-grasps).
  trainer   the trainer's own update (`agent.update` on half-expert / half-online batches, --algo) from scratch on
            both final buffers, with the run's config, then the same closed-loop success. --expert-batch draws the
            batches from the expert buffer alone (the offline study's data, through the trainer's losses).

Usage (docs/results.md lists what each gave):
  python experiments/bc_diagnostics.py features RUN
  python experiments/bc_diagnostics.py offline RUN --aux-weight 0.1 --lr-scale 3 --updates 6000 --eval-at 1500,3000,6000
  python experiments/bc_diagnostics.py offline RUN --set goal_conditioned=true --teacher-forcing --aux-weight 0.1 --lr-scale 3
  python experiments/bc_diagnostics.py offline RUN --aux-weight 0.1 --lr-scale 3 --train-fraction 0.25
  python experiments/bc_diagnostics.py trainer RUN --algo tac --updates 3000
  python experiments/bc_diagnostics.py trainer RUN --algo bc --expert-batch
  python experiments/bc_diagnostics.py failures RUN
  python experiments/bc_diagnostics.py privileged RUN --updates 4000
  python experiments/bc_diagnostics.py goal_error RUN
  python experiments/bc_diagnostics.py choice RUN
  python experiments/bc_diagnostics.py nearest RUN
  python experiments/bc_diagnostics.py dense RUN --updates 2000 --set normalise=true --max-grasps 256
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time

from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.learn.losses import ALGOS, delayed_metric_means

CHUNK = 250  # updates per compiled scan


def load_run(run: str):
    from gatac_jax.training import checkpoint
    from gatac_jax.training.trainer import init_carry

    config, _, _ = checkpoint.load_config(run)
    return config, checkpoint.restore_carry(run, init_carry(config))


def expert_rows(carry) -> tuple[dict, int, int]:
    """(rows as float32/bool device arrays, number of rows, first held-out row)."""
    import jax.numpy as jnp

    n = int(carry.expert_buffer.size)
    rows = {k: (v[:n].astype(jnp.float32) if v.dtype == jnp.float16 else v[:n])
            for k, v in carry.expert_buffer.data.items()}
    return rows, n, int(0.8 * n)


def bc_loss(pred_action, rows):
    from gatac_jax.learn import losses

    return losses.point_matching(losses.action_control_points(pred_action),
                                 losses.action_control_points(rows["expert_action"]), rows["expert"])


def goal_loss(pred_goal, rows):
    from gatac_jax.learn import losses

    return losses.point_matching(losses.goal_control_points(pred_goal), losses.goal_control_points(rows["goal"]),
                                 rows["success"])


def fit_adam(loss, params, train_rows: int, steps: int, batch: int = 256):
    """`steps` Adam steps (lr 1e-3) on `loss(params, idx)` over random batches of the first `train_rows` rows,
    compiled as one scan; returns the parameters."""
    import jax
    import optax

    opt = optax.adam(1e-3)

    @jax.jit
    def fit(params, state, key):
        def one(carry, k):
            params, state = carry
            grads = jax.grad(loss)(params, jax.random.randint(k, (batch,), 0, train_rows))
            updates, state = opt.update(grads, state, params)
            return (optax.apply_updates(params, updates), state), None

        return jax.lax.scan(one, (params, state), jax.random.split(key, steps))[0]

    return fit(params, opt.init(params), jax.random.PRNGKey(1))[0]


def with_overrides(config, assignments: list[str]):
    """`config` with FIELD=VALUE assignments (--set) of TrainConfig fields, values parsed as JSON (else str)."""
    import json

    changes = {}
    for item in assignments:
        name, _, value = item.partition("=")
        try:
            changes[name] = json.loads(value)
        except json.JSONDecodeError:
            changes[name] = value
    return dataclasses.replace(config, **changes)


def study_features(args) -> None:
    import flax.linen as nn
    import jax
    import jax.numpy as jnp

    from gatac_jax.learn.networks import normalise_goal, squash

    config, carry = load_run(args.run)
    rows, n, split = expert_rows(carry)
    test = {k: v[split:] for k, v in rows.items()}
    mean_action = jnp.mean(rows["expert_action"][:split], axis=0)
    print(f"{n} expert rows, {n - split} held out")
    own = config.agent_config().actor.apply(carry.agent.actor_params, test["points"], test["valid"],
                                            test["remaining"])[0]
    print(f"the run's own actor (trained on these rows too): BC {float(bc_loss(squash(own), test)):.4f} m")
    print(f"constant action (training mean): held-out BC {float(bc_loss(jnp.broadcast_to(mean_action, test['expert_action'].shape), test)):.4f} m")
    print(f"zero action:                     held-out BC {float(bc_loss(jnp.zeros_like(test['expert_action']), test)):.4f} m")

    valid = rows["valid"]
    count = jnp.maximum(jnp.sum(valid, axis=1, keepdims=True), 1)
    centroid = jnp.sum(rows["points"] * valid[..., None], axis=1) / count
    low = jnp.min(jnp.where(valid[..., None], rows["points"], 1e3), axis=1)
    high = jnp.max(jnp.where(valid[..., None], rows["points"], -1e3), axis=1)
    remaining = rows["remaining"][:, None]
    inputs = {"remaining": [remaining], "goal + remaining": [rows["goal"], remaining],
              "centroid + bbox + remaining": [centroid, low, high, remaining],
              "goal + centroid + bbox + remaining": [rows["goal"], centroid, low, high, remaining]}

    class Mlp(nn.Module):
        @nn.compact
        def __call__(self, x):
            for width in (256, 256):
                x = nn.relu(nn.Dense(width)(x))
            return squash(nn.Dense(6)(x)), normalise_goal(nn.Dense(7)(x))

    model = Mlp()
    for name, parts in inputs.items():
        x = jnp.concatenate(parts, axis=1)
        x = (x - x[:split].mean(0)) / (x[:split].std(0) + 1e-6)  # standardised on the training rows

        def loss(params, idx):
            action, goal = model.apply(params, x[idx])
            sub = {k: v[idx] for k, v in rows.items()}
            bc, aux = bc_loss(action, sub), goal_loss(goal, sub)
            return bc + aux, (bc, aux)

        params = fit_adam(lambda p, idx: loss(p, idx)[0], model.init(jax.random.PRNGKey(0), x[:1]), split,
                          args.updates)
        bc, aux = loss(params, jnp.arange(split, n))[1]
        print(f"MLP on {name:36s} held-out BC {float(bc):.4f} m, goal {float(aux):.4f} m")


def closed_loop(config, actor_params) -> str:
    import numpy as np

    from gatac_jax.objects import ycb
    from gatac_jax.training.trainer import PolicyEvaluator

    evaluators = closed_loop.__dict__.setdefault("evaluators", {})  # one compiled evaluation per network
    key = config.agent_config()
    if key not in evaluators:
        evaluators[key] = PolicyEvaluator(dataclasses.replace(config, seed=0), ycb.proxies())
    success = evaluators[key].run(actor_params, 10, seed=1000)["success"]
    return f"YCB {success.mean():.3f} {np.round(success, 1).tolist()}"


def study_offline(args) -> None:
    import jax
    import jax.numpy as jnp
    import optax

    from gatac_jax.learn import agent
    from gatac_jax.learn import augment, losses
    from gatac_jax.learn.networks import select_dense_grasp, squash

    run_config, carry = load_run(args.run)
    config = with_overrides(run_config, args.set)
    if (args.teacher_forcing or config.teacher_forcing) and not config.goal_conditioned:
        raise SystemExit("error: --teacher-forcing needs --set goal_conditioned=true")
    rows, n, split = expert_rows(carry)
    train_rows = max(1, int(args.train_fraction * split))  # the first rows of the training split
    print(f"{n} expert rows: training on the first {train_rows}, {n - split} held out", flush=True)
    if args.own:
        print(f"run's own actor: {closed_loop(run_config, carry.agent.actor_params)}", flush=True)
    agent_config = config.agent_config()
    actor = agent_config.actor  # the run's network with the --set options
    params = actor.init(jax.random.PRNGKey(0), rows["points"][:1], rows["valid"][:1], rows["remaining"][:1])
    ga_ddpg = losses.Hyper(q=1.5, alpha=0.0, lam=1.0)  # GA-DDPG's rates (the defaults of Hyper), scaled
    opt = agent.optimizer(agent.AgentConfig(), ga_ddpg._replace(encoder_lr=ga_ddpg.encoder_lr * args.lr_scale,
                                                              head_lr=ga_ddpg.head_lr * args.lr_scale))

    loss_config = dataclasses.replace(agent_config.loss, aux_on_policy_rows=False)  # expert rows: successes
    dense = loss_config.dense_radius > 0
    if loss_config.needs_goal_sets:
        if "object_id" not in rows:
            raise SystemExit("error: a set-valued or dense goal needs a run whose rows store object_id and object_pose")
        from gatac_jax.objects import library

        lib = library.load(config.objects, config.scale, count=config.object_count)
        grasp_points = losses.grasp_control_points(jnp.asarray(lib.grasp_poses, jnp.float32))
        grasp_valid = jnp.asarray(lib.grasp_valid)

    def loss(params, batch, key=None, forced=args.teacher_forcing or config.teacher_forcing):
        """Returns (loss, (BC, goal-aux to the expert's grasp, and for a dense head (else 0): its chosen grasp's
        point matching to the expert's grasp and to the nearest grasp of the set, and its own loss))."""
        if key is not None:
            batch = augment.augment_batch(batch, key, agent_config.augment)
        if loss_config.needs_goal_sets:
            batch = losses.with_goal_sets(batch, grasp_points, grasp_valid)
        inputs = (params, batch["points"], batch["valid"], batch["remaining"])
        goal_in = batch["goal"] if forced else None
        if dense:
            (mean, _, goal), sown = actor.apply(*inputs, goal_in=goal_in, mutable=["intermediates"])
            grasps, logits, centre_xyz, centre_valid = sown["intermediates"]["dense_grasps"][0]
            match, score = losses.dense_grasp_loss(grasps, logits, centre_xyz, centre_valid,
                                                   batch["goal_set_points"], batch["goal_set_valid"],
                                                   loss_config.dense_radius)
            chosen = select_dense_grasp(grasps, logits, centre_valid, goal)
            dense_goal = losses.goal_loss(chosen, batch["goal"], batch["success"], False)
            to_set = jnp.where(batch["goal_set_valid"], losses.pm_rows(losses.goal_control_points(chosen)[:, None],
                                                                        batch["goal_set_points"]), jnp.inf)
            dense_to_set = jnp.mean(jnp.min(to_set, axis=1))
            dense_loss = loss_config.dense_weight * (match + losses.DENSE_SCORE_WEIGHT * score)
        else:
            mean, _, goal = actor.apply(*inputs, goal_in=goal_in)
            dense_goal = dense_loss = dense_to_set = match = jnp.float32(0.0)
        bc = bc_loss(squash(mean), batch)
        # The reported goal error is always to the expert's grasp; the trained one follows the config.
        aux = losses.goal_loss(goal, batch["goal"], batch["success"], loss_config.aux_symmetric)
        trained = losses.goal_aux_loss(goal, batch, loss_config) if config.goal_set_margin > 0 else aux
        return bc + args.aux_weight * trained + dense_loss, (bc, aux, dense_goal, dense_to_set, match)

    @jax.jit
    def chunk(params, state, ema, key):
        def one(carry, k):
            params, state, ema = carry
            idx = jax.random.randint(k, (config.batch_size,), 0, train_rows)
            (_, (bc, *_)), grads = jax.value_and_grad(loss, has_aux=True)(params, {f: v[idx] for f, v in rows.items()},
                                                                    jax.random.fold_in(k, 1))
            updates, state = opt.update(grads, state, params)
            params = optax.apply_updates(params, updates)
            ema = jax.tree.map(lambda e, p: e + (1.0 - args.ema) * (p - e), ema, params)
            return (params, state, ema), bc

        (params, state, ema), bc = jax.lax.scan(one, (params, state, ema), jax.random.split(key, CHUNK))
        return params, state, ema, jnp.mean(bc)

    def held_out(params):
        """Held-out BC and goal-aux point matching (m), with the actor's own goal, as it acts."""
        bc_sum = aux_sum = dense_sum = aux_rows = to_set_sum = match_sum = 0.0
        for lo in range(split, n, 512):
            hi = min(lo + 512, n)
            chunk_rows = {f: v[lo:hi] for f, v in rows.items()}
            bc, aux, dense_goal, to_set, match = loss(params, chunk_rows, forced=False)[1]
            to_set_sum += float(to_set) * (hi - lo)
            match_sum += float(match) * (hi - lo)
            successes = float(jnp.sum(chunk_rows["success"]))  # the goal-aux mean is over these rows only
            bc_sum += float(bc) * (hi - lo)
            aux_sum += float(aux) * successes
            dense_sum += float(dense_goal) * successes
            aux_rows += successes
        text = f"held-out BC {bc_sum / (n - split):.4f} m, goal {aux_sum / max(aux_rows, 1.0):.4f} m"
        if dense:
            text += (f", dense: chosen grasp to the expert's {dense_sum / max(aux_rows, 1.0):.4f} m, to the set's "
                     f"nearest {to_set_sum / (n - split):.4f} m, per-centre match {match_sum / (n - split):.4f} m")
        return text

    state, ema, t0 = opt.init(params), params, time.perf_counter()
    for i in range(args.updates // CHUNK):
        params, state, ema, bc = chunk(params, state, ema, jax.random.fold_in(jax.random.PRNGKey(1), i))
        done = (i + 1) * CHUNK
        if done in args.eval_at:
            print(f"aux {args.aux_weight:g}, lr x{args.lr_scale:g}, {done} updates: batch BC {float(bc):.4f} m, "
                  f"{held_out(params)}, {closed_loop(config, params)} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
            if args.ema:
                print(f"  EMA {args.ema:g} of the weights: {held_out(ema)}, "
                      f"{closed_loop(config, ema)}", flush=True)


def ycb_env(config):
    """The YCB proxies' env (the run's env config) and their expert (grasp sets)."""
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.expert.policy import Expert
    from gatac_jax.objects import library

    lib = library.load("ycb")
    env = GraspEnv(lib.objects, config.env_config())
    return env, Expert(env, lib.grasp_poses, lib.grasp_valid)


def study_failures(args) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gatac_jax.env.grasp import POLICY
    from gatac_jax.expert.policy import hand_point_distances
    from gatac_jax.sim import control
    from gatac_jax.training.trainer import make_act

    config, carry = load_run(args.run)
    env, expert = ycb_env(config)
    act = make_act(config, carry.agent.actor_params, deterministic=True)

    def nearest_grasp(state):
        """Hand-point distance (m) from the hand to the nearest valid grasp of the env's object."""
        rots, poss = expert.world_grasps(state)
        hand_pos, hand_rot = control.hand_pose(state.data, env.index)
        d = hand_point_distances(hand_rot, hand_pos, rots, poss)
        return jnp.min(jnp.where(expert.grasp_valid[state.info["object_id"]], d, jnp.inf))

    @jax.jit
    def episodes(keys, object_ids):
        state = jax.vmap(env.reset)(keys, object_ids)

        def body(carry, key):
            state, at_close = carry
            acted = (state.info["phase"] == POLICY) & ~state.done  # this step runs a policy action
            state = jax.vmap(env.step)(state, act(state.obs, key))
            # Kept after the last policy action: where the hand was when it closed.
            at_close = jnp.where(acted, jax.vmap(nearest_grasp)(state), at_close)
            return (state, at_close), None

        init = (state, jax.vmap(nearest_grasp)(state))
        (state, at_close), _ = jax.lax.scan(body, init, jax.random.split(keys[0], env.config.steps_per_episode))
        return state.info["success"], state.info["fell"], state.info["step"], at_close

    k, per_object = env.num_objects, 10
    ids = np.arange(k * per_object) % k
    success, fell, steps, distance = (np.asarray(x) for x in episodes(
        jax.random.split(jax.random.PRNGKey(1000), ids.size), jnp.asarray(ids, jnp.int32)))
    triggered = ~fell & (steps < env.config.horizon)
    print(f"success {success.mean():.3f}; closed by the trigger {triggered.mean():.2f} (median step "
          f"{np.median(steps[triggered]) if triggered.any() else float('nan'):.0f}), by the horizon "
          f"{(~fell & ~triggered).mean():.2f}, fell {fell.mean():.2f}")
    for name, rows in (("successes", success), ("failures", ~success)):
        if rows.any():
            q = np.percentile(distance[rows], [25, 50, 75])
            print(f"{name}: hand-point distance to the nearest grasp at the close, quartiles "
                  f"{q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f} m ({rows.sum()} episodes)")


def study_privileged(args) -> None:
    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gatac_jax.expert.policy import Expert
    from gatac_jax.learn.networks import squash
    from gatac_jax.sim import control

    config, carry = load_run(args.run)
    rows, n, split = expert_rows(carry)
    x = jnp.concatenate([rows["goal"], rows["remaining"][:, None]], axis=1)
    x_mean, x_std = x[:split].mean(0), x[:split].std(0) + 1e-6  # standardised on the training rows

    class Mlp(nn.Module):
        @nn.compact
        def __call__(self, goal, remaining):
            h = (jnp.concatenate([goal, remaining[..., None]], axis=-1) - x_mean) / x_std
            for width in (256, 256):
                h = nn.relu(nn.Dense(width)(h))
            return squash(nn.Dense(6)(h))

    model = Mlp()

    def loss(params, idx):
        return bc_loss(model.apply(params, rows["goal"][idx], rows["remaining"][idx]), {k: v[idx] for k, v in rows.items()})

    params = fit_adam(loss, model.init(jax.random.PRNGKey(0), rows["goal"][:1], rows["remaining"][:1]), split,
                      args.updates)
    print(f"MLP on goal + remaining, {args.updates} steps: held-out BC {float(loss(params, jnp.arange(split, n))):.4f} m")

    env, expert = ycb_env(config)

    @jax.jit
    def episodes(keys, object_ids):
        state = jax.vmap(env.reset)(keys, object_ids)
        grasp_ids = expert.ensure_grasps(state, jnp.full(keys.shape[:1], -1, jnp.int32))

        def true_goal(state, grasp_id):
            """The episode's grasp in the current hand frame (what `Expert.act` returns as the goal)."""
            hand_pos, hand_rot = control.hand_pose(state.data, env.index)
            return Expert.goal(hand_pos, hand_rot, *expert.world_grasps(state, grasp_id)[::-1])

        def body(state, _):
            goal = jax.vmap(true_goal)(state, grasp_ids)
            return jax.vmap(env.step)(state, model.apply(params, goal, state.obs["remaining_steps"])), None

        state, _ = jax.lax.scan(body, state, None, length=env.config.steps_per_episode)
        return state.info["success"], state.info["step"]

    k, per_object = env.num_objects, 10
    ids = np.arange(k * per_object) % k
    success, steps = episodes(jax.random.split(jax.random.PRNGKey(1000), ids.size), jnp.asarray(ids, jnp.int32))
    by_object = np.bincount(ids, weights=np.asarray(success), minlength=k) / per_object
    print(f"closed loop with the true goal and the trigger: YCB {by_object.mean():.3f} "
          f"{np.round(by_object, 1).tolist()}, median steps {np.median(np.asarray(steps)):.0f}")


def study_goal_error(args) -> None:
    """The actor's goal-head error per episode step on the held-out YCB proxies (10 episodes each): with the
    expert acting, against the grasp it pursues (its goal label); with the run's deterministic policy acting,
    against the nearest grasp of the object's set. Point matching on the rotz control points (m), the nearer of a
    grasp and its half-turned twin (both are in every set). An actor with a dense grasp head also gets the error
    of the grasp its action head reads (`select_dense_grasp`)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gatac_jax.env.grasp import POLICY
    from gatac_jax.expert.policy import Expert
    from gatac_jax.learn import losses
    from gatac_jax.learn.networks import select_dense_grasp
    from gatac_jax.sim import control
    from gatac_jax.training.trainer import make_act

    config, carry = load_run(args.run)
    env, expert = ycb_env(config)
    actor = config.agent_config().actor
    params = carry.agent.actor_params
    act = make_act(config, params, deterministic=True)

    def error_to(pred, goals, valid):
        """(B, 7) predictions, (B, G, 7) candidate goals with valid (B, G) -> (B,) error to the nearest."""
        b, g = goals.shape[:2]
        p = losses.goal_control_points(pred)[:, None]  # (B, 1, 6, 3)
        c = losses.goal_control_points(goals.reshape(b * g, 7)).reshape(b, g, 6, 3)
        d = jnp.minimum(jnp.mean(jnp.sum(jnp.abs(p - c), -1), -1),
                        jnp.mean(jnp.sum(jnp.abs(p - c[:, :, losses.FLIPPED_POINTS]), -1), -1))
        return jnp.min(jnp.where(valid, d, jnp.inf), axis=1)

    def all_goals(state):
        rots, poss = expert.world_grasps(state)
        hand_pos, hand_rot = control.hand_pose(state.data, env.index)
        return jax.vmap(lambda r, p: Expert.goal(hand_pos, hand_rot, p, r))(rots, poss)

    @functools.partial(jax.jit, static_argnums=2)
    def episodes(keys, object_ids, expert_acts: bool):
        state = jax.vmap(env.reset)(keys, object_ids)
        grasp_ids = expert.ensure_grasps(state, jnp.full(keys.shape[:1], -1, jnp.int32))

        def body(state, key):
            acting = (state.info["phase"] == POLICY) & ~state.done
            obs = state.obs
            inputs = (params, obs["points"], obs["valid"], obs["remaining_steps"])
            if actor.dense_goals:
                (_, _, pred), sown = actor.apply(*inputs, mutable=["intermediates"])
                grasps, logits, _, centre_valid = sown["intermediates"]["dense_grasps"][0]
                preds = jnp.stack([pred, select_dense_grasp(grasps, logits, centre_valid, pred)])
            else:
                preds = actor.apply(*inputs)[2][None]
            if expert_acts:
                action, goal, at_grasp = jax.vmap(expert.act)(state, grasp_ids)
                goals, valid = goal[:, None], jnp.ones((goal.shape[0], 1), bool)
                state = jax.vmap(env.step)(state, action, at_grasp, jnp.zeros_like(at_grasp))
            else:
                goals, valid = jax.vmap(all_goals)(state), expert.grasp_valid[state.info["object_id"]]
                state = jax.vmap(env.step)(state, act(obs, key))
            return state, (jax.vmap(lambda p: error_to(p, goals, valid))(preds), acting)

        _, (err, acting) = jax.lax.scan(body, state, jax.random.split(keys[0], env.config.horizon))
        return err, acting  # (T, heads, B), (T, B)

    k, per_object = env.num_objects, 10
    ids = jnp.asarray(np.arange(k * per_object) % k, jnp.int32)
    keys = jax.random.split(jax.random.PRNGKey(1000), ids.size)
    heads = ("goal head", "dense head's chosen grasp")
    for name, expert_acts in (("expert acting, vs its goal", True), ("policy acting, vs the nearest grasp", False)):
        err, acting = (np.asarray(x) for x in episodes(keys, ids, expert_acts))
        for h in range(err.shape[1]):
            cells = [f"{t}:{np.median(err[t, h][acting[t]]):.3f}" for t in range(0, env.config.horizon, 3)
                     if acting[t].any()]
            print(f"{heads[h]} error by step ({name}; median m, {int(acting[0].sum())} episodes): {' '.join(cells)}")


def study_choice(args) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.expert.policy import Expert, hand_point_distance, hand_point_distances
    from gatac_jax.objects import library
    from gatac_jax.sim import control
    from gatac_jax.training import checkpoint

    config, _, _ = checkpoint.load_config(args.run)
    lib = library.load(config.objects, config.scale, config.object_count)
    env = GraspEnv(lib.objects, config.env_config())
    expert = Expert(env, lib.grasp_poses, lib.grasp_valid)
    half_turn = jnp.diag(jnp.array([-1.0, -1.0, 1.0]))
    batch = 128

    def one(state, chosen):
        rots, poss = expert.world_grasps(state)
        hand_pos, hand_rot = control.hand_pose(state.data, env.index)
        cost = hand_point_distances(hand_rot, hand_pos, rots, poss)
        cost = jnp.where(expert.grasp_valid[state.info["object_id"]], cost, jnp.inf)
        nearest = jnp.argmin(cost)

        def apart(i, j):  # hand-point distance between grasps i and j, blind to the half turn (the same grip)
            return jnp.minimum(hand_point_distance(rots[i], poss[i], rots[j], poss[j]),
                               hand_point_distance(rots[i] @ half_turn, poss[i], rots[j], poss[j]))

        from_nearest = jax.vmap(lambda j: apart(nearest, j))(jnp.arange(cost.shape[0]))
        other = jnp.min(jnp.where(from_nearest > 0.05, cost, jnp.inf))
        return apart(chosen, nearest), other - cost[nearest]

    @jax.jit
    def measure(keys, ids):
        states = jax.vmap(env.reset)(keys, ids)
        return jax.vmap(one)(states, jax.vmap(expert.choose)(states))

    ids = jnp.arange(batch, dtype=jnp.int32) % env.num_objects
    off, gap = (np.asarray(x) for x in measure(jax.random.split(jax.random.PRNGKey(5), batch), ids))
    print(f"{batch} resets on {config.objects}: the choice is the nearest grasp (or its half turn) in "
          f"{np.mean(off < 0.01):.0%}; otherwise {np.median(off[off >= 0.01]):.3f} m from it (median)")
    print(f"a grasp > 5 cm from the nearest is within 1 cm of its hand-point distance in {np.mean(gap < 0.01):.0%}"
          f", within 2 cm in {np.mean(gap < 0.02):.0%}, within 5 cm in {np.mean(gap < 0.05):.0%} of the resets "
          f"(gap quartiles {' / '.join(f'{q:.3f}' for q in np.percentile(gap, [25, 50, 75]))} m)")


def study_nearest(args) -> None:
    """How far the expert's goal label is a function of the visited state, on the run's expert rows (they store
    their object's pose): per step, how often the label is the object's grasp nearest the hand; then 256x256
    MLPs from the K grasps nearest the hand (their poses in the hand frame, nearest first) and the remaining
    steps to the expert's goal and action, for K = 1 and 8."""
    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gatac_jax.learn import losses
    from gatac_jax.learn.networks import hand_distance, normalise_goal, squash
    from gatac_jax.objects import library
    from gatac_jax.sim.geometry import quat_wxyz_to_matrix

    config, carry = load_run(args.run)
    rows, n, split = expert_rows(carry)
    if "object_pose" not in rows:
        raise SystemExit("error: this study needs a run whose rows store object_id and object_pose")
    lib = library.load(config.objects, config.scale, count=config.object_count)
    poses = jnp.asarray(lib.grasp_poses, jnp.float32)
    grasp_points, grasp_valid = losses.grasp_control_points(poses), jnp.asarray(lib.grasp_valid)
    k_max = 8
    steps, label_gap, nearest_k = [], [], []
    for lo in range(0, n, 1024):
        b = {k: v[lo:lo + 1024] for k, v in rows.items()}
        sets = losses.goal_set_points(grasp_points, b["object_id"], b["object_pose"])  # (B, G, 6, 3)
        dist = jnp.where(grasp_valid[b["object_id"]], hand_distance(sets), jnp.inf)
        order = jnp.argsort(dist, axis=1)
        nearest = jnp.take_along_axis(sets, order[:, :1, None, None], axis=1)[:, 0]
        label = losses.goal_control_points(b["goal"])
        label_gap.append(jnp.minimum(losses.pm_rows(label, nearest),
                                     losses.pm_rows(label[:, losses.FLIPPED_POINTS], nearest)))
        steps.append(config.horizon - b["remaining"])
        rot = quat_wxyz_to_matrix(b["object_pose"][:, :4])
        chosen = jnp.take_along_axis(poses[b["object_id"]], order[:, :k_max, None, None], axis=1)  # object frame
        grasp_rot = jnp.einsum("bij,bkjl->bkil", rot, chosen[..., :3, :3])
        grasp_pos = jnp.einsum("bij,bkj->bki", rot, chosen[..., :3, 3]) + b["object_pose"][:, None, 4:]
        nearest_k.append(jnp.concatenate([grasp_rot.reshape(*grasp_rot.shape[:2], 9), grasp_pos / 0.1], axis=-1))
    steps, label_gap = np.concatenate(steps), np.concatenate(label_gap)
    nearest_k = jnp.concatenate(nearest_k)
    print(f"{n} expert rows (successful episodes); the label's point matching to the grasp nearest the hand:")
    print("steps  rows  median  label is the nearest (< 5 mm)  within 2 cm")
    for s in range(0, config.horizon, 3):
        at = (steps >= s) & (steps < s + 3)
        if at.sum() >= 20:
            print(f"{s:2d}-{s + 2:<2d} {at.sum():5d}  {np.median(label_gap[at]):.3f} m  {np.mean(label_gap[at] < 0.005):.2f}"
                  f"                           {np.mean(label_gap[at] < 0.02):.2f}")

    class Mlp(nn.Module):
        out: int

        @nn.compact
        def __call__(self, x):
            for width in (256, 256):
                x = nn.relu(nn.Dense(width)(x))
            return nn.Dense(self.out)(x)

    remaining = rows["remaining"][:, None] / config.horizon
    for k in (1, k_max):
        x = jnp.concatenate([nearest_k[:, :k].reshape(n, -1), remaining], axis=1)
        for target in ("goal", "action"):
            net = Mlp(7 if target == "goal" else 6)

            def loss(params, idx, net=net, target=target, x=x):
                out, sub = net.apply(params, x[idx]), {f: v[idx] for f, v in rows.items()}
                return goal_loss(normalise_goal(out), sub) if target == "goal" else bc_loss(squash(out), sub)

            params = fit_adam(loss, net.init(jax.random.PRNGKey(0), x[:1]), split, args.updates)
            print(f"MLP on the {k} grasp(s) nearest the hand + remaining -> {target}: training "
                  f"{float(loss(params, jnp.arange(split))):.4f} m, held-out {float(loss(params, jnp.arange(split, n))):.4f} m",
                  flush=True)


def study_dense(args) -> None:
    """The dense grasp head alone: the run's actor network with a dense head (R = --set dense_radius, default
    0.03 m; the encoder's SA1 overridden by --sa1), trained from scratch on the dense loss only over the expert
    rows (Adam, 3x GA-DDPG's encoder rate, batch 128), against grasp sets of at most --max-grasps grasps.
    Reports the held-out per-centre point matching to the targets and the score's cross-entropy, beside what
    trivial heads get on the same centres and targets (the hand's own rotation with the contact at the centre,
    or with the true contact; the true rotation with the contact at the centre), and the head's error split into
    rotation (its rotation moved to the true contact) and position (the true rotation at its contact)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from gatac_jax.learn import losses, pointnet2
    from gatac_jax.learn.networks import Actor, pose_control_points
    from gatac_jax.sim.gripper import CONTROL_POINTS_ROTZ
    from gatac_jax.objects import library

    run_config, carry = load_run(args.run)
    config = with_overrides(run_config, args.set)
    radius = config.dense_radius or 0.03
    rows, n, split = expert_rows(carry)
    if "object_pose" not in rows:
        raise SystemExit("error: this study needs a run whose rows store object_id and object_pose")
    rows = {k: v for k, v in rows.items() if not k.startswith("next_")}
    max_grasps = args.max_grasps or library.MAX_GRASPS
    base = library.load(config.objects, config.scale, count=config.object_count)
    lib = library.load(config.objects, config.scale, count=config.object_count, max_grasps=max_grasps)
    # The rows' object ids index the run's library, which keeps the objects with a grasp in the default sets.
    index = {name: i for i, name in enumerate(lib.names)}
    if any(name not in index for name in base.names):
        raise SystemExit("error: an object of the run's library has no grasp in the --max-grasps sets")
    ids = np.array([index[name] for name in base.names])
    grasp_points = losses.grasp_control_points(jnp.asarray(lib.grasp_poses[ids], jnp.float32))
    grasp_valid = jnp.asarray(lib.grasp_valid[ids])
    encoder = config.agent_config().encoder
    if args.sa1:
        centres, radius_sa1, samples, widths = args.sa1.split(",")
        encoder = dataclasses.replace(encoder, sa1=pointnet2.SetAbstraction(
            int(centres), float(radius_sa1), int(samples), tuple(int(w) for w in widths.split("-"))))
    actor = Actor(encoder, goal_conditioned=True, dense_goals=True, dense_context=config.dense_context,
                  dense_moments=config.dense_moments)
    params = actor.init(jax.random.PRNGKey(0), rows["points"][:1], rows["valid"][:1], rows["remaining"][:1])
    opt = optax.adam(3e-3)

    def dense_losses(params, batch):
        """((per-centre match, score BCE), (the head's outputs and centres, the row's grasp set)) on `batch`."""
        batch = losses.with_goal_sets(batch, grasp_points, grasp_valid)
        groups = pointnet2.group_indices(encoder, batch["points"], batch["valid"])
        _, sown = actor.apply(params, batch["points"], batch["valid"], batch["remaining"], groups=groups,
                              mutable=["intermediates"])
        outputs = sown["intermediates"]["dense_grasps"][0]  # grasps, logits, centre xyz, centre valid
        sets = (batch["goal_set_points"], batch["goal_set_valid"])
        return losses.dense_grasp_loss(*outputs, *sets, radius), (outputs, sets)

    def loss(params, batch):
        (match, score), _ = dense_losses(params, batch)
        return match + losses.DENSE_SCORE_WEIGHT * score

    def metrics(params, batch):
        """(per-centre match, score BCE, the trivial heads' and the split matches (5,), the share of centres
        with a target) on `batch`."""
        (match, score), ((grasps, _, centre_xyz, centre_valid), sets) = dense_losses(params, batch)
        target, has = losses.dense_targets(centre_xyz, centre_valid, *sets, radius)  # the loss's targets
        target_contact = jnp.mean(target[:, :, 2:], axis=2, keepdims=True)
        hand = CONTROL_POINTS_ROTZ - jnp.mean(CONTROL_POINTS_ROTZ[2:], axis=0)  # the hand's rotation, contact at 0
        predicted = pose_control_points(grasps)  # (B, M, 6, 3)
        predicted_contact = jnp.mean(predicted[:, :, 2:], axis=2, keepdims=True)
        trivial = jnp.stack([losses.masked_mean(losses.pm_rows(p, target), has) for p in (
            hand + centre_xyz[:, :, None], hand + target_contact, target - target_contact + centre_xyz[:, :, None],
            predicted - predicted_contact + target_contact, target - target_contact + predicted_contact)])
        return match, score, trivial, jnp.mean(has)

    @jax.jit
    def chunk(params, state, key):
        def one(carry, k):
            params, state = carry
            idx = jax.random.randint(k, (config.batch_size,), 0, split)
            grads = jax.grad(loss)(params, {f: v[idx] for f, v in rows.items()})
            updates, state = opt.update(grads, state, params)
            return (optax.apply_updates(params, updates), state), None

        return jax.lax.scan(one, (params, state), jax.random.split(key, CHUNK))[0]

    held = jax.jit(metrics)
    print(f"{n} expert rows, {split} for training; grasps per object: {float(grasp_valid.sum(1).mean()):.1f} "
          f"(at most {max_grasps}); R {radius} m; SA1 {encoder.sa1}, normalise {encoder.normalise}", flush=True)
    state, t0 = opt.init(params), time.perf_counter()
    for i in range(args.updates // CHUNK):
        params, state = chunk(params, state, jax.random.fold_in(jax.random.PRNGKey(1), i))
        done = (i + 1) * CHUNK
        if done in args.eval_at:
            totals, count = np.zeros(8), 0
            for lo in range(split, n, 512):
                m = held(params, {f: v[lo:lo + 512] for f, v in rows.items()})
                size = min(lo + 512, n) - lo
                totals += np.array([float(m[0]), float(m[1]), *np.asarray(m[2]), float(m[3])]) * size
                count += size
            t = totals / count
            print(f"{done} updates: held-out per-centre match {t[0]:.4f} m (its rotation at the true contact "
                  f"{t[5]:.4f} m, the true rotation at its contact {t[6]:.4f} m), score BCE {t[1]:.3f}; trivial "
                  f"heads: the hand's rotation at the centre {t[2]:.4f} m, at the true contact {t[3]:.4f} m, the "
                  f"true rotation at the centre {t[4]:.4f} m; centres with a target {t[7]:.2f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)


def study_trainer(args) -> None:
    import jax
    import jax.numpy as jnp

    from gatac_jax.learn import agent, replay

    config, carry = load_run(args.run)
    config = dataclasses.replace(config, algo=args.algo)
    agent_config, hyper = config.agent_config(), config.hyper()
    expert, online = carry.expert_buffer, carry.online_buffer
    state = agent.init(jax.random.PRNGKey(7), agent_config, expert.data["points"].shape[1])

    @jax.jit
    def chunk(state, key):
        def one(state, k):
            k_sample, k_update = jax.random.split(k)
            batch = (replay.sample(expert, k_sample, config.batch_size) if args.expert_batch
                     else replay.sample_mixture(expert, online, k_sample, config.batch_size))
            return agent.update(agent_config, state, batch, k_update, hyper)

        state, metrics = jax.lax.scan(one, state, jax.random.split(key, CHUNK))
        return state, delayed_metric_means(metrics)

    t0 = time.perf_counter()
    for i in range(args.updates // CHUNK):
        state, metrics = chunk(state, jax.random.fold_in(jax.random.PRNGKey(3), i))
        done = (i + 1) * CHUNK
        if done in args.eval_at:
            print(f"{args.algo}, {done} updates: batch BC {float(metrics['bc']):.4f} m, q1 {float(metrics['q1']):.3f}, "
                  f"{closed_loop(config, state.actor_params)} ({time.perf_counter() - t0:.0f} s)", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=("features", "offline", "trainer", "failures", "privileged", "goal_error",
                                     "choice", "nearest", "dense"))
    p.add_argument("run", help="a run folder with a checkpoint (python -m gatac_jax.train --out RUN)")
    p.add_argument("--updates", type=int, default=None, help="updates (features, privileged: 4000 MLP steps; else 3000)")
    p.add_argument("--eval-at", default=None, help="comma-separated update counts to report (default: every 1000)")
    p.add_argument("--aux-weight", type=float, default=1.0, help="offline: goal-aux weight")
    p.add_argument("--lr-scale", type=float, default=1.0, help="offline: learning rates x GA-DDPG's 1e-3 / 3e-4")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="offline: a TrainConfig field for the fresh actor, e.g. normalise=true, augment=mirror")
    p.add_argument("--ema", type=float, default=0.0, help="offline: also evaluate an EMA of the weights (decay)")
    p.add_argument("--teacher-forcing", action="store_true",
                   help="offline: the goal-conditioned action head reads the row's true goal in training (needs "
                        "--set goal_conditioned=true); held-out BC and the closed loop use the predicted goal")
    p.add_argument("--own", action="store_true", help="offline: also evaluate the run's own actor first")
    p.add_argument("--algo", default="tac", choices=ALGOS, help="trainer: the loss")
    p.add_argument("--expert-batch", action="store_true",
                   help="trainer: batches from the expert buffer alone (default: half expert, half online)")
    p.add_argument("--max-grasps", type=int, default=None,
                   help="dense: grasps per object in the targets' sets (default: the library's, 64)")
    p.add_argument("--sa1", default=None, metavar="CENTRES,RADIUS,SAMPLES,W1-W2",
                   help="dense: the encoder's SA1 layer instead of the preset's, e.g. 16,0.04,16,16-32")
    p.add_argument("--train-fraction", type=float, default=1.0,
                   help="offline: train on this fraction of the training rows (the earliest), in (0, 1]")
    args = p.parse_args()
    args.updates = args.updates or (4000 if args.study in ("features", "privileged", "nearest") else 3000)
    if args.study in ("offline", "trainer", "dense") and args.updates < CHUNK:
        p.error(f"--updates must be >= {CHUNK}")
    if not 0.0 < args.train_fraction <= 1.0:
        p.error(f"--train-fraction must be in (0, 1], got {args.train_fraction}")
    args.eval_at = ({int(x) for x in args.eval_at.split(",")} if args.eval_at
                    else set(range(1000, args.updates + 1, 1000)) | {args.updates // CHUNK * CHUNK})
    enable_compilation_cache()
    {"features": study_features, "offline": study_offline, "trainer": study_trainer,
     "failures": study_failures, "privileged": study_privileged, "goal_error": study_goal_error,
     "choice": study_choice, "nearest": study_nearest, "dense": study_dense}[args.study](args)


if __name__ == "__main__":
    main()
