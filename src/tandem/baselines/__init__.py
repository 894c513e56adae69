"""The RL baselines of Table 1: ``rl-scratch`` (flat PPO on the whole task) and ``hrl`` (PPO
choosing skills). ``sequential`` and ``single-arm`` are the Transformer scheduler on other
demonstrations (``tandem.scheduler``)."""
