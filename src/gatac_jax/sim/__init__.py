"""Simulation: scene assembly, geometry helpers, arm control."""
