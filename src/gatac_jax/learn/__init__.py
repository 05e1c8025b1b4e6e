"""Learner: PointNet++ encoders, actor/critic networks, BC / GA-DDPG / GA-TAC losses, replay, update step."""
