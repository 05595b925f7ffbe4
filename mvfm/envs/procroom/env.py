"""ProcRoomEnv: the embedded indoor navigation simulator as a gymnasium environment."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
from collections import OrderedDict
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mvfm.checksums import sha256_file, verified_sha256
from mvfm.envs import contract
from mvfm.envs.contract import ACTIONS, DONE
from mvfm.envs.ground_truth import encode_ground_truth
from mvfm.envs.procroom.catalog import CLASS_ID, CLASS_NAMES, TARGETS, parse_room_id, room_ids
from mvfm.envs.procroom.config import ProcRoomConfig, keyword_signature, procroom_config
from mvfm.envs.procroom.episode import Episode
from mvfm.envs.procroom.graph import HORIZONS_DEG, ShortestPaths, StateGraph, unpack_state
from mvfm.envs.procroom.renderer import MAX_FRAME_SIZE_PX, Renderer, frame_bytes
from mvfm.envs.procroom.scene import Scene
from mvfm.envs.procroom.success import success_states
from mvfm.envs.task import (
    EpisodeMeasures,
    NavigationTask,
    TaskEnv,
)
from mvfm.files import atomic_write_json

CACHE_VERSION = 1


class NoReachableTargetError(RuntimeError):
    """An arrangement has no target class with a reachable success state."""


SCENE_CACHE_SIZE = 128
"""Scenes with their state graphs kept per process (shared by every ProcRoomEnv in it)."""
PATHS_CACHE_SIZE = 2048
"""(scene, target) success sets with their shortest paths kept per process (shared by every ProcRoomEnv in it):
computing one renders the target's candidate views, so the bound holds every pair of the 88 train plans (about
440) and a reset never recomputes one (docs/decisions.md, "envs/procroom/env.py: PATHS_CACHE_SIZE")."""
_SCENES: OrderedDict[tuple, tuple[Scene, StateGraph]] = OrderedDict()
_PATHS: OrderedDict[tuple, ShortestPaths] = OrderedDict()


def _lru_get(cache: OrderedDict, key, make, bound: int):
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = make()
    cache[key] = value
    while len(cache) > bound:
        cache.popitem(last=False)
    return value


SPACE_BYTES_PER_PX = {"rgb": 12, "target_rgb": 12, "depth": 10, "semantic": 4, "instance": 6}
"""What the observation space of a modality holds per pixel: gymnasium's ``Box`` keeps its low and high bounds and
two bool masks at the full frame shape."""


def check_frame_size(frame_size_px: int, outputs: tuple[str, ...], option: str = "frame_size_px",
                     extra_bytes_per_px: int = 0) -> None:
    """Refuse, before anything is rendered, a frame larger than the renderer draws (:data:`MAX_FRAME_SIZE_PX`) or
    one whose render of ``outputs`` (plus ``extra_bytes_per_px`` of the caller's own) needs more memory than is
    available. ``option`` is the setting the messages name (``frame_size_px``, ``env.frame_size_px``, ``--size``)."""
    from mvfm import memory

    if frame_size_px > MAX_FRAME_SIZE_PX:
        raise ValueError(f"{option}={frame_size_px} is larger than the largest frame the ProcRoom renderer draws "
                         f"({MAX_FRAME_SIZE_PX} px, OpenGL's renderbuffer limit); use a smaller frame size, e.g. "
                         f"{option}=300")
    needed = frame_bytes(frame_size_px, outputs) + frame_size_px * frame_size_px * extra_bytes_per_px
    memory.require(needed, f"{option}={frame_size_px} (a {frame_size_px} x {frame_size_px} px frame of "
                           f"{', '.join(outputs)})", f"use a smaller frame size, e.g. {option}=300")


class ProcRoomEnv(TaskEnv, gym.Env):
    """Embedded procedural indoor rooms (kitchen/living/bed/bath), moderngl on EGL, exact shortest paths."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    __signature__ = keyword_signature(ProcRoomConfig)  # what inspect.signature, help() and the env registry read

    def __init__(self, **options: Any) -> None:
        """Build the env from ``options``, the fields of :class:`ProcRoomConfig` (its defaults for the others);
        an unknown name raises a TypeError listing the valid ones."""
        super().__init__()
        c = self.config = procroom_config(options)
        self.frame_size_px = contract.validate_frame_size(c.frame_size_px)
        self.modalities = contract.validate_modalities(c.modalities, episode=True)
        rooms = c.rooms
        if rooms is None:
            rooms = room_ids(c.split, tuple(c.room_types) if c.room_types else ("kitchen", "living_room", "bedroom", "bathroom"))
        if not rooms:
            raise ValueError("rooms is empty: give room ids such as kitchen_07 or a split")
        for r in rooms:
            parse_room_id(r)
        self.rooms = list(rooms)
        if c.targets is not None:
            for t in c.targets:
                if t not in CLASS_ID or not any(t in ts for ts in TARGETS.values()):
                    raise ValueError(f"unknown target class {t!r}; targets are: {', '.join(sorted({x for v in TARGETS.values() for x in v}))}")
            if not any(t in TARGETS[parse_room_id(r)[0]] for r in self.rooms for t in c.targets):
                raise ValueError(f"none of the targets {c.targets} occurs in the rooms {self.rooms}")
        if c.render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {c.render_mode!r}")
        if c.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {c.max_steps}")
        if c.offline_cache_dir is not None and not c.fixed_arrangement and c.arrangements_per_room <= 0:
            raise ValueError(
                f"offline-graph mode (offline_cache_dir={c.offline_cache_dir}) needs a finite set of arrangements, but "
                f"fixed_arrangement is False and arrangements_per_room is {c.arrangements_per_room}: pass "
                "fixed_arrangement=True, arrangements_per_room=N (N > 0) or offline_cache_dir=None (render every step); "
                "in an `mvfm rl fit` config: env.fixed_arrangement=true, env.options.arrangements_per_room=N or "
                "env.offline_cache_dir=null"
            )
        self.targets = list(c.targets) if c.targets is not None else None
        self.task = NavigationTask(float(c.step_penalty), float(c.success_reward), float(c.reward_shaping_scale),
                                   int(c.max_steps))
        self.success_distance_m = float(c.success_distance_m)
        self.min_visible_pixels = int(c.min_visible_pixels)
        self.visibility_resolution_px = int(c.visibility_resolution_px)
        self.agent_radius_m = float(c.agent_radius_m)
        self.max_boxes = int(c.max_boxes)
        self.fixed_arrangement = bool(c.fixed_arrangement)
        self.ground_truth_frames = bool(c.ground_truth_frames)
        self.arrangements_per_room = int(c.arrangements_per_room)
        self.offline_cache_dir = c.offline_cache_dir
        self.max_start_steps: int | None = None
        self.set_max_start_steps(c.max_start_steps)
        self.render_mode = c.render_mode
        self.renderer = Renderer(fov_deg=c.fov_deg, camera_height_m=c.camera_height_m)
        self.class_names: tuple[str, ...] = CLASS_NAMES
        self.action_names: tuple[str, ...] = ACTIONS
        self.action_space = spaces.Discrete(len(ACTIONS))
        # what the renderer must produce for the requested observation keys
        outs = ["rgb"] + [m for m in ("depth", "semantic", "instance")
                          if m in self.modalities or (self.ground_truth_frames and m in ("depth", "semantic"))]
        if "boxes" in self.modalities and "instance" not in outs:
            outs.append("instance")
        self._outputs = tuple(outs)
        check_frame_size(self.frame_size_px, self._outputs,
                         extra_bytes_per_px=sum(SPACE_BYTES_PER_PX.get(m, 0) for m in self.modalities))
        self.observation_space = contract.observation_space(
            self.frame_size_px, self.frame_size_px, self.modalities, len(CLASS_NAMES), self.max_boxes
        )
        self._offline: dict[str, dict[str, np.memmap]] = {}
        self._frame_table = ""
        self._target_state = -1
        self._target_rgb: np.ndarray | None = None
        self.scene: Scene | None = None
        self.graph: StateGraph | None = None
        self.paths: ShortestPaths | None = None
        self._state = -1
        self._measures: EpisodeMeasures | None = None

    @classmethod
    def from_config(cls, config: ProcRoomConfig) -> ProcRoomEnv:
        """The env of ``config`` (the same env as the keywords of its fields)."""
        return cls(**{f.name: getattr(config, f.name) for f in dataclasses.fields(config)})

    # -- scenes and shortest paths (cached) --------------------------------------------------------
    def scene_graph(self, room_id: str, arrangement_seed: int) -> tuple[Scene, StateGraph]:
        """The scene and its state graph (cached per process: the envs of a sync vector env share them)."""
        key = (room_id, int(arrangement_seed), float(self.agent_radius_m))

        def make() -> tuple[Scene, StateGraph]:
            scene = Scene(room_id, arrangement_seed, self.agent_radius_m)
            return scene, StateGraph(scene)

        return _lru_get(_SCENES, key, make, SCENE_CACHE_SIZE)

    def shortest_paths(self, scene: Scene, graph: StateGraph, target: str) -> ShortestPaths:
        """Success states of ``target`` and the shortest paths to them (cached per process, keyed by everything
        success depends on)."""
        key = (scene.key, float(self.agent_radius_m), target, float(self.success_distance_m),
               int(self.min_visible_pixels), int(self.visibility_resolution_px), float(self.renderer.fov_deg),
               float(self.renderer.camera_height_m))

        def make() -> ShortestPaths:
            goal = success_states(scene, graph, self.renderer, target, self.success_distance_m,
                                  self.min_visible_pixels, self.visibility_resolution_px)
            return graph.paths_to(goal)

        return _lru_get(_PATHS, key, make, PATHS_CACHE_SIZE)

    def set_max_start_steps(self, steps: int | None) -> None:
        """Cap the oracle path length of the starts of the following sampled episodes (None: no cap); a start
        curriculum raises it during training. Given episodes (``reset(options={"episode": ...})``) are kept."""
        if steps is not None and (isinstance(steps, bool) or int(steps) != steps or steps < 1):
            raise ValueError(f"max_start_steps must be None or an integer >= 1, got {steps!r}")
        self.max_start_steps = None if steps is None else int(steps)

    def _arrangement(self, rng: np.random.Generator) -> int:
        if self.fixed_arrangement:
            return 0
        if self.arrangements_per_room > 0:
            return int(rng.integers(self.arrangements_per_room))
        return int(rng.integers(2**31 - 1))

    def sample_episode(self, room_id: str, arrangement_seed: int, rng: np.random.Generator) -> Episode:
        """Sample a target present in the arrangement (with a success state) and a random start."""
        scene, graph = self.scene_graph(room_id, arrangement_seed)
        room_type = parse_room_id(room_id)[0]
        candidates = [t for t in TARGETS[room_type] if (self.targets is None or t in self.targets)]
        candidates = [t for t in candidates if scene.instances_of(t)]
        order = rng.permutation(len(candidates))
        for k in order:
            target = candidates[k]
            paths = self.shortest_paths(scene, graph, target)
            # starts must need at least one move: with l_i = 0 (turning alone reaches the target) SPL is degenerate
            position, _, horizon = unpack_state(np.arange(graph.num_states))
            starts = np.flatnonzero(np.isfinite(paths.cost) & (paths.position_metres[position] > 0)
                                    & (horizon == HORIZONS_DEG.index(0)))
            if len(starts) == 0:
                continue
            if self.max_start_steps is not None:  # the curriculum's cap, else the nearest starts there are
                steps = paths.steps(starts)
                starts = starts[steps <= max(self.max_start_steps, int(steps.min()))]
            s = int(starts[rng.integers(len(starts))])
            x, z, rot, hor = graph.pose(s)
            actions, metres = paths.walk(s)
            return Episode(room_id, int(arrangement_seed), target, x, z, rot, hor, len(actions), metres)
        raise NoReachableTargetError(f"no reachable target in {scene.key} for targets {candidates}")

    # -- gymnasium API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        episode = (options or {}).get("episode")
        if episode is None:
            rng = self.np_random
            for _ in range(20):
                room = self.rooms[int(rng.integers(len(self.rooms)))]
                try:
                    episode = self.sample_episode(room, self._arrangement(rng), rng)
                    break
                except NoReachableTargetError:
                    continue
            else:
                raise RuntimeError(f"could not sample an episode in {self.rooms} with targets {self.targets}")
        elif isinstance(episode, dict):
            episode = Episode(**episode)
        self.episode = episode
        self.scene, self.graph = self.scene_graph(episode.scene_id, episode.arrangement_seed)
        self.paths = self.shortest_paths(self.scene, self.graph, episode.target)
        self._state = self.graph.state_of(self.scene, episode.x_m, episode.z_m, episode.rotation_deg, episode.horizon_deg)
        if not self.paths.reachable(self._state):
            raise ValueError(f"episode start {episode} cannot reach a {episode.target!r}")
        self._target_id = CLASS_ID[episode.target]
        self._measures = self.task.start(float(self.paths.walk(self._state)[1]), int(self.paths.steps(self._state)))
        if self.offline_cache_dir is not None:
            self._ensure_offline_cache(self.scene, self.graph)
            frame_table = self._offline[self.scene.key]["rgb"].filename  # the memmap's absolute path
            assert frame_table is not None  # a memmap np.load opened from a file
            self._frame_table = frame_table
        self._target_state = target_view_state(self.scene, self.graph, self.paths.goal, episode.target,
                                               self.renderer.camera_height_m)
        self._target_rgb = None
        if "target_rgb" in self.modalities:  # once per episode: from the frame table, else one render
            if self.offline_cache_dir is not None:
                self._target_rgb = np.array(self._offline[self.scene.key]["rgb"][self._target_state])
            else:
                self._target_rgb = self.render_state(self.scene, self.graph, self._target_state)["rgb"]
        return self._observe(), self._info(None, True)

    def step(self, action):
        measures = self._measures
        if measures is None or measures.over:
            raise RuntimeError("the episode is over: call reset() before step()")
        _, graph, paths = self._loaded()
        action = contract.validate_action(action)
        moved, moved_m, decrease_m = True, 0.0, 0.0
        if action != DONE:
            nxt = int(graph.next_state[self._state, action])
            if nxt < 0:
                moved = False
            else:
                moved_m = float(graph.move_length_m[self._state, action])
                if self.reward_shaping_scale:  # potential -geodesic distance: the sum telescopes over an episode
                    decrease_m = float(paths.geodesic_m(self._state) - paths.geodesic_m(nxt))
                self._state = nxt
        reward, terminated, truncated = measures.step(
            done=action == DONE, success=bool(paths.goal[self._state]), moved_m=moved_m,
            geodesic_decrease_m=decrease_m)
        return self._observe(), reward, terminated, truncated, self._info(ACTIONS[action], moved)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._observe()["rgb"]
        return None

    def close(self):
        self._offline.clear()

    # -- helpers -------------------------------------------------------------------------------------
    def _loaded(self) -> tuple[Scene, StateGraph, ShortestPaths]:
        """The current episode's scene, state graph and shortest paths (set by :meth:`reset`)."""
        if self.scene is None or self.graph is None or self.paths is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self.scene, self.graph, self.paths

    def oracle_action(self) -> int:
        """The shortest-path action from the current state (Done at a success state)."""
        return int(self._loaded()[2].oracle[self._state])

    def instance_classes(self) -> np.ndarray:
        """Class id of each instance id of the current scene (index 0: nothing)."""
        return self._loaded()[0].instance_classes

    def ground_truth(self) -> dict[str, np.ndarray]:
        """What the current view holds, for figures: ``semantic`` (H, W) class ids and ``depth`` (H, W) metres of
        the observed frame (rendered from the true scene, whatever the observation modalities)."""
        scene, graph, _ = self._loaded()
        frame = self.renderer.render(scene, *graph.pose(self._state), (self.frame_size_px, self.frame_size_px),
                                     ("semantic", "depth"))
        return {"semantic": np.asarray(frame["semantic"]), "depth": np.asarray(frame["depth"], np.float32)}

    @property
    def state(self) -> int:
        return self._state

    def pose(self) -> tuple[float, float, int, int]:
        return self._loaded()[1].pose(self._state)

    def render_state(self, scene: Scene, graph: StateGraph, s: int, outputs: tuple[str, ...] | None = None) -> dict:
        x, z, rot, hor = graph.pose(s)
        size = (self.frame_size_px, self.frame_size_px)
        frame = self.renderer.render(scene, x, z, rot, hor, size, outputs or self._outputs)
        if self.ground_truth_frames and "semantic" in frame and "depth" in frame:
            frame["rgb"] = encode_ground_truth(frame["semantic"], frame["depth"])
        return frame

    def _observe(self) -> dict[str, np.ndarray]:
        scene, graph, _ = self._loaded()
        if self.offline_cache_dir is not None:
            cache = self._offline[scene.key]
            obs = {k: np.array(v[self._state]) for k, v in cache.items()}
        else:
            frame = self.render_state(scene, graph, self._state)
            obs = {k: frame[k] for k in ("rgb", "depth", "semantic", "instance") if k in self.modalities}
            if "boxes" in self.modalities:
                b, c, i = contract.boxes_from_instances(frame["instance"], scene.instance_classes, self.max_boxes)
                obs.update(boxes=b, box_classes=c, box_instances=i)
        if self._target_rgb is not None:
            obs["target_rgb"] = self._target_rgb.copy()
        obs["target"] = np.array(self._target_id, np.int64)
        return obs

    def _info(self, action_name: str | None, moved: bool) -> dict[str, Any]:
        scene, graph, paths = self._loaded()
        assert self._measures is not None  # reset() starts the measures with the episode
        x, z, rot, hor = graph.pose(self._state)
        record = self._measures.info(
            pose={"x_m": x, "z_m": z, "rotation_deg": rot, "horizon_deg": hor},
            last_action=action_name, last_action_success=moved,
            geodesic_distance_m=float(paths.geodesic_m(self._state)),
            min_steps=int(paths.min_steps[self._state]),
            target_name=self.episode.target, scene_id=self.episode.scene_id,
            state_key=f"{scene.key}:{self._state}",
            # offline-graph mode: the frame of this observation is row ``frame_index`` of the .npy at
            # ``frame_table`` (the learner computes frozen features for a whole table at once)
            frame_table=self._frame_table, frame_index=self._state if self._frame_table else -1,
        )
        # the target image (TDRL): the target-view state, and its row of the frame table
        return record.to_dict(arrangement_seed=self.episode.arrangement_seed,
                              target_state_key=f"{scene.key}:{self._target_state}",
                              target_frame_index=self._target_state if self._frame_table else -1)

    # -- offline-graph mode --------------------------------------------------------------------------
    def _cache_key(self, scene: Scene) -> str:
        params = {
            "version": CACHE_VERSION, "scene": scene.key, "frame": self.frame_size_px, "outputs": self._outputs,
            "fov": self.renderer.fov_deg, "camera_height": self.renderer.camera_height_m,
            "agent_radius": self.agent_radius_m, "boxes": "boxes" in self.modalities, "max_boxes": self.max_boxes,
        }
        if self.ground_truth_frames:  # only then, so that existing caches keep their names
            params["ground_truth_frames"] = True
        digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]
        return f"{scene.room_id}_{scene.arrangement_seed}_{self.frame_size_px}px_{digest}"

    def _cache_layout(self, graph: StateGraph) -> dict[str, tuple[tuple[int, ...], Any]]:
        """The ``.npy`` files of this env's offline cache of a scene: file name -> (shape, dtype)."""
        n, size, boxes = graph.num_states, self.frame_size_px, self.max_boxes
        every = {"rgb": ((n, size, size, 3), np.uint8), "depth": ((n, size, size), np.float32),
                 "semantic": ((n, size, size), np.uint8), "instance": ((n, size, size), np.uint16)}
        layout = {f"{k}.npy": every[k] for k in ("rgb", "depth", "semantic", "instance") if k in self.modalities}
        if "boxes" in self.modalities:
            layout.update({"boxes.npy": ((n, boxes, 4), np.float32), "box_classes.npy": ((n, boxes), np.int16),
                           "box_instances.npy": ((n, boxes), np.int32)})
        return layout

    def _ensure_offline_cache(self, scene: Scene, graph: StateGraph) -> None:
        if scene.key in self._offline:
            return
        assert self.offline_cache_dir is not None  # called in offline-graph mode only
        folder = os.path.join(self.offline_cache_dir, self._cache_key(scene))
        if os.path.isfile(os.path.join(folder, "complete.json")):
            problem = verify_offline_cache(folder) or offline_cache_layout_problem(folder, self._cache_layout(graph))
            if problem is not None:
                import warnings

                warnings.warn(f"offline cache {problem}; rendering scene {scene.key} into {folder} again", stacklevel=2)
                _discard(folder)
        if not os.path.isfile(os.path.join(folder, "complete.json")):
            render_offline_cache(self, scene, graph, folder)
        keys: list[str] = [k for k in ("rgb", "depth", "semantic", "instance") if k in self.modalities]
        if "boxes" in self.modalities:
            keys += ["boxes", "box_classes", "box_instances"]
        self._offline[scene.key] = {k: np.load(os.path.join(folder, f"{k}.npy"), mmap_mode="r") for k in keys}


def offline_cache_layout_problem(folder: str, layout: dict[str, tuple[tuple[int, ...], Any]]) -> str | None:
    """What makes the ``.npy`` files of an offline cache other than the arrays ``layout`` names (file -> (shape,
    dtype)), read from their headers alone, or None. A file can pass its sha256 check (recorded along with it) and
    still hold Python objects or arrays of another shape, which ``np.load(mmap_mode="r")`` cannot map."""
    for name, (shape, dtype) in layout.items():
        path = os.path.join(folder, name)
        try:
            with open(path, "rb") as f:
                version = np.lib.format.read_magic(f)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                stored_shape, _, stored_dtype = read(f)
        except (OSError, ValueError, SyntaxError) as exc:
            return f"{path} is not a .npy array ({exc})"
        if stored_dtype.hasobject:
            return (f"{path} holds Python objects (dtype {stored_dtype}), not the {np.dtype(dtype)} array of a cache "
                    "(it cannot be memory-mapped)")
        if stored_dtype != np.dtype(dtype) or tuple(stored_shape) != tuple(shape):
            return (f"{path} holds a {stored_dtype} array of shape {tuple(stored_shape)}, not the {np.dtype(dtype)} "
                    f"array of shape {tuple(shape)} this cache holds")
    return None


def target_view_state(scene: Scene, graph: StateGraph, goal: np.ndarray, target: str, camera_height_m: float) -> int:
    """The success state whose view faces an instance of ``target`` most directly: the smallest angle between the
    camera's forward axis and the direction from the eye to the centre of the nearest instance (ties: the lowest
    state index). Its frame is the episode's target image (TDRL's "image of the target")."""
    states = np.flatnonzero(goal)
    if len(states) == 0:
        raise ValueError(f"{scene.key} has no success state for {target!r}: no target image")
    position, heading, horizon = unpack_state(states)
    x, z = graph.positions_m[position, 0], graph.positions_m[position, 1]
    instances = scene.instances_of(target)
    centres = np.array([(i.lo + i.hi) / 2 for i in instances])  # (K, 3)
    floor = np.stack([i.floor_distance_m(x, z) for i in instances])  # (K, S)
    centre = centres[floor.argmin(0)]  # (S, 3): the nearest instance of each state
    r = np.deg2rad(heading * 45.0)
    h = np.deg2rad(np.asarray(HORIZONS_DEG, float)[horizon])
    forward = np.stack([np.sin(r) * np.cos(h), -np.sin(h), np.cos(r) * np.cos(h)], 1)
    d = centre - np.stack([x, np.full(len(x), camera_height_m), z], 1)
    cos = (forward * d).sum(1) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    return int(states[np.argmax(cos)])  # argmax takes the first (lowest state) of equal values


def render_offline_cache(env: ProcRoomEnv, scene: Scene, graph: StateGraph, folder: str) -> None:
    """Render every state of a scene into ``folder`` (memory-mapped .npy files), atomically, with a progress line
    on stderr (``offline render <scene>: 1200/5184 states ...``, then the states rendered, their time and rate)."""
    from mvfm.console import CountProgress

    parent = os.path.dirname(folder) or "."
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".tmp-", dir=parent)
    try:
        n = graph.num_states
        layout = env._cache_layout(graph)
        keys: list[str] = [k for k in ("rgb", "depth", "semantic", "instance") if k in env.modalities]
        arrays: dict[str, np.memmap] = {
            name[:-len(".npy")]: np.lib.format.open_memmap(os.path.join(tmp, name), "w+", dtype, shape)
            for name, (shape, dtype) in layout.items()}
        boxes = "boxes" in env.modalities
        progress = CountProgress(f"offline render {scene.key}", n, "rendered", "render")
        for s in range(n):
            frame = env.render_state(scene, graph, s)
            for k in keys:
                arrays[k][s] = frame[k]
            if boxes:
                b, c, i = contract.boxes_from_instances(frame["instance"], scene.instance_classes, env.max_boxes)
                arrays["boxes"][s], arrays["box_classes"][s], arrays["box_instances"][s] = b, c, i
            progress.update(s + 1)
        for a in arrays.values():
            a.flush()
        del arrays
        sums = {name: sha256_file(os.path.join(tmp, name)) for name in sorted(os.listdir(tmp)) if name.endswith(".npy")}
        with open(os.path.join(tmp, "complete.json"), "w") as f:
            json.dump({"scene": scene.key, "states": n, "horizons_deg": HORIZONS_DEG, "sha256": sums}, f)
        try:
            os.replace(tmp, folder)
        except OSError:  # another process finished the same cache first
            shutil.rmtree(tmp, ignore_errors=True)
        progress.close(f" into {folder}")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def verify_offline_cache(folder: str) -> str | None:
    """Check every ``.npy`` of an offline cache against the sha256 that ``complete.json`` records; returns what is
    wrong ("<folder>/rgb.npy fails its sha256 check ...") or None. Each file is hashed once per process.
    A cache written before checksums existed gets them recorded now (it cannot be checked against older ones)."""
    meta_path = os.path.join(folder, "complete.json")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except (OSError, ValueError) as exc:
        return f"{meta_path} is unreadable ({exc})"
    sums = meta.get("sha256") if isinstance(meta, dict) else None
    if not isinstance(sums, dict):
        meta = meta if isinstance(meta, dict) else {}
        meta["sha256"] = {n: sha256_file(os.path.join(folder, n)) for n in sorted(os.listdir(folder)) if n.endswith(".npy")}
        atomic_write_json(meta_path, meta)
        return None
    for name, digest in sums.items():
        path = os.path.join(folder, name)
        try:
            if verified_sha256(path, digest) != digest:  # hashed once per process (mvfm.checksums)
                return f"{path} fails its sha256 check (recorded in {meta_path}): its bytes changed on disk or in a copy"
        except FileNotFoundError:
            return f"{path} is missing"
    return None


def _discard(folder: str) -> None:
    """Move a damaged cache folder out of the way (atomic; another worker may have done it first) and delete it."""
    aside = f"{folder}.damaged-{os.getpid()}"
    try:
        os.replace(folder, aside)
    except OSError:
        return
    shutil.rmtree(aside, ignore_errors=True)


__all__ = ["ProcRoomEnv", "ProcRoomConfig", "NoReachableTargetError"]
