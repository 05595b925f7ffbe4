"""The agent protocol the evaluator drives, and the two reference agents (random and oracle).

Any policy is evaluated through the same three members: ``name``, ``reset(obs, info)`` at the start of
an episode (clear recurrent state, meta-adapted weights, ...) and ``act(obs, info) -> action index``.
Optional attributes the evaluator honours: ``frame_size_px`` (render frames at this size) and
``modalities`` (observation modalities the agent reads).
"""

from __future__ import annotations

import zlib
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mvfm.envs.contract import ACTIONS

REFERENCE_FRAME_SIZE_PX = 64
"""Reference agents ignore the pixels, so they ask for small frames to keep rendering cheap."""


@runtime_checkable
class Agent(Protocol):
    """What the evaluator needs from a navigation agent."""

    name: str

    def reset(self, obs: dict[str, Any], info: dict[str, Any]) -> None:
        """Start a new episode from its first observation."""

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> int:
        """The index (into ``mvfm.envs.contract.ACTIONS``) of the next action."""


class RandomAgent:
    """Uniform over the action set, seeded (Done included, so it ends episodes early by chance).

    The generator is re-seeded at every episode start from ``seed`` and the episode's identity (scene,
    target, start pose in the reset info), so an episode gets the same actions whatever subset, order or
    number of evaluation workers it is run in.

    Args:
        num_actions: size of the action set (7 for the paper's actions).
        seed: seed of the agent's own generator.
    """

    name = "random"
    frame_size_px = REFERENCE_FRAME_SIZE_PX
    modalities = ("rgb",)

    def __init__(self, num_actions: int = len(ACTIONS), seed: int = 0) -> None:
        if num_actions < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}")
        self.num_actions = num_actions
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, obs: dict[str, Any], info: dict[str, Any]) -> None:
        pose = info.get("pose") or {}
        identity = repr((info.get("scene_id"), info.get("target_name"), sorted(pose.items())))
        self._rng = np.random.default_rng([self.seed, zlib.crc32(identity.encode("utf-8"))])

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> int:
        return int(self._rng.integers(self.num_actions))


class OracleAgent:
    """Follows the env's shortest path (``env.oracle_action()``) and says Done at a success state.

    Through a correct evaluator on a correct env it scores SR = SPL = 1; it tests both.

    Args:
        env: the env being evaluated (wrappers are looked through for ``oracle_action``).
    """

    name = "oracle"
    frame_size_px = REFERENCE_FRAME_SIZE_PX
    modalities = ("rgb",)

    def __init__(self, env: Any) -> None:
        self._oracle = _find_oracle(env)

    def reset(self, obs: dict[str, Any], info: dict[str, Any]) -> None:
        pass

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> int:
        return int(self._oracle())


def _find_oracle(env: Any):
    for candidate in (env, getattr(env, "unwrapped", None)):
        fn = getattr(candidate, "oracle_action", None)
        if callable(fn):
            return fn
    raise TypeError(
        f"env {type(getattr(env, 'unwrapped', env)).__name__} has no oracle_action(); the oracle agent needs "
        f"an env that knows its shortest paths (e.g. procroom) — use --agent random or a checkpoint instead"
    )


REFERENCE_AGENTS = ("random", "oracle")


def make_reference_agent(name: str, env: Any, seed: int = 0) -> Agent:
    """Build ``random`` or ``oracle`` for ``env``."""
    if name == "random":
        n = getattr(getattr(env, "action_space", None), "n", len(ACTIONS))
        return RandomAgent(int(n), seed=seed)
    if name == "oracle":
        return OracleAgent(env)
    raise ValueError(f"unknown reference agent {name!r}; choose from {', '.join(REFERENCE_AGENTS)}")
