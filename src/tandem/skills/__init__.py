"""The skill library: goal-conditioned PPO skills and the scripted wait."""
