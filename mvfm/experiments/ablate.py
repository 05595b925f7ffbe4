"""``mvfm ablate``: models x seeds, one recipe and one env-step budget, under one MLflow experiment.

A sweep lives in ``<out>/<name>/``: ``sweep.json`` (what it compares: models, seeds, the config and its overrides,
the evaluation episodes; the MLflow parent run), and one folder per child ``<model>-s<seed>`` that is an ordinary
``mvfm rl fit`` run folder (checkpoints, csv learning curve, ``fit.log``) plus ``eval.json`` (``mvfm rl eval``'s
report) and ``status.json``. Each child is one MLflow run under the sweep's parent run (tag
``mlflow.parentRunId``): ``rl fit`` logs its resolved config, seed and learning curve into it
(``trainer.mlflow_run_id``), the sweep adds the git commit, the checkpoint list, the evaluation metrics and the
evaluation JSON. The reference agents (``random``, ``oracle``) are evaluated on the same episodes as children too.

Every stage runs the real CLI in a subprocess (what a user would type, and a crash stays in its child);
``jobs`` children run at once (``--jobs``: on a machine with 2 cores, 2 children of ``trainer.num_threads=1``
each), taken in the order of :meth:`SweepSpec.children`, and share the feature tables on disk (a table that two
children need at once is filled by one while the other waits on its lock). Started
again, a sweep skips finished children, resumes a child from its last checkpoint, and re-runs a missing
evaluation; a sweep name that exists with other settings is refused. With a launcher
(:mod:`mvfm.experiments.launchers`: ``--launcher ray`` or ``slurm``) the same children, each run by
:meth:`Sweep._child` as here, are Ray tasks or SLURM jobs instead of threads of the sweep's process.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shlex
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mvfm.checksums import sha256_file
from mvfm.config_files import shipped_file
from mvfm.console import duration
from mvfm.evaluation.episodes import evaluation_episodes
from mvfm.experiments.launchers import FAILED_MARKER, ChildOutcome, ChildTask, Launcher, child_name
from mvfm.files import RunDirLock, atomic_write_json, folder_name
from mvfm.perception.latest import resolve_pretrained
from mvfm.preemption import StageSignals, StageStopped
from mvfm.rl.config import FitConfig, flat_keys, load_config, to_dict
from mvfm.rl.presets import get_preset
from mvfm.tracking import check_tracking_uri, experiment_client

SWEEP_FORMAT = 1
REFERENCE_AGENTS = ("random", "oracle")
INFERENCE_STEPS = 30
"""Agent steps timed per child for Table I's inference time (the whole model: backbone, heads, policy)."""


@dataclass
class SweepSpec:
    """What a sweep compares; stored in ``sweep.json`` and compared when a sweep is started again."""

    name: str
    models: list[str]
    seeds: list[int]
    config: str | None = None
    config_sha256: str | None = None
    """sha256 of the config file's bytes: recorded, not compared (a comment or a rewrite of the file on its
    ``defaults`` changes it without changing the config)."""
    config_resolved_sha256: str | None = None
    """sha256 of the config as it loads (:func:`resolved_config_sha256`): compared when a sweep is started again."""
    pretrained: str | None = None
    overrides: list[str] = field(default_factory=list)
    episodes_file: str | None = None
    episodes_sha256: str | None = None
    split: str = "test"
    episodes: int | None = None
    eval_max_steps: int = 200
    """Evaluation step limit per episode (``mvfm.evaluation.runner.EVAL_MAX_STEPS``)."""
    offline_cache_dir: str | None = None
    references: list[str] = field(default_factory=lambda: list(REFERENCE_AGENTS))

    def children(self) -> list[tuple[str, int]]:
        """(model, seed) of every child, seed by seed (an interrupted sweep has every model at its first seeds);
        the reference agents right after the first seed (cheap, and the chance level is known early; the
        oracle once, it is deterministic)."""
        out: list[tuple[str, int]] = []
        for i, seed in enumerate(self.seeds):
            out.extend((m, seed) for m in self.models)
            out.extend((ref, seed) for ref in self.references if ref == "random" or i == 0)
        return out

    def comparable(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("name")
        return d

    def compared(self) -> dict[str, Any]:
        """The settings a sweep started again must share with its record (:meth:`comparable` but the file's hash)."""
        d = self.comparable()
        d.pop("config_sha256")
        return d


REWRITTEN_CONFIGS = {
    "e9e84424e3d0eaf9e01f2872af75408b231e67153290a05c689472f1c98c0256":
        "configs/compare.yaml as a hand copy of configs/cpu_nav.yaml, before it was composed on it",
}
"""sha256 of packaged config files that were rewritten without changing the config they load (tests/
test_config_files.py proves each equal): a sweep recorded with one of them and no resolved hash continues."""


def resolved_config_sha256(config: str | None) -> str | None:
    """sha256 of the keys of ``config`` (its ``defaults`` composed) that differ from :class:`FitConfig`'s defaults,
    as sorted JSON: equal for files that load to the same config, and unchanged when the schema gains a key or
    renames one (a renamed key is hashed under its first name, :attr:`FitConfig.renamed_keys`, so that sweeps
    recorded before the renaming continue)."""
    if config is None:
        return None
    first_name = {new: old for old, new in FitConfig.renamed_keys.items()}
    default = flat_keys(to_dict(FitConfig()))
    loaded = {first_name.get(k, k): v for k, v in flat_keys(to_dict(load_config(config))).items()
              if k not in default or default[k] != v}
    return hashlib.sha256(json.dumps(loaded, sort_keys=True, default=str).encode()).hexdigest()


def read_record(path: Path, what: str, fix: str) -> dict[str, Any]:
    """The JSON object in ``path``, or one ValueError that names the file, what it should be and ``fix``."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}), so no "
                         f"{what}: {fix}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} cannot be read as a {what} ({exc}): {fix}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds a JSON {type(data).__name__}, not the object of a {what}: {fix}")
    return data


def read_child_status(path: Path) -> dict[str, Any]:
    """A child's ``status.json`` (its MLflow run and stage), or one ValueError naming the file."""
    fix = (f"delete it to run child {path.parent.name} again (it resumes from its checkpoints, under a new MLflow "
           "run)")
    status = read_record(path, "child status", fix)
    if status.get("stage", "fit") not in ("fit", "eval", "finished") or not isinstance(status.get("run_id", ""), str):
        raise ValueError(f"{path} is not a child status (its stage must be fit, eval or finished and its run_id an "
                         f"MLflow run id; got {status.get('stage')!r}, {status.get('run_id')!r}): {fix}")
    return status


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.TimeoutExpired):
        return ""


def validate_spec(spec: SweepSpec) -> None:
    """Every model and reference named exists, seeds are unique, the files exist: before anything is started."""
    folder_name(spec.name, "--name", "pass --runs-dir DIR (sweeps in DIR/ablate)")
    if not spec.models:
        raise ValueError("--models is empty: name at least one model (`mvfm models list`)")
    if len(set(spec.models)) != len(spec.models) or len(set(spec.seeds)) != len(spec.seeds):
        raise ValueError(f"--models and --seeds must not repeat (got {spec.models}, {spec.seeds})")
    if not spec.seeds:
        raise ValueError("--seeds is empty: give at least one seed, e.g. --seeds 0,1,2")
    for m in spec.models:
        get_preset(m)
    bad = [r for r in spec.references if r not in REFERENCE_AGENTS]
    if bad:
        raise ValueError(f"--references: unknown agent {bad[0]!r}; choose from {', '.join(REFERENCE_AGENTS)}")
    for label, path in (("--config", spec.config), ("--episodes-file", spec.episodes_file)):
        if path is not None and not os.path.isfile(path):
            raise FileNotFoundError(f"{label} {path} does not exist, as a path or as a packaged name (configs/<file>, "
                                    "e.g. configs/compare.yaml); pass a file that does")
    if spec.eval_max_steps < 1:
        raise ValueError(f"--eval-max-steps must be >= 1, got {spec.eval_max_steps}")
    # the config and overrides must load for every model, or the sweep would fail hours in
    for m in spec.models:
        load_config(spec.config, [*get_preset(m).config_overrides(), *spec.overrides])


class SweepProgress:
    """Which child of the sweep runs (child k of N) and the sweep's ETA.

    The ETA schedules what is left the way the sweep runs it: children in order, ``jobs`` at a time, each stage
    (fit, eval) taking the mean time of that stage in the children that ran it, in this invocation or an earlier one
    (``status.json``'s ``fit_s`` and ``eval_s``; a fit resumed from a checkpoint does not count, it ran only its
    remainder); a running stage needs that mean less the time it has run. Unknown until each stage that is left has
    run once."""

    def __init__(self, children: list[tuple[str, list[str]]], jobs: int, clock=time.monotonic,
                 stage_s: dict[str, list[float]] | None = None) -> None:
        self.total = len(children)
        self.jobs = jobs
        self.clock = clock
        self.index = {name: i + 1 for i, (name, _) in enumerate(children)}
        self.left = {name: list(stages) for name, stages in children if stages}
        """Stages still to run of each unfinished child, in sweep order."""
        self.stage_s = {"fit": [], "eval": [], **(stage_s or {})}
        self.running: dict[str, float] = {}
        """Child -> when its current stage (``left[child][0]``) started."""
        self.done = self.total - len(self.left)

    def child(self, name: str) -> str:
        return f"child {self.index[name]}/{self.total}"

    def stage_started(self, name: str) -> None:
        self.running[name] = self.clock()

    def stage_done(self, name: str, stage: str, timed: bool = True) -> float:
        """End ``name``'s current stage; ``timed``: its time counts in the stage's mean. Returns its seconds."""
        seconds = self.clock() - self.running.pop(name)
        self.left[name].remove(stage)
        if timed:
            self.stage_s[stage].append(seconds)
        return seconds

    def child_done(self, name: str) -> None:
        if self.left.pop(name, None) is not None:
            self.done += 1

    def eta_s(self) -> float | None:
        """Seconds until every child has finished, or None while a stage that is left has never run."""
        mean = {stage: sum(times) / len(times) for stage, times in self.stage_s.items() if times}
        if any(stage not in mean for stages in self.left.values() for stage in stages):
            return None
        now = self.clock()
        free_at = [0.0] * self.jobs  # seconds from now when each slot takes its next child
        running = [n for n in self.left if n in self.running]
        for slot, name in enumerate(running[: self.jobs]):
            first, *rest = self.left[name]
            free_at[slot] = max(0.0, mean[first] - (now - self.running[name])) + sum(mean[s] for s in rest)
        for name in self.left:
            if name not in self.running:
                slot = free_at.index(min(free_at))
                free_at[slot] += sum(mean[s] for s in self.left[name])
        return max(free_at)

    def summary(self) -> str:
        """``3/7 children done, ETA 1h20m`` (``ETA -`` while unknown)."""
        eta = self.eta_s()
        return f"{self.done}/{self.total} children done, ETA {'-' if eta is None else duration(eta)}"


class Sweep:
    """A sweep folder and its MLflow experiment (``run`` does the work; safe to call again after a kill)."""

    def __init__(self, spec: SweepSpec, out_dir: str, tracking_uri: str, experiment: str | None = None,
                 python: str | None = None, log=print, jobs: int = 1, clock=time.monotonic,
                 launcher: Launcher | None = None) -> None:
        if jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {jobs}")
        self.spec = spec
        self.jobs = jobs
        """Children at once in this process (``launcher`` None)."""
        self.launcher = launcher
        """Where the children run: None, in this process (``jobs`` threads); else Ray tasks or SLURM jobs."""
        self._lock = threading.RLock()
        """Held for everything but the subprocess stages: the MLflow client, status files, in-process timing."""
        self.dir = Path(out_dir) / spec.name
        self.tracking_uri = tracking_uri
        self.experiment = experiment or f"ablate-{spec.name}"
        self.python = python
        """The interpreter of the stages' ``python -m mvfm.cli``; None: the one running the child."""
        self.log = log
        self.clock = clock
        self._client = None
        self.progress: SweepProgress | None = None
        """Child k of N and the ETA of the sweep :meth:`run` runs."""
        self._signals: StageSignals | None = None
        """Sends a SIGTERM or SIGUSR1 to this process on to the running stages (children run in this process)."""

    def __getstate__(self) -> dict[str, Any]:
        """The sweep as a launcher's worker gets it: its settings, without this process's MLflow client, lock,
        progress or launcher."""
        return {**self.__dict__, "_lock": None, "_client": None, "progress": None, "launcher": None,
                "_signals": None}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.RLock()

    # -- MLflow ----------------------------------------------------------------------------------
    @property
    def client(self):
        if self._client is None:
            self._experiment_id()
        return self._client

    def _experiment_id(self) -> str:
        """The sweep's experiment, created if missing (artifacts inside the sweep folder for a local store), and
        the client, both opened under the store's lock (``mvfm.tracking.experiment_client``)."""
        location = None
        if self.tracking_uri.startswith(("sqlite:///", "file:")):  # artifacts inside the sweep folder
            location = (self.dir.resolve() / "mlartifacts").as_uri()
        self._client, exp_id = experiment_client(self.tracking_uri, self.experiment, location)
        return exp_id

    # -- the sweep -------------------------------------------------------------------------------
    def _state(self) -> dict[str, Any]:
        path = self.dir / "sweep.json"
        if path.is_file():
            state = self._stored_state(path)
            stored = self._with_resolved_config(state["spec"])
            mine = self.spec.compared()
            diff = [k for k in mine if stored.get(k) != mine[k]]
            if diff:
                raise ValueError(f"sweep {self.spec.name!r} in {self.dir} was started with other settings "
                                 f"({', '.join(f'{k}: {stored.get(k)!r} there, {mine[k]!r} now' for k in diff[:3])}); "
                                 "start it again with the same settings to continue it, or pick a new --name")
            if state.get("tracking_uri") != self.tracking_uri:
                raise ValueError(f"sweep {self.spec.name!r} logs to {state.get('tracking_uri')}, not "
                                 f"{self.tracking_uri}: pass --tracking-uri {state.get('tracking_uri')}")
            self._check_parent(path, state)
            return state
        self.dir.mkdir(parents=True, exist_ok=True)
        exp_id = self._experiment_id()
        from mvfm.perception.inference import cpu_model_name

        parent = self.client.create_run(exp_id, run_name=self.spec.name, tags={
            "mvfm.sweep": self.spec.name, "mvfm.role": "parent", "mvfm.git_commit": _git_commit(),
            "mvfm.cpu": cpu_model_name()})
        for key, value in {"models": ",".join(self.spec.models), "seeds": ",".join(map(str, self.spec.seeds)),
                           "config": self.spec.config or "", "overrides": " ".join(self.spec.overrides)[:500],
                           "pretrained": self.spec.pretrained or "",
                           "episodes_file": self.spec.episodes_file or "",
                           "eval_max_steps": self.spec.eval_max_steps}.items():
            self.client.log_param(parent.info.run_id, key, str(value))
        state = {"format": SWEEP_FORMAT, "spec": self.spec.comparable(), "name": self.spec.name,
                 "experiment": self.experiment, "experiment_id": exp_id, "tracking_uri": self.tracking_uri,
                 "parent_run_id": parent.info.run_id, "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        atomic_write_json(self.dir / "sweep.json", state)
        return state

    def _with_resolved_config(self, stored: dict[str, Any]) -> dict[str, Any]:
        """A record written before sweeps compared the resolved config holds only the config file's sha256: the
        same file, or a packaged file rewritten without changing its config (:data:`REWRITTEN_CONFIGS`), counts
        as this config; any other is refused by the comparison, naming the file's hashes."""
        if "config_resolved_sha256" in stored or stored.get("config") != self.spec.config:
            return stored
        old = stored.get("config_sha256")
        if old is not None and old in REWRITTEN_CONFIGS:
            warnings.warn(f"sweep {self.spec.name!r}: its record names {REWRITTEN_CONFIGS[old]} (sha256 {old[:12]}), "
                          f"which loads to the same config as {self.spec.config} now; continuing", stacklevel=2)
        elif old != self.spec.config_sha256:
            return {**stored, "config_resolved_sha256": f"unknown (file sha256 {old})"}
        return {**stored, "config_resolved_sha256": self.spec.config_resolved_sha256}

    def _stored_state(self, path: Path) -> dict[str, Any]:
        """``sweep.json``, checked to be the record of this sweep (its name and MLflow experiment)."""
        fix = (f"it is the record this sweep folder keeps; restore it, or start the sweep under a new --name (a fresh "
               f"folder under {self.dir.parent})")
        state = read_record(path, "sweep record", fix)
        fields = {"spec": dict, "name": str, "experiment": str, "experiment_id": str, "parent_run_id": str}
        bad = [k for k, kind in fields.items() if not isinstance(state.get(k), kind)]
        if bad:
            raise ValueError(f"{path} is not a sweep record (its {', '.join(bad)} missing or of the wrong type): {fix}")
        if state["name"] != self.spec.name:
            raise ValueError(f"{path} is the record of sweep {state['name']!r} (MLflow experiment "
                             f"{state['experiment']!r}), not of sweep {self.spec.name!r}: a sweep folder keeps its own "
                             f"sweep's record (was this one copied from another?); remove it to start sweep "
                             f"{self.spec.name!r} afresh, or continue {state['name']!r} with --name {state['name']} in "
                             f"its own folder")
        if state["experiment"] != self.experiment:
            raise ValueError(f"sweep {self.spec.name!r} in {self.dir} logs to MLflow experiment "
                             f"{state['experiment']!r}, not {self.experiment!r} (its record {path}): pass --experiment "
                             f"{state['experiment']} to continue it, or start this one under a new --name")
        return state

    def _check_parent(self, path: Path, state: dict[str, Any]) -> None:
        """The parent run ``sweep.json`` names is this sweep's, in this sweep's experiment of the store."""
        from mlflow.exceptions import MlflowException

        exp_id = self._experiment_id()
        try:
            parent = self.client.get_run(state["parent_run_id"])
        except MlflowException:
            parent = None
        tags = parent.data.tags if parent is not None else {}
        if (parent is None or state["experiment_id"] != exp_id or parent.info.experiment_id != exp_id
                or tags.get("mvfm.sweep") != self.spec.name or tags.get("mvfm.role") != "parent"):
            raise ValueError(f"{path} names parent run {state['parent_run_id']} (experiment {state['experiment_id']}), "
                             f"which is not the parent run of sweep {self.spec.name!r} in experiment "
                             f"{self.experiment!r} ({exp_id}) of {self.tracking_uri}: the record belongs to another "
                             f"sweep or store; remove it to start sweep {self.spec.name!r} afresh, or pass the "
                             f"--tracking-uri it was started with")

    def run(self) -> dict[str, Any]:
        """Run (or continue) every child, ``jobs`` at a time in the order of :meth:`SweepSpec.children` (or every
        unfinished child through the launcher, which places them); returns {child name: its status}. After a child
        fails no new child starts; the running ones finish, then the first error is raised (starting the sweep
        again continues it). The sweep folder is locked while it runs (:class:`mvfm.files.RunDirLock`): a second
        ``mvfm ablate`` of the same sweep fails at once."""
        check_tracking_uri(self.tracking_uri)  # before the sweep folder is made
        if self.launcher is not None:
            self.launcher.check()  # its package and engine, too
        with RunDirLock(self.dir, "sweep folder"):
            return self._run()

    def _run(self) -> dict[str, Any]:
        state = self._state()
        parent = state["parent_run_id"]
        self.client.update_run(parent, status="RUNNING")
        children = self.spec.children()
        self.progress = self._progress(children)
        (self.dir / FAILED_MARKER).unlink(missing_ok=True)
        statuses: dict[str, Any] = {}
        errors: list[BaseException] = []
        if self.launcher is None:
            self._run_here(state, children, statuses, errors)
        else:
            self._launch(self.launcher, state, children, statuses, errors)
        if errors:
            if isinstance(errors[0], StageStopped):
                self.client.set_terminated(parent, "KILLED")
                self.log(f"sweep {self.spec.name}: stopped by {errors[0].signal_name}; the running children wrote "
                         f"their checkpoints and are not marked finished: start the same `mvfm ablate` again to "
                         f"continue")
            raise errors[0]
        statuses = {child_name(m, s): statuses[child_name(m, s)] for m, s in children}
        self.client.set_terminated(parent, "FINISHED")
        self.log(f"sweep {self.spec.name}: {len(statuses)} runs finished under MLflow experiment "
                 f"{self.experiment!r} (parent run {parent}); `mvfm report {self.experiment} --tracking-uri "
                 f"{self.tracking_uri}` writes Table I and the figures")
        return statuses

    def _run_here(self, state: dict[str, Any], children: list[tuple[str, int]], statuses: dict[str, Any],
                  errors: list[BaseException]) -> None:
        """The children in this process, ``jobs`` threads each taking the next child in sweep order."""
        task = ChildTask(self, state, remote=False)
        pending = list(children)

        def worker() -> None:
            while True:
                with self._lock:
                    if errors or not pending:
                        return
                    model, seed = pending.pop(0)
                outcome = task(model, seed)
                with self._lock:
                    if outcome.error is not None:  # re-raised by run, after the running children end
                        errors.append(outcome.error)
                        return
                    if outcome.status is not None:
                        statuses[outcome.name] = outcome.status

        with StageSignals() as self._signals:
            if self.jobs == 1:
                worker()
            else:
                threads = [threading.Thread(target=worker, name=f"ablate-{i}", daemon=True) for i in range(self.jobs)]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
        self._signals = None

    def _launch(self, launcher: Launcher, state: dict[str, Any], children: list[tuple[str, int]],
                statuses: dict[str, Any], errors: list[BaseException]) -> None:
        """The unfinished children through ``launcher``; this process skips the finished ones, then reports each
        child that ends and the sweep's progress."""
        progress = self.progress
        assert progress is not None
        todo = []
        for model, seed in children:
            name = child_name(model, seed)
            path = self.dir / name / "status.json"
            status = read_child_status(path) if path.is_file() else {}
            if status.get("stage") == "finished":
                statuses[name] = status
                self.log(f"[{name}] {progress.child(name)} finished before: skipped")
            else:
                todo.append((model, seed))
        if not todo:
            return
        progress.jobs = launcher.parallelism(len(todo))
        self.log(f"sweep {self.spec.name}: {len(todo)} children through --launcher {launcher.name}")

        def on_outcome(outcome: ChildOutcome) -> None:
            if outcome.error is not None:
                errors.append(outcome.error)
                self.log(f"[{outcome.name}] {progress.child(outcome.name)} failed: {outcome.error}")
                return
            if outcome.status is None:  # not started: a child had failed
                return
            statuses[outcome.name] = outcome.status
            for stage in ("fit", "eval"):
                if isinstance(outcome.status.get(f"{stage}_s"), (int, float)):
                    progress.stage_s[stage].append(float(outcome.status[f"{stage}_s"]))
            progress.child_done(outcome.name)
            self.log(f"[{outcome.name}] {progress.child(outcome.name)} finished; sweep {self.spec.name}: "
                     f"{progress.summary()}")

        launcher.run(ChildTask(self, state, remote=True), todo, on_outcome, self.dir, self.log)

    def _progress(self, children: list[tuple[str, int]]) -> SweepProgress:
        """The progress of a sweep that starts now: the stages left of each child and the stage times its finished
        children took, from their ``status.json``."""
        left: list[tuple[str, list[str]]] = []
        stage_s: dict[str, list[float]] = {"fit": [], "eval": []}
        for model, seed in children:
            name = child_name(model, seed)
            path = self.dir / name / "status.json"
            status = read_child_status(path) if path.is_file() else {}
            for stage in stage_s:
                if isinstance(status.get(f"{stage}_s"), (int, float)):
                    stage_s[stage].append(float(status[f"{stage}_s"]))
            if status.get("stage") == "finished":
                left.append((name, []))
            elif model in REFERENCE_AGENTS or status.get("stage") == "eval":
                left.append((name, ["eval"]))
            else:
                left.append((name, ["fit", "eval"]))
        return SweepProgress(left, self.jobs, self.clock, stage_s)

    def retime(self) -> dict[str, float]:
        """Measure Table I's inference time of every finished trained child again and log it in place of the first
        measurement (eval.json's metadata, its MLflow artifact and ``eval/inference_ms_per_step``). Run it with
        nothing else on the machine: the times a sweep measures share the cores with the children still running
        (``--jobs``). Returns {child name: ms per step}."""
        if not (self.dir / "sweep.json").is_file():
            raise FileNotFoundError(f"no sweep {self.spec.name!r} in {self.dir.parent} to time: run `mvfm ablate` "
                                    "with these arguments (without --retime-inference) first")

        check_tracking_uri(self.tracking_uri)
        with RunDirLock(self.dir, "sweep folder"):
            return self._retime()

    def _retime(self) -> dict[str, float]:
        state = self._state()
        out: dict[str, float] = {}
        for model, seed in self.spec.children():
            name = child_name(model, seed)
            folder = self.dir / name
            status_path = folder / "status.json"
            if model in REFERENCE_AGENTS or not status_path.is_file():
                continue
            status = read_child_status(status_path)
            if status.get("stage") != "finished":
                continue
            ms = self._inference_ms(folder)
            report = json.loads((folder / "eval.json").read_text())
            report.setdefault("metadata", {})["inference_ms_per_step"] = ms
            atomic_write_json(folder / "eval.json", report)
            self.client.log_metric(status["run_id"], "eval/inference_ms_per_step", ms)
            self.client.log_artifact(status["run_id"], str(folder / "eval.json"), "eval")
            out[name] = ms
            self.log(f"[{name}] inference {ms:.1f} ms/step")
        if not out:
            self.log(f"sweep {state['name']}: no finished trained run to time")
        return out

    def _child(self, state: dict[str, Any], model: str, seed: int, summary: bool = True) -> dict[str, Any]:
        """One child's stages; only the subprocesses (fit, eval) run outside the sweep's lock. ``summary``: its last
        line has the sweep's progress (False where a launcher's worker runs it: the sweep process reports that)."""
        name = child_name(model, seed)
        folder = self.dir / name
        status_path = folder / "status.json"
        reference = model in REFERENCE_AGENTS
        with self._lock:
            folder.mkdir(parents=True, exist_ok=True)
            status = read_child_status(status_path) if status_path.is_file() else {}
            progress = self.progress or self._progress(self.spec.children())
            child = progress.child(name)
            if status.get("stage") == "finished":
                progress.child_done(name)
                self.log(f"[{name}] {child} finished before: skipped")
                return status
            if "run_id" not in status:
                run = self.client.create_run(state["experiment_id"], run_name=name, tags={
                    "mlflow.parentRunId": state["parent_run_id"], "mvfm.sweep": self.spec.name,
                    "mvfm.role": "child", "mvfm.model": model, "mvfm.seed": str(seed),
                    "mvfm.git_commit": _git_commit(), "mvfm.run_dir": str(folder.resolve())})
                status = {"run_id": run.info.run_id, "model": model, "seed": seed,
                          "stage": "eval" if reference else "fit"}
                atomic_write_json(status_path, status)
            run_id = status["run_id"]
            if reference and status["stage"] == "fit":  # nothing to train
                status["stage"] = "eval"
            self.client.update_run(run_id, status="RUNNING")
            self.log(f"[{name}] {child}: {'fit and eval' if status['stage'] == 'fit' else 'eval'}")
        if status["stage"] == "fit":
            resumed = any((folder / "checkpoints").glob("*.ckpt"))
            with self._lock:
                progress.stage_started(name)
            self._fit(name, model, seed, folder, run_id)
            with self._lock:
                seconds = progress.stage_done(name, "fit", timed=not resumed)
                if not resumed:  # a resumed fit ran only its remainder: not a fit's time
                    status["fit_s"] = round(seconds, 1)
                status["stage"] = "eval"
                atomic_write_json(status_path, status)
        if status["stage"] == "eval":
            with self._lock:
                progress.stage_started(name)
            report = self._eval(name, model, seed, folder)
            with self._lock:
                self._log_eval(run_id, folder, report, reference)
                status["eval_s"] = round(progress.stage_done(name, "eval"), 1)
                status["stage"] = "finished"
                status["eval"] = str(folder / "eval.json")
                atomic_write_json(status_path, status)
        with self._lock:
            self.client.set_tag(run_id, "mvfm.status", "finished")
            self.client.set_terminated(run_id, "FINISHED")
            progress.child_done(name)
            self.log(f"[{name}] {child} finished" + (f"; sweep {self.spec.name}: {progress.summary()}" if summary
                                                     else ""))
        return status

    def _command(self, args: list[str], log_path: Path, name: str, what: str) -> None:
        line = "mvfm " + " ".join(shlex.quote(a) for a in args)
        self.log(f"[{name}] {what}: {line}  (log: {log_path})")
        t0 = time.perf_counter()
        with open(log_path, "a") as logf:
            logf.write(f"\n$ {line}\n")
            logf.flush()
            code = (self._signals or StageSignals()).run(
                [self.python or sys.executable, "-m", "mvfm.cli", *args], what=f"[{name}] {what}", stdout=logf,
                stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        if code != 0:
            tail = "".join(open(log_path).readlines()[-5:]).strip()
            raise RuntimeError(f"[{name}] {what} failed (exit {code}); see {log_path}; its last lines:\n"
                               f"{tail}\nstart the same `mvfm ablate` again to continue after fixing it")
        self.log(f"[{name}] {what} done in {time.perf_counter() - t0:.0f} s")

    def _fit(self, name: str, model: str, seed: int, folder: Path, run_id: str) -> None:
        args = ["rl", "fit", "--model", model]
        if self.spec.config:
            args += ["--config", self.spec.config]
        if self.spec.pretrained:
            args += ["--pretrained", self.spec.pretrained]
        args += [*self.spec.overrides, f"trainer.seed={seed}", f"trainer.run_dir={self.dir}", f"trainer.run_name={name}",
                 f"trainer.tracking_uri={self.tracking_uri}", f"trainer.mlflow_run_id={run_id}",
                 "trainer.progress_bar=false"]
        if any((folder / "checkpoints").glob("*.ckpt")):
            args += ["--resume", str(folder)]
        self._command(args, folder / "fit.log", name, "fit")

    def _eval(self, name: str, model: str, seed: int, folder: Path) -> dict[str, Any]:
        spec = self.spec
        args = ["rl", "eval"]
        if model in REFERENCE_AGENTS:
            args += ["--agent", model, "--seed", str(seed)]
            frame = self._frame_size()
            if frame:
                args += ["--frame-size-px", str(frame)]
        else:
            args += ["--checkpoint", str(folder / "checkpoints" / "last.ckpt"), "--seed", str(seed)]
        if spec.episodes_file:
            args += ["--episodes-file", spec.episodes_file]
        else:
            args += ["--split", spec.split]
        if spec.episodes:
            args += ["--episodes", str(spec.episodes)]
        if spec.offline_cache_dir:
            args += ["--offline-cache-dir", spec.offline_cache_dir]
        threads = self._eval_threads(model)
        if threads:
            args += ["--num-threads", str(threads)]
        args += ["--max-steps", str(spec.eval_max_steps), "--tracking-uri", "none", "--quiet",
                 "--out", str(folder / "eval.json")]
        self._command(args, folder / "eval.log", name, "eval")
        report = json.loads((folder / "eval.json").read_text())
        if model not in REFERENCE_AGENTS:
            with self._lock:  # in this process (a GL context and torch): one at a time
                report.setdefault("metadata", {})["inference_ms_per_step"] = self._inference_ms(folder)
            atomic_write_json(folder / "eval.json", report)
        return report

    def _child_config(self, model: str):
        """The config ``model``'s child trains with (a reference agent: the first model's)."""
        preset = get_preset(self.spec.models[0] if model in REFERENCE_AGENTS else model)
        return load_config(self.spec.config, [*preset.config_overrides(), *self.spec.overrides])

    def _frame_size(self) -> int | None:
        return self._child_config(self.spec.models[0]).env.frame_size_px

    def _eval_threads(self, model: str) -> int | None:
        """The intra-op threads a child's evaluation runs with: its fit's ``trainer.num_threads`` (None: torch's
        default), so that ``--jobs`` children evaluating beside training ones keep to the cores they were given."""
        return self._child_config(model).trainer.num_threads

    def _inference_ms(self, folder: Path) -> float:
        """Median wall time of one ``act`` of the whole model (backbone, heads, policy, inner step) on real frames,
        one torch thread."""
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # as the children train (trainer.num_threads) and `rl eval` workers act: one thread
        try:
            return self._time_agent(folder)
        finally:
            torch.set_num_threads(threads)

    def _time_agent(self, folder: Path) -> float:
        import numpy as np

        from mvfm.evaluation.runner import eval_env_factory
        from mvfm.rl.agent import load_agent

        agent = load_agent(str(folder / "checkpoints" / "last.ckpt"))
        episodes = evaluation_episodes("procroom", self.spec.split, None, episodes_file=self.spec.episodes_file)
        env = eval_env_factory("procroom", split=self.spec.split, max_steps=INFERENCE_STEPS,
                               frame_size_px=agent.frame_size_px, modalities=None,
                               options=agent.env_options or None)()
        times = []
        try:
            obs, info = env.reset(seed=episodes[0].seed, options=episodes[0].options)
            agent.reset(obs, info)
            for _ in range(INFERENCE_STEPS):
                t0 = time.perf_counter()
                action = agent.act(obs, info)
                times.append(1000 * (time.perf_counter() - t0))
                obs, _, term, trunc, info = env.step(action)
                if term or trunc:
                    obs, info = env.reset(seed=episodes[0].seed, options=episodes[0].options)
                    agent.reset(obs, info)
        finally:
            env.close()
        return float(np.median(times[3:]))  # the first steps warm up allocators and caches

    def _log_eval(self, run_id: str, folder: Path, report: dict[str, Any], reference: bool) -> None:
        metrics = {}
        for group, key in (("overall", "all"), ("at_least_min_steps", "l5")):
            summary = report.get(group) or {}
            for name in ("success_rate", "spl"):
                value = summary.get(name)
                if isinstance(value, (int, float)) and math.isfinite(value):
                    metrics[f"eval/{key}/{name}"] = float(value)
        ms = report.get("metadata", {}).get("inference_ms_per_step")
        if ms is not None:
            metrics["eval/inference_ms_per_step"] = float(ms)
        for key, value in metrics.items():
            self.client.log_metric(run_id, key, value)
        self.client.log_artifact(run_id, str(folder / "eval.json"), "eval")
        if not reference:
            ckpts = sorted(str(p) for p in (folder / "checkpoints").glob("*.ckpt"))
            listing = folder / "checkpoints.json"
            atomic_write_json(listing, {"checkpoints": ckpts, "last": str(folder / "checkpoints" / "last.ckpt")})
            self.client.log_artifact(run_id, str(listing))
            self.client.set_tag(run_id, "mvfm.checkpoint", str((folder / "checkpoints" / "last.ckpt").resolve()))


def spec_from_args(args) -> SweepSpec:
    """The sweep of ``mvfm ablate``'s arguments (validated)."""
    def names(value: str) -> list[str]:
        return [v.strip() for v in value.split(",") if v.strip()]

    try:
        seeds = [int(s) for s in names(args.seeds)]
    except ValueError:
        raise ValueError(f"--seeds must be comma-separated integers, e.g. 0,1,2 (got {args.seeds!r})") from None

    config = shipped_file(args.config) if args.config else None  # configs/compare.yaml from a wheel too
    episodes_file = shipped_file(args.episodes_file) if args.episodes_file else None
    pretrained = None
    if args.pretrained:
        pretrained = resolve_pretrained(args.pretrained)
    spec = SweepSpec(
        name=args.name, models=names(args.models), seeds=seeds, config=config,
        config_sha256=sha256_file(config) if config and os.path.isfile(config) else None,
        config_resolved_sha256=resolved_config_sha256(config) if config and os.path.isfile(config) else None,
        pretrained=pretrained, overrides=list(args.overrides), episodes_file=episodes_file,
        episodes_sha256=sha256_file(episodes_file) if episodes_file and os.path.isfile(episodes_file) else None,
        split=args.split,
        episodes=args.episodes, eval_max_steps=args.eval_max_steps, offline_cache_dir=args.offline_cache_dir,
        references=names(args.references) if args.references.lower() != "none" else [],
    )
    validate_spec(spec)
    return spec
