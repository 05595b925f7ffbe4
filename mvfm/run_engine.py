"""The run engine shared by the Lightning stages (``mvfm pretrain`` and ``mvfm rl fit``).

- :class:`TrainerConfig`: the keys both stages' ``trainer`` sections have, in Lightning's words (``max_steps``,
  ``checkpoint_every_n_steps``, ``log_every_n_steps``, ...); each stage's section derives from it and adds its own
  keys (:class:`mvfm.rl.config.TrainerConfig`, :class:`mvfm.perception.recipe.TrainerConfig`).
- :class:`RunFolder`: the run folder, locked (:class:`mvfm.files.RunDirLock`) from the moment it is known (a
  resume) or claimed (a new run) until the run ends; a named new run over an earlier one's checkpoints is refused.
- :func:`checkpoint_callback` and :func:`build_trainer`: the checkpoints and the Lightning Trainer every stage
  writes and runs (atomic checkpoint files, the progress bar only in a terminal, no sanity validation).

Importing this module imports neither torch nor Lightning.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mvfm.files import RunDirLock, claim_run_dir, refuse_existing_run, remove_temporaries
from mvfm.tracking import DEFAULT_TRACKING_URI


@dataclass
class TrainerConfig:
    """The Lightning Trainer settings every stage has, with the same names and meanings in each.

    A step is one optimizer step of the stage: a batch of frames in pretraining, one update on a rollout of every
    env in ``rl fit`` (``trainer.max_steps=2000``: 2,000 updates).
    """

    max_steps: int = 2000
    """Optimizer steps to train for, counted across resumes (a resumed run continues up to this)."""
    checkpoint_every_n_steps: int = 500
    """Write a resumable checkpoint every this many steps (and at the end)."""
    log_every_n_steps: int = 20
    """Log metrics every this many steps; where the progress bar is not shown (a log file), also print a status
    line then."""
    seed: int = 0
    """Seed of the run's initialisation and data (each stage says what else it seeds)."""
    num_threads: int | None = None
    """torch intra-op CPU threads (None or 0: torch's default)."""
    accelerator: str = "auto"
    """Lightning accelerator: auto, cpu, gpu, mps."""
    devices: int = 1
    """Devices (processes) per node."""
    progress_bar: bool = True
    """Show a progress bar when stderr is a terminal (never in a log file: its carriage-return redraws would be one
    endless line; ``mvfm.console``); without it, a status line is printed every ``log_every_n_steps``."""
    tracking_uri: str | None = DEFAULT_TRACKING_URI
    """MLflow tracking URI (null or none: no MLflow; ``--tracking-uri`` sets it too; default: the one default
    store, ``mvfm.tracking.DEFAULT_TRACKING_URI``, which a command's ``--runs-dir DIR`` moves to DIR/mlflow.db)."""


def tracking_off(uri: str | None) -> bool:
    """Whether ``trainer.tracking_uri`` switches MLflow off: null, or the word ``none`` (``--tracking-uri none``)."""
    return uri is None or str(uri).strip().lower() in ("", "none", "null")


class RunFolder:
    """The folder one run writes to, and the lock on it.

    Args:
        held: where the lock is held (released when it closes: the end of the run).
        option: the option that names a run (``trainer.run_name``, ``--run-name``), for the messages.
        resume_command: ``run_dir -> the command that continues that run``, for the messages.
        lock: lock the folder (False: a process that writes into a folder another one holds, a DDP rank > 0).
    """

    def __init__(self, held: contextlib.ExitStack, option: str, resume_command: Any, lock: bool = True) -> None:
        self.held, self.option, self.resume_command, self.lock = held, option, resume_command, lock
        self.path: Path | None = None
        self.resumed = False
        self.named = False

    def resume(self, run_dir: Path) -> Path:
        """Continue the run in ``run_dir``: locked now, the temporaries of a killed invocation removed."""
        self.path, self.resumed = Path(run_dir), True
        if self.lock:
            self.held.enter_context(RunDirLock(self.path))
            remove_temporaries(self.path / "checkpoints", ".ckpt")  # no one else writes there now
        return self.path

    def name(self, run_dir: Path) -> Path:
        """A new run in the named folder ``run_dir``: refused now, before any set-up, where it holds an earlier run
        or another process holds it (the folder is locked once :meth:`claim` takes it)."""
        self.path, self.named = Path(run_dir), True
        if self.lock:
            refuse_existing_run(self.path, self.option, self.resume_command(self.path))
            RunDirLock(self.path).check_free()
        return self.path

    def use(self, run_dir: Path) -> Path:
        """Write into ``run_dir``, a folder another process claimed and holds (a DDP rank > 0)."""
        self.path = Path(run_dir)
        return self.path

    def claim(self, parent: Path, default_name: str) -> Path:
        """The run folder, created: the resumed or named one, else a fresh ``parent/default_name`` (``-2``, ``-3``
        ... when taken). Called once the run is set up, so that a failure leaves no empty run folder."""
        if self.path is None:
            self.path = claim_run_dir(parent, default_name)
        if self.lock and not self.resumed:
            self.held.enter_context(RunDirLock(self.path))
            if self.named:  # a run of the same name may have started and written checkpoints meanwhile
                refuse_existing_run(self.path, self.option, self.resume_command(self.path))
            remove_temporaries(self.path / "checkpoints", ".ckpt")  # of an earlier run killed before its first one
        self.path.mkdir(parents=True, exist_ok=True)
        return self.path


def set_num_threads(num_threads: int | None) -> None:
    """``trainer.num_threads``: torch's intra-op threads (None or 0: torch's default, left as it is)."""
    if num_threads:
        import torch

        torch.set_num_threads(num_threads)


def checkpoint_callback(checkpoints: Path, filename: str, every_n_steps: int, save_top_k: int):
    """Lightning's ModelCheckpoint as every stage uses it: ``filename`` every ``every_n_steps`` steps into
    ``checkpoints``, and ``last.ckpt``; ``save_top_k`` -1 keeps them all, 1 the newest."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    return ModelCheckpoint(
        dirpath=str(checkpoints), filename=filename, every_n_train_steps=every_n_steps, save_top_k=save_top_k,
        save_last=True, auto_insert_metric_name=False,
        # a resume that redoes steps (from an older checkpoint) replaces their files and last.ckpt, where Lightning
        # would write last-v1.ckpt beside a last.ckpt its restored state did not write
        enable_version_counter=False,
    )


def build_trainer(cfg: TrainerConfig, run_dir: Path, callbacks: Sequence[Any], logger: Any, *,
                  max_time: str | None = None, strategy: Any = "auto", num_nodes: int = 1,
                  precision: Any = "32-true", val_check_interval: int | None = None,
                  use_distributed_sampler: bool = True):
    """The Lightning Trainer of a stage from its ``trainer`` section (the shared keys) and the stage's own
    settings: checkpoints written atomically (:class:`mvfm.checkpoint_io.AtomicCheckpointIO`), a progress
    bar only when stderr is a terminal (:func:`mvfm.console.progress_bar`), no model summary and no sanity
    validation; ``val_check_interval`` None: no validation within training."""
    import lightning

    from mvfm.checkpoint_io import AtomicCheckpointIO
    from mvfm.console import progress_bar

    validation: dict[str, Any] = {} if val_check_interval is None else {
        "val_check_interval": val_check_interval, "check_val_every_n_epoch": None}
    return lightning.Trainer(
        max_steps=cfg.max_steps, max_epochs=-1, max_time=max_time, accelerator=cfg.accelerator, devices=cfg.devices,
        num_nodes=num_nodes, strategy=strategy, precision=precision, log_every_n_steps=cfg.log_every_n_steps,
        callbacks=list(callbacks), logger=logger, plugins=[AtomicCheckpointIO()],
        enable_progress_bar=progress_bar(cfg.progress_bar), enable_model_summary=False, num_sanity_val_steps=0,
        default_root_dir=str(run_dir), use_distributed_sampler=use_distributed_sampler, **validation,
    )


__all__ = ["RunFolder", "TrainerConfig", "build_trainer", "checkpoint_callback", "set_num_threads", "tracking_off"]
