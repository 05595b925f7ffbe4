"""``mvfm report EXPERIMENT``: the paper's Table I, the ablation table and Fig. 3-5 of a sweep, from MLflow.

Everything is read back from the tracking server: the sweep's parent run and its children (``mvfm ablate``), each
child's evaluation JSON (an artifact: the per-episode results) and its learning curve (metric history). Nothing is
taken from the sweep folder except, for Fig. 4 and 5, the checkpoints the children's tags point at.

- ``table1.md`` / ``table1.csv``: SPL and SR (all episodes and L >= 5) and inference ms per step, mean +- std
  over seeds (sample std; 0 with one seed), per model, and the reference agents;
- ``ablation.md`` / ``ablation.csv``: models B-D (and any other model of the sweep) against A: the difference of
  SR and SPL with a 95% confidence interval from a paired bootstrap over episodes (every model runs the same
  episodes; each episode's score is averaged over the model's seeds first);
- ``outcomes.md`` / ``outcomes.csv``: how the episodes ended, per model (mean +- std over seeds, % of the episodes):
  success, a failed Done (and the near misses among them), the step limit (:class:`mvfm.evaluation.metrics.Outcomes`);
- ``fig3_learning_curves.png``: rolling training SR and SPL vs env steps, mean over seeds, shaded min-max, a dotted
  line where the imitation stage ends, points of a rolling rate over fewer than ``MIN_CURVE_EPISODES`` episodes left
  out;
- ``fig4_trajectories.png`` and ``fig5_frames.png`` (mvfm/experiments/figures.py);
- ``index.html``: a header of what was run (config, budget, episodes, seeds, commit, CPU, date), the finding in
  words, the tables with captions (numbers right-aligned) and the paper's Table I beside them, the figures.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mvfm.evaluation.metrics import ENDINGS, NEAR_MISS_STEPS, outcomes_of

ABLATION_MODELS = ("A", "B", "C", "D")
BOOTSTRAP_SAMPLES = 10_000


@dataclass
class ChildRun:
    """One (model, seed) run of a sweep, as read back from MLflow."""

    run_id: str
    model: str
    seed: int
    report: dict[str, Any]
    """The evaluation JSON (``mvfm rl eval``'s report, with its episodes)."""
    checkpoint: str | None = None
    curve: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    """metric -> [(env steps, value)] of the learning curve."""
    imitation_end_env_steps: float | None = None
    """Env steps where the run's imitation stage (``rl.imitation_updates``) ended; None: no stage, or the run
    stopped inside it."""

    def episode_scores(self) -> dict[int, tuple[float, float]]:
        """episode index -> (success, SPL)."""
        return {int(e["episode_index"]): (float(e["success"]), float(e["spl"])) for e in self.report["episodes"]}


@dataclass
class SweepResult:
    experiment: str
    parent_run_id: str
    name: str
    models: list[str]
    children: list[ChildRun]
    info: dict[str, str] = field(default_factory=dict)
    """What was run, for the page's header (:data:`SWEEP_INFO` keys; ``-`` where the store does not say)."""

    def by_model(self) -> dict[str, list[ChildRun]]:
        out: dict[str, list[ChildRun]] = {}
        for c in sorted(self.children, key=lambda c: (self._order(c.model), c.seed)):
            out.setdefault(c.model, []).append(c)
        return out

    def _order(self, model: str) -> int:
        return self.models.index(model) if model in self.models else len(self.models) + (model == "oracle")


def load_sweep(experiment: str, tracking_uri: str, sweep: str | None = None) -> SweepResult:
    """The newest sweep (or the one named ``sweep``) of ``experiment``, with every finished child."""
    from mlflow.tracking import MlflowClient

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # one bar per child is noise in a log
    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        names = [e.name for e in client.search_experiments()]
        raise LookupError(f"no MLflow experiment {experiment!r} at {tracking_uri}; experiments there: "
                          f"{', '.join(names) or '-'} (mvfm ablate names its experiment ablate-<name>)")
    query = "tags.`mvfm.role` = 'parent'" + (f" and tags.`mvfm.sweep` = '{sweep}'" if sweep else "")
    parents = client.search_runs([exp.experiment_id], query, order_by=["attributes.start_time DESC"], max_results=1)
    if not parents:
        raise LookupError(f"experiment {experiment!r} has no `mvfm ablate` sweep"
                          f"{' named ' + repr(sweep) if sweep else ''}")
    parent = parents[0]
    runs = client.search_runs([exp.experiment_id], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'",
                              max_results=10_000)
    children = []
    with tempfile.TemporaryDirectory() as tmp:
        for run in runs:
            tags = run.data.tags
            if tags.get("mvfm.status") != "finished":
                continue
            path = client.download_artifacts(run.info.run_id, "eval/eval.json", tmp)
            report = _read_eval_artifact(Path(path), run.info.run_id, tags, experiment)
            os.remove(path)
            children.append(ChildRun(run.info.run_id, tags["mvfm.model"], int(tags["mvfm.seed"]), report,
                                     tags.get("mvfm.checkpoint"), _curve(client, run.info.run_id, run.data.params),
                                     imitation_end_env_steps(client, run.info.run_id, run.data.params)))
    if not children:
        raise LookupError(f"sweep {parent.data.tags.get('mvfm.sweep')!r} of {experiment!r} has no finished run yet")
    models = parent.data.params.get("models", "").split(",")
    trained = [r for r in runs if r.data.tags.get("mvfm.checkpoint") or _max_steps(r.data.params) is not None]
    info = sweep_info(parent.data.params, parent.data.tags, parent.info.start_time,
                      trained[0].data.params if trained else {}, children)
    return SweepResult(experiment, parent.info.run_id, parent.data.tags.get("mvfm.sweep", ""), models, children, info)


def _max_steps(params: dict[str, str]) -> str | None:
    """An ``rl fit`` run's logged ``trainer.max_steps`` (``trainer.max_updates`` in runs logged before the trainer
    keys were shared with pretraining), or None."""
    for key in ("trainer.max_steps", "trainer.max_updates"):
        if params.get(key) not in (None, "", "None"):
            return params[key]
    return None


SWEEP_INFO = ("config", "overrides", "budget", "episodes", "seeds", "commit", "cpu", "date")
"""The header of the report page: what was run, with which budget, on which episodes, code, machine and day."""


def sweep_info(params: dict[str, str], tags: dict[str, str], start_time_ms: int | None, child_params: dict[str, str],
               children: list[ChildRun]) -> dict[str, str]:
    """:data:`SWEEP_INFO` of a sweep: from its parent run (params ``config``, ``overrides``, ``seeds``,
    ``episodes_file``, ``eval_max_steps``; tags ``mvfm.git_commit``, ``mvfm.cpu``; its start time), a trained
    child's ``rl fit`` parameters (``trainer.max_steps`` / ``max_env_steps`` / ``max_time``, the rollout size)
    and the children's evaluation JSON (episode count and split)."""
    import datetime

    budget = []
    if _max_steps(child_params) is not None:
        budget.append(f"{_max_steps(child_params)} updates")
        if child_params.get("rl.num_envs") and child_params.get("rl.rollout_steps"):
            budget[-1] += f" of {child_params['rl.num_envs']} envs x {child_params['rl.rollout_steps']} steps"
    for key, unit in (("trainer.max_env_steps", "env steps"), ("trainer.max_time", "")):
        if child_params.get(key) not in (None, "", "None"):
            budget.append(f"at most {child_params[key]} {unit}".strip())
    meta = children[0].report.get("metadata", {}) if children else {}
    count = children[0].report.get("overall", {}).get("num_episodes") if children else None
    where = params.get("episodes_file") or meta.get("episodes_file") or f"split {meta.get('split', 'test')}"
    steps = params.get("eval_max_steps") or meta.get("max_steps")
    episodes = f"{count} episodes ({where})" if count is not None else where
    if steps:
        episodes += f", at most {steps} steps each"
    date = (datetime.datetime.fromtimestamp(start_time_ms / 1000, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
            if start_time_ms else "")
    info = {"config": params.get("config") or "the built-in defaults", "overrides": params.get("overrides", ""),
            "budget": ", ".join(budget), "episodes": episodes, "seeds": params.get("seeds", ""),
            "commit": tags.get("mvfm.git_commit", "")[:12], "cpu": tags.get("mvfm.cpu", ""), "date": date}
    return {k: (v or "-") for k, v in info.items()}


def _read_eval_artifact(path: Path, run_id: str, tags: dict[str, str], experiment: str) -> dict[str, Any]:
    """A child run's ``eval/eval.json`` artifact, checked for what the report reads (one line naming the run, the
    artifact and how to log it again where it is not ``mvfm rl eval``'s report)."""
    problem = None
    try:
        report = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        report, problem = None, f"is not valid JSON ({exc})"
    if problem is None:
        problem = eval_report_problem(report)
    if problem is None:
        return report
    child = f"{tags.get('mvfm.model', '?')}-s{tags.get('mvfm.seed', '?')}"
    local = Path(tags["mvfm.run_dir"]) / "eval.json" if tags.get("mvfm.run_dir") else Path(child) / "eval.json"
    raise ValueError(f"eval/eval.json of MLflow run {run_id} ({child} of experiment {experiment!r}) {problem}; it is "
                     f"the evaluation `mvfm ablate` logged: log the child's own copy again with `mlflow artifacts "
                     f"log-artifact --run-id {run_id} --artifact-path eval --local-file {local}`, or delete the run "
                     "to leave it out of the report")


def eval_report_problem(report: Any) -> str | None:
    """What makes ``report`` other than the ``mvfm rl eval`` report the tables read (its ``overall`` and
    ``at_least_min_steps`` summaries and its episodes), or None."""
    if not isinstance(report, dict):
        return f"holds a JSON {type(report).__name__}, not the object `mvfm rl eval` writes"
    for group, keys in (("overall", ("num_episodes", "spl", "success_rate")),
                        ("at_least_min_steps", ("spl", "success_rate"))):
        summary = report.get(group)
        if not isinstance(summary, dict) or not all(isinstance(summary.get(k), (int, float)) for k in keys):
            return f"has no {group} summary with numeric {', '.join(keys)}"
    episodes = report.get("episodes")
    if not isinstance(episodes, list) or not episodes:
        return "has no list of episodes"
    for i, episode in enumerate(episodes):
        if not isinstance(episode, dict) or not all(isinstance(episode.get(k), (int, float, bool))
                                                    for k in ("episode_index", "success", "spl")):
            return f"has an entry {i} in episodes without numeric episode_index, success and spl"
    if not isinstance(report.get("metadata", {}), dict):
        return "has a metadata entry that is not an object"
    return None


POLICY_CURVES = {"train/rolling_success_rate": "train/rolling_policy_success_rate",
                 "train/rolling_spl": "train/rolling_policy_spl"}
"""Fig. 3 draws the episodes the policy acted in alone where a run logs them (a DAgger stage lets the oracle steer
part of the others, which would show the oracle's success as the policy's)."""


MIN_CURVE_EPISODES = 20
"""Learning curves leave out the points of a rolling rate over fewer finished episodes than this: the first updates
of a run, and the policy-only rate of a DAgger stage where few episodes are the policy's alone (a rate over three
episodes is 0% or 100%)."""

EPISODE_COUNTS = {"train/rolling_success_rate": "train/rolling_episodes", "train/rolling_spl": "train/rolling_episodes",
                  "train/rolling_policy_success_rate": "train/rolling_policy_episodes",
                  "train/rolling_policy_spl": "train/rolling_policy_episodes"}
"""The metric that counts the episodes each rolling rate was taken over (``mvfm rl fit`` logs both)."""


def _curve(client, run_id: str, params: dict[str, str] | None = None) -> dict[str, list[tuple[float, float]]]:
    """Learning-curve metrics against env steps (joined on the logging step), without the points of a rate over
    fewer than ``MIN_CURVE_EPISODES`` episodes. The count is the run's ``EPISODE_COUNTS`` metric; a run that did
    not log it gives ``min(train/episodes, trainer.rolling_episodes)`` for every rate; a point whose count is not
    known at all is kept."""
    steps = {m.step: m.value for m in client.get_metric_history(run_id, "train/env_steps")}
    window = float((params or {}).get("trainer.rolling_episodes") or 100)
    finished = {m.step: min(m.value, window) for m in client.get_metric_history(run_id, "train/episodes")}
    counts: dict[str, dict[int, float]] = {}
    out = {}
    for key in ("train/rolling_success_rate", "train/rolling_spl", *POLICY_CURVES.values()):
        count_key = EPISODE_COUNTS[key]
        if count_key not in counts:
            counts[count_key] = {m.step: m.value for m in client.get_metric_history(run_id, count_key)} or finished
        count = counts[count_key]
        points = [(steps[m.step], m.value) for m in client.get_metric_history(run_id, key)
                  if m.step in steps and count.get(m.step, MIN_CURVE_EPISODES) >= MIN_CURVE_EPISODES]
        if points:
            out[key] = sorted(points)
    return out


def imitation_end_env_steps(client, run_id: str, params: dict[str, str]) -> float | None:
    """Env steps at the end of the run's imitation stage: ``rl.imitation_updates`` (a run parameter) on the run's
    ``train/env_steps`` against updates; None without a stage or where the run's log ends before it."""
    try:
        updates = int(float(params.get("rl.imitation_updates") or 0))
    except ValueError:
        return None
    if updates <= 0:
        return None
    history = sorted((m.step, m.value) for m in client.get_metric_history(run_id, "train/env_steps"))
    if not history or updates > history[-1][0]:
        return None
    if len(history) == 1:
        return float(history[0][1]) * updates / max(history[0][0], 1)
    x, y = np.asarray(history, dtype=float).T
    if updates < x[0]:  # before the first logged update: the constant env steps per update of the run
        return float(y[0] + (updates - x[0]) * (y[-1] - y[0]) / (x[-1] - x[0]))
    return float(np.interp(updates, x, y))


# -- Table I ---------------------------------------------------------------------------------------


def _mean_std(values: list[float]) -> tuple[float, float]:
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return math.nan, math.nan
    return float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else 0.0


def table1_rows(result: SweepResult) -> list[dict[str, Any]]:
    """One row per model: mean and std over seeds of SPL, SR (all, L >= 5), inference ms (percent for rates)."""
    rows = []
    for model, runs in result.by_model().items():
        row: dict[str, Any] = {"model": model, "seeds": len(runs),
                               "episodes": int(runs[0].report["overall"]["num_episodes"])}
        for col, group, key in (("spl", "overall", "spl"), ("sr", "overall", "success_rate"),
                                ("spl_l5", "at_least_min_steps", "spl"), ("sr_l5", "at_least_min_steps",
                                                                            "success_rate")):
            row[col], row[f"{col}_std"] = _mean_std([100 * r.report[group][key] for r in runs])
        row["inference_ms"], row["inference_ms_std"] = _mean_std(
            [r.report.get("metadata", {}).get("inference_ms_per_step", math.nan) for r in runs])
        rows.append(row)
    return rows


OUTCOME_COLUMNS = (("success", "Success"), ("done_failed", "Failed Done"), ("done_near_miss", "Near miss"),
                   ("step_limit", "Step limit"))
"""The columns of ``outcomes.md``: :class:`mvfm.evaluation.metrics.Outcomes` fields and their headings."""


def episode_ending(episode: dict[str, Any], max_steps: Any) -> str:
    """How one episode record ended: its ``ended_by``; for a record written before it, a success is ``done`` and a
    failure ``step_limit`` when it took the report's ``max_steps`` actions, else ``done`` (an evaluation episode ends
    only at Done or at the limit); "" where neither says."""
    ended = episode.get("ended_by")
    if ended in ENDINGS:
        return str(ended)
    if episode.get("success") is True:
        return "done"
    steps = episode.get("steps")
    if isinstance(max_steps, int) and not isinstance(max_steps, bool) and isinstance(steps, int):
        return "step_limit" if steps >= max_steps else "done"
    return ""


def run_outcomes(report: dict[str, Any]) -> dict[str, float]:
    """One evaluation's :class:`~mvfm.evaluation.metrics.Outcomes` fractions (:data:`OUTCOME_COLUMNS`) from its
    episode records (:func:`episode_ending`); ``done_near_miss`` is NaN where a failed Done's record has no
    ``final_min_steps``."""
    max_steps = report.get("metadata", {}).get("max_steps")
    endings = []
    for e in report["episodes"]:
        distance = e.get("final_min_steps")
        known = isinstance(distance, int) and not isinstance(distance, bool) and distance >= 0
        endings.append((e.get("success") is True, episode_ending(e, max_steps), distance if known else -1))
    ends = outcomes_of(endings).to_dict()
    if any(not success and end == "done" and d < 0 for success, end, d in endings):
        ends["done_near_miss"] = math.nan
    return {key: ends[key] for key, _ in OUTCOME_COLUMNS}


def outcome_rows(result: SweepResult) -> list[dict[str, Any]]:
    """One row per model: mean and std over seeds of each :data:`OUTCOME_COLUMNS` fraction, in percent."""
    rows = []
    for model, runs in result.by_model().items():
        per_run = [run_outcomes(r.report) for r in runs]
        row: dict[str, Any] = {"model": model, "seeds": len(runs)}
        for key, _ in OUTCOME_COLUMNS:
            values = [100 * o[key] for o in per_run]
            row[key], row[f"{key}_std"] = (math.nan, math.nan) if any(math.isnan(v) for v in values) \
                else _mean_std(values)
        rows.append(row)
    return rows


def outcomes_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| Model | " + " | ".join(f"{heading} (%)" for _, heading in OUTCOME_COLUMNS) + " | Seeds |",
             "|---|" + "---:|" * (len(OUTCOME_COLUMNS) + 1)]
    for r in rows:
        lines.append(f"| {r['model']} | " + " | ".join(_pm(r[k], r[f"{k}_std"]) for k, _ in OUTCOME_COLUMNS)
                     + f" | {r['seeds']} |")
    return "\n".join(lines) + "\n"


def _pm(mean: float, std: float, digits: int = 2) -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def table1_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| Model | SPL (%) | SR (%) | SPL L≥5 (%) | SR L≥5 (%) | Inference (ms/step) | Seeds | Episodes |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['model']} | {_pm(r['spl'], r['spl_std'])} | {_pm(r['sr'], r['sr_std'])} | "
                     f"{_pm(r['spl_l5'], r['spl_l5_std'])} | {_pm(r['sr_l5'], r['sr_l5_std'])} | "
                     f"{_pm(r['inference_ms'], r['inference_ms_std'], 1)} | {r['seeds']} | {r['episodes']} |")
    return "\n".join(lines) + "\n"


# -- the ablation table: paired bootstrap over episodes -------------------------------------------


def paired_bootstrap(a: np.ndarray, b: np.ndarray, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0
                     ) -> tuple[float, float, float]:
    """Mean of ``b - a`` over paired episodes and its 95% percentile interval (resampling episodes)."""
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"paired scores need the same non-empty episodes (got {a.shape} and {b.shape})")
    diff = b - a
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, diff.size, size=(samples, diff.size))
    means = diff[idx].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(diff.mean()), float(low), float(high)


def _per_episode(runs: list[ChildRun]) -> dict[int, tuple[float, float]]:
    """Episode -> (success, SPL) averaged over the model's seeds (episodes every seed ran)."""
    scores = [r.episode_scores() for r in runs]
    common = set.intersection(*(set(s) for s in scores))
    return {i: (float(np.mean([s[i][0] for s in scores])), float(np.mean([s[i][1] for s in scores])))
            for i in common}


def ablation_rows(result: SweepResult, baseline: str = "A") -> list[dict[str, Any]]:
    """Every other model against ``baseline`` on the same episodes: differences of SR and SPL with CIs (the
    baseline's own row, a difference of 0 to itself, is left out)."""
    groups = result.by_model()
    if baseline not in groups:
        return []
    base = _per_episode(groups[baseline])
    rows = []
    for model, runs in groups.items():
        if model == baseline:
            continue
        mine = _per_episode(runs)
        common = sorted(set(base) & set(mine))
        a = np.array([base[i] for i in common])
        b = np.array([mine[i] for i in common])
        row = {"model": model, "episodes": len(common), "sr": 100 * b[:, 0].mean(), "spl": 100 * b[:, 1].mean()}
        for col, k in (("sr", 0), ("spl", 1)):
            d, lo, hi = paired_bootstrap(a[:, k], b[:, k])
            row[f"d_{col}"], row[f"d_{col}_low"], row[f"d_{col}_high"] = 100 * d, 100 * lo, 100 * hi
        rows.append(row)
    return rows


def ablation_markdown(rows: list[dict[str, Any]], baseline: str = "A") -> str:
    lines = [f"| Model | SR (%) | ΔSR vs {baseline} [95% CI] | SPL (%) | ΔSPL vs {baseline} [95% CI] | Episodes |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['sr']:.2f} | {r['d_sr']:+.2f} [{r['d_sr_low']:+.2f}, {r['d_sr_high']:+.2f}] | "
                     f"{r['spl']:.2f} | {r['d_spl']:+.2f} [{r['d_spl_low']:+.2f}, {r['d_spl_high']:+.2f}] | "
                     f"{r['episodes']} |")
    return "\n".join(lines) + "\n"


def _csv(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


# -- Fig. 3 ----------------------------------------------------------------------------------------


def learning_curves_png(result: SweepResult, out_path: str, points: int = 50) -> str:
    """Rolling training SR and SPL vs env steps per model: mean over seeds, shaded between min and max, a dotted
    vertical line where the imitation stage ends (the legend and a caption say so)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for model, runs in result.by_model().items():
        ends = [r.imitation_end_env_steps for r in runs if r.imitation_end_env_steps is not None]
        for ax, key, label in ((axes[0], "train/rolling_success_rate", "SR"), (axes[1], "train/rolling_spl", "SPL")):
            curves = [np.array(r.curve.get(POLICY_CURVES[key]) or r.curve[key]) for r in runs if r.curve.get(key)]
            if not curves:
                continue
            start, end = max(c[0, 0] for c in curves), min(c[-1, 0] for c in curves)
            grid = np.linspace(start, end, points)
            ys = np.stack([np.interp(grid, c[:, 0], 100 * c[:, 1]) for c in curves])
            line, = ax.plot(grid, ys.mean(0), label=f"{model}: mean of {len(curves)} seeds")
            ax.fill_between(grid, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2,
                            label=f"{model}: min-max over seeds" if len(curves) > 1 else None)
            if ends:
                ax.axvline(float(np.mean(ends)), color=line.get_color(), ls=":", lw=1.5,
                           label=f"{model}: imitation ends")
            ax.set_ylabel(f"training {label} (%)")
    fig.text(0.01, 0.01, "Rolling SR and SPL of the training episodes the policy acted in alone; line: mean over "
             "seeds, band: min to max over seeds, dotted: end of the imitation stage; points of a rate over fewer "
             f"than {MIN_CURVE_EPISODES} episodes left out.", fontsize=7, ha="left", va="bottom")
    return _save_curves(fig, axes, ("Success rate while training (Fig. 3)", "SPL while training (Fig. 3)"), out_path,
                        bottom_in=0.35)


def _save_curves(fig, axes, titles: tuple[str, str], out_path: str, bottom_in: float = 0.0) -> str:
    """Title and grid both panels, env steps as 1.2M on a few ticks, a legend (or say that nothing was logged),
    write the PNG (``bottom_in`` inches kept below the panels for a caption), close the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter, MaxNLocator

    for ax, title in zip(axes, titles):
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.set_xlabel("training env steps")
        ax.xaxis.set_major_locator(MaxNLocator(6))
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 1.2M, not 1200000 running into its neighbours
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=8)
    else:
        axes[0].text(0.5, 0.5, "no learning curves logged", ha="center", transform=axes[0].transAxes)
    fig.tight_layout(rect=(0, bottom_in / fig.get_figheight(), 1, 1))  # labels inside the picture, none clipped
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


# -- the whole report ------------------------------------------------------------------------------


def _write(path: Path, text: str) -> str:
    from mvfm.files import atomic_write_text

    return str(atomic_write_text(path, text))


def write_report(experiment: str, tracking_uri: str, out_dir: str, sweep: str | None = None,
                 figures: bool = True, log=print) -> dict[str, str]:
    """Every output file of the report; returns {what: path}."""
    result = load_sweep(experiment, tracking_uri, sweep)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = table1_rows(result)
    files = {"table1.md": _write(out / "table1.md", table1_markdown(rows)),
             "table1.csv": _write(out / "table1.csv", _csv(rows))}
    ends = outcome_rows(result)
    files["outcomes.md"] = _write(out / "outcomes.md", outcomes_markdown(ends))
    files["outcomes.csv"] = _write(out / "outcomes.csv", _csv(ends))
    abl = ablation_rows(result)
    if abl:
        files["ablation.md"] = _write(out / "ablation.md", ablation_markdown(abl))
        files["ablation.csv"] = _write(out / "ablation.csv", _csv(abl))
    files["fig3"] = learning_curves_png(result, str(out / "fig3_learning_curves.png"))
    if figures:
        files.update(_episode_figures(result, out, log))
    files["index.html"] = _page(result, out, files, rows, abl)
    log(f"report of sweep {result.name!r} ({len(result.children)} runs) in {out}:")
    log(table1_markdown(rows))
    if abl:
        log(ablation_markdown(abl))
    log(outcomes_markdown(ends))
    return files


def _episode_figures(result: SweepResult, out: Path, log) -> dict[str, str]:
    """Fig. 4 and 5 on one episode: the first episode where the two best trained models differ, else the first."""
    from mvfm.experiments import figures

    groups = result.by_model()
    trained = [m for m in groups if groups[m][0].checkpoint and m not in ("random", "oracle")]
    if not trained:
        return {}
    rows = {r["model"]: r for r in table1_rows(result)}
    best = sorted(trained, key=lambda m: -rows[m]["sr"])[:2]
    runs = [groups[m][0] for m in best]
    episodes = {int(e["episode_index"]): e for e in runs[0].report["episodes"]}
    chosen = min(episodes)
    if len(runs) == 2:
        other = runs[1].episode_scores()
        for i, e in sorted(episodes.items()):
            if i in other and bool(e["success"]) != bool(other[i][0]):
                chosen = i
                break
    episode = _eval_episode(runs[0].report, chosen)
    files = {}
    meta = runs[0].report.get("metadata", {})
    max_steps = int(meta.get("max_steps", 100))
    agents = [(f"{r.model} (seed {r.seed})", r.checkpoint) for r in runs] + [("oracle", None)]
    figures.trajectories_png(agents, episode, str(out / "fig4_trajectories.png"), max_steps=max_steps)
    files["fig4"] = str(out / "fig4_trajectories.png")
    checkpoint = runs[0].checkpoint
    assert checkpoint is not None  # runs of trained models only (filtered above)
    figures.frame_strip_png(checkpoint, episode, str(out / "fig5_frames.png"), max_steps=max_steps)
    files["fig5"] = str(out / "fig5_frames.png")
    return files


def _eval_episode(report: dict[str, Any], index: int):
    """The EvalEpisode the report's episode ``index`` came from (same file or split as the evaluation)."""
    from mvfm.evaluation.episodes import evaluation_episodes

    meta = report.get("metadata", {})
    episodes = evaluation_episodes(meta.get("env", "procroom"), meta.get("split", "test"), None,
                                   episodes_file=meta.get("episodes_file") or None)
    for ep in episodes:
        if ep.index == index:
            return ep
    raise LookupError(f"episode {index} is not in the evaluation's episode set any more")


def finding_text(rows: list[dict[str, Any]], ablation: list[dict[str, Any]], baseline: str = "A") -> str:
    """The sweep's result in words: the best trained model's SR and SPL, the reference agents', and for every
    model against ``baseline`` whether its 95% interval of the SR difference excludes 0."""
    from mvfm.evaluation.agents import REFERENCE_AGENTS

    trained = [r for r in rows if r["model"] not in REFERENCE_AGENTS and math.isfinite(r["sr"])]
    if not trained:
        return "No trained model has finished yet."
    best = max(trained, key=lambda r: r["sr"])
    seeds = f"{best['seeds']} seed{'s' if best['seeds'] != 1 else ''}"
    parts = [f"Of the trained models, {best['model']} succeeds most often: SR {best['sr']:.1f}% ± {best['sr_std']:.1f} "
             f"(SPL {best['spl']:.1f}%), mean ± std over {seeds} on {best['episodes']} episodes."]
    refs = [f"{r['model']} {r['sr']:.1f}%" for r in rows if r["model"] in REFERENCE_AGENTS]
    if refs:
        parts.append(f"For scale, the reference agents' SR: {', '.join(refs)}.")
    for r in ablation:
        low, high = r["d_sr_low"], r["d_sr_high"]
        verdict = ("better than" if low > 0 else "worse than" if high < 0
                   else "not clearly different from (the interval includes 0)")
        parts.append(f"{r['model']} is {verdict} {baseline}: ΔSR {r['d_sr']:+.1f} points [{low:+.1f}, {high:+.1f}].")
    return " ".join(parts)


def paper_table_markdown() -> str:
    """The paper's Table I (:data:`mvfm.paper.TABLE_I`) as a markdown table, numbers right-aligned."""
    from mvfm.paper import TABLE_I

    lines = ["| Method (paper) | SPL (%) | SR (%) | Inference (ms/step) |", "|---|---:|---:|---:|"]
    lines += [f"| {r.method} | {r.spl_pct:.2f} | {r.success_rate_pct:.2f} | {1000 * r.seconds_per_step:.0f} |"
              for r in TABLE_I]
    return "\n".join(lines) + "\n"


def _on_test_plans(result: SweepResult) -> bool:
    """Every evaluated episode of the sweep is in an unseen test floor plan (where the paper's numbers are the
    comparison the paper makes)."""
    from mvfm.evaluation.report import test_plan

    episodes = [e for c in result.children for e in c.report.get("episodes", [])]
    return bool(episodes) and all(test_plan(str(e.get("scene_id", ""))) for e in episodes)


def _page(result: SweepResult, out: Path, files: dict[str, str], rows: list[dict[str, Any]],
          abl: list[dict[str, Any]]) -> str:
    """``index.html``: what was run, the finding in words, the tables with captions and the paper's Table I beside
    (episodes in unseen test plans only), the figures with captions."""
    info = {k: result.info.get(k, "-") for k in SWEEP_INFO}
    facts = [("sweep", f"{result.name} (MLflow experiment {result.experiment})"),
             ("models", ", ".join(m for m in result.by_model())), *info.items()]
    sections: list[dict[str, Any]] = [
        {"heading": "What was run", "facts": facts},
        {"heading": "Finding", "text": finding_text(rows, abl)},
        {"heading": "Table I", "markdown_table": (out / "table1.md").read_text(),
         "caption": "SPL and SR in percent on the sweep's evaluation episodes (all, and those whose shortest path is "
                    "at least 5 steps), inference time per step of the whole model; mean ± sample std over seeds "
                    "(± 0 with one seed)."}]
    if _on_test_plans(result):
        sections.append({"heading": "The paper's Table I, for reference", "markdown_table": paper_table_markdown(),
                         "caption": "AI2-THOR's numbers on the paper's own test episodes, inference on a GTX 1080 Ti: "
                                    "ProcRoom's rooms and this machine differ, so they frame the numbers above "
                                    "rather than equal them."})
    else:
        sections.append({"heading": "The paper's Table I",
                         "text": "Not shown: the sweep's episodes are not all in unseen test floor plans, where the "
                                 "paper's numbers (AI2-THOR) were measured."})
    if "ablation.md" in files:
        sections.append({"heading": "Ablation: differences to A", "markdown_table": (out / "ablation.md").read_text(),
                         "caption": "Each model minus A on the same episodes (each episode's score averaged over "
                                    "the model's seeds first), in percentage points, with a 95% interval from a "
                                    f"paired bootstrap over episodes ({BOOTSTRAP_SAMPLES:,} resamples). An interval "
                                    "that excludes 0 is a difference the episodes support."})
    sections.append({"heading": "How the episodes ended", "markdown_table": (out / "outcomes.md").read_text(),
                     "caption": "Percent of the episodes (mean ± sample std over seeds): a success, a Done that "
                                f"failed (of which a near miss: said at most {NEAR_MISS_STEPS} actions from a "
                                "success state; - where the episode records do not say), or the step limit. A failed "
                                "Done far from the target is a stop at something the policy took for it."})
    captions = {
        "fig3": ("Fig. 3: learning curves", "Rolling SR and SPL of the training episodes the policy acted in alone "
                 "against env steps; line: mean over seeds, band: min to max over seeds, dotted: end of the "
                 f"imitation stage; points of a rate over fewer than {MIN_CURVE_EPISODES} episodes left out."),
        "fig4": ("Fig. 4: trajectories", "The two best trained models and the shortest-path oracle on one "
                 "evaluation episode (where the two differ in success): start arrow, target stars, each path and "
                 "how it ended."),
        "fig5": ("Fig. 5: egocentric frames and head predictions", "The best model's frames at evenly spaced steps "
                 "of the same episode, with the ground truth and each perception head's prediction.")}
    for key, (heading, caption) in captions.items():
        if key in files:
            sections.append({"heading": heading, "images": [os.path.basename(files[key])], "captions": [caption]})
    from mvfm.experiments.page import write_page

    return write_page(str(out), f"mvfm report: {result.name} ({result.experiment})", sections)


# -- learning curves of single runs (mvfm rl curves) -----------------------------------------------------------


@dataclass
class RunCurves:
    """One `mvfm rl fit` run's learning curves: training (MLflow) and per-checkpoint evaluation (sweep.csv)."""

    label: str
    train: dict[str, list[tuple[float, float]]]
    """``train/rolling_*`` metrics against env steps, as :func:`_curve` reads them from the run's MLflow run."""
    evaluation: list[dict[str, float]] = field(default_factory=list)
    """Rows of ``<run>/eval/sweep.csv`` (`mvfm rl eval --sweep`): step, success_rate, spl (fractions) and, where
    known, their 95% intervals (``success_rate_ci95_low`` / ``_high``, ``spl_ci95_low`` / ``_high``)."""
    imitation_end_env_steps: float | None = None
    """Env steps where the run's imitation stage ended (:func:`imitation_end_env_steps`)."""


def read_run_curves(run_dir: str | os.PathLike, tracking_uri: str, label: str | None = None) -> RunCurves:
    """The curves of the run in ``run_dir``: its MLflow run is the id in ``<run_dir>/mlflow_run_id``."""
    import mlflow

    from mvfm.tracking import check_tracking_uri

    run_dir = Path(run_dir)
    id_file = run_dir / "mlflow_run_id"
    if not run_dir.is_dir():
        kind = "is a file, not a run folder" if run_dir.exists() else "does not exist"
        raise FileNotFoundError(f"run folder {run_dir} {kind}: give the folder of an `mvfm rl fit` run (e.g. "
                                "runs/rl/<run name>)")
    if not id_file.is_file():
        raise FileNotFoundError(f"{run_dir} has no mlflow_run_id: give the folder of an `mvfm rl fit` run that logged "
                                "to MLflow (trainer.tracking_uri not none)")
    run_id = id_file.read_text().strip()
    check_tracking_uri(tracking_uri, create=False)  # reading curves never makes an empty store
    client = mlflow.MlflowClient(tracking_uri)
    try:
        client.get_run(run_id)
    except Exception as exc:  # MlflowException: the run is in another store
        raise LookupError(f"MLflow run {run_id} of {run_dir} is not in {tracking_uri}: pass the --tracking-uri the "
                          "run logged to (its trainer.tracking_uri)") from exc
    rows = []
    sweep = run_dir / "eval" / "sweep.csv"
    if sweep.is_file():
        try:
            with open(sweep, newline="") as f:
                rows = [_sweep_row(r) for r in csv.DictReader(f)]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{sweep} is not a sweep.csv of `mvfm rl eval --sweep` (needs numeric step, success_rate "
                             f"and spl columns: {exc!r}); write it again with `mvfm rl eval --sweep {run_dir}`") from exc
    params = client.get_run(run_id).data.params
    return RunCurves(label or run_dir.name, _curve(client, run_id, params), sorted(rows, key=lambda r: r["step"]),
                     imitation_end_env_steps(client, run_id, params))


def _sweep_row(row: dict[str, str]) -> dict[str, float]:
    """One sweep.csv row: step, success_rate and spl, and the 95% interval of the success rate (its
    ``success_rate_ci95_*`` columns, else Wilson's from ``num_episodes``; none where neither is there)."""
    out = {k: float(row[k]) for k in ("step", "success_rate", "spl")}
    if row.get("success_rate_ci95_low") and row.get("success_rate_ci95_high"):
        out["success_rate_ci95_low"] = float(row["success_rate_ci95_low"])
        out["success_rate_ci95_high"] = float(row["success_rate_ci95_high"])
    elif row.get("num_episodes"):
        from mvfm.evaluation.metrics import wilson_interval

        n = int(float(row["num_episodes"]))
        out["success_rate_ci95_low"], out["success_rate_ci95_high"] = wilson_interval(round(out["success_rate"] * n), n)
    for key in ("spl_ci95_low", "spl_ci95_high"):
        if row.get(key):
            out[key] = float(row[key])
    return out


def run_curves_png(runs: list[RunCurves], out_path: str) -> str:
    """SR and SPL vs env steps of each run: the rolling training curve of the episodes the policy acted in alone
    (``train/rolling_policy_*`` where logged, else ``train/rolling_*``; points of a rate over fewer than
    ``MIN_CURVE_EPISODES`` episodes left out), a dotted line where the imitation stage ends and, where the run has
    one, the evaluation of every checkpoint (`mvfm rl eval --sweep`, dashed with markers and 95% intervals: Wilson's
    for the success rate, the evaluation's bootstrap for SPL)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for run in runs:
        color = None
        for ax, key, column in ((axes[0], "train/rolling_success_rate", "success_rate"),
                                (axes[1], "train/rolling_spl", "spl")):
            points = run.train.get(POLICY_CURVES[key]) or run.train.get(key)
            if points:
                line, = ax.plot([p[0] for p in points], [100 * p[1] for p in points], label=f"{run.label}: training",
                                color=color)
                color = line.get_color()
            if run.evaluation:
                x = [r["step"] for r in run.evaluation]
                y = [100 * r[column] for r in run.evaluation]
                interval = all(f"{column}_ci95_low" in r for r in run.evaluation)
                yerr = (np.array([[y_ - 100 * r[f"{column}_ci95_low"], 100 * r[f"{column}_ci95_high"] - y_]
                                  for y_, r in zip(y, run.evaluation)]).T.clip(min=0) if interval else None)
                drawn = ax.errorbar(x, y, yerr=yerr, fmt="o--", color=color, capsize=3,
                                    label=f"{run.label}: checkpoints (rl eval --sweep)"
                                          + (", 95% CI" if interval else ""))
                color = drawn.lines[0].get_color()
            if run.imitation_end_env_steps is not None:
                ax.axvline(run.imitation_end_env_steps, color=color, ls=":", lw=1.5,
                           label=f"{run.label}: imitation ends")
    axes[0].set_ylabel("SR (%)")
    axes[1].set_ylabel("SPL (%)")
    fig.text(0.01, 0.01, f"Training: rolling rate of the episodes the policy acted in alone (points over fewer than "
             f"{MIN_CURVE_EPISODES} episodes left out); checkpoints: evaluation with 95% intervals (SR: Wilson); "
             "dotted: end of the imitation stage.", fontsize=7, ha="left", va="bottom")
    return _save_curves(fig, axes, ("Success rate (%)", "SPL (%)"), out_path, bottom_in=0.35)
