"""Ground-truth perception: the env's own semantic and depth maps fed to the policy in place of learned heads.

An upper bound that tells a perception problem from a policy problem. The env encodes its ground truth into the
observation's ``rgb`` frame with :func:`mvfm.envs.ground_truth.encode_ground_truth` (ProcRoom
``ground_truth_frames=True``: red = semantic class id, green = depth in steps of :data:`DEPTH_STEP_M`), so every
fast path that works on frames (offline caches, whole-scene feature tables, the evaluation) works unchanged;
:class:`GroundTruthBackbone` (``model.backbone=ground_truth``, with ``--heads none``) decodes a frame into an f_im
at the usual stride 16: per cell, the fraction of pixels of each class, the mean depth and the nearest depth
(metres).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mvfm.envs.ground_truth import DEPTH_STEP_M, encode_ground_truth

GROUND_TRUTH_BACKBONE = "ground_truth"
"""The ``model.backbone`` name of :class:`GroundTruthBackbone`."""
STRIDE = 16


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
        semantic = frames[:, 0].long().clamp(0, self.num_classes - 1)
        depth = frames[:, 1:2] * DEPTH_STEP_M
        onehot = F.one_hot(semantic, self.num_classes).permute(0, 3, 1, 2).float()
        fractions = F.avg_pool2d(onehot, STRIDE)
        mean_depth = F.avg_pool2d(depth, STRIDE)
        min_depth = -F.max_pool2d(-depth, STRIDE)
        return torch.cat([fractions, mean_depth, min_depth], 1)


__all__ = ["DEPTH_STEP_M", "GROUND_TRUTH_BACKBONE", "GroundTruthBackbone", "encode_ground_truth"]
