"""``mvfm rl fit``: build the LightningModule, logger, checkpoints and Trainer from a FitConfig and run."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from mvfm.console import progress_bar, quiet_libraries
from mvfm.rl.config import FitConfig, to_dict


def run_name(cfg: FitConfig) -> str:
    heads = "+".join(cfg.heads.names) if cfg.heads.names else "none"
    return f"{heads}-{'meta' if cfg.rl.meta else 'a3c'}-{time.strftime('%Y%m%d-%H%M%S')}"


def last_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint ``--resume`` continues from: ``last.ckpt``, else the newest stored one."""
    ckpt_dir = run_dir / "checkpoints"
    last = ckpt_dir / "last.ckpt"
    if last.is_file():
        return last
    stored = sorted(ckpt_dir.glob("*.ckpt"), key=lambda p: p.stat().st_mtime)
    return stored[-1] if stored else None


def _ddp_strategy(cfg: FitConfig):
    if cfg.trainer.strategy != "ddp":
        return "auto"
    from lightning.pytorch.strategies import DDPStrategy

    backend = "gloo" if cfg.trainer.accelerator == "cpu" else None
    # L_int is unused on updates without an inner step, and first-order runs never reach it
    return DDPStrategy(process_group_backend=backend, find_unused_parameters=True)


def fit(cfg: FitConfig, resume: str | bool = False) -> dict[str, Any]:
    """Train; returns the run folder, the counters and the checkpoint paths. ``resume``: True (the run named
    by ``trainer.run_name``) or a run folder."""
    import lightning as L
    import torch
    from lightning.pytorch.callbacks import ModelCheckpoint

    from mvfm.files import claim_run_dir
    from mvfm.perception.lightning import AtomicCheckpointIO
    from mvfm.rl.build import probe_env
    from mvfm.rl.lightning import MVFMLightning

    if resume and resume is not True:
        run_dir = Path(resume)
    else:
        if resume and not cfg.trainer.run_name:
            raise ValueError("--resume needs the run: pass --resume RUN_DIR or trainer.run_name=NAME")
        if cfg.trainer.run_name:
            run_dir = Path(cfg.trainer.run_dir) / cfg.trainer.run_name
        else:
            run_dir = claim_run_dir(cfg.trainer.run_dir, run_name(cfg))
    ckpt_path = None
    if resume:
        ckpt_path = last_checkpoint(run_dir)
        if ckpt_path is None:
            raise FileNotFoundError(f"--resume: no checkpoint in {run_dir / 'checkpoints'} to resume from")
        from mvfm.safe_load import load_checkpoint

        # refuse a crafted or broken file now, before the env, the model and an MLflow run are set up (Lightning
        # loads it again later, through AtomicCheckpointIO's equally safe loader); mmap: nothing is copied
        load_checkpoint(ckpt_path, mmap=True, what="checkpoint to resume from")
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.rl.seed)
    if cfg.rl.torch_threads > 0:
        torch.set_num_threads(cfg.rl.torch_threads)
    # Adam's second moments of rarely-used weights decay into denormal floats, which x86 CPUs compute on ~100x
    # slower (measured: a 64^2 meta run fell from ~200 to ~60 env steps/s after 1500 updates); flush them to 0
    torch.set_flush_denormal(True)
    env = probe_env(cfg.env)
    module = MVFMLightning(to_dict(cfg), env.to_dict())
    from mvfm.rl.lightning import scene_graph_of

    graph = scene_graph_of(module.model)
    if graph is not None:  # SP: the object-relation graph this run uses (the default one: a file to edit)
        from mvfm.rl.baselines.scene_graph import SceneGraph

        SceneGraph.from_json(graph).save(run_dir / "scene_graph.json")
    loggers: list[Any] = []
    if cfg.trainer.mlflow_uri:
        from lightning.pytorch.loggers import MLFlowLogger

        uri = cfg.trainer.mlflow_uri
        if uri.startswith("sqlite:///"):
            Path(uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
        loggers.append(MLFlowLogger(experiment_name=cfg.trainer.experiment, tracking_uri=uri, run_name=run_dir.name,
                                    run_id=cfg.trainer.mlflow_run_id))
    from lightning.pytorch.loggers import CSVLogger

    # always a plain-text learning curve in the run folder, MLflow or not: <run>/csv/metrics.csv, and csv-2, csv-3 ...
    # for each resume (Lightning's CSV logger rewrites an existing metrics.csv from scratch)
    version, n = "csv", 1
    while (run_dir / version / "metrics.csv").exists():
        n += 1
        version = f"csv-{n}"
    loggers.append(CSVLogger(save_dir=run_dir, name="", version=version))
    checkpoint = ModelCheckpoint(
        dirpath=run_dir / "checkpoints", filename="env_steps={env_steps:.0f}-update={step}",
        every_n_train_steps=cfg.trainer.checkpoint_every_updates, save_top_k=-1, save_last=True,
        auto_insert_metric_name=False,
    )
    quiet_libraries()
    trainer = L.Trainer(
        accelerator=cfg.trainer.accelerator, devices=cfg.trainer.devices, num_nodes=cfg.trainer.num_nodes,
        strategy=_ddp_strategy(cfg), max_steps=cfg.trainer.max_updates, max_epochs=-1, max_time=cfg.trainer.max_time,
        logger=loggers or False, callbacks=[checkpoint], enable_progress_bar=progress_bar(cfg.trainer.progress_bar),
        enable_model_summary=False, log_every_n_steps=cfg.trainer.log_every_updates, default_root_dir=run_dir,
        use_distributed_sampler=False, plugins=[AtomicCheckpointIO()], num_sanity_val_steps=0,
    )
    if loggers:
        loggers[0].log_hyperparams(_flatten(to_dict(cfg)))
    if cfg.trainer.max_env_steps is not None:
        trainer.callbacks.append(StopAtEnvSteps(cfg.trainer.max_env_steps))
    trainer.fit(module, ckpt_path=str(ckpt_path) if ckpt_path else None)
    # the final state is always stored (Lightning saves only every N updates); save_checkpoint is collective
    ckpt_dir = run_dir / "checkpoints"
    if trainer.global_step % cfg.trainer.checkpoint_every_updates or not (ckpt_dir / "last.ckpt").is_file():
        trainer.save_checkpoint(ckpt_dir / f"env_steps={module.env_steps}-update={trainer.global_step}.ckpt")
        trainer.save_checkpoint(ckpt_dir / "last.ckpt")
    return {"run_dir": str(run_dir), "updates": trainer.global_step, "env_steps": module.env_steps,
            "episodes": module.episodes.total, "rolling_success_rate": module.episodes.success_rate(),
            "checkpoints": sorted(str(p) for p in (run_dir / "checkpoints").glob("*.ckpt")),
            "rank": trainer.global_rank, "world_size": trainer.world_size, "pid": os.getpid()}


class StopAtEnvSteps:
    """Stop training once this rank's module has counted ``max_env_steps`` env steps."""

    def __new__(cls, max_env_steps: int):
        from lightning.pytorch.callbacks import Callback

        class _Stop(Callback):
            def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
                if pl_module.env_steps >= max_env_steps:
                    trainer.should_stop = True

        return _Stop()


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
