"""A hand-made 3x3 SAVN scene, written at test time, with hand-computed shortest paths.

Grid points x, z in {0, 0.25, 0.5}; 8 rotations x horizons {0, 30} = 144 states. A wall blocks the move
between (0, 0) and (0, 0.25) in both directions. Edges are written by an explicit loop here (independent of
``mvfm.envs.savn.graph.grid_graph_edges``). A mug at (0.50, 1.25) (beyond the grid) is visible from:

- A ``0.50|0.50|0|0`` (0.75 m away), B ``0.25|0.50|45|0`` (0.79 m), E ``0.50|0.25|0|30`` (1.00 m): success
  states both ways;
- C ``0.50|0.00|0|0`` (1.25 m), D ``0.00|0.00|45|0`` (1.35 m): visible but too far for the paper's 1 m.

A bowl at (0, -0.5) is visible from ``0.00|0.00|180|0``. Start: ``0.00|0.00|0|0``.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

POINTS = [(x, z) for x in (0.0, 0.25, 0.5) for z in (0.0, 0.25, 0.5)]
WALL = {((0.0, 0.0), (0.0, 0.25)), ((0.0, 0.25), (0.0, 0.0))}
STEP = {0: (0, 1), 45: (1, 1), 90: (1, 0), 135: (1, -1), 180: (0, -1), 225: (-1, -1), 270: (-1, 0), 315: (-1, 1)}
MUG = "Mug|+00.50|+00.90|+01.25"
BOWL = "Bowl|+00.00|+00.90|-00.50"
VISIBLE = {
    MUG: ["0.50|0.50|0|0", "0.25|0.50|45|0", "0.50|0.25|0|30", "0.50|0.00|0|0", "0.00|0.00|45|0"],
    BOWL: ["0.00|0.00|180|0"],
}
START = "0.00|0.00|0|0"


def key(x: float, z: float, rot: int, hor: int) -> str:
    return f"{x:0.2f}|{z:0.2f}|{rot}|{hor}"


def fixture_edges() -> tuple[list[str], list[tuple[str, str]]]:
    nodes, edges = [], []
    on_grid = set(POINTS)
    for x, z in POINTS:
        for rot in STEP:
            for hor in (0, 30):
                here = key(x, z, rot, hor)
                nodes.append(here)
                edges.append((here, key(x, z, (rot + 45) % 360, hor)))
                edges.append((here, key(x, z, (rot - 45) % 360, hor)))
                edges.append((here, key(x, z, rot, 30 if hor == 0 else 0)))
                dx, dz = STEP[rot]
                to = (x + 0.25 * dx, z + 0.25 * dz)
                corner_ok = not (dx and dz) or ((x + 0.25 * dx, z) in on_grid and (x, z + 0.25 * dz) in on_grid)
                if to in on_grid and corner_ok and ((x, z), to) not in WALL:
                    edges.append((here, key(*to, rot, hor)))
    return nodes, edges


def frame_of(index: int, size: int = 16) -> np.ndarray:
    """A frame that identifies its state: every pixel is (index % 256, index // 256, 7)."""
    frame = np.empty((size, size, 3), np.uint8)
    frame[..., 0] = index % 256
    frame[..., 1] = index // 256
    frame[..., 2] = 7
    return frame


def write_fixture(root: Path, name: str = "FloorPlan1_physics", extras: bool = False) -> Path:
    """Write the scene folder ``root/name``; ``extras`` adds depth/instance HDF5 files and mvfm_metadata.json."""
    scene = root / name
    scene.mkdir(parents=True)
    nodes, edges = fixture_edges()
    graph = {"directed": True, "multigraph": False, "graph": {}, "nodes": [{"id": n} for n in nodes],
             "links": [{"source": a, "target": b} for a, b in edges]}
    (scene / "graph.json").write_text(json.dumps(graph))
    (scene / "grid.json").write_text(json.dumps([{"x": x, "y": 0.9, "z": z} for x, z in POINTS]))
    (scene / "visible_object_map.json").write_text(json.dumps(VISIBLE))
    with h5py.File(scene / "images.hdf5", "w") as f:
        for i, n in enumerate(nodes):
            f.create_dataset(n, data=frame_of(i))
    if extras:
        with h5py.File(scene / "depth.hdf5", "w") as f, h5py.File(scene / "instance.hdf5", "w") as g:
            for i, n in enumerate(nodes):
                f.create_dataset(n, data=np.full((16, 16), 0.5 + i / 100, np.float32))
                inst = np.zeros((16, 16), np.uint16)
                if n in VISIBLE[MUG]:
                    inst[2:6, 3:9] = 1
                if n in VISIBLE[BOWL]:
                    inst[8:16, 0:4] = 2
                g.create_dataset(n, data=inst)
        meta = {
            "format": "mvfm-savn/1", "scene_id": name, "room_type": "kitchen", "grid_size_m": 0.25,
            "horizons_deg": [0, 30], "class_names": ["background", "bowl", "mug", "table"],
            "objects": [
                {"objectId": MUG, "objectType": "Mug", "class_name": "mug", "instance_id": 1,
                 "position": {"x": 0.5, "y": 0.9, "z": 1.25}},
                {"objectId": BOWL, "objectType": "Bowl", "class_name": "bowl", "instance_id": 2,
                 "position": {"x": 0.0, "y": 0.9, "z": -0.5}},
            ],
            "targets": ["mug", "bowl"],
        }
        (scene / "mvfm_metadata.json").write_text(json.dumps(meta))
    return scene
