"""The one pretraining LightningModule shared by every head, and the artefacts it exports for the RL stage.

The module owns a :class:`~mvfm.perception.backbone.Backbone` and one or several heads. It only ever calls
``head(features)``, ``head.loss`` and ``head.update_metrics``; everything task-specific lives in the head
plugin. Several heads (``mvfm pretrain all``) train jointly on the sum of their weighted losses.

Backbone policy: no ImageNet weights exist offline, so ``mvfm pretrain all`` trains backbone and heads jointly
from scratch (or from a user-given trunk weights file); ``mvfm pretrain <head> --backbone runs/.../backbone.pt``
trains one head on that *frozen* backbone (kept in eval mode, no gradients), so its embedding fits the backbone
the other heads were trained on. Without ``--backbone`` a single-head run trains the backbone too.

Exports (:func:`export_artifacts`): ``backbone.pt`` (architecture name, channels, state dict and a fingerprint
of its weights; written and read by :mod:`mvfm.perception.backbone`) and ``<head>.pt`` per head, each recording the backbone fingerprint so the RL stage can check
that a head was trained on the backbone it is paired with.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import lightning
import torch
from torch import nn

from mvfm.checkpoint_io import (
    AtomicCheckpointIO as AtomicCheckpointIO,  # re-exported: the stages' checkpoint IO
)
from mvfm.files import claim_run_dir as claim_run_dir  # re-exported: it lived here before mvfm.files
from mvfm.perception.backbone import (
    FEATURE_CHANNELS,
    Backbone,
    load_backbone_checkpoint,
    save_backbone_checkpoint,
)
from mvfm.perception.head import heads_in
from mvfm.perception.heads import create_head, save_head_checkpoint

if TYPE_CHECKING:
    from torchmetrics import MetricCollection

    from mvfm.perception.head import Head

# Expected by design: a head pretrained on a frozen ``--backbone`` keeps that backbone in eval mode (its
# BatchNorm statistics stay those it was trained with), which Lightning warns about at the start of fit.
warnings.filterwarnings("ignore", message=r"Found \d+ module\(s\) in eval mode at the start of training")




class PretrainModule(lightning.LightningModule):
    """Backbone + heads; the training loss is the weighted sum of the heads' losses.

    Args:
        backbone_name: timm model name (``resnet18`` on CPU, ``resnet50`` as in the paper).
        backbone_out_channels: channels of f_im.
        backbone_weights_path: optional trunk weights file (ImageNet-style state dict; nothing is downloaded).
        backbone_checkpoint: optional ``backbone.pt`` from an earlier pretraining run.
        freeze_backbone: keep the backbone fixed (eval mode, no gradients).
        heads: head name -> keyword options of its constructor.
        loss_weights: head name -> weight of its loss in the sum (1.0 when absent).
        learning_rate: peak AdamW learning rate.
        weight_decay: AdamW weight decay.
        warmup_steps: linear warm-up steps before the cosine decay.
        max_steps: total optimisation steps (the length of the cosine schedule).
        backbone_feature_stage: where a new backbone takes f_im (``conv5`` or ``conv4``,
            :data:`mvfm.perception.backbone.FEATURE_STAGES`).
    """

    source_backbone_fingerprint: str | None
    """The fingerprint of ``backbone_checkpoint`` (None: a new backbone)."""

    def __init__(
        self,
        backbone_name: str = "resnet18",
        backbone_out_channels: int = FEATURE_CHANNELS,
        backbone_weights_path: str | None = None,
        backbone_checkpoint: str | None = None,
        freeze_backbone: bool = False,
        heads: dict[str, dict[str, Any]] | None = None,
        loss_weights: dict[str, float] | None = None,
        learning_rate: float = 1e-3,
        weight_decay: float = 1e-4,
        warmup_steps: int = 0,
        max_steps: int = 1000,
        backbone_feature_stage: str = "conv5",
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if not heads:
            raise ValueError("PretrainModule needs at least one head (e.g. heads={'seg': {}})")
        if backbone_checkpoint is not None:
            self.backbone, self.source_backbone_fingerprint = load_backbone_checkpoint(backbone_checkpoint)
        else:
            self.backbone = Backbone(backbone_name, backbone_out_channels, backbone_weights_path,
                                     feature_stage=backbone_feature_stage)
            self.source_backbone_fingerprint = None
        self.freeze_backbone = freeze_backbone
        if freeze_backbone:
            self.backbone.requires_grad_(False)
            self.backbone.eval()
        self.heads = nn.ModuleDict(
            {name: create_head(name, in_channels=self.backbone.out_channels, **dict(opts or {}))
             for name, opts in heads.items()}
        )
        self.loss_weights = {name: float((loss_weights or {}).get(name, 1.0)) for name in heads}
        self.val_metrics = nn.ModuleDict({name: head.make_metrics() for name, head in heads_in(self.heads).items()})

    # -- helpers ------------------------------------------------------------------------------------
    def train(self, mode: bool = True):
        super().train(mode)
        if self.freeze_backbone:  # frozen BatchNorm statistics too
            self.backbone.eval()
        return self

    def prepare_batch(self, batch: dict[str, Any]) -> dict[str, Any]:
        """uint8 (B, H, W, 3) frames -> normalised (B, 3, H, W) as the head contract expects (in place)."""
        for key in ("rgb", "rgb_right"):
            if key in batch and batch[key].dtype == torch.uint8:
                batch[f"{key}_uint8"] = batch[key]
                batch[key] = self.backbone.normalize(batch[key])
        return batch

    def features(self, rgb: torch.Tensor) -> torch.Tensor:
        if self.freeze_backbone:
            if self.backbone.training:  # Lightning restores recorded per-module modes; keep BN statistics fixed
                self.backbone.eval()
            with torch.no_grad():
                return self.backbone(rgb)
        return self.backbone(rgb)

    def forward(self, rgb: torch.Tensor) -> dict[str, Any]:
        """Normalised images -> {head name: task predictions}."""
        feats = self.features(rgb)
        return {name: head(feats)[1] for name, head in heads_in(self.heads).items()}

    def _losses(self, batch: dict[str, Any], stage: str) -> tuple[torch.Tensor, dict[str, Any]]:
        batch = self.prepare_batch(batch)
        feats = self.features(batch["rgb"])
        total = feats.new_zeros(())
        predictions = {}
        batch_size = len(batch["rgb"])
        for name, head in heads_in(self.heads).items():
            _, preds = head(feats)
            parts = head.loss(preds, batch)
            if "loss" not in parts:
                raise KeyError(f"head {name!r} loss() must return a dict with a scalar 'loss'")
            total = total + self.loss_weights[name] * parts["loss"]
            for part, value in parts.items():
                self.log(f"{stage}/{name}/{part}", value.detach(), batch_size=batch_size,
                         on_step=stage == "train", on_epoch=stage != "train")
            predictions[name] = preds
        self.log(f"{stage}/loss", total.detach(), prog_bar=True, batch_size=batch_size,
                 on_step=stage == "train", on_epoch=stage != "train")
        return total, predictions

    # -- Lightning hooks ----------------------------------------------------------------------------
    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        total, _ = self._losses(batch, "train")
        return total

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        _, predictions = self._losses(batch, "val")
        val_metrics = _metric_collections(self.val_metrics)
        for name, head in heads_in(self.heads).items():
            head.update_metrics(val_metrics[name], predictions[name], batch)

    def on_validation_epoch_end(self) -> None:
        for name, metrics in _metric_collections(self.val_metrics).items():
            for key, value in scalar_metrics(metrics.compute()).items():
                self.log(f"val/{name}/{key}", value, prog_bar=False)
            metrics.reset()

    def configure_optimizers(self):
        params = [p for p in self.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(params, lr=self.hparams.learning_rate, weight_decay=self.hparams.weight_decay)
        warmup, total = self.hparams.warmup_steps, max(self.hparams.max_steps, 1)

        def factor(step: int) -> float:
            if step < warmup:
                return (step + 1) / warmup
            progress = min((step - warmup) / max(total - warmup, 1), 1.0)
            return 0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * progress))

        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}


def _metric_collections(modules: nn.ModuleDict) -> dict[str, MetricCollection]:
    """``val_metrics``' entries, typed as what the heads' ``make_metrics`` built (``nn.ModuleDict`` is not generic
    in torch's stubs)."""
    return cast("dict[str, MetricCollection]", dict(modules.items()))


def scalar_metrics(values: dict[str, Any]) -> dict[str, float]:
    """Keep the scalar entries of a MetricCollection result (COCO mAP also returns per-class tensors)."""
    out = {}
    for key, value in values.items():
        if isinstance(value, torch.Tensor) and value.numel() == 1:
            out[key] = float(value)
        elif isinstance(value, (int, float)):
            out[key] = float(value)
    return out


@torch.no_grad()
def evaluate(module: PretrainModule, dataloader) -> dict[str, dict[str, float]]:
    """Head metrics of ``module`` over a dataloader (without a Trainer): {head: {metric: value}}."""
    was_training = module.training
    module.eval()
    metrics = {name: head.make_metrics() for name, head in heads_in(module.heads).items()}
    for batch in dataloader:
        batch = module.prepare_batch(batch)
        predictions = module(batch["rgb"])
        for name, head in heads_in(module.heads).items():
            head.update_metrics(metrics[name], predictions[name], batch)
    module.train(was_training)
    return {name: scalar_metrics(m.compute()) for name, m in metrics.items()}


def export_artifacts(module: PretrainModule, out_dir: str | Path, extra: dict[str, Any] | None = None) -> dict:
    """Write ``backbone.pt`` and ``<head>.pt`` per head into ``out_dir``; returns {what: path} and fingerprint."""
    out_dir = Path(out_dir)
    backbone = module.backbone
    fingerprint = save_backbone_checkpoint(backbone, out_dir / "backbone.pt")
    files: dict[str, Any] = {"backbone": str(out_dir / "backbone.pt"), "heads": {}, "backbone_fingerprint": fingerprint,
                             "backbone_name": backbone.name}
    for name, head in heads_in(module.heads).items():
        path = out_dir / f"{name}.pt"
        save_head(head, path, fingerprint, backbone.name, extra or {})
        files["heads"][name] = str(path)
    return files


def save_head(head: Head, path: Path, fingerprint: str, backbone_name: str, extra: dict[str, Any]) -> None:
    """Save one head as a head checkpoint (:func:`mvfm.perception.heads.save_head_checkpoint`) that records the
    backbone it was trained on (fingerprint and name)."""
    save_head_checkpoint(path, head, extra={"backbone_fingerprint": fingerprint, "backbone_name": backbone_name,
                                            **extra})
