"""MLflow runs that survive resumes and concurrent starts (``rl fit`` and ``pretrain`` share this).

- **One run per run folder.** The MLflow run id is stored in ``<run>/mlflow_run_id``; a resume passes it to
  Lightning's ``MLFlowLogger(run_id=...)``, so the learning curve continues in the same MLflow run and the run is
  marked FINISHED when the resumed invocation ends (instead of a second run and the first left RUNNING).
- **No duplicated steps.** A resume restarts from the checkpoint's step, which is often before the last step the
  killed invocation logged; the steps it redoes are not logged again (MLflow keeps the first invocation's values up
  to that step, then the curve continues), so every metric has one value per step.
- **Params.** MLflow refuses to change a logged param ("Changing param values is not allowed"). A resume logs only
  the params that are new; a changed one (e.g. a larger ``max_steps``) keeps its first value in MLflow, with a
  warning naming it; the run folder's own config records what each invocation used.
- **Concurrent starts.** Two runs started at once on a fresh sqlite store both create its tables ("table experiments
  already exists") and the experiment; the store is opened under a file lock beside the database, so they simply
  queue for the fraction of a second this takes.
- **Artifacts** go to ``<folder of the sqlite file>/mlartifacts`` (new experiments only; MLflow's default is the
  current directory).
"""

from __future__ import annotations

import contextlib
import os
import urllib.error
import urllib.request
import warnings
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from mvfm.files import atomic_write_text

RUN_ID_FILE = "mlflow_run_id"
"""The file in a run folder that holds its MLflow run id."""
STORE_FILE = "mlflow.db"
"""The sqlite database of the default MLflow store, inside the outputs folder (``--runs-dir``, default ``runs``)."""


def tracking_uri_in(runs_dir: str | os.PathLike) -> str:
    """The default MLflow store of the outputs folder ``runs_dir``: ``sqlite:///<runs_dir>/mlflow.db``."""
    return f"sqlite:///{Path(runs_dir) / STORE_FILE}"


DEFAULT_TRACKING_URI = tracking_uri_in("runs")
"""The MLflow store every command logs to and reads from unless told otherwise: ``sqlite:///runs/mlflow.db``
(``rl fit``'s ``trainer.tracking_uri``, ``pretrain``, ``ablate``, ``rl eval``, ``rl curves``, ``report``); a
command's ``--runs-dir DIR`` moves it to ``DIR/mlflow.db``."""


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, else None."""
    return Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None


def ensure_sqlite_folder(uri: str) -> None:
    """Make the folder of a ``sqlite:///`` URI's database file (nothing for any other URI)."""
    db = sqlite_path(uri)
    if db is not None and db.parent != Path():
        db.parent.mkdir(parents=True, exist_ok=True)


SERVER_SCHEMES = ("http", "https")
DATABASE_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")
HOSTED_SCHEMES = ("databricks", "databricks-uc", "uc")


def check_tracking_uri(uri: str, option: str = "--tracking-uri", create: bool = True) -> None:
    """Raise one ValueError line naming ``option`` and the fix where ``uri`` is no MLflow store this command can
    use, before anything is written: a scheme MLflow has no store for, a folder (MLflow's file store, which MLflow
    refuses unless ``MLFLOW_ALLOW_FILE_STORE`` is set), a ``sqlite:///`` file whose folder cannot be made (``create``:
    a command that logs) or that does not exist (not ``create``: a command that only reads, which must not leave an
    empty store behind), or an ``http(s)://`` server that does not answer within 5 s."""
    scheme = urlparse(uri).scheme
    fix = f"pass a database such as {DEFAULT_TRACKING_URI}, or a server such as http://127.0.0.1:5000"
    if scheme in ("", "file"):
        if os.environ.get("MLFLOW_ALLOW_FILE_STORE", "").lower() in ("1", "true"):
            return
        raise ValueError(f"{option} {uri} names a folder, MLflow's file store, which this MLflow refuses to open; "
                         f"{fix} (or set MLFLOW_ALLOW_FILE_STORE=true to use the folder)")
    if scheme == "sqlite":
        db = sqlite_path(uri)
        if db is None:
            raise ValueError(f"{option} {uri} is not a sqlite URI of a file: write sqlite:///PATH (three slashes, "
                             "then the path: sqlite:///runs/mlflow.db, or sqlite:////abs/path/mlflow.db)")
        if not create:
            if not db.is_file():
                kind = "is a folder" if db.is_dir() else "does not exist"
                raise ValueError(f"{option} {uri}: there is no MLflow store there ({db} {kind}); pass the "
                                 "--tracking-uri the runs logged to (`mvfm ablate --tracking-uri`, "
                                 "trainer.tracking_uri of `mvfm rl fit`)")
            return
        try:
            db.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"{option} {uri}: the folder of its database, {db.parent}, cannot be made "
                             f"({exc.strerror or exc}); {fix}") from None
        return
    if scheme in SERVER_SCHEMES:
        try:
            urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=5).close()
        except urllib.error.HTTPError:
            return  # a server answered (behind a proxy, /health may be refused): MLflow reports what it says
        except (urllib.error.URLError, OSError, ValueError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ValueError(f"{option} {uri}: no server answers there ({reason}); start it (`mlflow server "
                             f"--backend-store-uri {DEFAULT_TRACKING_URI} --port PORT`), or {fix}") from None
        return
    if scheme in DATABASE_SCHEMES or scheme in HOSTED_SCHEMES:
        return
    raise ValueError(f"{option} {uri}: MLflow has no store for the scheme {scheme!r} (it has "
                     f"{', '.join(('sqlite', *SERVER_SCHEMES, *DATABASE_SCHEMES[1:], *HOSTED_SCHEMES))}); {fix}")


def store_lock(uri: str):
    """A context manager that serialises MLflow store set-up between processes (a no-op except for sqlite)."""
    db = sqlite_path(uri)
    if db is None:
        return contextlib.nullcontext()
    from filelock import FileLock

    db.parent.mkdir(parents=True, exist_ok=True)
    return FileLock(str(db) + ".lock", timeout=120)


def experiment_client(uri: str, experiment: str, artifact_location: str | None = None):
    """An ``MlflowClient`` on ``uri`` and the id of ``experiment``, created if missing; the store's set-up and the
    get-or-create run under :func:`store_lock`, so processes started at once on a fresh sqlite store (a sweep
    beside its runs, two sweeps) neither fail on the schema nor create the experiment twice."""
    from mlflow.tracking import MlflowClient

    ensure_sqlite_folder(uri)
    with store_lock(uri):
        client = MlflowClient(tracking_uri=uri)
        exp = client.get_experiment_by_name(experiment)
        exp_id = exp.experiment_id if exp is not None else client.create_experiment(
            experiment, artifact_location=artifact_location)
    return client, exp_id


def mlflow_logger(uri: str, experiment: str, run_dir: str | os.PathLike, run_name: str | None = None,
                  run_id: str | None = None):
    """Lightning's MLFlowLogger for ``run_dir``: ``run_id`` (an existing run to log into, e.g. ``mvfm ablate``'s
    child runs), else the run stored in the run folder continued, else a new one; the id is stored in the folder and
    the store and the run are opened under :func:`store_lock`."""
    from lightning.pytorch.loggers import MLFlowLogger
    from lightning.pytorch.utilities import rank_zero_only

    def rank() -> int:
        return rank_zero_only.rank  # type: ignore[attr-defined]  # Lightning sets .rank on the function; its stub lacks it

    class ResumingMLFlowLogger(MLFlowLogger):
        """MLFlowLogger that skips the steps a resume redoes and logs only params that are new to the run."""

        logged_until: dict[str, int] = {}

        def log_hyperparams(self, params: Any) -> None:
            if rank() != 0:
                return
            if not self.logged_until and not _existing_params(self):
                super().log_hyperparams(params)
                return
            from lightning.fabric.utilities.logger import _convert_params, _flatten_dict

            flat = {k: str(v)[:250] for k, v in _flatten_dict(_convert_params(params)).items()}
            old = _existing_params(self)
            changed = sorted(k for k in flat if k in old and old[k] != flat[k])
            if changed:
                warnings.warn(
                    f"MLflow run {self.run_id}: resumed with changed params ({', '.join(changed)}); MLflow keeps the "
                    f"first values (it cannot change a param); this invocation's are in {run_dir}",
                    stacklevel=2,
                )
            new = {k: v for k, v in flat.items() if k not in old}
            if new:
                super().log_hyperparams(new)

        def log_metrics(self, metrics, step: int | None = None) -> None:
            if rank() != 0:
                return
            if self.logged_until and step is not None:
                metrics = {k: v for k, v in metrics.items() if step > self.logged_until.get(k, -1)}
                if not metrics:
                    return
            super().log_metrics(metrics, step)

    run_dir = Path(run_dir)
    id_file = run_dir / RUN_ID_FILE
    if run_id is None and id_file.is_file():
        run_id = id_file.read_text().strip() or None
    db = sqlite_path(uri)
    artifacts = (db.parent.resolve() / "mlartifacts").as_uri() if db is not None else None
    with store_lock(uri):
        logger = ResumingMLFlowLogger(experiment_name=experiment, tracking_uri=uri, run_name=run_name or run_dir.name,
                                      run_id=run_id, artifact_location=artifacts)
        if rank() == 0:
            if run_id is not None and not _run_exists(logger, run_id):
                warnings.warn(f"{id_file}: MLflow run {run_id} is not in {uri}; this invocation logs to a new run",
                              stacklevel=2)
                logger = ResumingMLFlowLogger(experiment_name=experiment, tracking_uri=uri,
                                              run_name=run_name or run_dir.name, artifact_location=artifacts)
                run_id = None
            if run_id is not None:
                logger.logged_until = _last_steps(logger)
                client = logger.experiment
                client.update_run(run_id, status="RUNNING")
            new_id = logger.run_id
            assert new_id is not None  # MLFlowLogger.run_id opens (or creates) the run first
            atomic_write_text(id_file, new_id)
    return logger


def _run_exists(logger, run_id: str) -> bool:
    from mlflow.exceptions import MlflowException

    try:
        logger._mlflow_client.get_run(run_id)
    except MlflowException:
        return False
    return True


def _existing_params(logger) -> dict[str, str]:
    return dict(logger.experiment.get_run(logger.run_id).data.params)


def _last_steps(logger) -> dict[str, int]:
    """The last logged step of every metric of the logger's run."""
    client = logger.experiment
    out = {}
    for key in client.get_run(logger.run_id).data.metrics:
        history = client.get_metric_history(logger.run_id, key)
        if history:
            out[key] = max(m.step for m in history)
    return out
