"""Ground-truth frames: an env's semantic and depth maps encoded into its ``rgb`` frame.

A simulator that offers ground-truth frames (ProcRoom ``ground_truth_frames=True``) writes them with
:func:`encode_ground_truth` (red = semantic class id, green = depth in steps of :data:`DEPTH_STEP_M`);
:class:`mvfm.perception.ground_truth.GroundTruthBackbone` decodes them into the policy's feature map.
"""

from __future__ import annotations

import numpy as np

DEPTH_STEP_M = 0.04
"""Depth resolution of an encoded frame: 255 steps cover 10.2 m."""


def encode_ground_truth(semantic: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(H, W) class ids and (H, W) depth in metres -> an (H, W, 3) uint8 frame (red: class, green: depth)."""
    if semantic.max(initial=0) > 255:
        raise ValueError("class ids above 255 cannot be encoded in a uint8 frame")
    out = np.zeros((*semantic.shape, 3), np.uint8)
    out[..., 0] = semantic
    out[..., 1] = np.clip(np.rint(np.nan_to_num(depth, nan=0.0) / DEPTH_STEP_M), 0, 255).astype(np.uint8)
    return out
