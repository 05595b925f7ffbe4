"""Evaluation reports: JSON (written atomically), MLflow, and a printed table beside the paper's Table I."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mvfm.envs.procroom.catalog import SPLITS, split_of
from mvfm.evaluation.metrics import NEAR_MISS_STEPS, Evaluation, Outcomes, Summary
from mvfm.files import atomic_write_json
from mvfm.paper import TABLE_I
from mvfm.tracking import DEFAULT_TRACKING_URI, ensure_sqlite_folder, store_lock

DEFAULT_EXPERIMENT = "mvfm-eval"

PAPER_TABLE_I = TABLE_I
"""The paper's Table I (:data:`mvfm.paper.TABLE_I`): method, SPL %, success rate %, seconds per step."""


def write_json(path: str | os.PathLike, data: Any) -> str:
    """Write ``data`` as JSON to ``path`` atomically (:func:`mvfm.files.atomic_write`)."""
    atomic_write_json(path, _jsonable(data), indent=2, allow_nan=False)
    return os.fspath(path)


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and callable(x.item):  # numpy / torch scalars
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None  # strict JSON has no NaN: an empty subset's mean is null
    return x


def report_dict(evaluation: Evaluation, metadata: Mapping[str, Any], with_episodes: bool = True) -> dict[str, Any]:
    """The JSON report: what was evaluated (``metadata``) and every number of the evaluation."""
    return {"metadata": dict(metadata), **evaluation.to_dict(with_episodes=with_episodes)}


def log_to_mlflow(
    evaluation: Evaluation,
    metadata: Mapping[str, Any],
    tracking_uri: str = DEFAULT_TRACKING_URI,
    experiment: str = DEFAULT_EXPERIMENT,
    run_name: str | None = None,
    artifact_path: str | None = None,
    step: int | None = None,
) -> str:
    """Log the metrics (flat names) and parameters of an evaluation as one MLflow run; returns its id."""
    import mlflow

    ensure_sqlite_folder(tracking_uri)
    client_uri = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(tracking_uri)
    try:
        with store_lock(tracking_uri):  # evaluations started at once on a fresh sqlite store create it one at a time
            if mlflow.get_experiment_by_name(experiment) is None:
                mlflow.create_experiment(experiment, artifact_location=_artifact_location(tracking_uri, experiment))
            mlflow.set_experiment(experiment)
        with mlflow.start_run(run_name=run_name) as run:
            mlflow.log_params({k: str(v)[:500] for k, v in metadata.items()})
            metrics = {k: v for k, v in evaluation.flat_metrics().items() if math.isfinite(v)}
            mlflow.log_metrics(metrics, step=step)
            if artifact_path is not None:
                mlflow.log_artifact(artifact_path)
            return run.info.run_id
    finally:
        mlflow.set_tracking_uri(client_uri)


def _artifact_location(tracking_uri: str, experiment: str) -> str | None:
    """Artifacts beside a sqlite database (MLflow's default, ./mlruns, would depend on the working folder)."""
    if not tracking_uri.startswith("sqlite:///"):
        return None
    folder = os.path.dirname(os.path.abspath(tracking_uri[len("sqlite:///") :]))
    return Path(folder, "mlartifacts", experiment).as_uri()


def _pct(x: float) -> str:
    return "   n/a" if not math.isfinite(x) else f"{100 * x:6.2f}"


def _ci(ci: tuple[float, float]) -> str:
    lo, hi = ci
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return ""
    return f"[{100 * lo:5.1f}, {100 * hi:5.1f}]"


def test_plan(scene_id: str) -> bool:
    """Whether ``scene_id`` is one of the paper's test floor plans, 27-30 of each room type: ProcRoom's
    ``kitchen_27`` .. ``bathroom_30`` or iTHOR's ``FloorPlan27`` .. ``FloorPlan430``."""
    if scene_id.startswith("FloorPlan") and scene_id[len("FloorPlan"):].isdigit():
        return int(scene_id[len("FloorPlan"):]) % 100 in SPLITS["test"]
    try:
        return split_of(scene_id) == "test"
    except ValueError:  # not a floor plan (a grid world, a third-party env)
        return False


def format_outcomes(o: Outcomes) -> str:
    """One line of how the episodes ended (:class:`mvfm.evaluation.metrics.Outcomes`), in % of all episodes."""
    median = o.done_failed_median_min_steps
    parts = [f"ended: success {100 * o.success:.1f}%",
             f"failed Done {100 * o.done_failed:.1f}% (near miss, at most {NEAR_MISS_STEPS} actions from a success "
             f"state: {100 * o.done_near_miss:.1f}%"
             + (f"; median {median:g} actions from one)" if math.isfinite(median) else ")"),
             f"step limit {100 * o.step_limit:.1f}%"]
    if o.unrecorded:
        parts.append(f"not recorded {100 * o.unrecorded:.1f}%")
    return ", ".join(parts)


def format_per_target(evaluation: Evaluation) -> str:
    """The report's ``per_target`` as text: per target class, its episodes, SR and SPL (with 95% CIs), and the
    failed Dones in % of its episodes (near misses in brackets), the most frequent classes first."""
    lines = [f"{'target':<16}{'N':>6}  {'SR %':>6} {'95% CI':<15} {'SPL %':>6}  {'failed Done % (near miss)':>26}"]
    for name, t in evaluation.per_target.items():
        s, o = t.summary, t.outcomes
        lines.append(f"{name:<16}{s.num_episodes:>6}  {_pct(s.success_rate)} {_ci(s.success_rate_ci95):<15} "
                     f"{_pct(s.spl)}  {100 * o.done_failed:>19.1f} ({100 * o.done_near_miss:4.1f})")
    return "\n".join(lines)


def format_table(evaluation: Evaluation, agent_name: str, reference: bool | None = None) -> str:
    """The report as text: SR/SPL (with 95% CIs) overall, L >= 5, per room type, then paper Table I where
    ``reference`` (default: every episode is in a test floor plan, :func:`test_plan`; on seen plans the paper's
    numbers compare nothing)."""
    k = evaluation.min_optimal_steps
    rows: list[tuple[str, Summary]] = [("all", evaluation.overall), (f"L>={k}", evaluation.at_least_min_steps)]
    rows += [(room, s) for room, s in evaluation.per_room_type.items()]
    lines = [
        f"{agent_name}: {evaluation.overall.num_episodes} episodes, mean length "
        f"{evaluation.overall.mean_episode_length_steps:.1f} steps, inference "
        f"{evaluation.inference_time_ms_per_step:.3f} ms/step",
        f"{'episodes':<14}{'N':>6}  {'SPL %':>6} {'95% CI':<15} {'SR %':>6} {'95% CI':<15} {'len':>7}",
    ]
    for label, s in rows:
        lines.append(
            f"{label:<14}{s.num_episodes:>6}  {_pct(s.spl)} {_ci(s.spl_ci95):<15} {_pct(s.success_rate)} "
            f"{_ci(s.success_rate_ci95):<15} {s.mean_episode_length_steps:>7.1f}"
        )
    if evaluation.outcomes is not None and evaluation.outcomes.num_episodes:
        lines.append(format_outcomes(evaluation.outcomes))
    if reference is None:
        reference = bool(evaluation.episodes) and all(test_plan(e.scene_id) for e in evaluation.episodes)
    if not reference:
        lines.append("(the paper's Table I is shown beside episodes in unseen test floor plans only)")
        return "\n".join(lines)
    ours = f"this: {agent_name}"
    width = max(16, len(ours) + 1)
    lines += [
        "",
        "Paper Table I, for reference: AI2-THOR's numbers on the paper's own test episodes (not ProcRoom's)",
        f"{'method':<{width}}{'SPL %':>7}{'SR %':>8}{'inference ms':>14}",
    ]
    for method, spl, sr, seconds in PAPER_TABLE_I:
        lines.append(f"{method:<{width}}{spl:>7.2f}{sr:>8.2f}{1000 * seconds:>14.1f}")
    lines.append(
        f"{ours:<{width}}{_pct(evaluation.overall.spl):>7}{_pct(evaluation.overall.success_rate):>8}"
        f"{evaluation.inference_time_ms_per_step:>14.3f}"
    )
    return "\n".join(lines)
