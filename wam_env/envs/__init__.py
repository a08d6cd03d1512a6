"""Gymnasium environments of the simulated test bed (registered when
``wam_env`` is imported): ``WAMReach-v0`` and ``WAMGrasp-v0``."""

from .config import WAMEnvConfig
from .grasp import WAMGraspEnv
from .reach import WAMReachEnv

__all__ = ["WAMEnvConfig", "WAMGraspEnv", "WAMReachEnv"]
