"""How closely the hand reaches a commanded 6-D delta within one 0.15 s action.

From random GA-DDPG reset poses, applies uniform random actions over the full limits (+-6 cm, +-pi/6 per
component) and reports the position and rotation error between the commanded and reached hand pose after each
action: mean, 95th percentile and max over envs x actions.

  .venv/bin/python experiments/tracking_error.py [--batch 64] [--actions 3] [--seed 1]
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.sim import control, geometry, object_spec


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--actions", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    enable_compilation_cache()
    env = GraspEnv(object_spec.TEST_BOX, EnvConfig(camera=None, grasp_trigger=False))
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    pose = jax.jit(jax.vmap(lambda d: control.hand_pose(d, env.index)))
    state = reset(jax.random.split(jax.random.PRNGKey(args.seed), args.batch))
    limits = np.array([0.06] * 3 + [np.pi / 6] * 3)
    rng = np.random.default_rng(args.seed)
    pos_err, rot_err = [], []
    for _ in range(args.actions):
        action = jnp.asarray(rng.uniform(-1, 1, (args.batch, 6)) * limits, jnp.float32)
        pos, rot = pose(state.data)
        target_pos, target_rot = jax.vmap(geometry.apply_delta_pose)(pos, rot, action)
        state = step(state, action)
        pos, rot = pose(state.data)
        pos_err.append(np.linalg.norm(np.asarray(pos - target_pos), axis=-1))
        rot_err.append(np.degrees(np.asarray(geometry.rotation_angle(rot, target_rot))))
    pos_err, rot_err = 1000 * np.concatenate(pos_err), np.concatenate(rot_err)
    print(f"{len(pos_err)} actions: position error mean {pos_err.mean():.1f} mm, p95 {np.percentile(pos_err, 95):.1f},"
          f" max {pos_err.max():.1f}; rotation error mean {rot_err.mean():.2f} deg,"
          f" p95 {np.percentile(rot_err, 95):.2f}, max {rot_err.max():.2f}")


if __name__ == "__main__":
    main()
