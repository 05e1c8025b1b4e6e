"""The expert (OMG-Planner's role): a batched, jittable grasp-and-approach policy over the objects' grasp sets
(`objects/grasps.py`), its whole episodes with DART (`episodes`) and the expert gate (`__main__`)."""
