"""The run engine shared by the Lightning stages (``mvfm pretrain`` and ``mvfm rl fit``): their one trainer schema.

:class:`TrainerConfig` holds the keys both stages' ``trainer`` sections have, in Lightning's words
(``max_steps``, ``checkpoint_every_n_steps``, ``log_every_n_steps``, ...); each stage's section derives from it and
adds its own keys (:class:`mvfm.rl.config.TrainerConfig`, :class:`mvfm.perception.recipe.TrainerConfig`).
Importing this module imports neither torch nor Lightning.
"""

from __future__ import annotations

from dataclasses import dataclass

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


__all__ = ["TrainerConfig", "tracking_off"]
