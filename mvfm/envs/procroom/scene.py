"""A scene: a floor plan with one arrangement of its movable objects, and what follows from it.

The arrangement is deterministic from ``(room_id, arrangement_seed)``. From it come the instance table (ids,
classes, world boxes), the triangle geometry the renderer draws, the obstacle map and the reachable grid the
agent walks on (grid points every 0.25 m, an agent disc of ``agent_radius_m`` that must not touch walls or
floor-standing objects), and the move table of the 8 headings.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage

from mvfm.envs.procroom import meshes as M
from mvfm.envs.procroom.catalog import CLASS_ID
from mvfm.envs.procroom.floorplan import GRID_M, FloorPlan, Placed, floor_plan, seed_of

HEADINGS_DEG = tuple(range(0, 360, 45))
HEADING_STEPS = ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))
"""Grid step (dx, dz) of MoveAhead for each heading (rotation 0 faces +z, 90 faces +x, as in AI2-THOR)."""
OBSTACLE_RES_M = 0.025
VERTEX_FLOATS = 12  # position 3, normal 3, colour 3, material, instance id, class id


@dataclass
class Instance:
    """One object (or structural part) of the scene."""

    instance_id: int
    category: str
    class_id: int
    static: bool
    lo: np.ndarray
    hi: np.ndarray
    """World AABB corners (x, y, z)."""

    def floor_distance_m(self, x, z):
        """Floor-plane distance from points to this instance's footprint (0 inside it)."""
        dx = np.maximum(np.maximum(self.lo[0] - np.asarray(x), 0), np.asarray(x) - self.hi[0])
        dz = np.maximum(np.maximum(self.lo[2] - np.asarray(z), 0), np.asarray(z) - self.hi[2])
        return np.hypot(dx, dz)


def _vertices(triangles: np.ndarray, part: M.Part, instance_id: int, class_id: int) -> np.ndarray:
    t = triangles.astype(np.float32)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    v = np.empty((len(t), 3, VERTEX_FLOATS), np.float32)
    v[..., 0:3] = t
    v[..., 3:6] = n[:, None, :]
    v[..., 6:9] = part.color
    v[..., 9] = part.material
    v[..., 10] = instance_id
    v[..., 11] = class_id
    return v.reshape(-1, VERTEX_FLOATS)


def _quad(p0, p1, p2, p3) -> np.ndarray:
    return np.array([[p0, p1, p2], [p0, p2, p3]], np.float32)


@lru_cache(maxsize=64)
def static_geometry(room_id: str) -> tuple[np.ndarray, tuple[Instance, ...]]:
    """Vertex array and instances of everything that never moves in a floor plan (cached)."""
    plan = floor_plan(room_id)
    verts, instances = [], []
    H = plan.wall_height_m
    floor = np.concatenate([_quad((x0, 0, z0), (x1, 0, z0), (x1, 0, z1), (x0, 0, z1)) for x0, z0, x1, z1 in plan.floor_rects()])
    ceil = np.concatenate([_quad((x0, H, z0), (x1, H, z0), (x1, H, z1), (x0, H, z1)) for x0, z0, x1, z1 in plan.floor_rects()])
    walls = np.concatenate([_quad((a[0], 0, a[1]), (b[0], 0, b[1]), (b[0], H, b[1]), (a[0], H, a[1])) for a, b, _ in plan.wall_segments()])
    lo, hi = np.array([0, 0, 0.0]), np.array([plan.width_m, H, plan.depth_m])
    for iid, (name, tris, color, mat) in enumerate(
        [("floor", floor, plan.floor_color, plan.floor_material), ("wall", walls, plan.wall_color, plan.wall_material),
         ("ceiling", ceil, plan.ceiling_color, M.PLAIN)], start=1):
        verts.append(_vertices(tris, M.Part(tris, color, mat), iid, CLASS_ID[name]))
        instances.append(Instance(iid, name, CLASS_ID[name], True, lo, hi))
    _add_objects(plan.static, True, verts, instances)
    return np.concatenate(verts), tuple(instances)


def _add_objects(objects, static: bool, verts: list[np.ndarray], instances: list[Instance]) -> None:
    """Append the vertices and instances of placed objects, numbering instances after the existing ones."""
    for obj in objects:
        iid = len(instances) + 1
        for tris, part in obj.world_triangles():
            verts.append(_vertices(tris, part, iid, CLASS_ID[obj.category]))
        lo, hi = obj.world_bounds()
        instances.append(Instance(iid, obj.category, CLASS_ID[obj.category], static, lo, hi))


class Scene:
    """A floor plan with its movable objects arranged by ``arrangement_seed``."""

    def __init__(self, room_id: str, arrangement_seed: int, agent_radius_m: float = 0.2) -> None:
        self.plan: FloorPlan = floor_plan(room_id)
        self.room_id = room_id
        self.arrangement_seed = int(arrangement_seed)
        self.agent_radius_m = agent_radius_m
        self.key = f"{room_id}:{self.arrangement_seed}"
        static_vertices, static_instances = static_geometry(room_id)
        self.static_vertices = static_vertices
        self.movables, free = self._arrange()
        verts: list[np.ndarray] = []
        instances = list(static_instances)
        _add_objects(self.movables, False, verts, instances)
        self.dynamic_vertices = np.concatenate(verts) if verts else np.zeros((0, VERTEX_FLOATS), np.float32)
        self.instances: tuple[Instance, ...] = tuple(instances)
        self.instance_classes = np.array([0] + [i.class_id for i in instances], np.int16)
        """Class id of each instance id (index 0: nothing)."""
        self._build_grid(free)

    # -- arrangement ---------------------------------------------------------------------------------
    def _free_space(self, extra: tuple[Placed, ...]) -> np.ndarray:
        """Distance (m) from each fine obstacle-map cell to the nearest wall or floor-standing object."""
        plan = self.plan
        nx, nz = int(round(plan.width_m / OBSTACLE_RES_M)), int(round(plan.depth_m / OBSTACLE_RES_M))
        cx = (np.arange(nx) + 0.5) * OBSTACLE_RES_M
        cz = (np.arange(nz) + 0.5) * OBSTACLE_RES_M
        free = plan.inside(cx[:, None], cz[None, :])
        for obj in (*[o for o in plan.static if o.blocks], *[o for o in extra if o.blocks]):
            x0, z0, x1, z1 = obj.footprint()
            free[(cx[:, None] > x0) & (cx[:, None] < x1) & (cz[None, :] > z0) & (cz[None, :] < z1)] = False
        pad = np.zeros((nx + 2, nz + 2), bool)
        pad[1:-1, 1:-1] = free
        return ndimage.distance_transform_edt(pad)[1:-1, 1:-1] * OBSTACLE_RES_M

    def _arrange(self) -> tuple[list[Placed], np.ndarray]:
        """Place the movables; returns them with the free-space map they leave (fewer than 85% of the
        positions reachable without them still reachable: the floor objects are drawn again)."""
        plan = self.plan
        rng = np.random.default_rng(seed_of("arrangement", self.room_id, self.arrangement_seed))
        static_rects = [o.footprint() for o in plan.static]
        reachable_without = self._reachable_count(self._free_space(()))
        for _attempt in range(30):
            placed: list[Placed] = []
            taken: list[tuple[float, float, float, float, float]] = []  # x0, z0, x1, z1, y
            for spec in plan.movables:
                obj = self._place(spec, rng, static_rects, taken)
                if obj is not None:
                    placed.append(obj)
                    fp = obj.footprint()
                    taken.append((*fp, obj.y))
            floor_objs = tuple(o for o in placed if o.blocks)
            free = self._free_space(floor_objs)
            if self._reachable_count(free) >= 0.85 * reachable_without:
                return placed, free
        on_surfaces = [o for o in placed if not o.blocks]
        return on_surfaces, self._free_space(())

    def _place(self, spec, rng, static_rects, taken) -> Placed | None:
        plan = self.plan
        lo, hi = M.model_bounds(spec.model)
        height = hi[1] - lo[1]
        for _ in range(25):
            kind = spec.supports[rng.integers(len(spec.supports))]
            if kind == "floor":
                yaw = int(rng.choice([0, 90, 180, 270]))
                x, z = rng.uniform(0.3, plan.width_m - 0.3), rng.uniform(0.3, plan.depth_m - 0.3)
                obj = Placed(spec.category, spec.model, float(x), float(z), 0.0, yaw, blocks=True)
                fp = obj.footprint()
                gx, gz = np.meshgrid(np.linspace(fp[0] - 0.05, fp[2] + 0.05, 4), np.linspace(fp[1] - 0.05, fp[3] + 0.05, 4))
                if not plan.inside(gx, gz).all() or _overlaps(fp, static_rects, 0.08):
                    continue
                if _overlaps(fp, [t[:4] for t in taken if t[4] < 0.05], 0.15):
                    continue
                return obj
            surfaces = [s for s in plan.surfaces if s.kind == kind and s.max_height_m >= height]
            if not surfaces:
                continue
            s = surfaces[rng.integers(len(surfaces))]
            long_x = (s.x1 - s.x0) >= (s.z1 - s.z0)
            if kind == "rack":  # hangs from the bar, aligned with it
                yaw = 0 if long_x else 90
                obj = Placed(spec.category, spec.model, 0.0, 0.0, s.y_m, yaw, blocks=False)
                fp = obj.footprint()
                hw = (fp[2] - fp[0]) / 2 if long_x else (fp[3] - fp[1]) / 2
                span = (s.x0, s.x1) if long_x else (s.z0, s.z1)
                if span[1] - span[0] < 2 * hw * 0.5:
                    continue
                t = rng.uniform(span[0] + min(hw, (span[1] - span[0]) / 2), span[1] - min(hw, (span[1] - span[0]) / 2))
                obj.x, obj.z = (t, (s.z0 + s.z1) / 2) if long_x else ((s.x0 + s.x1) / 2, t)
            else:
                yaw = int(rng.choice([0, 90, 180, 270]))
                obj = Placed(spec.category, spec.model, 0.0, 0.0, s.y_m, yaw, blocks=False)
                fp = obj.footprint()
                w, d = fp[2] - fp[0], fp[3] - fp[1]
                if w > s.x1 - s.x0 or d > s.z1 - s.z0:
                    continue
                obj.x = float(rng.uniform(s.x0 + w / 2, s.x1 - w / 2))
                obj.z = float(rng.uniform(s.z0 + d / 2, s.z1 - d / 2))
            fp = obj.footprint()
            if _overlaps(fp, [t[:4] for t in taken if abs(t[4] - s.y_m) < 0.05], 0.03):
                continue
            return obj
        return None

    # -- the walkable grid ---------------------------------------------------------------------------
    def _grid_free(self, free: np.ndarray, x, z) -> np.ndarray:
        i = np.clip((np.asarray(x) / OBSTACLE_RES_M).astype(int), 0, free.shape[0] - 1)
        j = np.clip((np.asarray(z) / OBSTACLE_RES_M).astype(int), 0, free.shape[1] - 1)
        return free[i, j] >= self.agent_radius_m

    def _move_table(self, free: np.ndarray):
        nx, nz = round(self.plan.width_m / GRID_M), round(self.plan.depth_m / GRID_M)
        grid_i, grid_j = np.meshgrid(np.arange(1, nx), np.arange(1, nz), indexing="ij")
        gi, gj = grid_i.ravel(), grid_j.ravel()
        ok = self._grid_free(free, gi * GRID_M, gj * GRID_M) & self.plan.inside(gi * GRID_M, gj * GRID_M)
        gi, gj = gi[ok], gj[ok]
        index = -np.ones((nx + 1, nz + 1), np.int64)
        index[gi, gj] = np.arange(len(gi))
        nb = -np.ones((len(gi), 8), np.int64)
        for k, (dx, dz) in enumerate(HEADING_STEPS):
            ti, tj = gi + dx, gj + dz
            inb = (ti >= 0) & (ti <= nx) & (tj >= 0) & (tj <= nz)
            tgt = np.where(inb, index[np.clip(ti, 0, nx), np.clip(tj, 0, nz)], -1)
            # the swept path must be clear too: check points along the segment
            clear = np.ones(len(gi), bool)
            for f in (0.25, 0.5, 0.75):
                clear &= self._grid_free(free, (gi + f * dx) * GRID_M, (gj + f * dz) * GRID_M)
            nb[:, k] = np.where((tgt >= 0) & clear, tgt, -1)
        return gi, gj, nb

    def _reachable_count(self, free: np.ndarray) -> int:
        gi, _, nb = self._move_table(free)
        return int(_largest_component(nb).size) if len(gi) else 0

    def _build_grid(self, free: np.ndarray) -> None:
        gi, gj, nb = self._move_table(free)
        keep = _largest_component(nb)
        remap = -np.ones(len(gi) + 1, np.int64)
        remap[keep] = np.arange(len(keep))
        self.grid_ij = np.stack([gi[keep], gj[keep]], 1)
        """(P, 2) grid indices of the reachable positions; the position is ``grid_ij * 0.25`` metres."""
        self.positions_m = self.grid_ij.astype(np.float64) * GRID_M
        self.position_neighbors = remap[nb[keep]]
        """(P, 8): index of the position MoveAhead reaches for each heading, -1 when blocked."""
        self.free_space_m = free
        self._pos_index = {(int(i), int(j)): p for p, (i, j) in enumerate(self.grid_ij)}

    def position_index(self, x_m: float, z_m: float) -> int:
        """Index of the reachable grid position at (x, z) metres; ValueError when it is not reachable."""
        key = (int(round(x_m / GRID_M)), int(round(z_m / GRID_M)))
        if key not in self._pos_index or abs(key[0] * GRID_M - x_m) > 1e-6 or abs(key[1] * GRID_M - z_m) > 1e-6:
            raise ValueError(f"({x_m}, {z_m}) is not a reachable grid position of {self.key}")
        return self._pos_index[key]

    def instances_of(self, class_name: str) -> list[Instance]:
        cid = CLASS_ID[class_name]
        return [i for i in self.instances if i.class_id == cid]

    def categories(self) -> list[str]:
        return sorted({i.category for i in self.instances})


def _overlaps(rect, rects, margin) -> bool:
    x0, z0, x1, z1 = rect
    return any(x0 < r[2] + margin and x1 > r[0] - margin and z0 < r[3] + margin and z1 > r[1] - margin for r in rects)


def _largest_component(nb: np.ndarray) -> np.ndarray:
    """Sorted node indices of the largest connected component of a neighbour table."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(nb)
    if n == 0:
        return np.zeros(0, np.int64)
    rows = np.repeat(np.arange(n), nb.shape[1])
    cols = nb.ravel()
    ok = cols >= 0
    g = coo_matrix((np.ones(ok.sum()), (rows[ok], cols[ok])), shape=(n, n))
    _, labels = connected_components(g, directed=True, connection="strong")
    biggest = np.bincount(labels).argmax()
    return np.flatnonzero(labels == biggest)
