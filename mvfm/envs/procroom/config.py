"""ProcRoom's options: :class:`ProcRoomConfig`, the one schema of :class:`mvfm.envs.procroom.env.ProcRoomEnv`.

The env's keyword arguments are this dataclass's fields with its defaults (``ProcRoomEnv(frame_size_px=64)`` and
``ProcRoomEnv.from_config(ProcRoomConfig(frame_size_px=64))`` build the same env); ``mvfm rl fit``'s ``env``
section (:class:`mvfm.rl.config.EnvConfig`) takes its ProcRoom fields' defaults and docs from here, setting its own
only where training differs. The module imports no simulator, so configs read it cheaply.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field
from typing import Any

from mvfm.envs.task import DEFAULT_MAX_STEPS, STEP_PENALTY, SUCCESS_REWARD
from mvfm.paper import SUCCESS_DISTANCE_M


@dataclass
class ProcRoomConfig:
    """Options of :class:`~mvfm.envs.procroom.env.ProcRoomEnv`: the names, types and defaults of its keywords."""

    rooms: list[str] | None = None
    """Room ids to sample episodes from (e.g. ``[kitchen_07]``); None: every room of ``split``."""
    split: str = "train"
    """Floor-plan split when ``rooms`` is None: train (22 per type), val (4), test (4) or all."""
    room_types: list[str] | None = None
    """Restrict ``split`` to these room types (kitchen, living_room, bedroom, bathroom)."""
    frame_size_px: int = 300
    """Height and width of the observed frames in pixels."""
    modalities: list[str] = field(default_factory=lambda: ["rgb"])
    """Observation keys to produce: rgb plus any of depth, semantic, instance, boxes, and target_rgb (the
    episode's target image: the view from its target-view state, rendered once per episode)."""
    max_steps: int = DEFAULT_MAX_STEPS
    """Episode length limit in actions (the paper evaluates with 5000)."""
    targets: list[str] | None = None
    """Restrict the sampled target classes to these names."""
    step_penalty: float = STEP_PENALTY
    """Reward of every action but a successful Done (paper IV-B; ``mvfm.envs.task``)."""
    success_reward: float = SUCCESS_REWARD
    """Reward of a successful Done, in place of the step penalty (paper IV-B: +4 on success)."""
    success_distance_m: float = SUCCESS_DISTANCE_M
    """A target instance must be this close (floor distance to its footprint) for Done to succeed."""
    reward_shaping_scale: float = 0.0
    """Add scale x (decrease of the geodesic distance to the nearest success state, metres) to every step's
    reward (habitat-lab ObjectNav's shaping; potential-based). 0: the paper's sparse reward."""
    min_visible_pixels: int = 10
    """Unoccluded pixels of one target instance needed, at ``visibility_resolution_px``."""
    visibility_resolution_px: int = 128
    """Resolution of the instance render that decides visibility (independent of the frame size)."""
    fov_deg: float = 90.0
    """Vertical (= horizontal) field of view in degrees."""
    camera_height_m: float = 1.5
    """Camera height above the floor."""
    agent_radius_m: float = 0.2
    """Radius of the agent's footprint for collisions."""
    max_boxes: int = 32
    """Rows of the padded ``boxes`` observation."""
    ground_truth_frames: bool = False
    """Replace the observed ``rgb`` by the encoded ground truth (red: semantic class id, green: depth in 4 cm
    steps; ``mvfm.envs.ground_truth``): the ground-truth-perception upper bound
    (``model.backbone=ground_truth``)."""
    fixed_arrangement: bool = False
    """Always use arrangement 0 of each room (as SAVN's offline data has one arrangement per scene)."""
    arrangements_per_room: int = 0
    """Draw arrangements from a pool of this many per room (0: a fresh arrangement every episode)."""
    offline_cache_dir: str | None = None
    """Offline-graph mode: render every state's frames once into this folder and step by lookup."""
    max_start_steps: int | None = None
    """Sample only starts at most this many oracle actions from the goal (the nearest starts where none is);
    None: any start. ``set_max_start_steps`` changes it between episodes (``rl.curriculum_start_steps``)."""
    render_mode: str | None = None
    """gymnasium render mode: None or rgb_array."""


def procroom_config(options: dict[str, Any], base: ProcRoomConfig | None = None) -> ProcRoomConfig:
    """``base`` (default: the defaults) with ``options`` replaced; an unknown name raises one TypeError line
    listing the valid ones."""
    names = [f.name for f in dataclasses.fields(ProcRoomConfig)]
    unknown = [k for k in options if k not in names]
    if unknown:
        raise TypeError(f"ProcRoomEnv got an unknown option {unknown[0]!r}; its options: {', '.join(names)}")
    return dataclasses.replace(base if base is not None else ProcRoomConfig(), **options)


def keyword_signature(schema: type) -> inspect.Signature:
    """The keyword-only signature of a dataclass's fields, with their annotations and defaults: what
    :func:`inspect.signature` reports for the env class (the env registry's option check, ``help()``)."""
    params = []
    for f in dataclasses.fields(schema):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=f.type))
    return inspect.Signature(params, return_annotation="None")


__all__ = ["ProcRoomConfig", "keyword_signature", "procroom_config"]
