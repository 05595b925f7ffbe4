"""What a navigation episode means, defined once for every simulator (habitat-lab's Task and Measures).

A simulator only simulates: it supplies states, observations, whether Done was issued at a success state,
how far a move went and the geodesic distances to the goal. Everything an episode *means* lives here:

- the reward (paper IV-B): ``step_penalty`` (-0.005) for every action, **+4 on the success step** (a
  successful Done pays ``success_reward`` in place of the step penalty, not on top of it), plus optional
  potential-based shaping ``reward_shaping_scale x`` (decrease of the geodesic distance, metres);
- termination at Done (successful or not) and truncation at ``max_steps``;
- SPL (paper Eq. 4), in metres or, for SAVN's ``compute_spl``, in actions;
- the info record every env returns after ``reset`` and ``step`` (:class:`NavigationInfo`, keys
  :data:`INFO_KEYS`), of which the evaluator reads :data:`EVALUATED_INFO_KEYS`; what an env outside this module
  must return (:data:`REQUIRED_INFO_KEYS`) and the defaults of the rest (:data:`OPTIONAL_INFO_DEFAULTS`, filled by
  :func:`with_info_defaults`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

STEP_PENALTY = -0.005
"""Reward of every action that is not a successful Done (paper IV-B)."""
SUCCESS_REWARD = 4.0
"""Reward of the successful Done step (paper IV-B: +4 on success), in place of the step penalty."""
DEFAULT_MAX_STEPS = 5000
"""Paper IV-C: an episode without a valid Done within 5000 actions is a failure."""

SplUnit = Literal["metres", "steps"]


def spl_term(success: bool, optimal_path_length_m: float, path_length_m: float) -> float:
    """One episode's term of Eq. 4, ``S_i * l_i / max(p_i, l_i)``.

    ``max`` keeps the term at 1 when a report has p < l (impossible for a correct env, but it must not
    score above 1); an episode with l = p = 0 scores S_i. Negative or non-finite lengths raise.
    """
    for name, value in (("optimal_path_length_m", optimal_path_length_m), ("path_length_m", path_length_m)):
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite distance >= 0 in metres, got {value!r}")
    if not success:
        return 0.0
    longest = max(path_length_m, optimal_path_length_m)
    return 1.0 if longest == 0.0 else optimal_path_length_m / longest


@dataclass(frozen=True)
class NavigationInfo:
    """The info record of every navigation env after ``reset`` and each ``step`` (``to_dict()`` is the info)."""

    success: bool
    """The episode ended with a successful Done."""
    pose: dict[str, float]
    """``x_m, z_m, rotation_deg, horizon_deg``."""
    last_action: str | None
    """Name of the action just taken (None after reset)."""
    last_action_success: bool
    """False when a move was blocked (the pose is unchanged)."""
    geodesic_distance_m: float
    """Shortest walkable distance from here to the nearest success state."""
    optimal_path_length_m: float
    """That distance from the episode's start: the l_i of SPL."""
    optimal_steps: int
    """Actions along the optimal path from the start, Done excluded."""
    min_steps: int
    """Fewest actions from here to any success state."""
    path_length_m: float
    """Distance walked so far: the p_i of SPL."""
    steps: int
    """Actions taken so far in the episode."""
    spl: float
    """The episode's SPL term once it is over (0 before and for failures)."""
    target_name: str
    scene_id: str
    state_key: str
    """Equal keys, equal observations (a feature-cache key); "" when the state is not cacheable."""
    frame_table: str = ""
    """Offline-graph mode: the (N, H, W, 3) uint8 ``.npy`` holding this observation's frame ("" if none)."""
    frame_index: int = -1
    """The observation's row in ``frame_table`` (-1 without one)."""
    spl_defined: bool = True
    """False for envs without path lengths (gym:<id>): the evaluator reports SPL as undefined."""

    def to_dict(self, **extra: Any) -> dict[str, Any]:
        """The info dict: every field (``pose`` copied) plus env-specific ``extra`` keys."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["pose"] = dict(self.pose)
        clash = set(extra) & set(out)
        if clash:
            raise ValueError(f"extra info keys {sorted(clash)} would overwrite fields of NavigationInfo")
        out.update(extra)
        return out


INFO_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(NavigationInfo))
"""Keys of the record (the fields of :class:`NavigationInfo`): what every env built on this module returns. Of
these, :data:`REQUIRED_INFO_KEYS` must be in every navigation env's info; the others are optional."""
REQUIRED_INFO_KEYS: tuple[str, ...] = (
    "success", "pose", "last_action", "last_action_success", "geodesic_distance_m", "optimal_path_length_m",
    "optimal_steps", "path_length_m", "steps", "target_name", "scene_id",
)
"""Keys every navigation env's info must have after ``reset`` and every ``step`` (the contract's first form, so
that an env written to it still trains and evaluates); ``mvfm.contracts.check_navigation_env`` enforces them."""
OPTIONAL_INFO_DEFAULTS: Mapping[str, Any] = MappingProxyType({
    "min_steps": -1,
    "state_key": "",
    "spl": None,
    "frame_table": "",
    "frame_index": -1,
    "spl_defined": True,
    "target_state_key": "",
    "target_frame_index": -1,
})
"""Optional info keys and the value a consumer reads when an env leaves one out (or returns None): the rest of
:data:`INFO_KEYS` and the target-image keys of ProcRoom and the RL toy env. ``min_steps`` -1: unknown;
``state_key`` "": not cacheable; ``frame_table`` "" / ``frame_index`` -1: no frame table; ``spl_defined`` True;
``target_state_key`` "" / ``target_frame_index`` -1: no target image. ``spl`` None stands for the episode's Eq. 4
term from the info's own ``optimal_path_length_m`` and ``path_length_m`` (NaN when it lacks them or its
``spl_defined`` is False). Consumers fill
them with :func:`with_info_defaults`, nowhere else."""
assert set(INFO_KEYS) == set(REQUIRED_INFO_KEYS) | (set(OPTIONAL_INFO_DEFAULTS) & set(INFO_KEYS))
assert not set(REQUIRED_INFO_KEYS) & set(OPTIONAL_INFO_DEFAULTS)


def with_info_defaults(info: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of an env's info with every optional key it lacks (or holds as None) set to its default
    (:data:`OPTIONAL_INFO_DEFAULTS`); required keys are left as they are."""
    out = dict(info)
    for key, default in OPTIONAL_INFO_DEFAULTS.items():
        if out.get(key) is None:
            out[key] = _spl_from_lengths(out) if key == "spl" else default
    return out


def _spl_from_lengths(info: Mapping[str, Any]) -> float:
    """Eq. 4 from the info's lengths: 0 before the end and for a failure, NaN without the lengths or where the
    info says SPL is undefined (``spl_defined`` False)."""
    optimal, walked = info.get("optimal_path_length_m"), info.get("path_length_m")
    if optimal is None or walked is None or info.get("spl_defined") is False:
        return math.nan
    if not info.get("success", False):
        return 0.0
    return spl_term(True, float(optimal), float(walked))

EVALUATED_INFO_KEYS: tuple[str, ...] = ("success", "optimal_path_length_m", "path_length_m", "optimal_steps",
                                        "scene_id")
"""The keys of the record that ``mvfm.evaluation`` reads (a subset of :data:`INFO_KEYS`)."""
assert set(EVALUATED_INFO_KEYS) <= set(REQUIRED_INFO_KEYS)


def geodesic_decrease_m(metres, before: int, after: int, scale: float) -> float:
    """The shaping term's input for a move from state ``before`` to ``after`` of a state graph whose geodesic
    distances to the goal are ``metres``: 0 when shaping is off or either distance is not finite (a state the goal
    cannot be reached from)."""
    if not scale:
        return 0.0
    d0, d1 = float(metres[before]), float(metres[after])
    return d0 - d1 if math.isfinite(d0) and math.isfinite(d1) else 0.0


@dataclass(frozen=True)
class NavigationTask:
    """Reward, termination and SPL of object-goal navigation; ``start`` opens one episode's measures."""

    step_penalty: float = STEP_PENALTY
    """Reward of every action that is not a successful Done."""
    success_reward: float = SUCCESS_REWARD
    """Reward of a successful Done (in place of the step penalty)."""
    reward_shaping_scale: float = 0.0
    """Add scale x (decrease of the geodesic distance to the nearest success state, metres) to every step."""
    max_steps: int = DEFAULT_MAX_STEPS
    """Episodes are truncated after this many actions."""
    spl_unit: SplUnit = "metres"
    """``metres`` (Eq. 4) or ``steps`` (SAVN's ``compute_spl``: shortest path in nodes / actions taken)."""

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {self.max_steps}")
        if self.spl_unit not in ("metres", "steps"):
            raise ValueError(f"spl_unit must be 'metres' or 'steps', got {self.spl_unit!r}")

    def reward(self, success: bool, geodesic_decrease_m: float = 0.0) -> float:
        """One step's reward: ``success_reward`` on a successful Done, else the penalty plus shaping."""
        if success:
            return self.success_reward
        return self.step_penalty + self.reward_shaping_scale * geodesic_decrease_m

    def start(self, optimal_path_length_m: float, optimal_steps: int) -> EpisodeMeasures:
        """The measures of a new episode whose optimal path is given (l_i and its length in actions)."""
        return EpisodeMeasures(self, float(optimal_path_length_m), int(optimal_steps))


class TaskEnv:
    """An env whose reward, termination and SPL are one :class:`NavigationTask`, kept in ``self.task``; its
    settings read through (``env.max_steps`` is ``env.task.max_steps``), so no simulator keeps copies."""

    task: NavigationTask

    @property
    def max_steps(self) -> int:
        return self.task.max_steps

    @property
    def step_penalty(self) -> float:
        return self.task.step_penalty

    @property
    def success_reward(self) -> float:
        return self.task.success_reward

    @property
    def reward_shaping_scale(self) -> float:
        return self.task.reward_shaping_scale


def object_goal_task(step_penalty: float, success_reward: float, reward_shaping_scale: float, max_steps: int,
                     success_mode: str = "paper") -> NavigationTask:
    """The task of an offline-graph simulator with SAVN's two success modes: SPL counted in actions as SAVN's
    ``compute_spl`` does in ``savn`` mode, in metres (Eq. 4) in ``paper`` mode."""
    return NavigationTask(float(step_penalty), float(success_reward), float(reward_shaping_scale),
                          max_steps=int(max_steps), spl_unit="steps" if success_mode == "savn" else "metres")


@dataclass
class EpisodeMeasures:
    """One episode's running measures: steps, path length, success, SPL; ``step`` gives reward and Done."""

    task: NavigationTask
    optimal_path_length_m: float
    """l_i: the shortest walkable distance from the start to a success state."""
    optimal_steps: int
    """Actions along that path (Done excluded)."""
    steps: int = 0
    """Actions taken so far (Done included)."""
    path_length_m: float = 0.0
    """p_i: the distance walked so far."""
    success: bool = False
    """The episode ended with a Done at a success state."""
    terminated: bool = False
    """Done was issued."""
    truncated: bool = False
    """``max_steps`` actions were taken without a Done."""

    @property
    def over(self) -> bool:
        return self.terminated or self.truncated

    def step(self, *, done: bool, success: bool = False, moved_m: float = 0.0,
             geodesic_decrease_m: float = 0.0) -> tuple[float, bool, bool]:
        """Record one action; returns ``(reward, terminated, truncated)``.

        Args:
            done: the action was Done (which ends the episode, successful or not).
            success: Done was issued at a success state (ignored unless ``done``).
            moved_m: distance the action moved the agent (0 for turns, Done and blocked moves).
            geodesic_decrease_m: geodesic distance to the goal before minus after the action.
        """
        if self.over:
            raise RuntimeError("the episode is over: call reset() before step()")
        self.steps += 1
        self.path_length_m += float(moved_m)
        self.success = bool(done and success)
        self.terminated = bool(done)
        self.truncated = not done and self.steps >= self.task.max_steps
        return self.task.reward(self.success, geodesic_decrease_m), self.terminated, self.truncated

    @property
    def spl(self) -> float:
        """This episode's SPL term (0 until it ends with a success)."""
        if not self.success:
            return 0.0
        if self.task.spl_unit == "steps":  # SAVN: nodes of the shortest path / actions taken, Done included
            return spl_term(True, self.optimal_steps + 1, self.steps)
        return spl_term(True, self.optimal_path_length_m, self.path_length_m)

    def info(self, *, pose: dict[str, float], last_action: str | None, last_action_success: bool,
             geodesic_distance_m: float, min_steps: int, target_name: str, scene_id: str, state_key: str,
             frame_table: str = "", frame_index: int = -1) -> NavigationInfo:
        """The info record of the current state, from what the simulator supplies and these measures."""
        return NavigationInfo(
            success=self.success, pose=pose, last_action=last_action, last_action_success=last_action_success,
            geodesic_distance_m=float(geodesic_distance_m), optimal_path_length_m=self.optimal_path_length_m,
            optimal_steps=self.optimal_steps, min_steps=int(min_steps), path_length_m=self.path_length_m,
            steps=self.steps, spl=self.spl, target_name=target_name, scene_id=scene_id, state_key=state_key,
            frame_table=frame_table, frame_index=int(frame_index),
        )


@dataclass(frozen=True)
class EpisodeStats:
    """The statistics of one finished episode, taken from the task layer's final ``info``.

    Training reads it as the ``episode_*`` info of :class:`mvfm.rl.envs.EpisodeEnv`; the evaluation builds it
    with :meth:`from_final_info`, and its :class:`mvfm.evaluation.metrics.EpisodeResult` adds the episode's
    identity. The learner fills in its own fields: inner meta-SGD steps and the oracle's share of the actions."""

    success: bool
    """The episode ended with a successful Done (``info["success"]``)."""
    length: int
    """Actions taken."""
    episode_return: float
    """Sum of the rewards."""
    spl: float = math.nan
    """The task layer's SPL term (``info["spl"]``); NaN where SPL is undefined."""
    inner_steps: float = math.nan
    """Inner meta-SGD steps taken in the episode; NaN: meta-learning off."""
    expert_share: float = 0.0
    """Share of the steps the oracle acted (DAgger); 0: the policy's own episode."""

    def to_stored(self) -> tuple[bool, int, float, float, float, float]:
        """The positional record a checkpoint keeps (``episodes_recent``; plain values for ``weights_only``)."""
        return (self.success, self.length, self.episode_return, self.spl, self.inner_steps, self.expert_share)

    @classmethod
    def from_final_info(cls, info: Mapping[str, Any], *, length: int, episode_return: float, terminated: bool,
                        inner_steps: float | None = None) -> EpisodeStats:
        """The record of an episode from the task's info after its last step: a success needs the task's
        ``success`` and a Done the env accepted (``terminated``; an episode cut at its step limit fails, paper
        IV-C); SPL is the task's ``spl`` term (SAVN's in actions), 0 for a failure, NaN where it is undefined."""
        info = with_info_defaults(info)
        success = bool(info["success"]) and bool(terminated)
        spl = (float(info["spl"]) if success else 0.0) if info["spl_defined"] else math.nan
        return cls(success, int(length), float(episode_return), spl,
                   math.nan if inner_steps is None else float(inner_steps))

    @classmethod
    def from_stored(cls, record: Sequence[Any]) -> EpisodeStats:
        """A record of a checkpoint's ``episodes_recent``: (success, length, return[, spl[, inner steps[, oracle
        share]]]); the fields a shorter record lacks take their defaults."""
        if len(record) < 3:
            raise ValueError(f"an episode record has at least (success, length, return), got {tuple(record)!r}")
        return cls(bool(record[0]), int(record[1]), *(float(v) for v in record[2:6]))


__all__ = [
    "DEFAULT_MAX_STEPS", "EVALUATED_INFO_KEYS", "INFO_KEYS", "OPTIONAL_INFO_DEFAULTS", "REQUIRED_INFO_KEYS",
    "STEP_PENALTY", "SUCCESS_REWARD", "EpisodeMeasures", "EpisodeStats", "NavigationInfo", "NavigationTask", "spl_term",
    "with_info_defaults",
]
