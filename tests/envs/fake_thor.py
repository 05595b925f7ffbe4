"""A stand-in for ``ai2thor.controller.Controller`` that replays recorded events of ai2thor 5's structure.

``record_scene()`` builds the recording of one small kitchen: for every grid pose, the event metadata an
ai2thor 5 controller returns (``agent.position/rotation/cameraHorizon``, ``objects`` with ``objectId``,
``objectType``, ``visible``, ``distance``, ``position``, ``axisAlignedBoundingBox``, ``lastActionSuccess``,
``actionReturn``, ``colors``, ``screenWidth/Height``) and its frames. The events are synthesised from a toy
geometry (not recorded from a real AI2-THOR): 4 x 3 reachable points minus one (a table), a fridge, a mug and
a bowl; an object is visible when within 1.5 m of the agent and its centre is inside the 90 degree frustum.
``FakeController`` replays them: moves land on reachable points (diagonal moves need ``moveMagnitude`` 0.25*sqrt(2)),
others fail with ``lastActionSuccess`` False, as AI2-THOR reports a collision.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

GRID = 0.25
AGENT_Y = 0.9
CAMERA_Y = AGENT_Y + 0.675
REACHABLE = [(x * GRID, z * GRID) for x in range(4) for z in range(3) if (x, z) != (2, 1)]
OBJECTS = [
    {"objectId": "Fridge|+01.10|+00.90|+01.20", "objectType": "Fridge", "position": (1.10, 0.90, 1.20),
     "size": (0.02, 0.02, 0.02), "color": (200, 10, 10)},
    {"objectId": "Mug|-00.40|+00.90|+00.30", "objectType": "Mug", "position": (-0.40, 0.90, 0.30),
     "size": (0.02, 0.02, 0.02), "color": (10, 200, 10)},
    {"objectId": "Bowl|+00.40|+00.90|-00.90", "objectType": "Bowl", "position": (0.40, 0.90, -0.90),
     "size": (0.02, 0.02, 0.02), "color": (10, 10, 200)},
]
SCENE = "FloorPlan1"


def _visible(x: float, z: float, rot: float, hor: float, p: tuple[float, float, float]) -> tuple[bool, float]:
    r, h = math.radians(rot), math.radians(hor)
    forward = np.array([math.sin(r) * math.cos(h), -math.sin(h), math.cos(r) * math.cos(h)])
    right = np.array([math.cos(r), 0.0, -math.sin(r)])
    up = np.cross(forward, right)
    d = np.array(p) - np.array([x, CAMERA_Y, z])
    distance = math.dist((x, AGENT_Y, z), p)
    depth = float(d @ forward)
    inside = depth > 0 and abs(float(d @ right)) <= depth and abs(float(d @ up)) <= depth
    return inside and distance <= 1.5, distance


def frame_for(x: float, z: float, rot: float, hor: float, size: int) -> np.ndarray:
    """A frame that identifies its pose."""
    frame = np.zeros((size, size, 3), np.uint8)
    frame[..., 0] = int(round(x / GRID)) * 20 + 5
    frame[..., 1] = int(round(z / GRID)) * 20 + 5
    frame[..., 2] = int(rot // 45) * 16 + int(hor // 30) * 4
    return frame


def event_metadata(x: float, z: float, rot: float, hor: float, size: int) -> dict[str, Any]:
    """The metadata of ai2thor 5 for the agent at a pose (a subset of its keys, with the real names)."""
    objects = []
    for o in OBJECTS:
        visible, distance = _visible(x, z, rot, hor, o["position"])
        px, py, pz = o["position"]
        sx, sy, sz = o["size"]
        objects.append({
            "name": o["objectType"] + "_1", "objectId": o["objectId"], "objectType": o["objectType"],
            "position": {"x": px, "y": py, "z": pz}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0},
            "visible": visible, "distance": distance, "isInteractable": visible, "pickupable": o["objectType"] == "Mug",
            "receptacle": o["objectType"] != "Mug", "openable": o["objectType"] == "Fridge", "isOpen": False,
            "parentReceptacles": None, "receptacleObjectIds": [],
            "axisAlignedBoundingBox": {"center": {"x": px, "y": py, "z": pz}, "size": {"x": sx, "y": sy, "z": sz},
                                       "cornerPoints": []},
        })
    return {
        "agent": {"name": "agent", "position": {"x": x, "y": AGENT_Y, "z": z}, "rotation": {"x": 0.0, "y": float(rot), "z": 0.0},
                  "cameraHorizon": float(hor), "isStanding": True, "inHighFrictionArea": False},
        "objects": objects, "sceneName": SCENE, "screenWidth": size, "screenHeight": size, "fov": 90.0,
        "lastAction": "", "lastActionSuccess": True, "errorMessage": "", "actionReturn": None,
        "colors": [{"name": o["objectId"], "color": list(o["color"])} for o in OBJECTS]
        + [{"name": "Floor", "color": [90, 90, 90]}],
    }


class FakeEvent:
    """The attributes of ``ai2thor.server.Event`` that adapters read."""

    def __init__(self, metadata: dict[str, Any], size: int) -> None:
        self.metadata = metadata
        agent = metadata["agent"]
        x, z = agent["position"]["x"], agent["position"]["z"]
        rot, hor = agent["rotation"]["y"], agent["cameraHorizon"]
        self.frame = frame_for(x, z, rot, hor, size)
        self.depth_frame = np.full((size, size), 1.0 + x + 2 * z, np.float32)
        seg = np.zeros((size, size, 3), np.uint8)
        seg[size // 2:] = (90, 90, 90)  # the floor fills the lower half
        self.color_to_object_id = {tuple(c["color"]): c["name"] for c in metadata["colors"]}
        self.object_id_to_color = {v: k for k, v in self.color_to_object_id.items()}
        self.instance_masks: dict[str, np.ndarray] = {}
        for n, obj in enumerate(o for o in metadata["objects"] if o["visible"]):
            y0, x0 = 2 + 3 * n, 1 + 4 * n
            seg[y0:y0 + 3 + n, x0:x0 + 5] = self.object_id_to_color[obj["objectId"]]
        for object_id, colour in self.object_id_to_color.items():
            mask = np.all(seg == np.array(colour, np.uint8), axis=-1)
            if mask.any():
                self.instance_masks[object_id] = mask
        self.instance_segmentation_frame = seg
        self.instance_detections2D = {}
        for object_id, mask in self.instance_masks.items():
            rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
            self.instance_detections2D[object_id] = (int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1]))


class FakeController:
    """Replays the recording of ``FloorPlan1``; records every step call in ``calls``."""

    def __init__(self, **kwargs: Any) -> None:
        self.init_kwargs = kwargs
        self.size = int(kwargs.get("width", 300))
        self.calls: list[dict[str, Any]] = []
        self.scene = kwargs.get("scene", SCENE)
        self.pose = (REACHABLE[0][0], REACHABLE[0][1], 0.0, 0.0)
        self.stopped = False

    def _event(self, success: bool = True, action: str = "", action_return: Any = None) -> FakeEvent:
        meta = copy.deepcopy(event_metadata(*self.pose, self.size))
        meta.update(lastActionSuccess=success, lastAction=action, actionReturn=action_return)
        self.last_event = FakeEvent(meta, self.size)
        return self.last_event

    def reset(self, scene: str | None = None, **kwargs: Any) -> FakeEvent:
        if scene is not None and scene != SCENE:
            raise ValueError(f"Scene '{scene}' not contained in build")
        self.calls.append({"action": "Reset", "scene": scene})
        self.pose = (REACHABLE[0][0], REACHABLE[0][1], 0.0, 0.0)
        return self._event(action="Reset")

    def step(self, action: str | dict | None = None, **kw: Any) -> FakeEvent:
        if isinstance(action, dict):
            kw = {**action, **kw}
            action = kw.pop("action")
        self.calls.append({"action": action, **kw})
        x, z, rot, hor = self.pose
        if action == "GetReachablePositions":
            return self._event(action=action, action_return=[{"x": px, "y": AGENT_Y, "z": pz} for px, pz in REACHABLE])
        if action == "Teleport":
            p = kw["position"]
            if (round(p["x"], 2), round(p["z"], 2)) not in {(round(a, 2), round(b, 2)) for a, b in REACHABLE}:
                return self._event(False, action)
            self.pose = (p["x"], p["z"], kw["rotation"]["y"], kw["horizon"])
            return self._event(action=action)
        if action in ("RotateLeft", "RotateRight"):
            d = kw.get("degrees", 90)
            self.pose = (x, z, (rot + (d if action == "RotateRight" else -d)) % 360, hor)
            return self._event(action=action)
        if action in ("LookUp", "LookDown"):
            d = kw.get("degrees", 30)
            new = hor + (d if action == "LookDown" else -d)
            if not -30 <= new <= 60:
                return self._event(False, action)
            self.pose = (x, z, rot, new)
            return self._event(action=action)
        if action in ("MoveAhead", "MoveBack"):
            m = kw.get("moveMagnitude", GRID) * (1 if action == "MoveAhead" else -1)
            nx, nz = x + m * math.sin(math.radians(rot)), z + m * math.cos(math.radians(rot))
            cell = (round(nx / GRID) * GRID, round(nz / GRID) * GRID)
            on_point = abs(cell[0] - nx) < 1e-3 and abs(cell[1] - nz) < 1e-3
            if not on_point or (round(cell[0], 2), round(cell[1], 2)) not in {(round(a, 2), round(b, 2)) for a, b in REACHABLE}:
                return self._event(False, action)
            self.pose = (cell[0], cell[1], rot, hor)
            return self._event(action=action)
        raise ValueError(f"FakeController does not replay action {action!r}")

    def stop(self) -> None:
        self.stopped = True
