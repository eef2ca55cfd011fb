"""Reinforcement learning of the ADRC gains (the paper's DDPG-ADRC, Section 3.3).

Importing this package registers the gymnasium environment ``sitl_bridge/QuadAttitude-v0``
(entry point ``sitl_bridge.rl.env:QuadAttitudeEnv``). Torch and stable-baselines3 are only
imported by :mod:`sitl_bridge.rl.train`.
"""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "sitl_bridge/QuadAttitude-v0"
ENV_ENTRY_POINT = "sitl_bridge.rl.env:QuadAttitudeEnv"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point=ENV_ENTRY_POINT)

__all__ = ["ENV_ID", "ENV_ENTRY_POINT"]
