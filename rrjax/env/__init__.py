"""rrjax as an environment: the functional JAX env (:class:`RoboRacerEnv`, gymnax / brax
style), the simulated LiDAR (:mod:`rrjax.env.lidar`) and, where Gymnasium is installed, the
Gymnasium env ``rrjax/RoboRacer-v0`` and its vector env (:mod:`rrjax.env.gym`), registered
on import::

    import gymnasium, rrjax.env
    env = gymnasium.make("rrjax/RoboRacer-v0", track="B")
"""

from rrjax.env.core import (ACTIONS, F1TENTH_KEYS, FRENET_FIELDS, OBSERVATIONS, PREVIEW_M, Box,
                            EnvParams, EnvState, RoboRacerEnv)
from rrjax.env.lidar import LidarConfig, scan, walls

__all__ = ["ACTIONS", "F1TENTH_KEYS", "FRENET_FIELDS", "OBSERVATIONS", "PREVIEW_M", "Box",
           "EnvParams", "EnvState", "LidarConfig", "RoboRacerEnv", "scan", "walls"]

ENV_ID = "rrjax/RoboRacer-v0"


def _register() -> None:
    try:
        import gymnasium
    except ImportError:      # the functional env needs no Gymnasium
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="rrjax.env.gym:RoboRacerGymEnv",
                           vector_entry_point="rrjax.env.gym:RoboRacerVectorEnv")


_register()
