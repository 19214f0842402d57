"""Reinforcement learning in the suite: the RL state, the environments, the replay, and the
``python -m drivelab.rl`` command (:mod:`drivelab.commands.rl`; the Lightning module is
:mod:`drivelab.training.reinforcement`)."""
