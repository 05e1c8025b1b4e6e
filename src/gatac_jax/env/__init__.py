"""Batched, pure-functional grasping environments."""
