"""A tiny grid room that follows the observation contract (for RL tests: fast, deterministic frames).

The agent walks a ``width x length`` grid facing one of 4 directions; the target (a "mug") sits in the far
cell. Frames are deterministic per state (colour bands encode the cell and the heading), ``state_key`` names
the state, Done at the target cell succeeds.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from mvfm.envs.contract import ACTIONS, observation_space, validate_modalities

CLASS_NAMES = ("background", "mug", "bowl")
_DIRS = ((0, 1), (1, 0), (0, -1), (-1, 0))  # (dx, dz) for heading 0..3 (0 faces the target row)


class ToyRoomEnv(gymnasium.Env):
    """Grid room with a fixed target; ``fixed_heading`` keeps the agent facing the target (a corridor task)."""

    metadata = {"render_modes": []}
    class_names = CLASS_NAMES

    def __init__(self, frame_size_px: int = 64, max_steps: int = 20, width: int = 1, length: int = 3,
                 step_penalty: float = -0.01, success_reward: float = 4.0, fixed_heading: bool = True,
                 frame_table_dir: str | None = None, two_targets: bool = False,
                 modalities: tuple[str, ...] = ("rgb",)) -> None:
        self.frame_size_px = frame_size_px
        self.max_steps = max_steps
        self.width, self.length = width, length
        self.step_penalty, self.success_reward = step_penalty, success_reward
        self.fixed_heading = fixed_heading
        self.action_space = spaces.Discrete(len(ACTIONS))
        # modalities: rgb, and target_rgb (the target image: the frame of the target cell facing heading 0)
        self.modalities = validate_modalities(modalities, episode=True)
        self.observation_space = observation_space(frame_size_px, frame_size_px, self.modalities, len(CLASS_NAMES))
        # two_targets: a mug at the far end and a bowl at the near end of the corridor, one drawn per episode,
        # the start between them: the right action depends on the target alone (frames do not show it)
        self.two_targets = two_targets
        self.cells = {1: (width - 1, length - 1), 2: (0, 0)} if two_targets else {1: (width - 1, length - 1)}
        self.target_id = 1
        self.target_cell = self.cells[1]
        self._frames: dict[tuple[int, int, int], np.ndarray] = {}
        self.frame_table = ""
        if frame_table_dir is not None:  # offline-graph style: every state's frame in one .npy
            import os

            path = os.path.join(frame_table_dir, f"toy_{frame_size_px}_{width}x{length}.npy")
            if not os.path.isfile(path):
                table = np.stack([self._frame(*self._unindex(i)) for i in range(width * length * 4)])
                tmp = f"{path}.{os.getpid()}.tmp.npy"
                np.save(tmp, table)
                os.replace(tmp, path)
            self.frame_table = os.path.abspath(path)

    def _index(self, x: int | None = None, z: int | None = None, heading: int | None = None) -> int:
        x, z = (self.x, self.z) if x is None else (x, z)
        return (x * self.length + z) * 4 + (self.heading if heading is None else heading)

    def _unindex(self, i: int) -> tuple[int, int, int]:
        return i // 4 // self.length, i // 4 % self.length, i % 4

    def _frame(self, x: int, z: int, heading: int) -> np.ndarray:
        key = (x, z, heading)
        if key not in self._frames:
            s = self.frame_size_px
            img = np.zeros((s, s, 3), np.uint8)
            img[: s // 2, :, 0] = 40 + 200 * z // max(1, self.length - 1)
            img[s // 2:, :, 1] = 40 + 200 * x // max(1, self.width - 1)
            img[:, heading * s // 4:(heading + 1) * s // 4, 2] = 255
            if not self.two_targets and (x, z) == self.target_cell:
                img[s // 4: 3 * s // 4, s // 4: 3 * s // 4] = (255, 255, 255)
            self._frames[key] = img
        return self._frames[key]

    def _obs(self):
        obs = {"rgb": self._frame(self.x, self.z, self.heading).copy(), "target": np.int64(self.target_id)}
        if "target_rgb" in self.modalities:
            obs["target_rgb"] = self._frame(*self.target_cell, 0).copy()
        return obs

    def _info(self, success=False):
        return {"success": success, "state_key": f"toy:{self.x},{self.z},{self.heading}", "steps": self.steps,
                "target_name": CLASS_NAMES[self.target_id], "scene_id": "toy", "pose": {"x_m": float(self.x), "z_m": float(self.z),
                                                                   "rotation_deg": 90.0 * self.heading,
                                                                   "horizon_deg": 0.0},
                "frame_table": self.frame_table, "frame_index": self._index() if self.frame_table else -1,
                "target_state_key": "toy:{},{},0".format(*self.target_cell),
                "target_frame_index": self._index(*self.target_cell, 0) if self.frame_table else -1}

    def oracle_action(self) -> int:
        """The shortest-path action (corridor tasks only: fixed heading, the start in the target's column)."""
        if not self.fixed_heading or self.x != self.target_cell[0]:
            raise NotImplementedError("the toy oracle knows fixed-heading corridors only")
        if self.z == self.target_cell[1]:
            return ACTIONS.index("Done")
        return ACTIONS.index("MoveAhead" if self.target_cell[1] > self.z else "MoveBack")

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.two_targets:
            self.target_id = int(self.np_random.integers(1, 3))
            self.target_cell = self.cells[self.target_id]
            self.x, self.z = 0, self.length // 2
            self.heading, self.steps = 0, 0
            return self._obs(), self._info()
        while True:
            self.x = int(self.np_random.integers(self.width))
            self.z = int(self.np_random.integers(self.length))
            if (self.x, self.z) != self.target_cell:
                break
        self.heading = 0 if self.fixed_heading else int(self.np_random.integers(4))
        self.steps = 0
        return self._obs(), self._info()

    def step(self, action):
        name = ACTIONS[int(action)]
        self.steps += 1
        if name == "Done":
            success = (self.x, self.z) == self.target_cell
            return self._obs(), self.success_reward if success else self.step_penalty, True, False, \
                self._info(success)
        if name in ("MoveAhead", "MoveBack"):
            dx, dz = _DIRS[self.heading]
            sign = 1 if name == "MoveAhead" else -1
            nx, nz = self.x + sign * dx, self.z + sign * dz
            if 0 <= nx < self.width and 0 <= nz < self.length:
                self.x, self.z = nx, nz
        elif name in ("RotateLeft", "RotateRight") and not self.fixed_heading:
            self.heading = (self.heading + (1 if name == "RotateRight" else -1)) % 4
        truncated = self.steps >= self.max_steps
        return self._obs(), self.step_penalty, False, truncated, self._info()


class SlowToyRoomEnv(ToyRoomEnv):
    """The toy room with a slow step (a long rollout, for the preemption tests); each step appends a line to
    ``step_log`` so a test can tell that a rollout is in progress."""

    def __init__(self, frame_size_px: int = 64, max_steps: int = 20, width: int = 1, length: int = 3,
                 frame_table_dir: str | None = None, step_delay_s: float = 0.0, step_log: str | None = None) -> None:
        super().__init__(frame_size_px=frame_size_px, max_steps=max_steps, width=width, length=length,
                         frame_table_dir=frame_table_dir)
        self.step_delay_s, self.step_log = step_delay_s, step_log

    def step(self, action):
        import time

        if self.step_log:
            with open(self.step_log, "a") as f:
                f.write("step\n")
        time.sleep(self.step_delay_s)
        return super().step(action)
