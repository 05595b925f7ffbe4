"""Result pages generated from result files: ``mvfm results`` writes ``docs/results/{perception,ladder,demo,
benchmarks}.md``.

The pages are regenerated from the files under a data folder (``docs/results/data`` in the repository), never
typed by hand:

    data/perception/<name>/metrics.json   a pretraining run's held-out metrics (``mvfm pretrain``), with the
    data/perception/<name>/recipe.yaml    recipe it ran
    data/pipelines/<name>/pipeline.json   an ``mvfm pipeline`` folder's stage record, the pipeline it ran
    data/pipelines/<name>/pipeline.yaml   (where the folder has it) and its evaluation reports (``mvfm rl
    data/pipelines/<name>/eval/*.json     eval``), without the per-episode lists
    data/demos/<name>/demo.json           an ``mvfm demo --out`` folder's record (code, CPU, date, minutes), and
    data/demos/<name>/eval/*.json         its evaluation reports (seen_*, test_*), without the per-episode lists
    data/bench/<name>.json                an ``mvfm bench ...`` result as it wrote it (with its CPU)
    data/earlier/<page>.md                measurements of a page that have no result file: shown under their own
                                          heading, :data:`EARLIER_HEADING`, after the generated part

:func:`add_pretraining`, :func:`add_pipeline`, :func:`add_demo` and :func:`add_bench` copy a run's files in (``mvfm
results --add-pretrain`` / ``--add-pipeline`` / ``--add-demo`` / ``--add-bench``); :func:`write_pages` renders every
page from what the data folder holds. Every number in a generated part names the file it comes from.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any

from mvfm.files import atomic_write_json, atomic_write_text

# The head goals of the perception issue on held-out plans at the RL frame size: (head, metric, bound, higher?);
# head "*": the best figure of any of the run's heads that reports the metric (seg's or the cells head's).
HEAD_GOALS: tuple[tuple[str, str, float, bool], ...] = (
    ("seg", "miou_present", 0.40, True),
    ("dep", "abs_rel", 0.10, False),
    ("det", "map50_targets", 0.30, True),
    ("*", "target_cell_ap", 0.60, True),
)

GOAL_FRAMES = 2000
"""The head goals are judged on runs held out on at least this many frames."""

# Agents of a pipeline in ladder order; others follow in their own order.
LADDER_ORDER = ("oracle",)


class ResultsError(ValueError):
    """A result file or folder that cannot make a page; the message names the file and the fix."""


def lower_is_better(metric: str) -> bool:
    """Whether a smaller value of a held-out metric is better (errors: abs_rel, rmse, L1)."""
    return any(word in metric for word in ("abs_rel", "rmse", "sq_rel", "l1", "error"))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ResultsError(f"result file {path} is unreadable ({exc}); copy it in again with mvfm results "
                           "--add-pretrain/--add-pipeline") from None


def _object(path: Path, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ResultsError(f"result file {path} is not a JSON object; copy it in again with mvfm results "
                           "--add-pretrain/--add-pipeline")
    return value


# -- collecting result files ----------------------------------------------------------------------------------
def _check_name(name: str) -> None:
    if not name or name in (".", "..") or Path(name).name != name or name.startswith("."):
        raise ResultsError(f"--name {name!r} must be one folder name (no '/', not '.' or '..'), e.g. --name nav")


def add_pretraining(run_dir: str | Path, data: str | Path, name: str) -> Path:
    """Copy a pretraining run's ``metrics.json`` and ``recipe.yaml`` to ``<data>/perception/<name>/``."""
    run_dir = Path(run_dir)
    _check_name(name)
    metrics = run_dir / "metrics.json"
    if not metrics.is_file():
        raise ResultsError(f"{run_dir} has no metrics.json: name a finished pretraining run "
                           "(runs/pretrain/<run>, as mvfm pretrain prints it)")
    summary = _object(metrics, _read_json(metrics))
    if "metrics" not in summary or "trivial" not in summary:
        raise ResultsError(f"{metrics} has no metrics/trivial sections: it is not mvfm pretrain's metrics.json")
    folder = Path(data) / "perception" / name
    keep = {k: summary[k] for k in ("target", "heads", "global_step", "metrics", "trivial", "cell_oracle", "holdout",
                                    "throughput") if k in summary}
    atomic_write_json(folder / "metrics.json", keep, indent=1)
    recipe = run_dir / "recipe.yaml"
    if recipe.is_file():
        atomic_write_text(folder / "recipe.yaml", recipe.read_text())
    return folder


def add_pipeline(out: str | Path, data: str | Path, name: str) -> Path:
    """Copy an ``mvfm pipeline`` folder's ``pipeline.json`` and evaluation reports (without their per-episode
    lists) to ``<data>/pipelines/<name>/``."""
    out = Path(out)
    _check_name(name)
    record = out / "pipeline.json"
    if not record.is_file():
        raise ResultsError(f"{out} has no pipeline.json: name the --out folder of an mvfm pipeline run")
    state = _object(record, _read_json(record))
    reports = sorted((out / "eval").glob("*.json"))
    if not reports:
        raise ResultsError(f"{out / 'eval'} holds no evaluation report: run mvfm pipeline ... --stages eval first")
    folder = Path(data) / "pipelines" / name
    atomic_write_json(folder / "pipeline.json", {k: {kk: vv for kk, vv in v.items() if kk in ("done", "finished",
                                                 "seconds", "resumed")} for k, v in state.items() if isinstance(v, dict)},
                      indent=1)
    for report in reports:
        body = _object(report, _read_json(report))
        body.pop("episodes", None)
        atomic_write_json(folder / "eval" / report.name, body, indent=1)
    settings = out / "pipeline.yaml"
    if settings.is_file():
        from mvfm.files import atomic_write_text

        atomic_write_text(folder / "pipeline.yaml", settings.read_text())
    return folder


def add_eval(report: str | Path, data: str | Path, name: str) -> Path:
    """Copy one ``mvfm rl eval`` report (without its per-episode list) to ``<data>/evals/<name>.json``: an agent
    evaluated outside a pipeline, for instance on episodes that are not shipped. It joins the ladder of the
    episodes it was evaluated on, named ``name`` (a reference agent keeps its own name)."""
    report = Path(report)
    _check_name(name)
    if not report.is_file():
        raise ResultsError(f"{report} is not a file: name the report JSON mvfm rl eval wrote (its --out)")
    body = _object(report, _read_json(report))
    if not isinstance(body.get("metadata"), dict) or not isinstance(body.get("overall"), dict):
        raise ResultsError(f"{report} has no metadata/overall sections: it is not an mvfm rl eval report")
    body.pop("episodes", None)
    target = Path(data) / "evals" / f"{name}.json"
    atomic_write_json(target, body, indent=1)
    return target


def add_demo(out: str | Path, data: str | Path, name: str) -> Path:
    """Copy an ``mvfm demo --out`` folder's evaluation reports (``eval/seen_*.json``, ``eval/test_*.json``, without
    their per-episode lists; not the episode files) and its ``demo.json`` record to ``<data>/demos/<name>/``."""
    from mvfm.files import atomic_write_json

    out = Path(out)
    _check_name(name)
    reports = sorted(p for p in (out / "eval").glob("*.json")
                     if p.name.startswith(("seen_", "test_")) and not p.stem.endswith("_episodes"))
    if not reports:
        raise ResultsError(f"{out / 'eval'} holds no seen_*.json or test_*.json report: name the --out folder of a "
                           "finished mvfm demo (its eval stage writes them)")
    folder = Path(data) / "demos" / name
    for report in reports:
        body = _object(report, _read_json(report))
        body.pop("episodes", None)
        atomic_write_json(folder / "eval" / report.name, body, indent=1)
    record = out / "demo.json"
    if record.is_file():
        atomic_write_json(folder / "demo.json", _object(record, _read_json(record)), indent=1)
    return folder


def add_bench(path: str | Path, data: str | Path, name: str) -> Path:
    """Copy an ``mvfm bench ...`` result (``<--out>/<benchmark>.json``) to ``<data>/bench/<name>.json``."""
    from mvfm.files import atomic_write_json

    path = Path(path)
    _check_name(name)
    if not path.is_file():
        raise ResultsError(f"{path} is not a file: name the JSON an mvfm bench run wrote (outputs/bench/<name>.json)")
    result = _object(path, _read_json(path))
    if "cpu_model" not in result:
        raise ResultsError(f"{path} records no cpu_model: it is not a result of mvfm bench (which records the CPU "
                           "it ran on); run the benchmark again")
    result.setdefault("benchmark", path.stem)
    target = Path(data) / "bench" / f"{name}.json"
    atomic_write_json(target, result, indent=1)
    return target


# -- pages ------------------------------------------------------------------------------------------------------
def _fmt(value: Any, digits: int = 4) -> str:
    if isinstance(value, (int, float)) and not (isinstance(value, float) and math.isnan(value)):
        return f"{value:.{digits}f}"
    return "n/a"


def _header(title: str, source: str, intro: str) -> list[str]:
    """A page's opening lines: its title, where its numbers come from (one ``source`` each), what it shows."""
    return [f"# {title}", "", f"Generated by `mvfm results` from the files named under each {source}; do not edit by "
            "hand.", "", intro, ""]


def perception_page(data: str | Path) -> str:
    """``perception.md``: each pretraining run's held-out metrics beside its trivial predictor, and the goals."""
    root = Path(data) / "perception"
    lines = _header("Perception: held-out metrics of the pretrained heads", "run",
                    "Each head is scored on frames of floor plans it never saw, at the RL frame size, beside its "
                    "trivial predictor: seg the training frames' majority label (per-cell: their mean label "
                    "fractions), dep the per-cell mean depth, det the prior-box predictor (each class's mean box at "
                    "its frequency). `*_targets` figures are over the navigation-target classes alone, `*_objects` "
                    "without the background class; per-cell figures are over the stride-16 cells the ground-truth "
                    "backbone gives the policy. For errors (abs_rel, rmse, L1) lower is better. The cell oracle of a "
                    "seg mIoU figure knows the true label fractions of each cell of the head's score maps (their "
                    "stride in pixels beside it) and up-samples them as the head's are: what score maps at that stride "
                    "resolve.")
    runs = sorted(p for p in root.glob("*/metrics.json")) if root.is_dir() else []
    if not runs:
        lines.append("No pretraining results yet: `mvfm results --add-pretrain RUN_DIR --name NAME`.")
    goal_rows = []
    for path in runs:
        summary = _object(path, _read_json(path))
        name = path.parent.name
        holdout = summary.get("holdout") or {}
        lines += [f"## {name}", "", f"Source: `{path.relative_to(Path(data).parent)}`"
                  + (f", recipe `{(path.parent / 'recipe.yaml').relative_to(Path(data).parent)}`"
                     if (path.parent / "recipe.yaml").is_file() else "") + ".", ""]
        facts = [f"global step {summary.get('global_step', 'n/a')}"]
        if holdout:
            facts.append(f"held-out: {holdout.get('frames', 'n/a')} frames of {len(holdout.get('plans', []))} plans")
        speed = summary.get("throughput") or {}
        if speed.get("frames_per_s"):
            facts.append(f"training {speed['frames_per_s']:.1f} frames/s over {speed['steps']} steps of "
                         f"{speed['batch_size']} ({speed['fit_seconds']:.0f} s), peak RSS {speed['peak_rss_mb']:.0f} "
                         f"MB, {speed.get('cpu_model', '?')}, {speed.get('cpu_count', '?')} cores")
        style = _style_augmentation(path.parent / "recipe.yaml")
        if style:
            facts.append(style)
        lines += ["; ".join(facts) + ".", "",
                  "| head | metric | heads | trivial | better than trivial | cell oracle |", "|---|---|---:|---:|---|---:|"]
        beaten = total = 0
        for head, values in summary.get("metrics", {}).items():
            trivial = summary.get("trivial", {}).get(head, {})
            oracle = (summary.get("cell_oracle") or {}).get(head, {})
            for metric, value in values.items():
                base = trivial.get(metric)
                verdict = ""
                if isinstance(base, (int, float)) and isinstance(value, (int, float)):
                    mine, theirs = round(value, 4), round(base, 4)  # a tie at the printed digits is no win
                    better = mine < theirs if lower_is_better(metric) else mine > theirs
                    verdict = "yes" if better else "**no**"
                    beaten, total = beaten + better, total + 1
                reference = (f"{_fmt(oracle[metric])} (stride {oracle.get('stride_px', 0):.0f})"
                             if metric in oracle else "")
                lines.append(f"| {head} | {metric} | {_fmt(value)} | {_fmt(base)} | {verdict} | {reference} |")
        lines += ["", f"Better than the trivial predictor on {beaten} of {total} figures.", ""]
        if int(holdout.get("frames", 0)) < GOAL_FRAMES:
            continue
        for head, metric, bound, higher in HEAD_GOALS:
            if head == "*":
                reported = {h: m[metric] for h, m in summary.get("metrics", {}).items()
                            if isinstance(m, dict) and isinstance(m.get(metric), (int, float))}
                pick = max if higher else min
                head = pick(reported, key=reported.__getitem__) if reported else "any head"
            value = summary.get("metrics", {}).get(head, {}).get(metric)
            met = isinstance(value, (int, float)) and (value >= bound if higher else value <= bound)
            goal_rows.append(f"| {name} | {head} {metric} | {'>=' if higher else '<='} {bound:.2f} | {_fmt(value)} "
                             f"| {'yes' if met else 'no'} |")
    if goal_rows:
        lines += ["## Head goals", "", f"Runs held out on at least {GOAL_FRAMES:,} frames.", "",
                  "| run | figure | goal | reached | met |", "|---|---|---|---:|---|",
                  *goal_rows, ""]
    return "\n".join(lines)


def _pct_ci(summary: dict[str, Any], key: str) -> str:
    value = summary.get(key)
    ci = summary.get(f"{key}_ci95") or [float("nan"), float("nan")]
    if not isinstance(value, (int, float)):
        return "n/a"
    return f"{100 * value:.1f} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def ladder_page(data: str | Path) -> str:
    """``ladder.md``: each pipeline's agents on the same episodes, SR and SPL with 95% CIs, and its stage times."""
    root = Path(data) / "pipelines"
    lines = _header("Navigation: pipelines and their reference agents", "pipeline",
                    "Each table is one `mvfm pipeline` folder: its trained agent and the reference agents evaluated on "
                    "the same episodes; SR and SPL in %, with 95% CIs over episodes.")
    folders = sorted(p.parent for p in root.glob("*/pipeline.json")) if root.is_dir() else []
    if not folders:
        lines.append("No pipeline results yet: `mvfm results --add-pipeline OUT --name NAME`.")
    lines += _ladder_tables(folders, Path(data))
    for folder in folders:
        state = _object(folder / "pipeline.json", _read_json(folder / "pipeline.json"))
        reports = {p.stem: _object(p, _read_json(p)) for p in sorted((folder / "eval").glob("*.json"))}
        order = sorted(reports, key=lambda n: (n in ("random",) or n in LADDER_ORDER, n))
        lines += [f"## {folder.name}", "", f"Source: `{folder.relative_to(Path(data).parent)}/` (pipeline.json, "
                  f"{'pipeline.yaml, ' if (folder / 'pipeline.yaml').is_file() else ''}eval/*.json).", ""]
        recipe = _recipe_line(folder)
        if recipe:
            lines += [recipe, ""]
        stages = [f"{stage} {info['seconds'] / 60:.0f} min" + (" (its last invocation only: resumed after a stop)"
                                                            if info.get("resumed") else "")
                  for stage, info in state.items()
                  if isinstance(info, dict) and isinstance(info.get("seconds"), (int, float))]
        if stages:
            lines += ["Wall time: " + ", ".join(stages) + ".", ""]
        lines += ["| agent | episodes | split | step limit | SR % [95% CI] | SPL % [95% CI] |",
                  "|---|---:|---|---:|---:|---:|"]
        for name in order:
            rep = reports[name]
            meta, overall = rep.get("metadata", {}), rep.get("overall", {})
            where = meta.get("episodes_file") or meta.get("split", "")
            lines.append(f"| {name} | {overall.get('num_episodes', meta.get('num_episodes', 'n/a'))} | {where} | "
                         f"{meta.get('max_steps', 'n/a')} | {_pct_ci(overall, 'success_rate')} | "
                         f"{_pct_ci(overall, 'spl')} |")
        lines.append("")
    return "\n".join(lines)


def _episode_set(report: dict[str, Any]) -> tuple[str, int, int]:
    """What a report was evaluated on: (episodes file or split, number of episodes, step limit)."""
    meta, overall = report.get("metadata", {}), report.get("overall", {})
    where = str(meta.get("episodes_file") or meta.get("split", ""))
    return where, int(overall.get("num_episodes", meta.get("num_episodes", 0)) or 0), int(meta.get("max_steps", 0) or 0)


def _ladder_tables(folders: list[Path], data: Path) -> list[str]:
    """One table per set of episodes that several pipelines were evaluated on: each pipeline's trained agent,
    then the reference agents (from the first pipeline that has them)."""
    groups: dict[tuple[str, int, int], list[tuple[str, dict[str, Any]]]] = {}
    references: dict[tuple[str, int, int], dict[str, dict[str, Any]]] = {}
    for folder in folders:
        for path in sorted((folder / "eval").glob("*.json")):
            report = _object(path, _read_json(path))
            key = _episode_set(report)
            if path.stem in ("random", "oracle"):
                references.setdefault(key, {}).setdefault(path.stem, report)
            else:  # the pipeline's trained agent, named by the folder it was copied to
                groups.setdefault(key, []).append((folder.name, report))
    singles: dict[tuple[str, int, int], list[str]] = {}
    for path in sorted((data / "evals").glob("*.json")):
        report = _object(path, _read_json(path))
        key = _episode_set(report)
        agent = str(report.get("metadata", {}).get("agent", ""))
        singles.setdefault(key, []).append(f"`{path.relative_to(data.parent)}`")
        if agent in ("random", "oracle"):
            references.setdefault(key, {})[agent] = report
        else:
            groups.setdefault(key, []).append((path.stem, report))
    lines: list[str] = []
    for key, trained in groups.items():
        if len(trained) < 2:
            continue
        where, count, limit = key
        lines += [f"## The ladder: {count} episodes of {where}, {limit}-step limit", "",
                  "Every pipeline evaluated on these episodes (sources in its own section below), then the reference "
                  "agents.", ""]
        if key in singles:
            lines += ["Evaluations outside a pipeline (`mvfm results --add-eval`): " + ", ".join(singles[key]) + ".",
                      ""]
        lines += ["| agent | SR % [95% CI] | SPL % [95% CI] | failed Done % (near miss) | step limit % |",
                  "|---|---:|---:|---:|---:|"]
        for name, report in sorted(trained, key=lambda t: -float(t[1].get("overall", {}).get("success_rate", 0))):
            lines.append(f"| {name} | {_pct_ci(report.get('overall', {}), 'success_rate')} | "
                         f"{_pct_ci(report.get('overall', {}), 'spl')} | {_endings(report)} |")
        for agent in ("oracle", "random"):
            if agent in references.get(key, {}):
                report = references[key][agent]
                overall = report.get("overall", {})
                lines.append(f"| {agent} | {_pct_ci(overall, 'success_rate')} | {_pct_ci(overall, 'spl')} | "
                             f"{_endings(report)} |")
        lines += ["", "Failed Done and step limit: how the other episodes ended, in % of all (the report's "
                  "`outcomes`, docs/training.md); near miss: a failed Done at most 2 actions from a success state; "
                  "- for a report written before episodes recorded it.", ""]
    return lines


def _endings(report: dict[str, Any]) -> str:
    """The ladder's two outcome cells of a report: failed Done % (near miss %) | step limit %, "-" without them."""
    ends = report.get("outcomes")
    if not isinstance(ends, dict) or not all(isinstance(ends.get(k), (int, float))
                                             for k in ("done_failed", "done_near_miss", "step_limit")):
        return "- | -"
    return (f"{100 * ends['done_failed']:.1f} ({100 * ends['done_near_miss']:.1f}) | "
            f"{100 * ends['step_limit']:.1f}")


def _recipe_line(folder: Path) -> str:
    """What a pipeline ran, from its ``pipeline.yaml``: the pretraining recipe and the rl fit config, with their
    overrides ("" when the folder has no pipeline.yaml)."""
    path = folder / "pipeline.yaml"
    if not path.is_file():
        return ""
    from mvfm.config_files import ConfigFileError, load_yaml_mapping

    try:
        settings = load_yaml_mapping(path, "pipeline file", "fit: {config: configs/cpu_nav.yaml}")
    except ConfigFileError as exc:
        raise ResultsError(f"{exc}; copy it in again with mvfm results --add-pipeline") from None
    parts = []
    pre, fit = settings.get("pretrain"), settings.get("fit") or {}
    if isinstance(pre, dict):
        parts.append(f"pretraining `{pre.get('recipe')}`" + "".join(f" `{o}`" for o in pre.get("overrides") or []))
    elif fit.get("pretrained"):
        parts.append(f"the pretrained stack `{fit['pretrained']}`")
    else:
        parts.append("no pretrained heads")
    policy = f"model `{fit['model']}`" if fit.get("model") else f"heads `{fit.get('heads')}`"
    parts.append(f"rl fit `{fit.get('config')}` with {policy}" + "".join(f" `{o}`" for o in fit.get("overrides") or []))
    return "Recipe: " + "; ".join(parts) + "."


EARLIER_HEADING = "## Earlier measurements, no result file in the repository"
"""The heading above a page's ``data/earlier/<page>.md``: figures typed from runs whose files were not kept."""


def _earlier(data: str | Path, page: str) -> list[str]:
    """The page's earlier measurements (``data/earlier/<page>``) under :data:`EARLIER_HEADING`, or nothing."""
    path = Path(data) / "earlier" / page
    if not path.is_file():
        return []
    return [EARLIER_HEADING, "", f"Source: `{path.relative_to(Path(data).parent)}`, typed from the runs' printed "
            "output; their result files were not kept, so these figures cannot be regenerated or traced to a file.",
            "", path.read_text().strip(), ""]


def _reports_table(reports: dict[str, dict[str, Any]]) -> list[str]:
    lines = ["| agent | episodes | step limit | SR % [95% CI] | SPL % [95% CI] | ms/step |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, rep in reports.items():
        meta, overall = rep.get("metadata", {}), rep.get("overall", {})
        ms = rep.get("inference_time_ms_per_step")
        lines.append(f"| {meta.get('agent', name)} | {overall.get('num_episodes', 'n/a')} | "
                     f"{meta.get('max_steps', 'n/a')} | {_pct_ci(overall, 'success_rate')} | "
                     f"{_pct_ci(overall, 'spl')} | {_fmt(ms, 2)} |")
    return lines


def _beats_random(reports: dict[str, dict[str, Any]]) -> str | None:
    """Whether the trained agent's 95% CI of SR lies above the random agent's (the demo's verdict line)."""
    trained = next((r for n, r in reports.items() if n not in ("oracle", "random")), None)
    if trained is None or "random" not in reports:
        return None
    mine, theirs = trained.get("overall", {}), reports["random"].get("overall", {})
    low = (mine.get("success_rate_ci95") or [math.nan])[0]
    high = (theirs.get("success_rate_ci95") or [math.nan, math.nan])[1]
    if not all(isinstance(v, (int, float)) for v in (low, high)):
        return None
    return "beats the random agent (the 95% CIs of SR do not overlap)" if low > high else \
        "does not clearly beat the random agent (the 95% CIs of SR overlap)"


def demo_page(data: str | Path) -> str:
    """``demo.md``: each ``mvfm demo`` run's agents in the room it trained in and in unseen rooms, with 95% CIs."""
    root = Path(data) / "demos"
    lines = _header("`make demo`: measured runs", "run",
                    "`make demo` runs `mvfm demo --out outputs/demo`: the simulator stage, pretraining of the three "
                    "heads, `mvfm rl fit --heads det,seg,dep --config configs/demo.yaml` on one room (an imitation "
                    "stage, then A3C), and `mvfm rl eval` of the trained agent, the random agent and the oracle, on "
                    "new episodes in the room it trained in (**seen room**, `eval/seen_*.json`) and on the first fixed "
                    "test episodes of unseen rooms (**unseen rooms**, `eval/test_*.json`). A run's files come in with "
                    "`mvfm results --add-demo OUT --name NAME`. SR and SPL in %, 95% CIs over episodes.")
    folders = sorted(p.parent.parent for p in root.glob("*/eval/*.json")) if root.is_dir() else []
    folders = sorted(set(folders))
    if not folders:
        lines += ["No demo results yet: `mvfm results --add-demo outputs/demo --name NAME`.", ""]
    summary = []
    for folder in folders:
        record = _object(folder / "demo.json", _read_json(folder / "demo.json")) if (folder / "demo.json").is_file() \
            else {}
        lines += [f"## {folder.name}", "", f"Source: `{folder.relative_to(Path(data).parent)}/` ("
                  + ("demo.json, " if record else "") + "eval/*.json).", ""]
        facts = [f"{label} {record[key]}" for key, label in (("commit", "code"), ("date", "date"),
                                                               ("cpu_model", "CPU"), ("cpu_count", "cores"),
                                                               ("updates", "rl fit updates"), ("seed", "seed"))
                 if record.get(key) not in (None, "")]
        if isinstance(record.get("minutes"), (int, float)):
            facts.append(f"the demo's own clock {record['minutes']:.1f} min")
        lines += [("; ".join(facts) + "." if facts else "This run has no demo.json: its code, CPU, date and time "
                   "are not recorded."), ""]
        row = [folder.name, str(record["seed"]) if isinstance(record.get("seed"), int) else "n/a"]
        seen_sr = None
        for prefix, label in (("seen", "Seen room"), ("test", "Unseen rooms")):
            reports = {p.stem[len(prefix) + 1:]: _object(p, _read_json(p))
                       for p in sorted((folder / "eval").glob(f"{prefix}_*.json"))}
            reports = dict(sorted(reports.items(), key=lambda kv: (kv[0] in ("oracle", "random"), kv[0])))
            if not reports:
                row.append("n/a")
                continue
            first = next(iter(reports.values())).get("metadata", {})
            where = first.get("episodes_file") or f"split {first.get('split', 'n/a')}"
            lines += [f"{label}: {where}.", "", *_reports_table(reports), ""]
            verdict = _beats_random(reports)
            if verdict:
                lines += [f"The trained agent {verdict}.", ""]
            trained = next((r for n, r in reports.items() if n not in ("oracle", "random")), None)
            row.append(_pct_ci(trained.get("overall", {}), "success_rate") if trained else "n/a")
            if prefix == "seen" and trained and isinstance(trained.get("overall", {}).get("success_rate"), float):
                seen_sr = trained["overall"]["success_rate"]
        summary.append((row, seen_sr))
    if len(summary) > 1:
        lines += ["## All runs", "", "| run | seed | seen room SR % [95% CI] | unseen rooms SR % [95% CI] |",
                  "|---|---:|---:|---:|", *(f"| {' | '.join(r)} |" for r, _ in summary), ""]
        srs = sorted(sr for _, sr in summary if sr is not None)
        if srs:
            lines += [f"Seen-room SR of the trained agent over these {len(srs)} runs: lowest {100 * srs[0]:.1f}%, "
                      f"median {100 * statistics.median(srs):.1f}%, highest {100 * srs[-1]:.1f}%.", ""]
    lines += _earlier(data, "demo.md")
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return _fmt(value, 1 if abs(value) >= 100 else 3)
    if isinstance(value, (list, tuple)):
        return ", ".join(str(v) for v in value)
    return "n/a" if value is None else str(value)


def _plain(value: Any) -> bool:
    """A value one table cell can show (a number, a string, a list of them)."""
    if isinstance(value, list):
        return all(not isinstance(v, (dict, list)) for v in value)
    return not isinstance(value, dict)


def _dict_table(rows: list[dict[str, Any]]) -> list[str]:
    """A markdown table of ``rows`` (one column per scalar key, in first-seen order; numbers right-aligned), and a
    blank line; nothing for no rows."""
    if not rows:
        return []
    columns = list(dict.fromkeys(k for r in rows for k, v in r.items() if not isinstance(v, (dict, list))))
    numeric = [all(isinstance(r.get(c), (int, float)) and not isinstance(r.get(c), bool) for r in rows
                   if r.get(c) is not None) for c in columns]
    return ["| " + " | ".join(columns) + " |", "|" + "|".join("---:" if n else "---" for n in numeric) + "|",
            *("| " + " | ".join(_cell(r.get(c)) for c in columns) + " |" for r in rows), ""]


def benchmarks_page(data: str | Path) -> str:
    """``benchmarks.md``: each ``mvfm bench`` result's settings, the CPU it ran on and its rows."""
    root = Path(data) / "bench"
    lines = _header("Benchmarks", "benchmark",
                    "`mvfm bench sim|heads|rl|...` writes its result to `<--out>/<name>.json` with the CPU it ran on "
                    "(model, torch's CPU capability, cores) and the CPU share it had (busy / idle / stolen by the "
                    "hypervisor, from /proc/stat: timings taken under steal or beside other jobs are inflated). A "
                    "result comes in with `mvfm results --add-bench FILE --name NAME`. Speed targets live in `mvfm "
                    "bench`, never in timed tests.")
    files = sorted(root.glob("*.json")) if root.is_dir() else []
    if not files:
        lines += ["No benchmark results yet: `mvfm results --add-bench outputs/bench/sim.json --name NAME`.", ""]
    hidden = {"rows", "cpu_share", "cpu_model", "cpu_capability", "native_bf16", "cpu_count", "benchmark", "date",
              "commit"}
    for path in files:
        result = _object(path, _read_json(path))
        lines += [f"## {path.stem}: `mvfm bench {result.get('benchmark', '?')}`", "",
                  f"Source: `{path.relative_to(Path(data).parent)}`.", ""]
        cpu = (f"CPU: {result.get('cpu_model', 'n/a')}, {result.get('cpu_count', 'n/a')} cores, torch CPU capability "
               f"{result.get('cpu_capability', 'n/a')}, native bf16 {_cell(result.get('native_bf16'))}")
        share = result.get("cpu_share")
        if isinstance(share, dict):
            cpu += (f"; CPU share while it ran: busy {100 * share.get('busy_fraction', math.nan):.0f}%, idle "
                    f"{100 * share.get('idle_fraction', math.nan):.0f}%, stolen "
                    f"{100 * share.get('steal_fraction', math.nan):.0f}%")
        for key in ("date", "commit"):
            if result.get(key):
                cpu += f"; {key} {result[key]}"
        lines += [cpu + ".", ""]
        settings = [f"{k} {_cell(v)}" for k, v in result.items() if k not in hidden and _plain(v)]
        if settings:
            lines += ["Settings and totals: " + "; ".join(settings) + ".", ""]
        lines += _dict_table([r for r in result.get("rows") or [] if isinstance(r, dict)])
        # figures kept per frame size and the like ({"128": x, "224": y}): one row each
        keyed = {k: v for k, v in result.items() if k not in hidden and isinstance(v, dict) and v
                 and all(_plain(x) and not isinstance(x, list) for x in v.values())}
        if keyed:
            lines += _dict_table([{"measure": k, **v} for k, v in keyed.items()])
        # nested tables (e.g. bench pretrain --profile's parts and operators)
        for key, value in result.items():
            if key in hidden or not isinstance(value, dict) or key in keyed:
                continue
            for sub, items in value.items():
                if isinstance(items, list) and items and all(isinstance(i, dict) for i in items):
                    totals = [f"{k} {_cell(v)}" for k, v in value.items() if _plain(v) and not isinstance(v, list)]
                    lines += [f"`{key}.{sub}`" + (f" ({'; '.join(totals)})" if totals else "") + ":", "",
                              *_dict_table(items)]
    lines += _earlier(data, "benchmarks.md")
    return "\n".join(lines)


README_BEGIN = ("<!-- results table: written by mvfm results --readme from docs/results/data; do not edit by "
                "hand -->")
README_END = "<!-- end of the results table -->"
"""The markers between which ``mvfm results --readme FILE`` writes :func:`readme_table`."""


def _pipeline_name(folder: Path) -> str:
    """The ``name`` a pipeline folder's ``pipeline.yaml`` gives (its folder name where it has none)."""
    path = folder / "pipeline.yaml"
    if path.is_file():
        from mvfm.config_files import ConfigFileError, load_yaml_mapping

        try:
            name = load_yaml_mapping(path, "pipeline file", "name: nav").get("name")
        except ConfigFileError as exc:
            raise ResultsError(f"{exc}; copy it in again with mvfm results --add-pipeline") from None
        if isinstance(name, str) and name:
            return name
    return folder.name


def _style_augmentation(recipe: Path) -> str | None:
    """What a pretraining run's recipe.yaml says of style augmentation (``data.style_augmentation``), or None
    without a readable recipe."""
    if not recipe.is_file():
        return None
    from omegaconf import OmegaConf

    try:
        loaded = OmegaConf.to_container(OmegaConf.load(recipe))
    except Exception:  # an unreadable recipe only loses this line
        return None
    section = loaded.get("data") if isinstance(loaded, dict) else None
    style = (section.get("style_augmentation") if isinstance(section, dict) else None) or {}
    method = style.get("method", "none") if isinstance(style, dict) else "none"
    if method == "none":
        return "no style augmentation"
    return f"style augmentation {method} on a share {style.get('probability', 'n/a')} of the frames"


def readme_table(data: str | Path, base: str | Path | None = None) -> str:
    """The README's results table: the newest demo run of `make demo`'s seed (with the range of the seen-room SR
    over the runs that record their seed), the best learned-perception pipeline and the ground-truth
    bound (the pipeline named ``gt``) on the shipped test episodes, with the reference agents of those episodes
    and the paper's MVFM row; every row links the file it comes from (relative to ``base``, the README's folder;
    default: the data folder's parent)."""
    import os

    data = Path(data)
    base = Path(base) if base is not None else data.parent
    rows: list[str] = []

    def row(what: str, report: dict[str, Any], source: Path) -> None:
        overall, meta = report.get("overall", {}), report.get("metadata", {})
        episodes = f"{overall.get('num_episodes', meta.get('num_episodes', 'n/a'))} of " + str(
            meta.get("episodes_file") or meta.get("split", "n/a"))
        rows.append(f"| {what} | {episodes} | {_pct_ci(overall, 'success_rate')} | {_pct_ci(overall, 'spl')} | "
                    f"[{source.name}]({Path(os.path.relpath(source, base)).as_posix()}) |")

    def demo_record(seen: Path) -> dict[str, Any]:
        path = seen.parent.parent / "demo.json"
        return _object(path, _read_json(path)) if path.is_file() else {}

    records = {p: demo_record(p) for p in (data / "demos").glob("*/eval/seen_mvfm*.json")}  # each read once
    demos = sorted(records, key=lambda p: (str(records[p].get("date") or ""), p.parent.parent.name))
    default_seed = [p for p in demos if records[p].get("seed", 0) == 0]  # what `make demo` runs
    if demos:
        newest = (default_seed or demos)[-1]
        seen_reports = {p: _object(p, _read_json(p)) for p in demos}
        seeded = [seen_reports[p].get("overall", {}).get("success_rate") for p in demos
                  if isinstance(records[p].get("seed"), int)]
        seeded = [sr for sr in seeded if isinstance(sr, float)]
        spread = (f"; {len(seeded)} seeds: {100 * min(seeded):.1f} to {100 * max(seeded):.1f}"
                  if len(seeded) > 1 else "")
        row(f"`make demo` ({newest.parent.parent.name}), seen room{spread}", seen_reports[newest], newest)
        unseen = newest.with_name(newest.name.replace("seen_", "test_", 1))
        if unseen.is_file():
            row("`make demo`, unseen rooms", _object(unseen, _read_json(unseen)), unseen)
    best: tuple[float, str, dict[str, Any], Path] | None = None
    bound: tuple[dict[str, Any], Path] | None = None
    references: dict[str, tuple[dict[str, Any], Path]] = {}
    for record in sorted((data / "pipelines").glob("*/pipeline.json")):
        folder = record.parent
        for path in sorted((folder / "eval").glob("*.json")):
            report = _object(path, _read_json(path))
            where, count, _ = _episode_set(report)
            if where != "test" or report.get("metadata", {}).get("episodes_file"):
                continue  # the shipped test episodes only
            if path.stem in ("random", "oracle"):
                references.setdefault(path.stem, (report, path))
            elif _pipeline_name(folder) == "gt":
                bound = (report, path)
            else:
                sr = float(report.get("overall", {}).get("success_rate", 0.0))
                if best is None or sr > best[0]:
                    best = (sr, folder.name, report, path)
    if best is not None:
        row(f"best learned-perception pipeline ({best[1]})", best[2], best[3])
    if bound is not None:
        row("ground-truth perception (the bound)", *bound)
    for agent in ("random", "oracle"):
        if agent in references:
            row(f"{agent} agent", *references[agent])
    from mvfm.paper import table_i_row

    paper = table_i_row("MVFM (paper)")
    rows.append(f"| MVFM, the paper's Table I (AI2-THOR, its own test episodes: not comparable) | n/a | "
                f"{paper.success_rate_pct:.2f} | {paper.spl_pct:.2f} | the paper |")
    if len(rows) == 1:
        return "No results yet: `mvfm results --add-pipeline OUT --name NAME` (or `--add-demo`) copies a run in."
    return "\n".join(["| run | episodes | SR % [95% CI] | SPL % [95% CI] | result file |",
                      "|---|---|---:|---:|---|", *rows])


def write_readme_table(readme: str | Path, data: str | Path) -> bool:
    """Replace the block between :data:`README_BEGIN` and :data:`README_END` of ``readme`` with
    :func:`readme_table`; False (nothing written) where the file lacks the markers."""
    path = Path(readme)
    text = path.read_text() if path.is_file() else ""
    if README_BEGIN not in text or README_END not in text.split(README_BEGIN, 1)[1]:
        return False
    head, rest = text.split(README_BEGIN, 1)
    tail = rest.split(README_END, 1)[1]
    new = f"{head}{README_BEGIN}\n{readme_table(data, path.parent)}\n{README_END}{tail}"
    if new != text:
        atomic_write_text(path, new)
    return True


PAGES = {"perception.md": perception_page, "ladder.md": ladder_page, "demo.md": demo_page,
         "benchmarks.md": benchmarks_page}


def write_pages(data: str | Path, out: str | Path) -> list[Path]:
    """Render every page from ``data`` into ``out``; returns the files written."""
    if not Path(data).is_dir():
        raise ResultsError(f"result data folder {data} does not exist: pass --data (docs/results/data in a checkout)")
    written = []
    for filename, page in PAGES.items():
        path = Path(out) / filename
        atomic_write_text(path, page(data) + "\n")
        written.append(path)
    return written
