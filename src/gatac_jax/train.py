"""`python -m gatac_jax.train`: the main job.

Training is not built yet: the learner core exists (`gatac_jax.learn`), the expert and the training loop do not.
Until they do, this command runs the environment demo: a batch of tabletop episodes in which the scripted oracle (`env/oracle.py`) grasps a 5 x 5 x 10 cm box from the top and a
can from the side, starting from GA-DDPG's random initial hand poses, and reports how many it lifted.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.config import EnvConfig
from gatac_jax.jax_setup import enable_compilation_cache


def run_oracle_demo(num_envs: int, seed: int, horizon: int) -> dict[str, float]:
    """Oracle episodes from random resets, box (top-down) and can (side); returns success rate per object."""
    from gatac_jax.env import oracle
    from gatac_jax.env.grasp import GraspEnv
    from gatac_jax.sim import control, objects

    grasps = {
        objects.TEST_BOX.name: (objects.TEST_BOX, lambda p, q: oracle.top_down_grasp(p, oracle.object_yaw(q),
                                                                                      p[2] + 0.025)),
        objects.TEST_CAN.name: (objects.TEST_CAN, lambda p, q: oracle.side_grasp(p, p[2] + 0.01)),
    }
    results = {}
    for name, (obj, grasp_fn) in grasps.items():
        env = GraspEnv(obj, EnvConfig(horizon=horizon))

        def policy(state, env=env, grasp_fn=grasp_fn):
            hand_pos, hand_rot = control.hand_pose(state.data, env.index)
            grasp_pos, grasp_rot = grasp_fn(*env.object_pose(state.data))
            return oracle.oracle_action(hand_pos, hand_rot, grasp_pos, grasp_rot)

        @jax.jit
        def episode(keys, env=env, policy=policy):
            state = jax.vmap(env.reset)(keys)

            def body(s, _):
                return jax.vmap(env.step)(s, jax.vmap(policy)(s)), None

            state, _ = jax.lax.scan(body, state, None, length=env.config.steps_per_episode)
            return state.info["success"], state.done

        t0 = time.perf_counter()
        success, done = episode(jax.random.split(jax.random.PRNGKey(seed), num_envs))
        assert bool(done.all())
        results[name] = float(jnp.mean(success))
        print(f"  {name:>16}: {int(np.sum(success))}/{num_envs} lifted > 8 cm "
              f"({time.perf_counter() - t0:.0f} s incl. compile)", flush=True)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gatac_jax.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=16, help="episodes per object (default 16)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    parser.add_argument("--horizon", type=int, default=24, help="policy steps per episode (default 24)")
    args = parser.parse_args(argv)
    if args.num_envs < 1 or args.horizon < 1:
        parser.error("--num-envs and --horizon must be >= 1")
    enable_compilation_cache()
    print("gatac-jax: training is not implemented yet (the expert and the training loop are pending).")
    print(f"Environment demo on {jax.devices()[0].device_kind}: scripted oracle grasps from random initial poses")
    run_oracle_demo(args.num_envs, args.seed, args.horizon)
    return 0


if __name__ == "__main__":
    sys.exit(main())
