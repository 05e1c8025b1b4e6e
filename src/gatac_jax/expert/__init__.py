"""The expert (OMG-Planner's role): per-object grasp sets and a batched, jittable grasp-and-approach policy."""
