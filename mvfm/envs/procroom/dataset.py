"""Frames with ground truth for pretraining perception heads, rendered from random reachable poses."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from mvfm.envs import contract
from mvfm.envs.procroom.catalog import parse_room_id
from mvfm.envs.procroom.floorplan import seed_of
from mvfm.envs.procroom.graph import StateGraph
from mvfm.envs.procroom.renderer import Renderer
from mvfm.envs.procroom.scene import Scene


def render_views(
    room_ids: Sequence[str],
    num_views: int,
    frame_size_px: int,
    seed: int,
    modalities: Sequence[str] = ("rgb", "depth", "semantic", "instance", "boxes"),
    stereo_baseline_m: float | None = None,
    views_per_arrangement: int = 20,
    max_boxes: int = 32,
    fov_deg: float = 90.0,
    camera_height_m: float = 1.5,
    object_view_fraction: float = 0.0,
    object_view_distance_m: float = 2.0,
) -> Iterator[dict[str, np.ndarray]]:
    """Yield ``num_views`` frames (dicts of arrays) from random poses of random arrangements, deterministically.

    ``object_view_fraction`` of the frames (drawn per frame) come from *object views* instead: poses within
    ``object_view_distance_m`` of an instance of a random target class of the room, with at least 10 of its pixels
    visible (the navigation success test with a wider radius), so that objects fill more of the frame than
    from a uniformly random pose (on 64x64 ProcRoom frames objects cover ~9% of the pixels).

    Each dict has ``rgb`` and the requested ground truth (``depth`` metres, ``semantic`` class ids,
    ``instance`` ids, ``boxes``/``box_classes`` padded with -1), plus ``rgb_right`` (the view from a camera
    ``stereo_baseline_m`` to the right) when a baseline is given, and ``room_id``/``pose`` metadata.
    Rooms are cycled in order, so every room contributes.
    """
    for r in room_ids:
        parse_room_id(r)
    contract.validate_frame_size(frame_size_px)
    mods = contract.validate_modalities(modalities)
    outputs = tuple(["rgb"] + [m for m in ("depth", "semantic", "instance") if m in mods or (m == "instance" and "boxes" in mods)])
    if not 0.0 <= object_view_fraction <= 1.0:
        raise ValueError(f"object_view_fraction must be within [0, 1], got {object_view_fraction}")
    renderer = Renderer(fov_deg=fov_deg, camera_height_m=camera_height_m)
    rng = np.random.default_rng(seed_of("render_views", seed))
    size = (frame_size_px, frame_size_px)
    produced = 0
    k = 0
    while produced < num_views:
        room = room_ids[k % len(room_ids)]
        scene = Scene(room, int(rng.integers(2**31 - 1)))
        graph = StateGraph(scene)
        object_states = None
        for _ in range(min(views_per_arrangement, num_views - produced)):
            s = int(rng.integers(graph.num_states))
            if object_view_fraction > 0 and rng.random() < object_view_fraction:
                if object_states is None:
                    object_states = _object_view_states(scene, graph, renderer, room, object_view_distance_m, rng)
                if len(object_states):
                    s = int(object_states[rng.integers(len(object_states))])
            x, z, rot, hor = graph.pose(s)
            frame = renderer.render(scene, x, z, rot, hor, size, outputs)
            item = {key: frame[key] for key in outputs if key in mods}
            if "boxes" in mods:
                b, c, _ = contract.boxes_from_instances(frame["instance"], scene.instance_classes, max_boxes)
                item["boxes"], item["box_classes"] = b, c
            if stereo_baseline_m is not None:
                item["rgb_right"] = renderer.render(scene, x, z, rot, hor, size, ("rgb",), eye_offset_m=stereo_baseline_m)["rgb"]
            item["room_id"] = np.array(room)
            item["pose"] = np.array([x, z, rot, hor], np.float32)
            yield item
            produced += 1
        k += 1


def _object_view_states(scene: Scene, graph: StateGraph, renderer: Renderer, room: str, distance_m: float,
                        rng: np.random.Generator) -> np.ndarray:
    """States near a visible instance of one random target class present in the arrangement (may be empty)."""
    from mvfm.envs.procroom.catalog import TARGETS
    from mvfm.envs.procroom.env import ProcRoomConfig
    from mvfm.envs.procroom.success import success_states

    rule = ProcRoomConfig()  # the navigation success test's visibility rule, with a wider radius
    present = [t for t in TARGETS[parse_room_id(room)[0]] if scene.instances_of(t)]
    for k in rng.permutation(len(present)):
        goal = np.flatnonzero(success_states(scene, graph, renderer, present[k], distance_m, rule.min_visible_pixels,
                                             rule.visibility_resolution_px))
        if len(goal):
            return goal
    return np.zeros(0, np.int64)
