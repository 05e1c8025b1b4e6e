"""gatac-jax: Goal-Auxiliary Tsallis Actor-Critic for 6-DoF grasping from point clouds, in JAX + MuJoCo MJX."""

__version__ = "0.1.0"
