"""The reachable state graph of a scene and exact shortest paths to success states.

A state is (position, heading, horizon): ``s = (p * 8 + heading) * 4 + horizon_index`` with headings
``0, 45, ..., 315`` degrees and horizons ``-30, 0, 30, 60`` degrees. Edges are the six motion actions; Done is
not an edge. Shortest paths are lexicographic: fewest metres walked first (SPL's measure, paper Eq. 4), then
fewest actions. So the oracle's path length is exactly the optimal path length l_i, and its action count is
``optimal_steps``. ``min_steps`` (fewest actions regardless of metres, SAVN's trajectory length) is kept too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mvfm.envs.contract import DONE
from mvfm.envs.procroom.floorplan import GRID_M
from mvfm.envs.procroom.scene import HEADING_STEPS, Scene

HORIZONS_DEG = (-30, 0, 30, 60)
N_HEADINGS = len(HEADING_STEPS)
N_HORIZONS = len(HORIZONS_DEG)
STEP_EPS = 1e-7
"""Cost of one action added to the metres walked: breaks ties towards fewer actions, and is far smaller
than the smallest difference between two distinct path lengths on the grid (> 1e-3 m for paths < 100 m)."""
MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, LOOK_DOWN, LOOK_UP, MOVE_BACK = range(6)
DIAGONAL_M = GRID_M * np.sqrt(2.0)


IndexT = TypeVar("IndexT", int, np.ndarray)


def state_index(p: IndexT, heading: IndexT, horizon: IndexT) -> IndexT:
    """(position index, heading index, horizon index) -> state index; works on arrays."""
    return (p * N_HEADINGS + heading) * N_HORIZONS + horizon


def unpack_state(s):
    """state index -> (position index, heading index, horizon index); works on arrays."""
    horizon = s % N_HORIZONS
    heading = (s // N_HORIZONS) % N_HEADINGS
    return s // (N_HEADINGS * N_HORIZONS), heading, horizon


class StateGraph:
    """The state graph of one scene: transition table and the length of each move."""

    def __init__(self, scene: Scene) -> None:
        P = len(scene.positions_m)
        self.num_positions = P
        self.num_states = P * N_HEADINGS * N_HORIZONS
        s = np.arange(self.num_states)
        p, h, v = unpack_state(s)
        nxt = -np.ones((self.num_states, 6), np.int64)
        length = np.zeros((self.num_states, 6))
        fwd = scene.position_neighbors[p, h]
        back = scene.position_neighbors[p, (h + 4) % N_HEADINGS]
        step_m = np.where(h % 2 == 1, DIAGONAL_M, GRID_M)
        nxt[:, MOVE_AHEAD] = np.where(fwd >= 0, (fwd * N_HEADINGS + h) * N_HORIZONS + v, -1)
        nxt[:, MOVE_BACK] = np.where(back >= 0, (back * N_HEADINGS + h) * N_HORIZONS + v, -1)
        length[:, MOVE_AHEAD] = length[:, MOVE_BACK] = step_m
        nxt[:, ROTATE_LEFT] = (p * N_HEADINGS + (h - 1) % N_HEADINGS) * N_HORIZONS + v
        nxt[:, ROTATE_RIGHT] = (p * N_HEADINGS + (h + 1) % N_HEADINGS) * N_HORIZONS + v
        nxt[:, LOOK_DOWN] = np.where(v < N_HORIZONS - 1, s + 1, -1)
        nxt[:, LOOK_UP] = np.where(v > 0, s - 1, -1)
        self.next_state = nxt
        """(N, 6): the state each motion action leads to, -1 when blocked (the pose stays)."""
        self.move_length_m = np.where(nxt >= 0, length, 0.0)
        """(N, 6): metres walked by each action (0 for rotations and looks)."""
        ok = nxt >= 0
        rows = np.repeat(s, 6)[ok.ravel()]
        cols = nxt.ravel()[ok.ravel()]
        w = (self.move_length_m + STEP_EPS).ravel()[ok.ravel()]
        self._graph_t = csr_matrix((w, (cols, rows)), shape=(self.num_states,) * 2)  # reversed edges
        self._graph_t_unit = csr_matrix((np.ones_like(w), (cols, rows)), shape=(self.num_states,) * 2)
        self.positions_m = scene.positions_m
        pn = scene.position_neighbors
        pk = np.repeat(np.arange(P), N_HEADINGS)
        ok = pn.ravel() >= 0
        plen = np.tile(np.where(np.arange(N_HEADINGS) % 2 == 1, DIAGONAL_M, GRID_M), P)[ok]
        self._positions_t = csr_matrix((plen, (pn.ravel()[ok], pk[ok])), shape=(P, P))

    def pose(self, s: int) -> tuple[float, float, int, int]:
        p, h, v = unpack_state(int(s))
        x, z = self.positions_m[p]
        return float(x), float(z), int(h * 45), HORIZONS_DEG[v]

    def state_of(self, scene: Scene, x_m: float, z_m: float, rotation_deg: float, horizon_deg: float) -> int:
        p = scene.position_index(x_m, z_m)
        if rotation_deg % 45 or horizon_deg not in HORIZONS_DEG:
            raise ValueError(f"rotation must be a multiple of 45 and horizon one of {HORIZONS_DEG}")
        return state_index(p, int(rotation_deg % 360) // 45, HORIZONS_DEG.index(int(horizon_deg)))

    def paths_to(self, goal: np.ndarray) -> ShortestPaths:
        """Shortest paths from every state to the nearest state where ``goal`` (bool (N,)) is True."""
        return ShortestPaths(self, goal)


@dataclass
class ShortestPaths:
    """Distances from every state to a goal set, and the oracle action of every state."""

    graph: StateGraph
    goal: np.ndarray

    def __post_init__(self) -> None:
        goals = np.flatnonzero(self.goal)
        n = self.graph.num_states
        if len(goals) == 0:
            self.cost = np.full(n, np.inf)
            self.min_steps = np.full(n, np.inf)
        else:
            self.cost = dijkstra(self.graph._graph_t, directed=True, indices=goals, min_only=True)
            self.min_steps = dijkstra(self.graph._graph_t_unit, directed=True, indices=goals, min_only=True)
        nxt = self.graph.next_state
        w = self.graph.move_length_m + STEP_EPS
        oracle = np.full(n, -1, np.int64)
        for a in range(6):  # the first action (in ACTIONS order) on a shortest path
            tgt = nxt[:, a]
            ok = (tgt >= 0) & (oracle < 0)
            on_path = np.zeros(n, bool)
            with np.errstate(invalid="ignore"):  # inf - inf at unreachable states: never on a path
                on_path[ok] = (np.abs(w[ok, a] + self.cost[tgt[ok]] - self.cost[ok])
                               <= 1e-9 * np.maximum(1.0, self.cost[ok]))
            oracle[on_path & np.isfinite(self.cost)] = a
        oracle[self.goal] = DONE
        self.oracle = oracle
        goal_positions = np.unique(unpack_state(goals)[0])
        if len(goal_positions):
            self.position_metres = dijkstra(self.graph._positions_t, directed=True, indices=goal_positions, min_only=True)
        else:
            self.position_metres = np.full(self.graph.num_positions, np.inf)
        """(N,): the oracle action of each state (Done at goal states, -1 where no goal is reachable)."""

    def reachable(self, s: int) -> bool:
        return bool(np.isfinite(self.cost[s]))

    def walk(self, s: int, max_steps: int = 100_000) -> tuple[list[int], float]:
        """Follow the oracle from ``s`` to a goal: (actions without the final Done, metres walked)."""
        actions: list[int] = []
        metres = 0.0
        while not self.goal[s]:
            a = int(self.oracle[s])
            if a < 0 or len(actions) >= max_steps:
                raise ValueError(f"no path from state {s} to the goal")
            metres += float(self.graph.move_length_m[s, a])
            s = int(self.graph.next_state[s, a])
            actions.append(a)
        return actions, metres

    def geodesic_m(self, s) -> np.ndarray:
        """Metres of the shortest walk from state(s) ``s`` to the goal (rotations are free)."""
        p, _, _ = unpack_state(np.asarray(s))
        return self.position_metres[p]

    def steps(self, s) -> np.ndarray:
        """Actions on the oracle path from state(s) ``s``, Done excluded."""
        c = np.asarray(self.cost[s])
        return np.asarray(np.rint((c - self.geodesic_m(s)) / STEP_EPS), np.int64)
