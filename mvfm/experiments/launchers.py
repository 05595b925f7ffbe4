"""Where the children of an ``mvfm ablate`` sweep run: Ray tasks (``--launcher ray``) or SLURM jobs through submitit
(``--launcher slurm``); ``--launcher local`` runs them in the sweep's own process (:meth:`Sweep.run`).

A launcher only places children: each runs :class:`ChildTask`, the sweep's own child (``Sweep._child``: its
``status.json``, its MLflow child run, the ``mvfm rl fit`` and ``mvfm rl eval`` subprocesses, resume from its
checkpoints), in the sweep's working directory on a filesystem the sweep and the workers share. How many run at
once and where is the engine's: Ray schedules each child as a task needing ``cpus_per_child`` CPUs, SLURM runs the
children as one job array. The sweep process waits for the children and reports as ``local`` does.
"""

from __future__ import annotations

import importlib
import logging
import os
import pickle
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from mvfm.experiments.ablate import Sweep

LAUNCHERS = ("local", "ray", "slurm")
CLUSTER_INSTALL = "pip install 'mvfm[cluster]'"
FAILED_MARKER = "failed"
"""A file in the sweep folder written by the first child that fails: children that start after it do not run (as
with ``local``, no new child starts after a failure). The sweep removes it when it starts."""


def child_name(model: str, seed: int) -> str:
    """The name of a sweep's child: its folder under the sweep and its MLflow child run."""
    return f"{model}-s{seed}"


def require(module: str, launcher: str) -> ModuleType:
    """``module`` imported, or one RuntimeError naming the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise RuntimeError(f"--launcher {launcher} needs the {module} package, which is not installed: "
                           f"{CLUSTER_INSTALL}") from None


@dataclass
class ChildOutcome:
    """What one child's task hands back: its status once finished, or its error, or neither (not started: another
    child had failed)."""

    name: str
    status: dict[str, Any] | None = None
    error: BaseException | None = None


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling (the trip back to the sweep process), else a RuntimeError of its message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 -- any exception that cannot make the trip is sent as its message
        return RuntimeError(f"{type(exc).__name__}: {exc}")


class ChildTask:
    """One child of a sweep, run where a launcher places it (pickled with the sweep: its settings, not its MLflow
    client or lock). Returns a :class:`ChildOutcome`: a failing child does not raise, so that the engine's own
    failures (a worker lost, a job killed by SLURM) stay apart from the child's."""

    def __init__(self, sweep: Sweep, state: dict[str, Any], remote: bool) -> None:
        self.sweep = sweep
        self.state = state
        self.remote = remote
        self.cwd = os.getcwd()
        """The sweep's working directory: relative paths (--out, a sqlite tracking URI, config files) mean the same
        in a worker."""

    def __call__(self, model: str, seed: int) -> ChildOutcome:
        name = child_name(model, seed)
        if self.remote:
            try:
                os.chdir(self.cwd)
            except OSError as exc:
                import socket

                return ChildOutcome(name, error=RuntimeError(
                    f"[{name}] the sweep's working directory {self.cwd} is not there on {socket.gethostname()} "
                    f"({exc.strerror}): the sweep and its workers need a filesystem they share, at the same path"))
        failed = self.sweep.dir / FAILED_MARKER
        if failed.exists():
            return ChildOutcome(name)
        try:
            return ChildOutcome(name, status=self.sweep._child(self.state, model, seed, summary=not self.remote))
        except BaseException as exc:  # noqa: BLE001 -- handed back to the sweep process, which raises it
            try:
                failed.write_text(f"{name}: {exc}\n")
            except OSError:
                pass
            return ChildOutcome(name, error=_portable(exc) if self.remote else exc)


class Launcher(Protocol):
    """Runs the tasks of children elsewhere than the sweep's process and hands each outcome back as it comes."""

    name: str

    def check(self) -> None:
        """Its package and engine are there (one error line with the fix otherwise), before the sweep starts."""

    def parallelism(self, children: int) -> int:
        """How many children may run at once (the sweep's ETA schedules that many)."""

    def run(self, task: Callable[[str, int], ChildOutcome], children: Sequence[tuple[str, int]],
            on_outcome: Callable[[ChildOutcome], None], work_dir: Path, log: Callable[[str], Any]) -> None:
        """Run ``task(model, seed)`` for every child and call ``on_outcome`` with each outcome as it comes;
        ``work_dir`` is the sweep's folder for the engine's own files."""


@dataclass
class RayOptions:
    """``--launcher ray``: the cluster and what each child asks of it."""

    address: str | None = None
    """The Ray cluster to run on (``ray.init(address=...)``: ``auto``, ``HOST:PORT``, ``ray://HOST:10001``); None
    starts a Ray instance on this machine for the sweep (its node on 127.0.0.1) and stops it at the end."""
    cpus_per_child: float = 1.0
    """CPUs Ray reserves for each child (``num_cpus`` of its task): match trainer.num_threads (and rl.num_envs for
    subprocess envs)."""
    max_children: int | None = None
    """At most this many children submitted at once (``--jobs``); None: as many as the cluster's CPUs take."""


class RayLauncher:
    """Each child is one Ray task (``num_cpus=cpus_per_child``), all submitted up front unless ``max_children``
    caps those in flight; Ray places and queues them by resources."""

    name = "ray"

    def __init__(self, options: RayOptions) -> None:
        self.options = options

    def check(self) -> None:
        require("ray", self.name)
        if self.options.cpus_per_child <= 0:
            raise ValueError(f"--cpus-per-child must be > 0, got {self.options.cpus_per_child}")

    def parallelism(self, children: int) -> int:
        return max(1, min(children, self.options.max_children or children))

    def _connect(self, ray: Any) -> bool:
        """Joins (or starts) a cluster unless this process is already connected; True if it connected here."""
        if ray.is_initialized():
            return False
        if self.options.address:
            ray.init(address=self.options.address, logging_level=logging.WARNING)
        else:
            ray.init(address="local", include_dashboard=False, _node_ip_address="127.0.0.1",
                     logging_level=logging.WARNING)
        return True

    def run(self, task: Callable[[str, int], ChildOutcome], children: Sequence[tuple[str, int]],
            on_outcome: Callable[[ChildOutcome], None], work_dir: Path, log: Callable[[str], Any]) -> None:
        ray = require("ray", self.name)
        connected = self._connect(ray)
        try:
            remote = ray.remote(num_cpus=self.options.cpus_per_child)(_run_task)
            task_ref = ray.put(task)
            waiting = list(children)
            running: dict[Any, tuple[str, int]] = {}
            try:
                while waiting or running:
                    while waiting and len(running) < (self.options.max_children or len(waiting) + len(running)):
                        model, seed = waiting.pop(0)
                        ref = remote.options(name=f"mvfm-ablate-{child_name(model, seed)}").remote(task_ref, model,
                                                                                                     seed)
                        running[ref] = (model, seed)
                    (ready,), _ = ray.wait(list(running), num_returns=1)
                    model, seed = running.pop(ready)
                    try:
                        outcome = ray.get(ready)
                    except ray.exceptions.RayError as exc:  # the task itself was lost (a worker or node died)
                        name = child_name(model, seed)
                        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                        outcome = ChildOutcome(name, error=RuntimeError(
                            f"[{name}] its Ray task ended without a result ({type(exc).__name__}: {first}); start the "
                            "same `mvfm ablate` again to continue it"))
                    on_outcome(outcome)
            except BaseException:
                for ref in running:  # interrupted: the children Ray still runs for this sweep end with it
                    ray.cancel(ref, force=True)
                raise
        finally:
            if connected:
                ray.shutdown()


def _run_task(task: Callable[[str, int], ChildOutcome], model: str, seed: int) -> ChildOutcome:
    return task(model, seed)


SLURM_EXECUTORS = ("slurm", "local")


@dataclass
class SlurmOptions:
    """``--launcher slurm``: submitit's executor and the resources of each child's job."""

    executor: str = "slurm"
    """``slurm``: sbatch, one job array for the sweep; ``local``: submitit's LocalExecutor, every child a process on
    this machine, all started at once (a small sweep, a test)."""
    partition: str | None = None
    """SLURM partition (``sbatch --partition``); None: the cluster's default."""
    time_min: int = 1440
    """Wall-time limit of each child's job, minutes (``timeout_min``; a child killed at it resumes from its last
    checkpoint when the sweep is started again)."""
    cpus_per_child: int = 1
    """CPUs of each child's job (``--cpus-per-task``): match trainer.num_threads (and rl.num_envs for subprocess
    envs)."""
    mem_gb: float | None = None
    """Memory of each child's job in GB (``--mem``); None: the partition's default."""
    gpus_per_child: int = 0
    """GPUs of each child's job (``--gpus-per-node``)."""
    array_parallelism: int | None = None
    """At most this many of the array's jobs run at once (``--array=...%N``, from ``--jobs``); None: submitit's
    default, SLURM's limits decide."""
    options: dict[str, str] = field(default_factory=dict)
    """Further sbatch options, name to value (``--slurm-option account=abc``: ``#SBATCH --account=abc``)."""
    poll_s: float | None = None
    """Seconds between checks of the jobs' states; None: 30 for SLURM, 1 for the local executor."""


class SlurmLauncher:
    """The children as one submitit job array (``map_array``); SLURM schedules and places them."""

    name = "slurm"

    def __init__(self, options: SlurmOptions) -> None:
        self.options = options

    def check(self) -> None:
        require("submitit", self.name)
        o = self.options
        if o.executor not in SLURM_EXECUTORS:
            raise ValueError(f"--slurm-executor {o.executor!r}: choose from {', '.join(SLURM_EXECUTORS)}")
        if o.executor == "slurm" and shutil.which("sbatch") is None:
            raise RuntimeError("--launcher slurm: sbatch is not on PATH (no SLURM client here); start the sweep on "
                               "a machine that submits to the cluster (a login node), or pass --slurm-executor local "
                               "to run the children on this machine through submitit")
        if o.time_min < 1 or o.cpus_per_child < 1 or o.gpus_per_child < 0:
            raise ValueError(f"--slurm-time-min and --cpus-per-child must be >= 1 and --slurm-gpus-per-child >= 0 "
                             f"(got {o.time_min}, {o.cpus_per_child}, {o.gpus_per_child})")

    def parallelism(self, children: int) -> int:
        if self.options.executor == "local":
            return max(1, children)
        return max(1, min(children, self.options.array_parallelism or children))

    def executor(self, folder: Path) -> Any:
        """The submitit executor of the sweep's children, its job files in ``folder``."""
        submitit = require("submitit", self.name)
        o = self.options
        executor = submitit.AutoExecutor(folder=str(folder / "%j"), cluster=o.executor)
        params: dict[str, Any] = {"name": "mvfm-ablate", "timeout_min": o.time_min, "cpus_per_task": o.cpus_per_child,
                                  "gpus_per_node": o.gpus_per_child, "mem_gb": o.mem_gb,
                                  "slurm_partition": o.partition, "slurm_array_parallelism": o.array_parallelism}
        if o.options:
            params["slurm_additional_parameters"] = dict(o.options)
        executor.update_parameters(**params)
        return executor

    def run(self, task: Callable[[str, int], ChildOutcome], children: Sequence[tuple[str, int]],
            on_outcome: Callable[[ChildOutcome], None], work_dir: Path, log: Callable[[str], Any]) -> None:
        submitit = require("submitit", self.name)
        folder = work_dir / "slurm"
        executor = self.executor(folder)
        jobs = executor.map_array(task, [m for m, _ in children], [s for _, s in children])
        child_of = {job.job_id: child for job, child in zip(jobs, children)}
        log(f"submitted {len(jobs)} children as {self.options.executor} jobs {jobs[0].job_id}"
            f"{f' .. {jobs[-1].job_id}' if len(jobs) > 1 else ''} (job files: {folder})")
        poll_s = self.options.poll_s or (1.0 if self.options.executor == "local" else 30.0)
        try:
            for job in submitit.helpers.as_completed(jobs, poll_frequency=poll_s):
                model, seed = child_of[job.job_id]
                try:
                    outcome = job.result()
                except Exception as exc:  # noqa: BLE001 -- the job ended without a result (killed, timed out, lost)
                    name = child_name(model, seed)
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    outcome = ChildOutcome(name, error=RuntimeError(
                        f"[{name}] its job {job.job_id} ended without a result ({type(exc).__name__}: {first}); its "
                        f"log: {job.paths.stdout}; start the same `mvfm ablate` again to continue it"))
                on_outcome(outcome)
        except BaseException:
            for job in jobs:  # interrupted: the sweep's jobs end with it (started again, the sweep resubmits)
                if not job.done():
                    job.cancel(check=False)
            raise
