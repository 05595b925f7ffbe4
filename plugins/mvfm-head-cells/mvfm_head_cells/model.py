"""The ``cells`` head: per stride-16 cell, the class fractions, the mean and the nearest depth, from f_im.

These are exactly the channels the ground-truth backbone gives the navigation bound
(:class:`mvfm.perception.ground_truth.GroundTruthBackbone`, ``model.backbone=ground_truth``): the head's ground truth
is :func:`mvfm.perception.ground_truth.cell_features` of the batch's ``semantic`` and ``depth``, the function that
backbone computes its f_im with, and its embedding is its prediction, in the same channel order and units. A policy
on ``--heads cells`` therefore sees the layout the bound's policy sees, predicted from RGB instead of read from the
simulator.

Network: ``num_layers`` 3x3 convs (``hidden_channels``, ReLU) on f_im, then the pointwise ``embedding`` conv to
``num_classes + 2`` raw channels; the first ``num_classes`` go through a softmax over the classes (fractions that sum
to 1 per cell, as the ground truth's do), the last two through a softplus (mean and nearest depth in metres,
positive).

Loss: the soft-label cross-entropy of the predicted fractions against the true fractions (its gradient is that of
the KL divergence, which reaches 0 when the fractions match; the cross-entropy itself bottoms out at the true
fractions' entropy, reported as ``fraction_kl`` beside it), plus ``depth_weight`` times the L1 distance of the log
depths of the two depth channels, averaged over the cells whose true nearest depth is positive and finite. An L1 on
log depth is a relative error (``|log d - log d*|`` is about ``|d - d*| / d*`` for small errors), the quantity the
``*_depth_abs_rel`` metrics measure, so a near obstacle weighs as much as a far wall.

Metrics (held-out, per cell, the names :mod:`mvfm.perception.navmetrics` gives the seg and dep heads' cell figures):
``cell_fraction_l1`` (sum over classes of the absolute fraction error, 0..2, averaged over cells),
``cell_mean_depth_abs_rel`` and ``cell_min_depth_abs_rel`` (``|d - d*| / d*`` over the cells whose true nearest depth
is positive); ``mvfm pretrain`` adds ``target_cell_ap`` (navmetrics). The trivial predictor gives every cell its
position's mean over the training frames (fractions, mean and nearest depth).

Frames whose side is not a multiple of 16 give an f_im with one more row or column than the whole cells of the
ground truth (``ceil`` against ``floor``); the loss and the metrics use the whole cells only (the top-left ones).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchmetrics import Metric, MetricCollection

from mvfm.envs.procroom.catalog import CLASS_NAMES
from mvfm.perception.ground_truth import STRIDE, cell_features
from mvfm.perception.head import Head, ShowPanel

METRIC_KINDS = ("fraction_l1", "mean_depth_abs_rel", "min_depth_abs_rel")
"""What a :class:`CellError` measures."""
STATISTICS_BATCH = 64
"""Training frames turned into cell maps at a time by the trivial predictor."""


def _valid_depth(truth: Tensor, num_classes: int) -> Tensor:
    """(B, h, w) bool: cells whose true nearest depth is positive and finite (and so their mean depth too)."""
    mean, nearest = truth[:, num_classes], truth[:, num_classes + 1]
    return torch.isfinite(mean) & torch.isfinite(nearest) & (nearest > 0)


class CellError(Metric):
    """One per-cell error of a predicted cell map against the true one, both (B, num_classes + 2, h, w).

    ``fraction_l1``: the sum over classes of the absolute fraction errors, averaged over every cell;
    ``mean_depth_abs_rel`` / ``min_depth_abs_rel``: ``|d - d*| / d*`` of the mean / nearest depth, averaged over the
    cells whose true nearest depth is positive (:mod:`mvfm.perception.navmetrics`'s definitions).
    """

    full_state_update = False
    total: Tensor
    count: Tensor

    def __init__(self, kind: str, num_classes: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if kind not in METRIC_KINDS:
            raise ValueError(f"unknown cell error {kind!r}; choose one of {', '.join(METRIC_KINDS)}")
        self.kind, self.num_classes = kind, int(num_classes)
        self.add_state("total", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, predicted: Tensor, truth: Tensor) -> None:
        """Add one batch of predicted and true cell maps (the same shape)."""
        predicted, truth = predicted.double(), truth.double()
        c = self.num_classes
        if self.kind == "fraction_l1":
            error = (predicted[:, :c] - truth[:, :c]).abs().sum(1)
            self.total += error.sum()
            self.count += error.numel()
            return
        channel = c if self.kind == "mean_depth_abs_rel" else c + 1
        valid = _valid_depth(truth, c)
        relative = (predicted[:, channel] - truth[:, channel]).abs() / truth[:, channel].clamp_min(1e-6)
        self.total += relative[valid].sum()
        self.count += valid.sum()

    def compute(self) -> Tensor:
        return (self.total / self.count.clamp_min(1)).float()


class CellsHead(Head):
    """3x3 convs on f_im and a pointwise conv to per-cell class fractions (softmax) and depths (softplus, metres)."""

    name: ClassVar[str] = "cells"
    ground_truth: ClassVar[tuple[str, ...]] = ("semantic", "depth")

    def __init__(
        self,
        in_channels: int = 1024,
        num_classes: int | None = None,
        hidden_channels: int = 128,
        num_layers: int = 3,
        depth_weight: float = 1.0,
    ) -> None:
        """Build the head.

        Args:
            in_channels: channels of f_im.
            num_classes: class channels, indexed by the batch's ``semantic`` class ids; None: ProcRoom's classes
                (``mvfm.envs.procroom.catalog.CLASS_NAMES``, what the ground-truth backbone uses on ProcRoom).
            hidden_channels: width of the 3x3 convs.
            num_layers: number of 3x3 convs (at least 1).
            depth_weight: weight of the log-depth L1 beside the fractions' cross-entropy in the loss.
        """
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"num_layers must be at least 1, got {num_layers}")
        self.num_classes = len(CLASS_NAMES) if num_classes is None else int(num_classes)
        if self.num_classes < 1:
            raise ValueError(f"num_classes must be at least 1, got {num_classes}")
        self.class_names: tuple[str, ...] = (
            CLASS_NAMES if self.num_classes == len(CLASS_NAMES) else tuple(str(i) for i in range(self.num_classes))
        )
        self.depth_weight = float(depth_weight)
        self.embedding_channels = self.num_classes + 2
        layers: list[nn.Module] = []
        for i in range(num_layers):
            layers += [nn.Conv2d(in_channels if i == 0 else hidden_channels, hidden_channels, 3, padding=1),
                       nn.ReLU(inplace=True)]
        self.trunk = nn.Sequential(*layers)
        self.embedding = nn.Conv2d(hidden_channels, self.embedding_channels, 1)

    # -- network --------------------------------------------------------------------------------------------
    def _cells(self, raw: Tensor) -> Tensor:
        """Raw (B, num_classes + 2, h, w) -> the cell map: softmax fractions, softplus depths (float32)."""
        raw = raw.float()  # softmax and softplus in float32 under bf16 autocast
        c = self.num_classes
        return torch.cat([raw[:, :c].softmax(1), F.softplus(raw[:, c:])], 1)

    def embed(self, features: Tensor) -> Tensor:
        """The predicted cell map, (B, num_classes + 2, h, w) in the ground-truth backbone's order and units."""
        return self._cells(self.embedding(self.trunk(features)))

    def forward(self, features: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """f_im -> (cell map, {"cells": the cell map, "class_logits": (B, num_classes, h, w)})."""
        raw = self.embedding(self.trunk(features))
        cells = self._cells(raw)
        return cells, {"cells": cells, "class_logits": raw[:, : self.num_classes].float()}

    # -- ground truth -----------------------------------------------------------------------------------------
    def targets(self, batch: Mapping[str, Any]) -> Tensor:
        """The true cell map of a batch: :func:`cell_features` of ``semantic`` and ``depth``."""
        missing = [k for k in ("semantic", "depth") if k not in batch]
        if missing:
            raise KeyError(f"the cells head's ground truth is batch['semantic'] and batch['depth']; the batch lacks "
                           f"{missing} (it has {sorted(batch)})")
        return cell_features(batch["semantic"], batch["depth"].float(), self.num_classes)

    @staticmethod
    def _whole_cells(predicted: Tensor, truth: Tensor) -> Tensor:
        """The predicted cells that cover a whole cell of the ground truth (module docstring)."""
        return predicted[..., : truth.shape[-2], : truth.shape[-1]]

    def loss(self, predictions: dict[str, Tensor], batch: dict[str, Any]) -> dict[str, Tensor]:
        """Soft-label cross-entropy of the fractions + ``depth_weight`` x log-depth L1 (module docstring)."""
        truth = self.targets(batch)
        c = self.num_classes
        logits = self._whole_cells(predictions["class_logits"], truth)
        cells = self._whole_cells(predictions["cells"], truth)
        fractions = truth[:, :c]
        cross_entropy = -(fractions * logits.log_softmax(1)).sum(1).mean()
        entropy = -(fractions * fractions.clamp_min(1e-12).log()).sum(1).mean()
        valid = _valid_depth(truth, c)
        log_error = (cells[:, c:].clamp_min(1e-3).log() - truth[:, c:].clamp_min(1e-3).log()).abs().sum(1)
        depth_l1 = (log_error * valid).sum() / valid.sum().clamp_min(1)
        loss = cross_entropy + self.depth_weight * depth_l1
        return {"loss": loss, "fraction_ce": cross_entropy.detach(), "fraction_kl": (cross_entropy - entropy).detach(),
                "log_depth_l1": depth_l1.detach()}

    # -- metrics ----------------------------------------------------------------------------------------------
    def make_metrics(self) -> MetricCollection:
        """``cell_fraction_l1``, ``cell_mean_depth_abs_rel`` and ``cell_min_depth_abs_rel`` (:class:`CellError`)."""
        return MetricCollection({f"cell_{kind}": CellError(kind, self.num_classes) for kind in METRIC_KINDS})

    def update_metrics(self, metrics: MetricCollection, predictions: dict[str, Tensor], batch: dict[str, Any]) -> None:
        """Compare the predicted cell map with the batch's true one, on the whole cells."""
        truth = self.targets(batch)
        metrics.update(self._whole_cells(predictions["cells"].detach(), truth), truth)

    def trivial_baseline(self, train: Mapping[str, Any], batches: Iterable[dict[str, Any]]) -> MetricCollection:
        """Every cell gets its position's mean over the training frames of the class fractions and of the mean and
        nearest depth (each depth averaged over the frames where that cell's depth is valid)."""
        semantic, depth = np.asarray(train["semantic"]), np.asarray(train["depth"])
        total: Tensor | None = None
        valid_count: Tensor | None = None
        for start in range(0, len(semantic), STATISTICS_BATCH):
            cells = cell_features(torch.from_numpy(semantic[start:start + STATISTICS_BATCH]),
                                  torch.from_numpy(depth[start:start + STATISTICS_BATCH]).float(),
                                  self.num_classes).double()
            valid = _valid_depth(cells, self.num_classes)[:, None]
            cells[:, self.num_classes:] = torch.where(valid, cells[:, self.num_classes:], 0.0)
            total = cells.sum(0) if total is None else total + cells.sum(0)
            valid_count = valid.sum(0) if valid_count is None else valid_count + valid.sum(0)
        if total is None or valid_count is None:
            raise ValueError("no training frames to take the cells' statistics of")
        prior = total / len(semantic)
        prior[self.num_classes:] = total[self.num_classes:] / valid_count.clamp_min(1)
        metrics = self.make_metrics()
        for batch in batches:
            truth = self.targets(batch)
            predicted = prior.float()[None, :, : truth.shape[-2], : truth.shape[-1]].expand(len(truth), -1, -1, -1)
            metrics.update(predicted, truth)
        return metrics

    # -- pictures ---------------------------------------------------------------------------------------------
    def show_panels(self, predictions: dict[str, Tensor], batch: dict[str, Any],
                    score_threshold: float = 0.3) -> list[ShowPanel]:
        """The majority class and the mean depth of each cell, drawn at frame size (ground truth beside them when
        the batch holds ``semantic`` and ``depth``)."""
        size = tuple(batch["rgb"].shape[-2:])

        def pictures(cells: Tensor) -> tuple[np.ndarray, np.ndarray]:
            up = F.interpolate(cells.detach().float(), scale_factor=STRIDE, mode="nearest")
            up = F.pad(up, (0, max(size[1] - up.shape[-1], 0), 0, max(size[0] - up.shape[-2], 0)), mode="replicate")
            up = up[..., : size[0], : size[1]]
            return (up[:, : self.num_classes].argmax(1).cpu().numpy(), up[:, self.num_classes].cpu().numpy())

        classes, depth = pictures(predictions["cells"])
        panels: list[ShowPanel] = []
        if "semantic" in batch and "depth" in batch:
            true_classes, true_depth = pictures(self.targets(batch))
            panels += [(f"{self.name}: true majority class", "mask", true_classes),
                       (f"{self.name}: true mean depth (m)", "depth", true_depth)]
        panels += [(f"{self.name}: majority class", "mask", classes), (f"{self.name}: mean depth (m)", "depth", depth)]
        return panels
