"""A third-party style env that declares its registry metadata as plain data (``mvfm_env``), importing no mvfm."""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces


class VariantEnv(gymnasium.Env):
    """One-step env whose ``variant`` comes from the ``name:argument`` part."""

    mvfm_env = {"takes_argument": True, "argument_name": "variant", "description": "a declared test env"}
    metadata = {"render_modes": []}

    def __init__(self, variant: str, frame_size_px: int = 16, colour: int = 0) -> None:
        self.variant, self.colour = variant, colour
        self.observation_space = spaces.Dict({"rgb": spaces.Box(0, 255, (frame_size_px, frame_size_px, 3), np.uint8)})
        self.action_space = spaces.Discrete(2)
        self._frame = np.full((frame_size_px, frame_size_px, 3), colour, np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return {"rgb": self._frame.copy()}, {}

    def step(self, action):
        return {"rgb": self._frame.copy()}, 0.0, True, False, {}


class PlainEnv(VariantEnv):
    """The same env without an argument (declares nothing)."""

    mvfm_env: dict = {}

    def __init__(self, frame_size_px: int = 16, colour: int = 0) -> None:
        super().__init__("plain", frame_size_px, colour)
