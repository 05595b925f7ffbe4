"""Success Rate (paper Eq. 3) and SPL (Eq. 4) with 95% confidence intervals, overall and per group.

Everything is computed from what the environment reported (its info dicts), never from the agent:
``S_i`` is the env's ``success``, and an episode's SPL term is the one the env's task measured (its final
``info["spl"]``: Eq. 4 in metres, or SAVN's step-based SPL). For an env whose info has no ``spl`` the runner reads
the contract's default (:func:`mvfm.envs.task.with_info_defaults`: Eq. 4 from ``l_i``, its
``optimal_path_length_m``, and ``p_i``, its ``path_length_m`` at the end, both in metres); a result built without
``reported_spl`` computes the same from its own lengths.

Confidence intervals (95%): the Wilson score interval for the success rate (a binomial proportion; unlike
the normal approximation it stays inside [0, 1] and is not degenerate at SR = 0 or 1), and the Student-t
interval ``mean +- t(0.975, N-1) * s / sqrt(N)`` for SPL and episode length (means of bounded, non-binary
per-episode values), SPL clipped to [0, 1]. Both are deterministic, contain the estimate and shrink as
``1 / sqrt(N)``.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from mvfm.envs.task import EpisodeStats, spl_term

MIN_OPTIMAL_STEPS = 5
"""The paper's (and SAVN's) harder subset: episodes whose optimal path is at least 5 steps."""
ENDINGS = ("done", "step_limit")
"""The values of :attr:`EpisodeResult.ended_by` in a record that has one."""
NEAR_MISS_STEPS = 2
"""A Done that fails this many actions or fewer from a success state is a near miss (:class:`Outcomes`): the
agent stopped by the target, a turn or a step short of a state from which it counts as found."""
Z_95 = 1.959963984540054


@dataclass(frozen=True)
class EpisodeResult:
    """What one evaluation episode came to, as reported by the environment: the task layer's record
    (:class:`mvfm.envs.task.EpisodeStats`, :meth:`stats`) with the episode's identity and lengths, in the fields of
    an eval JSON's ``episodes`` (a public format: :meth:`to_dict`)."""

    episode_index: int
    scene_id: str
    room_type: str
    target_name: str
    success: bool
    optimal_path_length_m: float
    """l_i: the shortest walkable distance from the start to a success state."""
    path_length_m: float
    """p_i: the distance the agent actually walked."""
    optimal_steps: int
    steps: int
    """Actions the agent took (Done included)."""
    reward: float = 0.0
    inference_time_ms: float = 0.0
    """Total wall time spent in ``agent.act`` over the episode, milliseconds."""
    spl_defined: bool = True
    """False for envs without path lengths (e.g. gym:<id> envs): SPL is NaN and left out of means."""
    inner_steps: int | None = None
    """Inner meta-SGD steps the agent took in the episode (None: an agent without meta-learning)."""
    reported_spl: float | None = None
    """The episode's SPL term as the env's task measured it (its final ``info["spl"]``); None: an env whose info
    has no ``spl``, whose SPL is computed from the lengths."""
    ended_by: str = ""
    """How the episode ended (:data:`ENDINGS`): ``"done"`` (the agent said Done, successfully or not) or
    ``"step_limit"`` (the evaluation's or the env's step limit came first); ``""`` in a record written without it."""
    final_min_steps: int = -1
    """Fewest actions from the final state to a success state (the env's last ``info["min_steps"]``; 0 after a
    success); -1 where the env does not say or no success state can be reached from there."""

    @property
    def spl(self) -> float:
        """The env's ``reported_spl`` for a success (0 for a failure); without one ``S_i * l_i / max(p_i, l_i)``,
        where an episode that starts at a success state (l = p = 0) scores S_i. NaN where SPL is not defined."""
        if not self.spl_defined:
            return math.nan
        if self.reported_spl is not None:
            return float(self.reported_spl) if self.success else 0.0
        return spl_term(self.success, self.optimal_path_length_m, self.path_length_m)

    @classmethod
    def from_stats(cls, stats: EpisodeStats, *, episode_index: int, scene_id: str, room_type: str, target_name: str,
                   optimal_path_length_m: float, path_length_m: float, optimal_steps: int,
                   inference_time_ms: float = 0.0, spl_defined: bool = True, ended_by: str = "",
                   final_min_steps: int = -1) -> EpisodeResult:
        """The evaluation's view of the task's record ``stats``: its success, length, return, SPL and inner steps."""
        return cls(episode_index=episode_index, scene_id=scene_id, room_type=room_type, target_name=target_name,
                   success=stats.success, optimal_path_length_m=optimal_path_length_m, path_length_m=path_length_m,
                   optimal_steps=optimal_steps, steps=stats.length, reward=stats.episode_return,
                   inference_time_ms=inference_time_ms, spl_defined=spl_defined,
                   inner_steps=None if math.isnan(stats.inner_steps) else int(stats.inner_steps),
                   reported_spl=None if math.isnan(stats.spl) else stats.spl, ended_by=ended_by,
                   final_min_steps=final_min_steps)

    def stats(self) -> EpisodeStats:
        """The task layer's record of this episode (what training's curves read for its own episodes)."""
        return EpisodeStats(self.success, self.steps, self.reward, self.spl,
                            math.nan if self.inner_steps is None else float(self.inner_steps))

    def to_dict(self) -> dict[str, Any]:
        """The episode's record in a report: every field but ``reported_spl``, which ``spl`` carries."""
        record = asdict(self)
        del record["reported_spl"]
        return {**record, "spl": self.spl}


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``(0, 1)`` when ``n == 0``)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_interval(values: Sequence[float], lower: float = -math.inf, upper: float = math.inf) -> tuple[float, float]:
    """Student-t 95% interval of a mean, clipped to ``[lower, upper]`` (the whole range when ``n < 2``)."""
    n = len(values)
    if n == 0:
        return (lower if math.isfinite(lower) else math.nan), (upper if math.isfinite(upper) else math.nan)
    mean = sum(values) / n
    if n < 2:
        return (lower if math.isfinite(lower) else mean), (upper if math.isfinite(upper) else mean)
    from scipy.stats import t

    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    half = float(t.ppf(0.975, n - 1)) * math.sqrt(var / n)
    return max(lower, mean - half), min(upper, mean + half)


@dataclass
class Summary:
    """SR, SPL and episode length of a set of episodes, with 95% intervals (fractions in [0, 1])."""

    num_episodes: int
    success_rate: float
    success_rate_ci95: tuple[float, float]
    spl: float
    spl_ci95: tuple[float, float]
    mean_episode_length_steps: float
    mean_episode_length_ci95: tuple[float, float]
    mean_optimal_steps: float

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d


def summarize(results: Sequence[EpisodeResult]) -> Summary:
    """Eq. 3 and Eq. 4 over ``results`` (NaN means for an empty set)."""
    n = len(results)
    if n == 0:
        nan = math.nan
        return Summary(0, nan, (0.0, 1.0), nan, (0.0, 1.0), nan, (nan, nan), nan)
    successes = sum(bool(r.success) for r in results)
    spls = [r.spl for r in results if r.spl_defined]
    lengths = [float(r.steps) for r in results]
    return Summary(
        num_episodes=n,
        success_rate=successes / n,
        success_rate_ci95=wilson_interval(successes, n),
        spl=sum(spls) / len(spls) if spls else math.nan,
        spl_ci95=mean_interval(spls, 0.0, 1.0) if spls else (math.nan, math.nan),
        mean_episode_length_steps=sum(lengths) / n,
        mean_episode_length_ci95=mean_interval(lengths, 0.0),
        mean_optimal_steps=sum(r.optimal_steps for r in results) / n,
    )


@dataclass
class Outcomes:
    """How a set of episodes ended, as fractions of all of them: ``success`` + ``done_failed`` + ``step_limit`` +
    ``unrecorded`` = 1. ``done_near_miss`` is the part of ``done_failed`` said within :data:`NEAR_MISS_STEPS`
    actions of a success state (the target was found but the stop missed), ``done_failed_median_min_steps`` the
    median of those actions over every failed Done whose env reports them (NaN without one). A policy whose
    failures are mostly far Dones stops at what it takes for the target; one whose failures are step limits does not
    find the target in time."""

    num_episodes: int
    success: float
    done_failed: float
    done_near_miss: float
    step_limit: float
    unrecorded: float
    """Failed episodes whose record says not how they ended (written before records had ``ended_by``)."""
    done_failed_median_min_steps: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def outcomes(results: Sequence[EpisodeResult]) -> Outcomes:
    """The :class:`Outcomes` of ``results`` (NaN fractions for an empty set)."""
    return outcomes_of([(bool(r.success), r.ended_by, r.final_min_steps) for r in results])


def outcomes_of(endings: Sequence[tuple[bool, str, int]]) -> Outcomes:
    """The :class:`Outcomes` of episodes given as ``(success, ended_by, final_min_steps)``, the fields of
    :class:`EpisodeResult` (an ``ended_by`` outside :data:`ENDINGS` is unrecorded, a negative distance unknown)."""
    n = len(endings)
    failed_done = [d for success, ended, d in endings if not success and ended == "done"]
    counts = {"success": sum(success for success, _, _ in endings), "done_failed": len(failed_done),
              "done_near_miss": sum(1 <= d <= NEAR_MISS_STEPS for d in failed_done),
              "step_limit": sum(not success and ended == "step_limit" for success, ended, _ in endings),
              "unrecorded": sum(not success and ended not in ENDINGS for success, ended, _ in endings)}
    known = [d for d in failed_done if d >= 0]
    median = float(statistics.median(known)) if known else math.nan
    return Outcomes(num_episodes=n, **{k: (v / n if n else math.nan) for k, v in counts.items()},
                    done_failed_median_min_steps=median)


def group_by(results: Iterable[EpisodeResult], key: Callable[[EpisodeResult], str]) -> dict[str, list[EpisodeResult]]:
    """Results grouped by ``key``, groups in order of first appearance."""
    groups: dict[str, list[EpisodeResult]] = {}
    for r in results:
        groups.setdefault(key(r), []).append(r)
    return groups


@dataclass
class TargetSummary:
    """One target class's episodes: their :class:`Summary` and how they ended (:class:`Outcomes`)."""

    summary: Summary
    outcomes: Outcomes

    def to_dict(self) -> dict[str, Any]:
        return {**self.summary.to_dict(), "outcomes": self.outcomes.to_dict()}


def per_target(results: Sequence[EpisodeResult]) -> dict[str, TargetSummary]:
    """:class:`TargetSummary` per ``target_name``, the classes with most episodes first (ties by name): where a
    policy fails by what it looks for (small objects a coarse head cannot resolve, a class it confuses)."""
    groups = group_by(results, lambda r: r.target_name)
    order = sorted(groups, key=lambda name: (-len(groups[name]), name))
    return {name: TargetSummary(summarize(groups[name]), outcomes(groups[name])) for name in order}


@dataclass
class Evaluation:
    """The full report of one agent on one episode set."""

    overall: Summary
    min_optimal_steps: int
    at_least_min_steps: Summary
    """SR/SPL restricted to episodes with ``optimal_steps >= min_optimal_steps`` (paper: L >= 5)."""
    per_room_type: dict[str, Summary]
    per_room_type_at_least_min_steps: dict[str, Summary]
    inference_time_ms_per_step: float
    """Mean wall time of one ``agent.act`` call, milliseconds (the paper's Table I column, there in s)."""
    total_steps: int
    episodes: list[EpisodeResult] = field(default_factory=list)
    outcomes: Outcomes | None = None
    """How the episodes ended (:func:`outcomes`)."""
    per_target: dict[str, TargetSummary] = field(default_factory=dict)
    """SR, SPL and endings per target class, the most frequent first (:func:`per_target`)."""

    def to_dict(self, with_episodes: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {
            "overall": self.overall.to_dict(),
            "min_optimal_steps": self.min_optimal_steps,
            "at_least_min_steps": self.at_least_min_steps.to_dict(),
            "per_room_type": {k: v.to_dict() for k, v in self.per_room_type.items()},
            "per_room_type_at_least_min_steps": {
                k: v.to_dict() for k, v in self.per_room_type_at_least_min_steps.items()
            },
            "inference_time_ms_per_step": self.inference_time_ms_per_step,
            "total_steps": self.total_steps,
        }
        if self.outcomes is not None:
            d["outcomes"] = self.outcomes.to_dict()
        if self.per_target:
            d["per_target"] = {k: v.to_dict() for k, v in self.per_target.items()}
        if with_episodes:
            d["episodes"] = [e.to_dict() for e in self.episodes]
        return d

    def flat_metrics(self) -> dict[str, float]:
        """Scalar metrics with flat names (for MLflow and the sweep CSV)."""
        out: dict[str, float] = {}

        def add(prefix: str, s: Summary) -> None:
            out[f"{prefix}success_rate"] = s.success_rate
            out[f"{prefix}success_rate_ci95_low"], out[f"{prefix}success_rate_ci95_high"] = s.success_rate_ci95
            out[f"{prefix}spl"] = s.spl
            out[f"{prefix}spl_ci95_low"], out[f"{prefix}spl_ci95_high"] = s.spl_ci95
            out[f"{prefix}num_episodes"] = float(s.num_episodes)

        add("", self.overall)
        out["mean_episode_length_steps"] = self.overall.mean_episode_length_steps
        add(f"ge{self.min_optimal_steps}_", self.at_least_min_steps)
        for room, s in self.per_room_type.items():
            add(f"{room}_", s)
        out["inference_time_ms_per_step"] = self.inference_time_ms_per_step
        if self.outcomes is not None:
            for name, value in self.outcomes.to_dict().items():
                if name != "num_episodes":
                    out[f"outcome_{name}"] = float(value)
        return out


def evaluate_results(results: Sequence[EpisodeResult], min_optimal_steps: int = MIN_OPTIMAL_STEPS) -> Evaluation:
    """Every number of the evaluation report from per-episode results."""
    hard = [r for r in results if r.optimal_steps >= min_optimal_steps]
    rooms = group_by(results, lambda r: r.room_type)
    total_steps = sum(r.steps for r in results)
    total_ms = sum(r.inference_time_ms for r in results)
    return Evaluation(
        overall=summarize(results),
        min_optimal_steps=min_optimal_steps,
        at_least_min_steps=summarize(hard),
        per_room_type={k: summarize(v) for k, v in rooms.items()},
        per_room_type_at_least_min_steps={
            k: summarize([r for r in v if r.optimal_steps >= min_optimal_steps]) for k, v in rooms.items()
        },
        inference_time_ms_per_step=(total_ms / total_steps) if total_steps else math.nan,
        total_steps=total_steps,
        episodes=list(results),
        outcomes=outcomes(results),
        per_target=per_target(results),
    )
