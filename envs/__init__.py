"""Gymnasium environments over agv-rl's dispatch process.

Importing this package registers ``agv_rl/ZoneOrder-v0``::

    import gymnasium as gym
    import envs  # noqa: F401  (registers the environment)

    env = gym.make("agv_rl/ZoneOrder-v0", instance="paper-21agv")

or, without the import, ``gym.make("envs:agv_rl/ZoneOrder-v0", ...)`` (Gymnasium imports the
module named before the colon). Gymnasium 1.x no longer loads environment plugins from package
entry points, so importing is the way to register.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ZONE_ORDER_ID = "agv_rl/ZoneOrder-v0"

if ZONE_ORDER_ID not in registry:
    register(id=ZONE_ORDER_ID, entry_point="envs.zone_order:ZoneOrderEnv")

__all__ = ["ZONE_ORDER_ID"]
