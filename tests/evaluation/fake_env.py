"""A tiny grid-world navigation env that follows mvfm/envs/contract.py, with exact shortest paths.

Cells are 0.25 m; the agent faces one of 4 directions (RotateLeft/Right turn by 90 degrees); MoveAhead and
MoveBack move one cell unless a wall or obstacle blocks them; LookUp/LookDown only tilt the camera; Done
ends the episode, a success when the agent stands on a target cell. Shortest paths minimise metres first
and actions second, so the oracle walks exactly ``optimal_path_length_m`` (SPL 1).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import gymnasium
import numpy as np

from mvfm.envs.contract import ACTIONS, observation_space

CELL_M = 0.25
DIRS = ((0, 1), (1, 0), (0, -1), (-1, 0))  # (dx, dz) for rotation 0, 90, 180, 270 degrees
CLASS_NAMES = ("background", "fridge", "lamp")
ROOMS: dict[str, tuple[str, ...]] = {
    # '#' obstacle, 'F'/'L' target cells of class fridge/lamp, '.' free
    "kitchen_27": (
        "........",
        "..##....",
        "..#...F.",
        "..#.....",
        "........",
        "....##..",
        "L.......",
    ),
    "bedroom_28": (
        "......",
        ".####.",
        "......",
        "F...#L",
    ),
}


@dataclass(frozen=True)
class GridEpisode:
    """A fixed evaluation episode of the grid world."""

    scene_id: str
    target: str
    start_x: int
    start_z: int
    start_rotation: int


def _cells(room: str, symbol: str) -> list[tuple[int, int]]:
    rows = ROOMS[room]
    return [(x, z) for z, row in enumerate(rows) for x, c in enumerate(row) if c == symbol]


def _free(room: str, x: int, z: int) -> bool:
    rows = ROOMS[room]
    return 0 <= z < len(rows) and 0 <= x < len(rows[0]) and rows[z][x] != "#"


def load_grid_episodes(split: str, path: str | None = None) -> list[GridEpisode]:
    """Deterministic fixed episodes: 6 per room, alternating targets (``path``: a JSON list of episodes)."""
    if path is not None:
        import json

        with open(path) as f:
            return [GridEpisode(**e) for e in json.load(f)]
    rng = np.random.default_rng(0 if split == "test" else 1)
    out = []
    for room in ROOMS:
        for i in range(6):
            target = "fridge" if i % 2 == 0 else "lamp"
            goal = set(_cells(room, target[0].upper()))
            free = [c for c in _cells(room, ".") if c not in goal]
            x, z = free[int(rng.integers(len(free)))]
            out.append(GridEpisode(room, target, x, z, int(rng.integers(4))))
    return out


class GridNavEnv(gymnasium.Env):
    """Grid navigation env for evaluator tests (contract info keys, ``oracle_action``)."""

    metadata = {"render_modes": []}

    def __init__(self, split: str = "test", max_steps: int = 5000, frame_size_px: int = 16) -> None:
        self.split = split
        self.max_steps = max_steps
        self.frame_size_px = frame_size_px
        self.class_names = CLASS_NAMES
        self.observation_space = observation_space(frame_size_px, frame_size_px, ("rgb",), len(CLASS_NAMES))
        self.action_space = gymnasium.spaces.Discrete(len(ACTIONS))
        self._episode: GridEpisode | None = None

    # -- shortest paths ------------------------------------------------------------------------------
    def _next(self, state: tuple[int, int, int], action: int) -> tuple[tuple[int, int, int], bool]:
        x, z, r = state
        name = ACTIONS[action]
        if name in ("MoveAhead", "MoveBack"):
            dx, dz = DIRS[r]
            sign = 1 if name == "MoveAhead" else -1
            nx, nz = x + sign * dx, z + sign * dz
            if _free(self._room, nx, nz):
                return (nx, nz, r), True
            return state, False
        if name == "RotateLeft":
            return (x, z, (r - 1) % 4), True
        if name == "RotateRight":
            return (x, z, (r + 1) % 4), True
        return state, True

    def _distances(self) -> dict[tuple[int, int, int], tuple[int, int]]:
        """(moves, actions) to the nearest goal from every state, by Dijkstra on the reversed graph."""
        rows = ROOMS[self._room]
        cells = [(x, z) for z in range(len(rows)) for x in range(len(rows[0])) if _free(self._room, x, z)]
        states = [(x, z, r) for (x, z) in cells for r in range(4)]
        rev: dict[tuple[int, int, int], list[tuple[tuple[int, int], tuple[int, int, int]]]] = {}
        for s in states:
            for a in range(len(ACTIONS)):
                if ACTIONS[a] in ("LookUp", "LookDown", "Done"):
                    continue
                t, moved = self._next(s, a)
                if t == s:
                    continue
                cost = (1 if ACTIONS[a] in ("MoveAhead", "MoveBack") else 0, 1)
                rev.setdefault(t, []).append((cost, s))
        dist = {(x, z, r): (0, 0) for (x, z) in self._goal_cells() for r in range(4)}
        heap = [(d, s) for s, d in dist.items()]
        heapq.heapify(heap)
        while heap:
            d, s = heapq.heappop(heap)
            if d > dist[s]:
                continue
            for (cm, ca), p in rev.get(s, []):
                nd = (d[0] + cm, d[1] + ca)
                if p not in dist or nd < dist[p]:
                    dist[p] = nd
                    heapq.heappush(heap, (nd, p))
        return dist

    def _goal_cells(self) -> list[tuple[int, int]]:
        return _cells(self._room, self._target[0].upper())

    def oracle_action(self) -> int:
        """The first action of a shortest path (metres, then actions); Done on a goal cell."""
        if self._dist[self._state] == (0, 0):
            return ACTIONS.index("Done")
        best = None
        for a in range(len(ACTIONS)):
            if ACTIONS[a] in ("LookUp", "LookDown", "Done"):
                continue
            t, _ = self._next(self._state, a)
            if t == self._state or t not in self._dist:
                continue
            moves = 1 if ACTIONS[a] in ("MoveAhead", "MoveBack") else 0
            cand = (self._dist[t][0] + moves, self._dist[t][1] + 1)
            if best is None or cand < best[0]:
                best = (cand, a)
        return best[1]

    # -- gymnasium -----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        ep = (options or {}).get("episode")
        if ep is None:
            room = list(ROOMS)[int(self.np_random.integers(len(ROOMS)))]
            target = ("fridge", "lamp")[int(self.np_random.integers(2))]
            goal = set(_cells(room, target[0].upper()))
            free = [c for c in _cells(room, ".") if c not in goal]
            x, z = free[int(self.np_random.integers(len(free)))]
            ep = GridEpisode(room, target, x, z, int(self.np_random.integers(4)))
        self._episode = ep
        self._room, self._target = ep.scene_id, ep.target
        self._state = (ep.start_x, ep.start_z, ep.start_rotation)
        self._horizon = 0
        self._dist = self._distances()
        self._start_dist = self._dist[self._state]
        self._steps = 0
        self._walked_m = 0.0
        self._success = False
        self._last = (None, True)
        return self._obs(), self._info()

    def step(self, action: int):
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}")
        self._steps += 1
        name = ACTIONS[action]
        terminated = False
        if name == "Done":
            terminated = True
            self._success = self._dist[self._state] == (0, 0)
            ok = True
        elif name in ("LookUp", "LookDown"):
            new_h = self._horizon + (30 if name == "LookDown" else -30)
            ok = -30 <= new_h <= 60
            self._horizon = new_h if ok else self._horizon
        else:
            new, ok = self._next(self._state, action)
            if ok and name in ("MoveAhead", "MoveBack"):
                self._walked_m += CELL_M
            self._state = new
        self._last = (name, ok)
        reward = 4.0 if self._success else -0.005
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(), reward, terminated, truncated, self._info()

    def _obs(self) -> dict:
        rgb = np.zeros((self.frame_size_px, self.frame_size_px, 3), np.uint8)
        rgb[..., 0] = 10 * self._state[0]
        rgb[..., 1] = 10 * self._state[1]
        rgb[..., 2] = 60 * self._state[2]
        return {"rgb": rgb, "target": np.array(CLASS_NAMES.index(self._target), np.int64)}

    def _info(self) -> dict:
        x, z, r = self._state
        return {
            "success": self._success,
            "pose": {"x_m": x * CELL_M, "z_m": z * CELL_M, "rotation_deg": 90.0 * r, "horizon_deg": self._horizon},
            "last_action": self._last[0],
            "last_action_success": self._last[1],
            "geodesic_distance_m": self._dist[self._state][0] * CELL_M,
            "optimal_path_length_m": self._start_dist[0] * CELL_M,
            "optimal_steps": self._start_dist[1],
            "path_length_m": self._walked_m,
            "steps": self._steps,
            "target_name": self._target,
            "scene_id": self._room,
        }
