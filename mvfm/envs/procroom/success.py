"""Success states: where Done succeeds for a target class.

Done succeeds in a state when an instance of the target class is (1) within ``success_distance_m`` of the
agent, measured on the floor plane from the agent's position to the instance's footprint, and (2) visible:
at least ``min_visible_pixels`` unoccluded pixels of that one instance in an instance-id render of the view
at ``visibility_resolution_px`` (a fixed resolution, so success does not depend on the frame size the agent
observes). Only states passing (1) and a conservative frustum test are rendered.
"""

from __future__ import annotations

import numpy as np

from mvfm.envs.procroom.graph import HORIZONS_DEG, N_HEADINGS, N_HORIZONS, StateGraph, state_index
from mvfm.envs.procroom.renderer import Renderer
from mvfm.envs.procroom.scene import Scene


def in_frustum(eyes: np.ndarray, rotation_deg: np.ndarray, horizon_deg: np.ndarray, fov_deg: float, lo, hi) -> np.ndarray:
    """Conservative test of an AABB against many views: False only when it is surely out of view."""
    r, h = np.deg2rad(rotation_deg), np.deg2rad(horizon_deg)
    forward = np.stack([np.sin(r) * np.cos(h), -np.sin(h), np.cos(r) * np.cos(h)], 1)
    right = np.stack([np.cos(r), np.zeros_like(r), -np.sin(r)], 1)
    up = np.cross(forward, right)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    d = corners[None, :, :] - eyes[:, None, :]  # (V, 8, 3)
    cx = np.einsum("vkc,vc->vk", d, right)
    cy = np.einsum("vkc,vc->vk", d, up)
    cz = np.einsum("vkc,vc->vk", d, forward)
    t = np.tan(np.deg2rad(fov_deg) / 2)
    outside = (
        np.all(cz <= 0, 1) | np.all(cx > cz * t, 1) | np.all(cx < -cz * t, 1) | np.all(cy > cz * t, 1) | np.all(cy < -cz * t, 1)
    )
    return ~outside


def visible_pixels(
    scene: Scene, renderer: Renderer, pose: tuple[float, float, float, float], instance_ids: list[int], resolution_px: int
) -> dict[int, int]:
    """Unoccluded pixel count of each given instance in the view from ``pose`` (x, z, rotation, horizon)."""
    ids = renderer.render(scene, *pose, size=(resolution_px, resolution_px), outputs=("instance",))["instance"]
    counts = np.bincount(ids.ravel(), minlength=len(scene.instances) + 1)
    return {i: int(counts[i]) for i in instance_ids}


def success_states(
    scene: Scene,
    graph: StateGraph,
    renderer: Renderer,
    class_name: str,
    success_distance_m: float,
    min_visible_pixels: int,
    resolution_px: int,
) -> np.ndarray:
    """Boolean (N,) mask of the states where Done succeeds for ``class_name``."""
    goal = np.zeros(graph.num_states, bool)
    targets = scene.instances_of(class_name)
    if not targets:
        return goal
    pos = scene.positions_m
    for inst in targets:
        near = np.flatnonzero(inst.floor_distance_m(pos[:, 0], pos[:, 1]) <= success_distance_m + 1e-9)
        if len(near) == 0:
            continue
        p_grid, h_grid, v_grid = np.meshgrid(near, np.arange(N_HEADINGS), np.arange(N_HORIZONS), indexing="ij")
        p_idx, h_idx, v_idx = p_grid.ravel(), h_grid.ravel(), v_grid.ravel()
        rot = h_idx * 45.0
        hor = np.asarray(HORIZONS_DEG, float)[v_idx]
        eyes = np.stack([pos[p_idx, 0], np.full(len(p_idx), renderer.camera_height_m), pos[p_idx, 1]], 1)
        all_states = state_index(p_idx, h_idx, v_idx)
        keep = in_frustum(eyes, rot, hor, renderer.fov_deg, inst.lo, inst.hi) & ~goal[all_states]
        states = all_states[keep]
        poses = [(float(x), float(z), float(a), float(b)) for x, z, a, b in
                 zip(pos[p_idx[keep], 0], pos[p_idx[keep], 1], rot[keep], hor[keep])]
        if len(states) == 0:
            continue
        ids = renderer.render_instance_batch(scene, poses, resolution_px)
        counts = (ids == inst.instance_id).sum(axis=(1, 2))
        goal[np.asarray(states)[counts >= min_visible_pixels]] = True
    return goal

