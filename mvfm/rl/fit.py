"""``mvfm rl fit``: build the LightningModule, logger, checkpoints and Trainer from a FitConfig and run (the run
folder, the checkpoints and the Trainer are the engine's every stage shares, :mod:`mvfm.run_engine`)."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mvfm import run_engine
from mvfm.console import progress_bar, quiet_libraries
from mvfm.preemption import Preemption
from mvfm.rl.config import FitConfig, flat_keys, to_dict
from mvfm.safe_load import CheckpointLoadError, load_checkpoint, newest_intact_checkpoint, refuse_code_in
from mvfm.safe_load import checkpoints_newest_first as newest_first
from mvfm.tracking import mlflow_logger


def run_name(cfg: FitConfig) -> str:
    heads = "+".join(cfg.heads.names) if cfg.heads.names else "none"
    return f"{heads}-{'meta' if cfg.rl.meta else 'a3c'}-{time.strftime('%Y%m%d-%H%M%S')}"


def checkpoints_newest_first(run_dir: Path) -> list[Path]:
    """``<run_dir>/checkpoints``: ``last.ckpt``, then the stored checkpoints from the latest update back."""
    return newest_first(Path(run_dir) / "checkpoints")


def check_resumable(ckpt: Path, what: str = "checkpoint to resume from") -> None:
    """Read ``ckpt`` safely (mapped, nothing copied) and check it is an ``rl fit`` checkpoint; Lightning loads it again
    later through AtomicCheckpointIO's equally safe loader.

    Raises:
        CheckpointLoadError: crafted, truncated, corrupted, or a checkpoint of something else.
    """
    state = load_checkpoint(ckpt, mmap=True, what=what)
    if not (isinstance(state, dict) and isinstance(state.get("mvfm"), dict) and "pytorch-lightning_version" in state):
        raise CheckpointLoadError(ckpt, f"{ckpt} is not an `mvfm rl fit` checkpoint (it has no 'mvfm' and Lightning "
                                        "entries): pass a run folder of `mvfm rl fit` or a .ckpt from its checkpoints/")


def intact_checkpoint(run_dir: Path, flag: str = "--resume") -> Path:
    """The newest checkpoint of ``run_dir`` that reads back as an ``rl fit`` checkpoint
    (:func:`mvfm.safe_load.newest_intact_checkpoint`); ``flag`` starts the messages (``--resume``, ``--checkpoint``)."""
    what = "checkpoint to resume from" if flag == "--resume" else "checkpoint"
    return newest_intact_checkpoint(Path(run_dir) / "checkpoints", lambda p: check_resumable(p, what), flag)


def resume_target(cfg: FitConfig, resume: str | bool) -> tuple[Path, Path]:
    """(run folder, checkpoint) of ``--resume``: True (the run named by ``trainer.run_name``), a run folder (its newest
    intact checkpoint) or a ``.ckpt`` file (exactly that one; its run folder is the one above ``checkpoints/``)."""
    if resume is False:
        raise ValueError("resume_target needs a --resume value: true, a run folder or a .ckpt")
    if resume is True:
        if not cfg.trainer.run_name:
            raise ValueError("--resume needs the run: pass --resume RUN_DIR (or a .ckpt in it) or trainer.run_name=NAME")
        resume = str(Path(cfg.trainer.run_dir) / cfg.trainer.run_name)
    path = Path(resume)
    if path.is_file() or path.suffix == ".ckpt":
        check_resumable(path)  # refuse it now, before any set-up
        run_dir = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        refuse_code_in(run_dir / "checkpoints", path)  # the run writes last.ckpt and later ones: never over code
        return run_dir, path
    if not path.is_dir():
        raise FileNotFoundError(f"--resume {resume}: no such run folder; pass a folder under {cfg.trainer.run_dir} "
                                "(ls it) or a checkpoint file in its checkpoints/")
    return path, intact_checkpoint(path)


def _ddp_strategy(cfg: FitConfig):
    if cfg.trainer.strategy != "ddp":
        return "auto"
    from lightning.pytorch.strategies import DDPStrategy

    backend = "gloo" if cfg.trainer.accelerator == "cpu" else None
    # L_int is unused on updates without an inner step, and first-order runs never reach it
    return DDPStrategy(process_group_backend=backend, find_unused_parameters=True)


def fit(cfg: FitConfig, resume: str | bool = False,
        reconfigure: Callable[[FitConfig, Path, Path], FitConfig] | None = None) -> dict[str, Any]:
    """Train; returns the run folder, the counters and the checkpoint paths. ``resume``: True (the run named
    by ``trainer.run_name``) or a run folder. The run folder is locked (:class:`mvfm.files.RunDirLock`) from the
    moment it is known (a resume) or claimed (a new run) until the run ends. ``reconfigure(cfg, run_dir, ckpt)``:
    the config a resume continues with, once its folder is held (``rl fit --resume``: the run's stored one)."""
    with contextlib.ExitStack() as held:
        return _fit(cfg, resume, held, reconfigure)


def _rank() -> int:
    """This process's global rank, from the variables Lightning's launchers and SLURM set (0 when alone)."""
    for key in ("RANK", "LOCAL_RANK", "SLURM_PROCID", "JSM_NAMESPACE_RANK"):
        if key in os.environ:
            return int(os.environ[key])
    return 0


SHARED_RUN_DIR = "MVFM_RL_RUN_DIR"
"""The environment variable through which rank 0 of a DDP run that Lightning launches (``trainer.devices=N`` in
one command) hands the run folder it claimed to the ranks it starts: they inherit its environment."""


def _launched_ranks() -> int:
    """How many processes torchrun or srun started for this run (1: none of them, or Lightning launches them)."""
    for key in ("WORLD_SIZE", "SLURM_NTASKS"):
        if os.environ.get(key, "").isdigit() and int(os.environ[key]) > 1:
            return int(os.environ[key])
    return 1


def _check_shared_run_dir(cfg: FitConfig, resume: str | bool) -> None:
    """Ranks started by torchrun or srun each run this function on their own: they can share a run folder only
    when it is named (a new run's folder is named by the time it starts, which differs between processes)."""
    if cfg.trainer.strategy == "ddp" and not resume and not cfg.trainer.run_name and _launched_ranks() > 1 \
            and SHARED_RUN_DIR not in os.environ:
        raise ValueError(f"{_launched_ranks()} ranks started by torchrun or srun need one run folder: pass "
                         "trainer.run_name=NAME (each rank would otherwise name its own after the time it started)")


def _fit(cfg: FitConfig, resume: str | bool, held: contextlib.ExitStack,
         reconfigure: Callable[[FitConfig, Path, Path], FitConfig] | None = None) -> dict[str, Any]:
    import torch

    from mvfm.rl.build import check_env_memory, probe_env
    from mvfm.rl.lightning import MVFMLightning

    lock = _rank() == 0  # the other ranks of a DDP run write into the folder rank 0 holds
    _check_shared_run_dir(cfg, resume)
    folder = run_engine.RunFolder(held, "trainer.run_name", lambda run: f"mvfm rl fit --resume {run}", lock=lock)
    ckpt_path = None
    if not lock and not resume and SHARED_RUN_DIR in os.environ:  # a rank Lightning started: rank 0's folder
        folder.use(Path(os.environ[SHARED_RUN_DIR]))
    elif resume:
        run_dir, ckpt_path = resume_target(cfg, resume)  # crafted or broken files are refused before any set-up
        folder.resume(run_dir)
        if reconfigure is not None:
            cfg = reconfigure(cfg, run_dir, ckpt_path)
    elif cfg.trainer.run_name:
        folder.name(Path(cfg.trainer.run_dir) / cfg.trainer.run_name)
    # else the folder is claimed once the env and the model are built: a failure leaves no empty run folder
    torch.manual_seed(cfg.trainer.seed)
    run_engine.set_num_threads(cfg.trainer.num_threads)
    # Adam's second moments of rarely-used weights decay into denormal floats, which x86 CPUs compute on far more
    # slowly than normal ones (docs/decisions.md); flush them to 0
    torch.set_flush_denormal(True)
    env = probe_env(cfg.env)
    check_env_memory(cfg.rl, env)  # before any env worker starts, and before a new run claims its folder
    module = MVFMLightning(to_dict(cfg), env.to_dict())
    run_dir = folder.claim(Path(cfg.trainer.run_dir), run_name(cfg))
    if lock and cfg.trainer.strategy == "ddp":  # the ranks Lightning starts in trainer.fit inherit it
        held.callback(os.environ.pop, SHARED_RUN_DIR, None)
        os.environ[SHARED_RUN_DIR] = str(run_dir)
    graph = getattr(module.model.core, "graph", None)
    if graph is not None:  # SP: the object-relation graph this run uses (the default one: a file to edit)
        graph.save(run_dir / "scene_graph.json")
    loggers: list[Any] = []
    if cfg.trainer.tracking_uri:
        # the run's MLflow run id is kept in <run>/mlflow_run_id: a resume continues that run; trainer.mlflow_run_id
        # (mvfm ablate's child runs) names the run to log into instead
        loggers.append(mlflow_logger(cfg.trainer.tracking_uri, cfg.trainer.experiment, run_dir,
                                     run_id=cfg.trainer.mlflow_run_id))
    from lightning.pytorch.loggers import CSVLogger

    # always a plain-text learning curve in the run folder, MLflow or not: <run>/csv/metrics.csv, and csv-2, csv-3 ...
    # for each resume (Lightning's CSV logger rewrites an existing metrics.csv from scratch)
    version, n = "csv", 1
    while (run_dir / version / "metrics.csv").exists():
        n += 1
        version = f"csv-{n}"
    loggers.append(CSVLogger(save_dir=run_dir, name="", version=version))
    # every checkpoint is kept (the evaluation sweep reads them all); names are unique by update
    checkpoint = run_engine.checkpoint_callback(run_dir / "checkpoints", "env_steps={env_steps:.0f}-update={step}",
                                            cfg.trainer.checkpoint_every_n_steps, save_top_k=-1)
    quiet_libraries()
    from mvfm.rl.lightning import filter_expected_warnings

    filter_expected_warnings()
    trainer = run_engine.build_trainer(cfg.trainer, run_dir, [checkpoint], loggers or False,
                                   max_time=cfg.trainer.max_time, strategy=_ddp_strategy(cfg),
                                   num_nodes=cfg.trainer.num_nodes, use_distributed_sampler=False)
    if loggers:
        loggers[0].log_hyperparams(flat_keys(to_dict(cfg)))
    if cfg.trainer.max_env_steps is not None:
        trainer.callbacks.append(StopAtEnvSteps(cfg.trainer.max_env_steps))  # type: ignore[attr-defined]  # set by Lightning's CallbackConnector, not declared on Trainer
    if not progress_bar(cfg.trainer.progress_bar):  # a log file: one status line per logging interval instead
        from mvfm.rl.lightning import StatusLines

        trainer.callbacks.append(StatusLines(  # type: ignore[attr-defined]
            cfg.trainer.log_every_n_steps, cfg.trainer.max_steps, cfg.trainer.max_env_steps))
    ckpt_dir = run_dir / "checkpoints"

    # SIGTERM/SIGUSR1: the collector stops at its next env step or table-fill batch, the last update is checkpointed
    preemption = Preemption(trainer, lambda: save_checkpoints(trainer, module, ckpt_dir), module.request_stop,
                            stopping="the collector")
    preemption.fit(lambda: trainer.fit(module, ckpt_path=str(ckpt_path) if ckpt_path else None))
    if preemption.signal_name is not None:
        module.close_collection()
        preemption.finish(loggers[0] if cfg.trainer.tracking_uri else None, f"mvfm rl fit --resume {run_dir}",
                          f"update {trainer.global_step}")
    elif trainer.strategy.broadcast(bool(trainer.global_step % cfg.trainer.checkpoint_every_n_steps
                                         or not (ckpt_dir / "last.ckpt").is_file())):
        # the final state is always stored (Lightning saves only every N updates); save_checkpoint is collective, so
        # every rank follows rank 0, which sees the checkpoints (another node may not share the folder)
        save_checkpoints(trainer, module, ckpt_dir)
    if trainer.world_size > 1:
        from mvfm.files import atomic_write_json

        atomic_write_json(run_dir / "ranks" / f"rank-{trainer.global_rank}.json",
                          {**module.rank_record(), "preempted": preemption.signal_name}, indent=2)
    return {"run_dir": str(run_dir), "updates": trainer.global_step, "env_steps": module.env_steps,
            "episodes": module.episodes.total, "rolling_success_rate": module.episodes.success_rate(),
            "checkpoints": sorted(str(p) for p in (run_dir / "checkpoints").glob("*.ckpt")),
            "preempted": preemption.signal_name,
            "rank": trainer.global_rank, "world_size": trainer.world_size, "pid": os.getpid()}


def save_checkpoints(trainer, module, ckpt_dir: Path) -> Path:
    """The current state as ``env_steps=N-update=U.ckpt`` and ``last.ckpt``; returns the first."""
    path = ckpt_dir / f"env_steps={module.env_steps}-update={trainer.global_step}.ckpt"
    trainer.save_checkpoint(path, weights_only=False)
    trainer.save_checkpoint(ckpt_dir / "last.ckpt", weights_only=False)
    return path


class StopAtEnvSteps:
    """Stop training once the module has counted ``max_env_steps`` env steps (every rank's: the ranks share their
    counts at each update, so all of them stop after the same one)."""

    def __new__(cls, max_env_steps: int):
        from lightning.pytorch.callbacks import Callback

        class _Stop(Callback):
            def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
                if pl_module.env_steps >= max_env_steps:
                    trainer.should_stop = True

        return _Stop()


