"""Ground-truth perception: the env's own semantic and depth maps fed to the policy in place of learned heads.

An upper bound that tells a perception problem from a policy problem. The env encodes its ground truth into the
observation's ``rgb`` frame with :func:`mvfm.envs.ground_truth.encode_ground_truth` (ProcRoom
``ground_truth_frames=True``: red = semantic class id, green = depth in steps of :data:`DEPTH_STEP_M`), so every
fast path that works on frames (offline caches, whole-scene feature tables, the evaluation) works unchanged;
:class:`GroundTruthBackbone` (``model.backbone=ground_truth``, with ``--heads none``) decodes a frame into an f_im
at the usual stride 16: per cell, the fraction of pixels of each class, the mean depth and the nearest depth
(metres), computed by :func:`cell_features`, which the ``cells`` head plugin (``plugins/mvfm-head-cells``) also
takes its ground truth from, so that a learned head predicts exactly what the bound's policy sees.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mvfm.envs.ground_truth import DEPTH_STEP_M, encode_ground_truth

GROUND_TRUTH_BACKBONE = "ground_truth"
"""The ``model.backbone`` name of :class:`GroundTruthBackbone`."""
STRIDE = 16
"""Frame pixels per cell side (the backbone's stride)."""


def cell_features(semantic: torch.Tensor, depth_m: torch.Tensor, num_classes: int) -> torch.Tensor:
    """Per stride-16 cell: the fraction of pixels of each class, the mean depth and the nearest depth.

    Args:
        semantic: (B, H, W) class ids (any integer dtype); ids outside ``0..num_classes-1`` count as the nearest
            valid id.
        depth_m: (B, 1, H, W) or (B, H, W) depth in metres.
        num_classes: the class channels.

    Returns:
        (B, num_classes + 2, H // 16, W // 16) float32: ``num_classes`` class fractions (summing to 1 per cell),
        then the mean and the minimum depth (metres). Rows and columns past the last whole cell are left out.
    """
    if depth_m.dim() == 3:
        depth_m = depth_m[:, None]
    onehot = F.one_hot(semantic.long().clamp(0, num_classes - 1), num_classes).permute(0, 3, 1, 2).float()
    fractions = F.avg_pool2d(onehot, STRIDE)
    mean_depth = F.avg_pool2d(depth_m, STRIDE)
    min_depth = -F.max_pool2d(-depth_m, STRIDE)
    return torch.cat([fractions, mean_depth, min_depth], 1)


class GroundTruthBackbone(nn.Module):
    """Encoded ground-truth frames -> (B, num_classes + 2, H/16, W/16): class fractions, mean and min depth."""

    def __init__(self, num_classes: int) -> None:
        super().__init__()
        self.name = GROUND_TRUTH_BACKBONE
        self.num_classes = int(num_classes)
        self.out_channels = self.num_classes + 2

    def normalize(self, rgb_uint8: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 encoded frames -> (B, 3, H, W) float channel values (no scaling)."""
        return rgb_uint8.permute(0, 3, 1, 2).float()

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) float channel values (:meth:`normalize`) -> :func:`cell_features` of the decoded frames."""
        return cell_features(frames[:, 0], frames[:, 1:2] * DEPTH_STEP_M, self.num_classes)


__all__ = ["DEPTH_STEP_M", "GROUND_TRUTH_BACKBONE", "STRIDE", "GroundTruthBackbone", "cell_features", "encode_ground_truth"]
