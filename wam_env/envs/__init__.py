"""The Gymnasium environments, task × backend (registered when ``wam_env``
is imported): ``WAMReach-v0`` and ``WAMGrasp-v0`` over the simulation,
``WAMGraspReal-v0`` over the real test bed.

* :mod:`.base` — :class:`WAMEnv`, what every environment shares;
* backends: :mod:`.simulated` (:class:`WAMSimEnv`), :mod:`.real` (:class:`WAMRealEnv`);
* tasks: :mod:`.reach` (:class:`ReachTask`), :mod:`.grasp` (:class:`GraspTask`).
"""

from .base import WAMEnv
from .config import WAMEnvConfig
from .grasp import GraspTask, WAMGraspEnv, WAMGraspRealEnv
from .reach import ReachTask, WAMReachEnv
from .real import RealBackend, WAMRealEnv
from .simulated import WAMSimEnv

__all__ = ["WAMEnv", "WAMEnvConfig", "WAMSimEnv", "WAMRealEnv", "RealBackend", "ReachTask", "GraspTask",
           "WAMReachEnv", "WAMGraspEnv", "WAMGraspRealEnv"]
