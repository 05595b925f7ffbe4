"""Environments: the registry, the embedded ProcRoom simulator and adapters to other simulators."""

from mvfm.envs.adapters import register_adapters
from mvfm.envs.registry import ENVS, describe, env_class, make, register_env

register_env(
    "procroom",
    "mvfm.envs.procroom.env:ProcRoomEnv",
    description="Embedded procedural indoor rooms (kitchen/living/bed/bath), moderngl on EGL, exact shortest paths",
    gym_id="mvfm/ProcRoom-v0",
)
register_adapters()

__all__ = ["ENVS", "describe", "env_class", "make", "register_env"]
