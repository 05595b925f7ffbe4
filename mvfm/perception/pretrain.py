"""The run that ``mvfm pretrain`` performs, from a recipe (:mod:`mvfm.perception.recipe`).

:func:`run_pretraining` builds every object from the recipe here, at the edge, and passes plain values inward
(the data module, the LightningModule, the Trainer).

Outputs of a run ``<runs-dir>/pretrain/<target>-<time>/``: ``recipe.yaml`` (resolved), ``checkpoints/``
(Lightning checkpoints, ``last.ckpt`` for ``--resume``), ``backbone.pt`` and ``<head>.pt`` (what ``mvfm rl fit``
loads), ``metrics.json`` (held-out metrics beside a trivial predictor's) and with ``--show`` ``show.png``.
``<runs-dir>/pretrain/latest.json`` names the newest backbone and the heads trained on it (a head run on a frozen
``--backbone`` is added to the heads already listed for that backbone; :mod:`mvfm.perception.latest` reads and
writes it).
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from mvfm import run_engine
from mvfm.bench._cpu import cpu_identity, cpu_share, read_cpu_times
from mvfm.console import progress_bar, quiet_libraries
from mvfm.files import atomic_save, atomic_write_text, folder_name
from mvfm.perception.latest import LATEST_FILE, LatestError, read_latest, write_latest
from mvfm.perception.recipe import Recipe, RecipeError, heads_of_target, recipe_to_yaml
from mvfm.preemption import Preemption
from mvfm.run_engine import tracking_off
from mvfm.safe_load import load_checkpoint, newest_intact_checkpoint
from mvfm.tracking import DEFAULT_TRACKING_URI, mlflow_logger, tracking_uri_in

if TYPE_CHECKING:
    from lightning.fabric.connector import _PRECISION_INPUT


# -- the run ------------------------------------------------------------------------------------------------
@dataclass
class RunOptions:
    """Command-line level options of one pretraining run."""

    runs_dir: str = "runs"
    tracking_uri: str | None = None
    """MLflow tracking URI; None: the recipe's ``trainer.tracking_uri``, whose default store is
    sqlite:///<runs-dir>/mlflow.db; "none": no MLflow."""
    resume: str | None = None
    """"latest" (the newest run of this target) or a run folder."""
    show: bool = False
    rebuild: bool = False
    run_name: str | None = None
    """The run folder's name under ``<runs-dir>/pretrain`` (one path component; None: ``<target>-<time>``)."""


def find_resume_dir(runs_dir: Path, target: str, resume: str) -> Path:
    """The run folder to resume: an explicit folder, or the newest ``<target>-*`` run with a last.ckpt."""
    if resume != "latest":
        run = Path(resume)
        if not (run / "checkpoints" / "last.ckpt").is_file():
            raise FileNotFoundError(f"cannot resume {run}: it has no checkpoints/last.ckpt")
        return run
    candidates = sorted(
        (p for p in (runs_dir / "pretrain").glob(f"{target}-*") if (p / "checkpoints" / "last.ckpt").is_file()),
        key=lambda p: p.name,
    )
    if not candidates:
        raise FileNotFoundError(
            f"--resume: no earlier `mvfm pretrain {target}` run with checkpoints/last.ckpt under {runs_dir}/pretrain"
        )
    return candidates[-1]


def build_module(recipe: Recipe, head_names: list[str]):
    """The LightningModule for ``head_names`` from the recipe's plain values."""
    from mvfm.perception.lightning import PretrainModule

    # Options for heads this run does not train are ignored: one recipe serves several targets.
    frozen = recipe.backbone.freeze if recipe.backbone.freeze is not None else recipe.backbone.checkpoint is not None
    return PretrainModule(
        backbone_name=recipe.backbone.name,
        backbone_out_channels=recipe.backbone.out_channels,
        backbone_feature_stage=recipe.backbone.feature_stage,
        backbone_weights_path=recipe.backbone.weights_path,
        backbone_checkpoint=recipe.backbone.checkpoint,
        freeze_backbone=frozen,
        heads={name: dict(recipe.heads.get(name, {})) for name in head_names},
        loss_weights={name: recipe.loss_weights.get(name, 1.0) for name in head_names},
        learning_rate=recipe.trainer.learning_rate,
        weight_decay=recipe.trainer.weight_decay,
        warmup_steps=recipe.trainer.warmup_steps,
        max_steps=recipe.trainer.max_steps,
    )


def ground_truth_needed(module) -> tuple[str, ...]:
    """Ground truth the module's heads train on and are evaluated against (instance attributes included)."""
    keys: list[str] = []
    for head in module.heads.values():
        keys += list(head.ground_truth) + list(head.metric_ground_truth)
    return tuple(dict.fromkeys(keys))


def build_datamodule(recipe: Recipe, ground_truth: tuple[str, ...], cache_dir: Path, rebuild: bool, render=None,
                     log: bool = True):
    """The data module (rendered dataset + external sources) from the recipe's plain values."""
    from mvfm.perception.datamodule import PretrainDataModule, PretrainDataSpec, StyleAugmentationSpec
    from mvfm.perception.external import ExternalSpec
    from mvfm.perception.shards import GROUND_TRUTH_MODALITY, RenderSpec, select_rooms

    d = recipe.data
    modalities = list(d.modalities)
    for gt in ground_truth:
        if gt == "rgb_right":
            if d.stereo_baseline_m is None:
                raise RecipeError("a head trains on stereo pairs (rgb_right): set data.stereo_baseline_m (e.g. 0.1)")
        elif GROUND_TRUTH_MODALITY[gt] not in modalities:
            modalities.append(GROUND_TRUTH_MODALITY[gt])
    try:
        train_rooms, holdout_rooms = select_rooms(d.room_types, d.rooms_per_type, d.holdout_rooms_per_type, d.seed,
                                                  d.holdout_split)
    except ValueError as exc:
        raise RecipeError(f"recipe data section: {exc}") from exc
    render_spec = RenderSpec(
        train_rooms=tuple(train_rooms), holdout_rooms=tuple(holdout_rooms),
        train_views_per_room=d.train_views_per_room, holdout_views_per_room=d.holdout_views_per_room,
        frame_size_px=d.frame_size_px, seed=d.seed,
        modalities=tuple(m for m in ("depth", "semantic", "instance", "boxes") if m in modalities),
        stereo_baseline_m=d.stereo_baseline_m, shard_size=d.shard_size,
        object_view_fraction=d.object_view_fraction, holdout_object_view_fraction=d.holdout_object_view_fraction,
        views_per_arrangement=d.views_per_arrangement,
    )
    external = tuple(
        ExternalSpec(e.kind, e.path, e.class_map, e.annotations, e.style, e.fda_beta, e.depth_png_scale_m)
        for e in d.external
    )
    aug = d.style_augmentation
    spec = PretrainDataSpec(
        render=render_spec, cache_dir=str(cache_dir), ground_truth=ground_truth, batch_size=d.batch_size,
        num_workers=d.num_workers, style_augmentation=StyleAugmentationSpec(aug.method, aug.probability, aug.fda_beta),
        external=external, rebuild=rebuild, max_frames_in_memory=d.max_frames_in_memory,
        stream_buffer_shards=d.stream_buffer_shards, seed=recipe.trainer.seed,
    )
    return PretrainDataModule(spec, render=render, log=log)


def resolved_tracking_uri(recipe: Recipe, options: RunOptions, runs_dir: Path) -> str | None:
    """The MLflow store of the run (None: no MLflow): ``--tracking-uri``, else the recipe's
    ``trainer.tracking_uri`` where it is not the default, else ``sqlite:///<runs-dir>/mlflow.db``."""
    uri = options.tracking_uri
    if uri is None:
        uri = recipe.trainer.tracking_uri
        if uri == DEFAULT_TRACKING_URI:  # the default store moves with --runs-dir, as rl fit's
            uri = tracking_uri_in(runs_dir.resolve())
    return None if tracking_off(uri) else uri


def _make_logger(experiment: str, uri: str | None, run_dir: Path):
    from lightning.pytorch.loggers import CSVLogger

    if uri is None:
        return CSVLogger(str(run_dir), name="logs", version="")
    # <run>/mlflow_run_id: a resume continues that MLflow run, without the steps it redoes and without changing params
    return mlflow_logger(uri, experiment, run_dir)


def update_latest(runs_dir: Path, exported: dict[str, Any], run_dir: Path) -> Path:
    """Point ``<runs-dir>/pretrain/latest.json`` at this run's backbone, keeping heads trained on the same one."""
    path = runs_dir / "pretrain" / LATEST_FILE
    heads: dict[str, str | Path] = {}
    backbone: str | Path = exported["backbone"]
    try:
        old = read_latest(path, missing_ok=True)
    except LatestError:
        old = None  # a damaged file is replaced by this run's
    if old is not None and old.backbone_fingerprint == exported["backbone_fingerprint"]:
        heads.update({k: v for k, v in old.heads.items() if v.is_file()})
        backbone = old.backbone or backbone
    heads.update(exported["heads"])
    return write_latest(path, run=run_dir, backbone=backbone, backbone_name=exported["backbone_name"],
                        backbone_fingerprint=exported["backbone_fingerprint"], heads=heads)


def run_pretraining(target: str, recipe: Recipe, options: RunOptions, render=None) -> dict[str, Any]:
    """Pretrain the target's heads; returns a summary (run folder, exported files, metrics vs trivial). The run
    folder is locked (:class:`mvfm.run_engine.RunFolder`) from the moment it is known (a resume) or claimed (a new run)
    until the run ends."""
    with contextlib.ExitStack() as held:
        return _pretrain(target, recipe, options, render, held)


def _pretrain(target: str, recipe: Recipe, options: RunOptions, render, held) -> dict[str, Any]:
    import lightning

    from mvfm.perception.lightning import evaluate, export_artifacts
    from mvfm.perception.progress import StepsProgressBar, StepStatusLines

    head_names = heads_of_target(target)
    runs_dir = Path(options.runs_dir)
    run_engine.set_num_threads(recipe.trainer.num_threads)
    ckpt_path: str | None = None
    started_at = 0
    if options.run_name:
        folder_name(options.run_name, "--run-name", "pass --runs-dir PATH (runs go to PATH/pretrain)")
    folder = run_engine.RunFolder(held, "--run-name", lambda run: f"mvfm pretrain {target} --resume {run}")
    if options.resume:
        # `--resume --run-name NAME`: that run; `--resume` alone: the newest run of the target
        resume = str(runs_dir / "pretrain" / options.run_name) if options.resume == "latest" and options.run_name \
            else options.resume
        run_dir = find_resume_dir(runs_dir, target, resume)
        # read safely (mapped, not copied) before anything is built or written: a crafted file stops the run here
        # with one line, a truncated or corrupted last.ckpt falls back to the stored step checkpoint (a warning);
        # Lightning loads it again later through AtomicCheckpointIO's equally safe loader
        ckpt_path = str(newest_intact_checkpoint(
            run_dir / "checkpoints", lambda p: load_checkpoint(p, mmap=True, what="pretraining checkpoint")))
        folder.resume(run_dir)
        state = load_checkpoint(ckpt_path, mmap=True, what="pretraining checkpoint")
        started_at = int(state.get("global_step", 0)) if isinstance(state, dict) else 0
        del state  # unmap it: training rewrites last.ckpt
    elif options.run_name:
        folder.name(runs_dir / "pretrain" / options.run_name)
    # else the folder is claimed once the model and the data are ready: a failure leaves no empty run folder

    lightning.seed_everything(recipe.trainer.seed, workers=True, verbose=False)
    module = build_module(recipe, head_names)
    cache_dir = Path(recipe.data.cache_dir) if recipe.data.cache_dir else runs_dir / "datasets"
    datamodule = build_datamodule(recipe, ground_truth_needed(module), cache_dir, options.rebuild, render)
    datamodule.prepare_data()
    datamodule.setup("fit")
    run_dir = folder.claim(runs_dir / "pretrain", f"{target}-{time.strftime('%Y%m%d-%H%M%S')}")
    atomic_write_text(run_dir / "recipe.yaml", recipe_to_yaml(recipe))
    logger = _make_logger(recipe.experiment, resolved_tracking_uri(recipe, options, runs_dir), run_dir)
    t = recipe.trainer
    # the newest step checkpoint beside last.ckpt: the fallback of a resume whose last.ckpt is damaged
    checkpoints = run_engine.checkpoint_callback(run_dir / "checkpoints", "step{step:06d}", t.checkpoint_every_n_steps,
                                             save_top_k=1)
    callbacks: list[Any] = [checkpoints]
    if progress_bar(t.progress_bar):  # one bar over trainer.max_steps; in a log file a line per log_every_n_steps
        callbacks.append(StepsProgressBar(refresh_rate=max(1, t.log_every_n_steps // 4)))
    else:
        callbacks.append(StepStatusLines(t.log_every_n_steps))
    quiet_libraries()
    # ShardStream gives each DataLoader worker its own shards, so its __len__ is the exact frame count.
    warnings.filterwarnings("ignore", message=r"Your `IterableDataset` has `__len__` defined")
    trainer = run_engine.build_trainer(
        t, run_dir, callbacks, logger,
        precision=cast("_PRECISION_INPUT", t.precision),  # a str the recipe checked against Lightning's choices
        val_check_interval=min(t.val_every_n_steps, t.max_steps))
    last = run_dir / "checkpoints" / "last.ckpt"

    def save_last() -> Path:
        trainer.save_checkpoint(str(last), weights_only=False)
        return last

    # SIGTERM/SIGUSR1: stop after the current step, checkpoint it, exit 0 without the held-out evaluation and export
    preemption = Preemption(trainer, save_last, stopping="pretraining")
    fit_started = time.perf_counter()
    cpu_before = read_cpu_times()
    preemption.fit(lambda: trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path))
    throughput = fit_throughput(int(trainer.global_step) - started_at, recipe.data.batch_size,
                                time.perf_counter() - fit_started, cpu_share(cpu_before, read_cpu_times()))
    if preemption.signal_name is not None:
        preemption.finish(logger, f"mvfm pretrain {target} --resume {run_dir}", f"step {trainer.global_step}")
        return {"target": target, "heads": head_names, "run_dir": str(run_dir), "resumed_from_step": started_at,
                "global_step": int(trainer.global_step), "preempted": preemption.signal_name, "checkpoint": str(last)}
    save_last()

    module.cpu()
    metrics = evaluate(module, datamodule.val_dataloader())
    baselines = trivial_metrics(module, datamodule)
    oracles: dict[str, dict[str, float]] = {}
    holdout = add_navigation_metrics(module, datamodule, metrics, baselines, oracles)
    exported = export_artifacts(module, run_dir, extra={"run": str(run_dir), "metrics": metrics,
                                                       "recipe": recipe_to_yaml(recipe)})
    latest = update_latest(runs_dir, exported, run_dir)
    summary = {
        "target": target, "heads": head_names, "run_dir": str(run_dir), "resumed_from_step": started_at,
        "global_step": int(trainer.global_step), "dataset": str(datamodule.directory),
        "metrics": metrics, "trivial": baselines, "cell_oracle": oracles, "holdout": holdout, "exported": exported,
        "latest": str(latest), "throughput": throughput,
    }
    if options.show:
        summary["show"] = str(write_show_png(module, datamodule, run_dir / "show.png", recipe.show.num_frames,
                                             recipe.show.score_threshold))
    atomic_write_text(run_dir / "metrics.json", json.dumps(summary, indent=1, default=str))
    _log_to_tracker(logger, metrics, baselines, run_dir, summary)
    return summary


def fit_throughput(steps: int, batch_size: int, seconds: float, share: dict[str, float] | None) -> dict[str, Any]:
    """What this invocation's ``trainer.fit`` cost: its steps, wall seconds, training frames per second (forward and
    backward of the whole stack, data loading and the in-training validations included), the process's peak RSS
    and the CPU it ran on with the share of it that was busy."""
    import resource

    return {"steps": steps, "batch_size": batch_size, "fit_seconds": round(seconds, 3),
            "frames_per_s": round(steps * batch_size / seconds, 2) if seconds > 0 else None,
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            **cpu_identity(), "cpu_share": share}


def _log_to_tracker(logger, metrics: dict, baselines: dict, run_dir: Path, summary: dict) -> None:
    from lightning.pytorch.loggers import MLFlowLogger

    flat = {f"heldout/{h}/{k}": v for h, m in metrics.items() for k, v in m.items()}
    flat.update({f"trivial/{h}/{k}": v for h, m in baselines.items() for k, v in m.items()})
    flat.update({f"cell_oracle/{h}/{k}": v for h, m in (summary.get("cell_oracle") or {}).items() for k, v in m.items()})
    speed = summary.get("throughput") or {}
    flat.update({f"throughput/{k}": float(speed[k]) for k in ("frames_per_s", "fit_seconds", "peak_rss_mb")
                 if isinstance(speed.get(k), (int, float))})
    logger.log_metrics(flat, step=summary["global_step"])
    if isinstance(logger, MLFlowLogger):
        files = [run_dir / "metrics.json", run_dir / "recipe.yaml", Path(summary["exported"]["backbone"]),
                 *map(Path, summary["exported"]["heads"].values())]
        if "show" in summary:
            files.append(Path(summary["show"]))
        for file in files:
            if file.is_file():
                logger.experiment.log_artifact(logger.run_id, str(file))
    logger.finalize("success")


def print_summary(summary: dict[str, Any], stream=None) -> None:
    """A short table of held-out metrics beside the trivial predictor's."""
    stream = stream or sys.stdout
    print(f"run: {summary['run_dir']} (global step {summary['global_step']})", file=stream)
    holdout = summary.get("holdout") or {}
    if holdout:
        print(f"held-out: {holdout['frames']} frames of {len(holdout['plans'])} plans the heads never saw",
              file=stream)
    oracles = summary.get("cell_oracle") or {}
    for head, values in summary["metrics"].items():
        trivial = summary["trivial"].get(head, {})
        oracle = oracles.get(head, {})
        for key, value in values.items():
            base = f"{trivial[key]:.4f}" if key in trivial else "-"
            bound = f"   cell oracle {oracle[key]:.4f}" if key in oracle else ""
            print(f"  {head:>6} {key:<24} {value:.4f}   trivial {base}{bound}", file=stream)
    if "stride_px" in oracles.get("seg", {}):
        print(f"  seg cell oracle: the true label fractions of each {oracles['seg']['stride_px']:.0f}-pixel cell of "
              "the score maps, up-sampled as the head's", file=stream)
    speed = summary.get("throughput") or {}
    if speed.get("frames_per_s"):
        print(f"  trained {speed['steps']} steps of {speed['batch_size']} in {speed['fit_seconds']:.0f} s: "
              f"{speed['frames_per_s']:.1f} frames/s, peak RSS {speed['peak_rss_mb']:.0f} MB ({speed['cpu_model']}, "
              f"{speed['cpu_count']} cores)", file=stream)
    for head, path in summary["exported"]["heads"].items():
        print(f"  wrote {path} ({head})", file=stream)
    print(f"  wrote {summary['exported']['backbone']}; latest: {summary['latest']}", file=stream)
    if "show" in summary:
        print(f"  wrote {summary['show']}", file=stream)


# -- trivial baselines --------------------------------------------------------------------------------------
def trivial_metrics(module, datamodule) -> dict[str, dict[str, float]]:
    """Held-out metrics of each head's trivial predictor (its optional ``Head.trivial_baseline`` hook).

    The built-in heads define one (seg: the training frames' majority label; dep: their mean depth; det: no
    boxes); heads without the hook are left out. Pretraining never looks inside a head for this.
    """
    from mvfm.perception.datamodule import STATISTICS_FRAMES
    from mvfm.perception.lightning import scalar_metrics
    from mvfm.perception.shards import load_sample

    train = load_sample(datamodule.directory, "train", STATISTICS_FRAMES)
    results: dict[str, dict[str, float]] = {}
    for name, head in module.heads.items():
        try:
            metrics = head.trivial_baseline(train, datamodule.val_dataloader())
            if metrics is not None:
                results[name] = scalar_metrics(metrics.compute())
        except Exception as exc:  # a baseline is a report, never a reason to fail a finished run
            warnings.warn(f"no trivial baseline for head {name!r}: {type(exc).__name__}: {exc}", stacklevel=2)
    return results


def add_navigation_metrics(module, datamodule, metrics: dict, baselines: dict,
                           oracles: dict | None = None) -> dict[str, Any]:
    """Add :mod:`mvfm.perception.navmetrics`' figures (seg, dep, det and cells heads) to ``metrics`` and ``baselines``,
    and the seg cell oracle at the head's score-map stride to ``oracles``, in place; returns the held-out frames and
    plans they come from (empty when there are none)."""
    from mvfm.perception.datamodule import STATISTICS_FRAMES
    from mvfm.perception.navmetrics import (
        NAVIGATION_HEADS,
        navigation_metrics,
        seg_cell_oracle,
        seg_stride_px,
    )
    from mvfm.perception.shards import load_part, load_sample, read_manifest

    if not any(name in module.heads for name in NAVIGATION_HEADS):
        return {}
    holdout = load_part(datamodule.directory, "holdout", verify=False)
    if "room_index" not in holdout:
        return {}  # a dataset without per-frame rooms
    rooms = read_manifest(datamodule.directory)["parts"]["holdout"].get("rooms", [])
    train = load_sample(datamodule.directory, "train", STATISTICS_FRAMES)
    ours, trivial = navigation_metrics(module, holdout, rooms, train)
    for name, values in ours.items():
        metrics.setdefault(name, {}).update(values)
        baselines.setdefault(name, {}).update(trivial[name])
    if oracles is not None and "seg" in ours:
        stride = seg_stride_px(module.heads["seg"])
        oracles["seg"] = {"stride_px": float(stride), **seg_cell_oracle(module.heads["seg"], holdout, stride)}
    return {"frames": len(holdout["rgb"]), "plans": rooms}


# -- the --show figure --------------------------------------------------------------------------------------
def write_show_png(module, datamodule, path: Path, num_frames: int = 4, score_threshold: float = 0.3) -> Path:
    """A PNG with one row per held-out frame: the frame, then each head's panels (``Head.show_panels``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch
    from matplotlib.patches import Rectangle

    from mvfm.envs.procroom.viz import DEPTH_COLORMAP
    from mvfm.perception.datamodule import collate_frames

    holdout = datamodule.holdout_set
    count = min(num_frames, len(holdout))
    picks = np.linspace(0, len(holdout) - 1, count).round().astype(int)
    batch = module.prepare_batch(collate_frames([holdout[int(i)] for i in picks]))
    module.eval()
    with torch.no_grad():
        predictions = module(batch["rgb"])
    panels: list[tuple[str, str, Any]] = []  # (title, kind, per-frame arrays): each head's show_panels hook
    for name, head in module.heads.items():
        panels += head.show_panels(predictions[name], batch, score_threshold)
    rgb = batch["rgb_uint8"].numpy()
    cols = 1 + len(panels)
    fig, axes = plt.subplots(count, cols, figsize=(2.2 * cols, 2.2 * count), squeeze=False)
    depth_max = max([float(np.nanmax(p[2])) for p in panels if p[1] == "depth"] or [1.0])
    mask_max = max([int(p[2].max()) for p in panels if p[1] == "mask"] or [1])  # one colour per label everywhere
    for r in range(count):
        axes[r, 0].imshow(rgb[r])
        axes[r, 0].set_title("held-out frame" if r == 0 else "", fontsize=8)
        for c, (title, kind, data) in enumerate(panels, start=1):
            ax = axes[r, c]
            if kind == "mask":
                ax.imshow(data[r], cmap="tab20", vmin=0, vmax=mask_max, interpolation="nearest")
            elif kind == "depth":
                shown = ax.imshow(data[r], cmap=DEPTH_COLORMAP, vmin=0, vmax=depth_max)
                if r == 0:  # one scale for every depth panel
                    fig.colorbar(shown, ax=ax, fraction=0.046, label="depth (m)")
            else:
                ax.imshow(rgb[r])
                boxes, labels = data[r]
                for box, label in zip(boxes, labels):
                    x0, y0, x1, y1 = box
                    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color="yellow", lw=1))
                    ax.text(x0, y0, str(int(label)), color="yellow", fontsize=6)
            if r == 0:
                ax.set_title(title, fontsize=8)
    for ax in axes.flat:
        ax.set_axis_off()
    fig.tight_layout()

    path = Path(path)
    try:
        atomic_save(path, lambda f: fig.savefig(f, format="png", dpi=100))
    finally:
        plt.close(fig)
    return path
