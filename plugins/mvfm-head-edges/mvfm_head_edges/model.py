"""Example third-party head ``edges``: depth-discontinuity maps predicted from f_im.

The ground truth is derived from the depth frame, so any dataset with depth trains it: a pixel is an edge
when the log depth jumps by more than ``edge_threshold`` to a 4-neighbour (a relative depth change of about
``edge_threshold`` between adjacent pixels: an occlusion boundary, not a floor receding smoothly).

Network: a 3x3 conv (``hidden_channels``, ReLU) on f_im, a 1x1 conv to ``stride**2`` logits per cell and a
pixel shuffle back to the frame's resolution. The hidden features feed the pointwise ``embedding`` conv.
Loss: class-balanced binary cross-entropy (edges are rare; HED's weighting). Metrics: F1 and IoU of the edge
class (torchmetrics, threshold 0.5).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mvfm.perception.head import Head


def depth_edges(depth: Tensor, edge_threshold: float = 0.15) -> Tensor:
    """(B, H, W) metres -> (B, H, W) bool: both pixels of any 4-neighbour pair whose log depths differ by more
    than ``edge_threshold``. Invalid depth (<= 0 or not finite) never makes an edge."""
    valid = torch.isfinite(depth) & (depth > 0)
    log_d = torch.log(torch.where(valid, depth, torch.ones_like(depth)))
    edges = torch.zeros_like(valid)
    dx = (log_d[..., :, 1:] - log_d[..., :, :-1]).abs() > edge_threshold
    dx &= valid[..., :, 1:] & valid[..., :, :-1]
    dy = (log_d[..., 1:, :] - log_d[..., :-1, :]).abs() > edge_threshold
    dy &= valid[..., 1:, :] & valid[..., :-1, :]
    edges[..., :, 1:] |= dx
    edges[..., :, :-1] |= dx
    edges[..., 1:, :] |= dy
    edges[..., :-1, :] |= dy
    return edges


class EdgesHead(Head):
    """Depth-discontinuity head: 3x3 conv, pixel-shuffled edge logits, pointwise embedding."""

    name: ClassVar[str] = "edges"
    ground_truth: ClassVar[tuple[str, ...]] = ("depth",)

    def __init__(
        self,
        in_channels: int = 1024,
        embedding_channels: int = 32,
        hidden_channels: int = 128,
        feature_stride: int = 16,
        edge_threshold: float = 0.15,
    ) -> None:
        """Build the head.

        Args:
            in_channels: channels of f_im.
            embedding_channels: channels of the edge embedding fused by the policy.
            hidden_channels: width of the 3x3 conv whose output feeds the logits and the embedding.
            feature_stride: frame pixels per f_im cell (the logits are pixel-shuffled by this factor).
            edge_threshold: log-depth jump between neighbouring pixels that makes an edge.
        """
        super().__init__()
        self.embedding_channels = embedding_channels
        self.feature_stride = feature_stride
        self.edge_threshold = edge_threshold
        self.hidden = nn.Sequential(
            nn.Conv2d(in_channels, hidden_channels, 3, padding=1), nn.ReLU(inplace=True)
        )
        self.logits = nn.Conv2d(hidden_channels, feature_stride**2, 1)
        self.embedding = nn.Conv2d(hidden_channels, embedding_channels, 1)

    def embed(self, features: Tensor) -> Tensor:
        """The policy path: the 3x3 conv and the embedding conv (no edge logits)."""
        return self.embedding(self.hidden(features))

    def forward(self, features: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """f_im (B, C, h, w) -> (embedding (B, E, h, w), {"edge_logits": (B, h*stride, w*stride)})."""
        hidden = self.hidden(features)
        logits = F.pixel_shuffle(self.logits(hidden), self.feature_stride)[:, 0]
        return self.embedding(hidden), {"edge_logits": logits}

    def _target(self, predictions: dict[str, Tensor], batch: dict[str, Any]) -> tuple[Tensor, Tensor]:
        if "depth" not in batch:
            raise KeyError(
                f"the edges head derives its ground truth from batch['depth']; the batch has {sorted(batch)}"
            )
        target = depth_edges(batch["depth"].float(), self.edge_threshold)
        logits = predictions["edge_logits"]
        if logits.shape[-2:] != target.shape[-2:]:  # frames not divisible by the stride
            logits = F.interpolate(
                logits[:, None], size=target.shape[-2:], mode="bilinear", align_corners=False
            )[:, 0]
        return logits, target

    def loss(self, predictions: dict[str, Tensor], batch: dict[str, Any]) -> dict[str, Tensor]:
        """Binary cross-entropy with edges up-weighted by the negative/positive ratio (clamped to 1..50)."""
        logits, target = self._target(predictions, batch)
        positives = target.sum().clamp_min(1)
        pos_weight = ((target.numel() - positives) / positives).clamp(1.0, 50.0)
        loss = F.binary_cross_entropy_with_logits(logits, target.float(), pos_weight=pos_weight)
        return {"loss": loss, "edge_fraction": (positives / target.numel()).detach()}

    def make_metrics(self):
        """F1 and IoU of the edge class at probability 0.5."""
        from torchmetrics import MetricCollection
        from torchmetrics.classification import BinaryF1Score, BinaryJaccardIndex

        return MetricCollection({"edge_f1": BinaryF1Score(), "edge_iou": BinaryJaccardIndex()})

    def update_metrics(self, metrics, predictions: dict[str, Tensor], batch: dict[str, Any]) -> None:
        """Update with edge probabilities against the depth-derived edges."""
        logits, target = self._target(predictions, batch)
        metrics.update(torch.sigmoid(logits.detach()), target.long())
