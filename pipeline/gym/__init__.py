"""The Gymnasium environment ``sumodrive/Route-v0`` (:mod:`pipeline.gym.env`); importing
this package registers it::

    import gymnasium
    import pipeline.gym  # registers sumodrive/Route-v0

    env = gymnasium.make("sumodrive/Route-v0")
"""

from pipeline.gym.env import ENV_ID, RouteEnv, register

register()

__all__ = ["ENV_ID", "RouteEnv", "register"]
