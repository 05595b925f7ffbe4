"""Run an agent over a fixed episode set on any registered env and collect what the env reports."""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from mvfm.envs.task import EVALUATED_INFO_KEYS, EpisodeStats, with_info_defaults
from mvfm.evaluation.agents import Agent
from mvfm.evaluation.episodes import EvalEpisode, room_type_of
from mvfm.evaluation.metrics import MIN_OPTIMAL_STEPS, EpisodeResult, Evaluation, evaluate_results

if TYPE_CHECKING:
    from mvfm.envs.registry import EnvFactory

EVAL_MAX_STEPS = 200
"""The step limit of an evaluation episode unless one is given (``rl eval --max-steps``, ``ablate
--eval-max-steps``, the demo): an episode without a Done by then is a failure. Every documented result uses it."""


def _check_info(info: dict[str, Any], when: str) -> None:
    missing = [k for k in EVALUATED_INFO_KEYS if k not in info]
    if missing:
        raise KeyError(
            f"env info after {when} lacks {', '.join(missing)}; evaluated envs must follow "
            f"mvfm/envs/task.py NavigationInfo (info keys {', '.join(EVALUATED_INFO_KEYS)})"
        )


def _check_against_episode_file(episode: EvalEpisode, info: dict[str, Any]) -> None:
    """Warn when a fixed episode's stored optimum disagrees with the env (a stale episode file)."""
    stored = (episode.options or {}).get("episode")
    mismatches = []
    for key in ("optimal_steps", "optimal_path_length_m"):
        expected = getattr(stored, key, None)
        if expected is not None and abs(float(expected) - float(info[key])) > 1e-6:
            mismatches.append(f"{key}={expected} in the file, {info[key]} from the env")
    if mismatches:
        warnings.warn(
            f"episode {episode.index} ({info.get('scene_id')}): {'; '.join(mismatches)}. The episode file is "
            f"stale for this simulator version: regenerate it so that results stay comparable",
            stacklevel=3,
        )


def run_episode(env: Any, agent: Agent, episode: EvalEpisode, max_steps: int = EVAL_MAX_STEPS) -> EpisodeResult:
    """Play one episode; success and lengths come from the env's info, never from the agent."""
    try:
        obs, info = env.reset(seed=episode.seed, options=episode.options)
    except (ValueError, LookupError, TypeError) as exc:
        if episode.source is None:
            raise
        raise ValueError(f"{episode.source} cannot be played: {exc}; the file may be of another simulator version "
                         "or env: write it again (`mvfm sim episodes --out FILE` for ProcRoom), or remove that "
                         "episode") from exc
    _check_info(info, "reset")
    info = with_info_defaults(info)  # agents and results read the optional keys of the contract with their defaults
    start = dict(info)
    _check_against_episode_file(episode, start)
    agent.reset(obs, info)
    steps = 0
    reward_sum = 0.0
    act_seconds = 0.0
    terminated = truncated = False
    while steps < max_steps and not (terminated or truncated):
        t0 = time.perf_counter()
        action = agent.act(obs, info)
        act_seconds += time.perf_counter() - t0
        obs, reward, terminated, truncated, info = env.step(int(action))
        _check_info(info, "step")
        info = with_info_defaults(info)
        steps += 1
        reward_sum += float(reward)
    scene_id = str(start["scene_id"])
    # the task's record; a success needs a Done the env accepted: an episode cut at max_steps fails (paper IV-C)
    stats = EpisodeStats.from_final_info(info, length=steps, episode_return=reward_sum, terminated=terminated,
                                         inner_steps=getattr(agent, "inner_steps", None))
    return EpisodeResult.from_stats(
        stats,
        episode_index=episode.index,
        scene_id=scene_id,
        room_type=episode.room_type or room_type_of(scene_id),
        target_name=str(start.get("target_name", "")),
        optimal_path_length_m=float(start["optimal_path_length_m"]),
        path_length_m=float(info["path_length_m"]),
        optimal_steps=int(start["optimal_steps"]),
        inference_time_ms=1000.0 * act_seconds,
        spl_defined=bool(info["spl_defined"]),
        ended_by="done" if terminated else "step_limit",
        final_min_steps=_min_steps(info.get("min_steps")),
    )


def _min_steps(value: Any) -> int:
    """The info's ``min_steps`` as a count, -1 where it is unknown or no success state can be reached."""
    try:
        steps = float(value)
    except (TypeError, ValueError):
        return -1
    return int(steps) if math.isfinite(steps) and steps >= 0 else -1


def run_evaluation(
    env: Any,
    agent: Agent,
    episodes: Sequence[EvalEpisode],
    max_steps: int = EVAL_MAX_STEPS,
    min_optimal_steps: int = MIN_OPTIMAL_STEPS,
    progress: Callable[[int, int, EpisodeResult], None] | None = None,
) -> Evaluation:
    """Run ``agent`` on every episode in order and compute the report."""
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    results = []
    for i, ep in enumerate(episodes):
        results.append(run_episode(env, agent, ep, max_steps))
        if progress is not None:
            progress(i + 1, len(episodes), results[-1])
    return evaluate_results(results, min_optimal_steps)


_WORKER: dict[str, Any] = {}
"""The env of an evaluation worker process (built once by ``_init_worker``)."""
CHUNKS_PER_WORKER = 4
"""Episodes are split into this many chunks per worker: finer progress and load balance, few agent builds."""


def _init_worker(make_env: Callable[[], Any]) -> None:
    import torch

    torch.set_num_threads(1)  # workers share the cores; one intra-op thread each avoids oversubscription
    # ... and a feature-table fill in the worker must not raise it again (mvfm.rl.features.fill_threads): in a
    # forked child of a process that already ran multi-threaded ops, a parallel region never returns (the
    # OpenMP runtime is not fork-safe), which hung `rl eval --workers 2` on scenes without a stored table
    os.environ["OMP_NUM_THREADS"] = "1"
    _WORKER["env"] = make_env()


def _worker_chunk(make_agent: Callable[[Any], Agent], episodes: Sequence[EvalEpisode], max_steps: int):
    # A fresh agent per chunk: whichever process runs a chunk, its episodes see the same agent state (a
    # sampling policy's generator included), so results do not depend on scheduling.
    from mvfm.console import holding_once

    env = _WORKER["env"]
    with holding_once() as notes:  # lines every agent would print (a feature table loaded): the parent prints each once
        agent = make_agent(env)
        results = [run_episode(env, agent, ep, max_steps) for ep in episodes]
    return results, notes


def _safe_start_method() -> str:
    gl = sys.modules.get("mvfm.envs.procroom.gl")
    return "forkserver" if gl is not None and gl.context_created() else "fork"


def run_evaluation_parallel(
    make_env: Callable[[], Any],
    make_agent: Callable[[Any], Agent],
    episodes: Sequence[EvalEpisode],
    max_steps: int = EVAL_MAX_STEPS,
    workers: int = 2,
    min_optimal_steps: int = MIN_OPTIMAL_STEPS,
    progress: Callable[[int, int, EpisodeResult], None] | None = None,
    start_method: str | None = None,
) -> Evaluation:
    """:func:`run_evaluation` over ``workers`` processes, each with its own env.

    ``make_env()`` runs once per worker and ``make_agent(env)`` once per chunk of episodes (contiguous
    chunks, ``CHUNKS_PER_WORKER`` per worker), so results are reproducible whatever the scheduling; both
    must be picklable (module-level functions or ``functools.partial`` of them, e.g.
    :func:`eval_env_factory`). Results come back in episode order. ``start_method=None`` forks (cheap)
    unless this process already holds an OpenGL context, which Mesa cannot carry across fork; then
    ``forkserver``. Pass ``"spawn"`` when this process has initialised CUDA.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from mvfm.console import once

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    workers = min(workers, max(1, len(episodes)))
    size = max(1, -(-len(episodes) // (workers * CHUNKS_PER_WORKER)))
    chunks = [list(episodes[i : i + size]) for i in range(0, len(episodes), size)]
    ctx = multiprocessing.get_context(start_method or _safe_start_method())
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(make_env,)) as pool:
        futures = [pool.submit(_worker_chunk, make_agent, chunk, max_steps) for chunk in chunks]
        finished = 0
        for future in as_completed(futures):
            chunk, notes = future.result()
            for key, line in notes:
                once(key, line)
            for result in chunk:  # once per episode, as run_evaluation reports them
                finished += 1
                if progress is not None:
                    progress(finished, len(episodes), result)
        results = [r for future in futures for r in future.result()[0]]  # chunk order = episode order
    return evaluate_results(results, min_optimal_steps)


def eval_env_factory(
    env_name: str,
    *,
    split: str,
    max_steps: int,
    frame_size_px: int | None,
    modalities: Sequence[str] | None,
    options: dict[str, Any] | None = None,
) -> EnvFactory:
    """A picklable ``() -> env`` for ``env_name`` from the registry's :func:`~mvfm.envs.registry.env_factory`.

    ``split``, ``max_steps``, ``frame_size_px`` and ``modalities`` are offered (passed where the env takes them,
    ``None`` never); ``options`` are env keywords an agent needs (e.g. ``ground_truth_frames`` of a
    ground-truth-perception agent): the env must take them, or :class:`~mvfm.envs.registry.EnvError` lists
    the ones it takes.
    """
    from mvfm.envs.registry import env_factory

    wanted = {"split": split, "max_steps": max_steps, "frame_size_px": frame_size_px,
              "modalities": tuple(modalities) if modalities is not None else None}
    return env_factory(env_name, options, offered={k: v for k, v in wanted.items() if v is not None})


def make_eval_env(
    env_name: str,
    *,
    split: str,
    max_steps: int,
    frame_size_px: int | None,
    modalities: Sequence[str] | None,
) -> Any:
    """Build ``env_name`` for evaluation (see :func:`eval_env_factory`)."""
    return eval_env_factory(env_name, split=split, max_steps=max_steps, frame_size_px=frame_size_px,
                            modalities=modalities)()
