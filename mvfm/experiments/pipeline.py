"""``mvfm pipeline``: a whole recipe (pretraining, ``rl fit``, evaluation) from one file, resumable stage by stage.

A pipeline file (``configs/pipelines/*.yaml``, schema :class:`Pipeline`) names the pretraining recipe, the
``rl fit`` config and the evaluation. :func:`run_pipeline` runs each stage as the real CLI in a subprocess, so a
stage does exactly what a user types, into one folder::

    <out>/pretrain/         the pretraining run(s) and latest.json (``mvfm pretrain --runs-dir <out>``)
    <out>/rl/<name>/        the rl fit run (checkpoints, csv, mlflow_run_id)
    <out>/eval/<agent>.json the evaluation reports (``mvfm rl eval --out``)
    <out>/mlflow.db         every stage's MLflow runs
    <out>/pipeline.yaml     the resolved pipeline (a folder that ran other settings is refused)
    <out>/pipeline.json     which stages finished (written atomically after each)

Run again after a kill, the pipeline skips the finished stages and resumes the one that was running: pretraining
with ``--resume``, ``rl fit`` with ``--resume <run>`` (both from their newest intact checkpoint); an evaluation
whose report exists is not repeated. It ends with the table of every evaluated agent.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mvfm.config_files import find_file, load_structured, read_yaml, rename_override, renamed_keys
from mvfm.files import atomic_write_json
from mvfm.paper import table_i_row
from mvfm.preemption import StageSignals
from mvfm.rl.action_choice import ACTION_CHOICES
from mvfm.tracking import tracking_uri_in


class PipelineError(ValueError):
    """A pipeline file or folder mvfm cannot use; the message names the key or the file and the fix."""


@dataclass
class PretrainStage:
    """The pretraining stage (``mvfm pretrain``)."""

    target: str = "all"
    """What to pretrain: seg, dep, det, all or an installed head."""
    recipe: str = "pretrain/nav.yaml"
    """The pretraining recipe (a path or a packaged name)."""
    overrides: list[str] = field(default_factory=list)
    """``key=value`` recipe overrides."""


@dataclass
class FitStage:
    """The ``mvfm rl fit`` stage, on the heads the pretraining stage exported."""

    heads: str = "det,seg,dep"
    """Comma-separated heads of the policy (none: f_im only)."""
    config: str = "configs/cpu_nav.yaml"
    """The rl fit config (a path or a packaged name)."""
    model: str | None = None
    """A model name (``mvfm models list``, e.g. a3c) instead of ``heads``: ``rl fit --model NAME``."""
    pretrained: str | None = None
    """The pretrained stack (a ``latest.json`` or a pretraining run folder) when the pipeline has no pretraining
    stage; null there: the policy uses no pretrained heads."""
    overrides: list[str] = field(default_factory=list)
    """``key=value`` config overrides."""


@dataclass
class EvalStage:
    """The evaluation stage (``mvfm rl eval``) of the trained agent and of the reference agents."""

    split: str = "test"
    """Episodes: the fixed episodes of this split (ignored when ``episodes_file`` is set)."""
    episodes: int | None = None
    """How many of them (None: all)."""
    episodes_file: str | None = None
    """An episodes JSON file instead of a split's fixed episodes."""
    max_steps: int = 200
    """Step limit of an episode."""
    workers: int = 2
    """Evaluation worker processes."""
    agents: list[str] = field(default_factory=lambda: ["random", "oracle"])
    """Reference agents evaluated on the same episodes (random, oracle)."""
    action_choice: str = "sample"
    """How the trained agent chooses its actions (``rl eval --action-choice``): sample (as A3C and SAVN evaluate),
    greedy or confident-done."""


@dataclass
class Pipeline:
    """A whole recipe: pretraining, rl fit and evaluation."""

    name: str = "nav"
    """Name of the rl fit run (``<out>/rl/<name>``)."""
    pretrain: PretrainStage | None = field(default_factory=PretrainStage)
    """The pretraining stage (null: the policy uses no pretrained heads)."""
    fit: FitStage = field(default_factory=FitStage)
    """The rl fit stage."""
    eval: EvalStage = field(default_factory=EvalStage)
    """The evaluation stage."""


STAGES = ("pretrain", "fit", "eval")


def load_pipeline(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Pipeline:
    """A pipeline file (a path or a packaged name such as ``configs/pipelines/nav.yaml``) plus overrides."""
    file = find_file("configs", path, PipelineError)
    layer = read_yaml(file, "pipeline file", "fit: {config: configs/cpu_nav.yaml}")
    pipeline = load_structured(Pipeline, [(str(path), layer)], overrides, error=PipelineError)
    if not pipeline.name or pipeline.name in (".", "..") or "/" in pipeline.name or os.sep in pipeline.name:
        raise PipelineError(f"pipeline key 'name' is {pipeline.name!r}; it names the folder <out>/rl/<name>: give "
                            f"one path component such as nav")
    if pipeline.pretrain is not None and pipeline.fit.pretrained is not None:
        raise PipelineError("pipeline keys 'pretrain' and 'fit.pretrained' both name the policy's heads: set "
                            "pretrain: null to use fit.pretrained, or drop fit.pretrained")
    for agent in pipeline.eval.agents:
        if agent not in ("random", "oracle"):
            raise PipelineError(f"pipeline key 'eval.agents' holds {agent!r}; reference agents are random, oracle")
    if pipeline.eval.action_choice not in ACTION_CHOICES:
        raise PipelineError(f"pipeline key 'eval.action_choice' is {pipeline.eval.action_choice!r}; choose one of "
                            f"{', '.join(ACTION_CHOICES)}")
    return pipeline


def run_cli(cmd: list[str], log: list[str] | None = None, what: str = "stage", signals: StageSignals | None = None
            ) -> None:
    """Run ``mvfm <cmd>`` in a subprocess (exactly what a user types), echoing the line and its wall time; with
    ``signals``, a SIGTERM or SIGUSR1 to this process is sent on to it and raises :class:`StageStopped` after it."""
    line = "mvfm " + " ".join(shlex.quote(c) for c in cmd)
    print(f"\n$ {line}", flush=True)
    if log is not None:
        log.append(line)
    t = time.perf_counter()
    argv, env = [sys.executable, "-m", "mvfm.cli", *cmd], {**os.environ, "PYTHONUNBUFFERED": "1"}
    code = (signals or StageSignals()).run(argv, what=what, env=env)
    if code != 0:
        raise RuntimeError(f"{what} failed (exit {code}): {line}")
    print(f"  ({time.perf_counter() - t:.0f} s)", flush=True)


def ci95(summary: dict, key: str) -> tuple[float, float]:
    """The (low, high) 95% CI of a figure of an ``mvfm rl eval`` summary (NaN when it has none)."""
    ci = summary.get(f"{key}_ci95") or [float("nan"), float("nan")]
    return float(ci[0]), float(ci[1])


def _pct(summary: dict, key: str) -> str:
    value = summary.get(key)
    return f"{100 * value:6.2f}" if isinstance(value, (int, float)) else "   n/a"


def print_eval_table(reports: dict[str, dict], reference: bool = False, stream=None) -> None:
    """SR and SPL with 95% CIs, the L>=5 figures and ms/step of ``mvfm rl eval`` reports, one row per agent;
    ``reference`` adds the paper's Table I (AI2-THOR, not ProcRoom) for episodes of unseen test plans."""
    stream = stream or sys.stdout
    print(" agent               SR (%)  [95% CI]        SPL (%)  [95% CI]        SR L>=5   SPL L>=5   ms/step",
          file=stream)
    for name, rep in reports.items():
        o, long = rep["overall"], rep.get("at_least_min_steps", {})
        lo, hi = ci95(o, "success_rate")
        slo, shi = ci95(o, "spl")
        print(f" {name:18s} {_pct(o, 'success_rate')}  [{100 * lo:5.1f}, {100 * hi:5.1f}]   {_pct(o, 'spl')}  "
              f"[{100 * slo:5.1f}, {100 * shi:5.1f}]   {_pct(long, 'success_rate')}    {_pct(long, 'spl')}   "
              f"{rep.get('inference_time_ms_per_step', float('nan')):7.2f}", file=stream)
    if reference:
        rows = (table_i_row(m) for m in ("A3C", "SAVN", "MVFM (paper)"))
        cells = ", ".join(f"{r.method.removesuffix(' (paper)')} {r.success_rate_pct:.2f} / {r.spl_pct:.2f}" for r in rows)
        print(f" paper (AI2-THOR, not ProcRoom; Table I): {cells} (SR / SPL %)", file=stream)


def _record_settings(out: Path, pipeline: Pipeline) -> None:
    """Write the resolved pipeline to ``<out>/pipeline.yaml`` (what ``mvfm results`` shows beside its figures);
    a folder that ran other settings is refused, so that its stages are never mixed."""
    from omegaconf import OmegaConf

    from mvfm.files import atomic_write_text

    text = OmegaConf.to_yaml(OmegaConf.structured(pipeline))
    path = out / "pipeline.yaml"
    if path.is_file() and _comparable(path.read_text()) != _comparable(text):
        raise PipelineError(f"{out} holds a pipeline run with other settings ({path}): use another --out, or "
                            f"delete {out} to start again")
    if not path.is_file():
        atomic_write_text(path, text)


def _comparable(text: str) -> Any:
    """A recorded pipeline with its stages' override keys under their current names (a config key renamed since,
    such as ``trainer.max_updates`` -> ``trainer.max_steps``, is the same setting), for :func:`_record_settings`."""
    from omegaconf import OmegaConf

    from mvfm.perception.recipe import Recipe
    from mvfm.rl.config import FitConfig

    data = OmegaConf.to_container(OmegaConf.create(text))
    if not isinstance(data, dict):
        return data
    for stage, schema in (("pretrain", Recipe), ("fit", FitConfig)):
        section = data.get(stage)
        if isinstance(section, dict) and isinstance(section.get("overrides"), list):
            renamed = renamed_keys(schema)
            section["overrides"] = [rename_override(str(item), renamed, warn=False) for item in section["overrides"]]
    if isinstance(data.get("eval"), dict):  # recorded before the key existed: the trained agent sampled
        data["eval"].setdefault("action_choice", "sample")
    return data


def _state(out: Path) -> dict[str, Any]:
    path = out / "pipeline.json"
    if not path.is_file():
        return {}
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise PipelineError(f"{path} is unreadable ({exc}); delete it to run every stage again") from None
    if not isinstance(state, dict):
        raise PipelineError(f"{path} is not a JSON object; delete it to run every stage again")
    return state


def _mark(out: Path, state: dict[str, Any], stage: str, **info: Any) -> None:
    state[stage] = {"done": True, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **info}
    atomic_write_json(out / "pipeline.json", state, indent=1)


def _pretrain_runs(out: Path, target: str) -> list[Path]:
    return sorted(p.parent.parent for p in (out / "pretrain").glob(f"{target}-*/checkpoints/last.ckpt"))


def run_pipeline(pipeline: Pipeline, out: str | Path, stages: tuple[str, ...] = STAGES) -> dict[str, dict]:
    """Run (or resume) the pipeline's stages into ``out``; returns the evaluation reports by agent. A SIGTERM or
    SIGUSR1 to this process is sent on to the running stage, which checkpoints; that stage is not marked finished
    and :class:`StageStopped` is raised once it ended (running the pipeline again resumes it)."""
    with StageSignals() as signals:
        return _run_stages(pipeline, Path(out), stages, signals)


def _run_stages(pipeline: Pipeline, out: Path, stages: tuple[str, ...], signals: StageSignals) -> dict[str, dict]:
    out.mkdir(parents=True, exist_ok=True)
    _record_settings(out, pipeline)
    state = _state(out)
    uri = tracking_uri_in(out.resolve())
    timings: dict[str, float] = {}
    latest = out / "pretrain" / "latest.json"
    if "pretrain" in stages and pipeline.pretrain is not None and not state.get("pretrain", {}).get("done"):
        p = pipeline.pretrain
        t = time.perf_counter()
        cmd = ["pretrain", p.target, "--recipe", p.recipe, "--runs-dir", str(out), "--tracking-uri", uri, *p.overrides]
        resumed = bool(_pretrain_runs(out, p.target))
        if resumed:
            cmd += ["--resume"]
        run_cli(cmd, what="pretraining", signals=signals)
        timings["pretrain"] = time.perf_counter() - t
        _mark(out, state, "pretrain", latest=str(latest), seconds=round(timings["pretrain"]), resumed=resumed)
    run_dir = out / "rl" / pipeline.name
    if "fit" in stages and not state.get("fit", {}).get("done"):
        f = pipeline.fit
        t = time.perf_counter()
        resumed = (run_dir / "checkpoints" / "last.ckpt").is_file()
        if resumed:
            cmd = ["rl", "fit", "--resume", str(run_dir)]
        else:
            if pipeline.pretrain is not None:
                pretrained = ["--pretrained", str(latest)]
            else:
                pretrained = ["--pretrained", f.pretrained] if f.pretrained else []
            policy = ["--model", f.model] if f.model else ["--heads", f.heads]
            cmd = ["rl", "fit", *policy, "--config", f.config, *pretrained,
                   f"trainer.run_dir={out / 'rl'}", f"trainer.run_name={pipeline.name}", f"trainer.tracking_uri={uri}",
                   *f.overrides]
        run_cli(cmd, what="rl fit", signals=signals)
        timings["fit"] = time.perf_counter() - t
        _mark(out, state, "fit", run=str(run_dir), seconds=round(timings["fit"]), resumed=resumed)
    reports: dict[str, dict] = {}
    if "eval" in stages:
        e = pipeline.eval
        episodes = ["--episodes-file", e.episodes_file] if e.episodes_file else ["--split", e.split]
        if e.episodes is not None and not e.episodes_file:
            episodes += ["--episodes", str(e.episodes)]
        common = [*episodes, "--max-steps", str(e.max_steps), "--workers", str(e.workers), "--tracking-uri", uri,
                  "--quiet"]
        choice = ["--action-choice", e.action_choice] if e.action_choice != "sample" else []
        agents = [(pipeline.name, ["--checkpoint", str(run_dir), *choice]), *((a, ["--agent", a]) for a in e.agents)]
        t = time.perf_counter()
        evaluated = False
        for name, agent in agents:
            report = out / "eval" / f"{name}.json"
            if not report.is_file():
                run_cli(["rl", "eval", *agent, *common, "--out", str(report)], what=f"evaluation of {name}",
                        signals=signals)
                evaluated = True
            try:
                reports[name] = json.loads(report.read_text())
            except (OSError, ValueError) as exc:
                raise PipelineError(f"evaluation report {report} is unreadable ({exc}); delete it to evaluate "
                                    f"{name} again") from None
        timings["eval"] = time.perf_counter() - t
        if evaluated or not state.get("eval", {}).get("done"):  # a rerun that evaluated nothing keeps the record
            _mark(out, state, "eval", reports={n: str(out / "eval" / f"{n}.json") for n in reports},
                  seconds=round(timings["eval"]))
        where = e.episodes_file or f"{e.split} split"
        print(f"\n{pipeline.name}: {where}, {e.max_steps}-step limit")
        print_eval_table(reports, reference=not e.episodes_file and e.split == "test")
    return reports
