"""The compiled puck emulator as a thread on a shared MuJoCo scene
(``SceneEmulator``; ``control/emulator/``): what the emulated lab runs
(``wam_lab.compiled_emulator``). Its own process is the ``wamemu`` program."""

from ._wamemu import SceneEmulator

__all__ = ["SceneEmulator"]
