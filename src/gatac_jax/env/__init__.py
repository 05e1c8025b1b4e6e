"""Batched, pure-functional grasping environments."""

from gatac_jax.jax_setup import import_mjx_quietly

import_mjx_quietly()  # before this package's modules import mujoco.mjx, which would print its warp noise
