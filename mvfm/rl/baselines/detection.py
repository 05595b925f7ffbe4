"""The detector's per-class score maps: the frozen detection output that RPLS and SP read.

The det head (R-FCN, ``plugins/mvfm-head-det``) scores a region by position-sensitive RoI pooling of its class
maps ``cls_maps(conv_new(f_im))`` and voting over the k x k bins. :func:`det_score_maps` scores one region per
f_im cell, a square of ``box_px`` pixels (the middle anchor size, 64 px by default) centred on the cell, and
softmaxes the votes over the C+1 labels: ``(B, C+1, h, w)``, channel ``c`` the detector's probability that the
region around the cell is an object of head label ``c`` (0: background). No RPN, thresholds or NMS are involved,
so the maps are a smooth, dense function of the frame; every layer involved is frozen (only the det head's
``embedding`` conv is a policy parameter, and RPLS and SP do not use it), so the maps are cached per state and
filled into the feature tables like any head trunk output.

Only the head's R-FCN layers are read (``conv_new``, ``cls_maps``, ``k``, ``feature_stride``, ``num_classes``):
another det head implementation with those attributes works too.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn


def det_score_maps(head: nn.Module, f_im: Tensor, box_px: float | None = None) -> Tensor:
    """(B, C_in, h, w) f_im -> (B, C+1, h, w) per-class probabilities of a ``box_px`` region at every cell."""
    from torchvision.ops import ps_roi_align

    missing = [a for a in ("conv_new", "cls_maps", "k", "feature_stride", "num_classes") if not hasattr(head, a)]
    if missing:
        raise TypeError(f"the det head {type(head).__name__} has no R-FCN {missing[0]!r}: the detection score maps "
                        "need the R-FCN det head (plugins/mvfm-head-det)")
    rfcn: Any = head  # the plugin's R-FCN head (checked above); its class is not importable from here
    if box_px is None:
        sizes = rfcn.hparams().get("anchor_sizes_px", (32, 64, 128)) if hasattr(rfcn, "hparams") else (64,)
        box_px = float(sorted(sizes)[len(sizes) // 2])
    b, _, h, w = f_im.shape
    stride = float(rfcn.feature_stride)
    ps_cls = rfcn.cls_maps(rfcn.conv_new(f_im)).float()  # torchvision's CPU PS-RoI kernel is float32 only
    ys, xs = torch.meshgrid((torch.arange(h, device=f_im.device, dtype=torch.float32) + 0.5) * stride,
                            (torch.arange(w, device=f_im.device, dtype=torch.float32) + 0.5) * stride, indexing="ij")
    half = box_px / 2
    boxes = torch.stack([xs - half, ys - half, xs + half, ys + half], -1).reshape(-1, 4)  # row-major cells
    rois = torch.cat([torch.full((h * w, 1), float(i), device=f_im.device) for i in range(b)]
                     ) if b else boxes.new_zeros(0, 1)
    rois = torch.cat([rois, boxes.repeat(b, 1)], 1)
    votes = ps_roi_align(ps_cls, rois, rfcn.k, spatial_scale=1.0 / stride, sampling_ratio=2).mean((2, 3))
    probs = torch.softmax(votes, -1)  # (B*h*w, C+1)
    return probs.reshape(b, h, w, rfcn.num_classes + 1).permute(0, 3, 1, 2).contiguous()
