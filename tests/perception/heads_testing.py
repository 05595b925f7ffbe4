"""Helpers of the perception tests: tiny head configs, a synthetic batch and f_im."""

from __future__ import annotations

import inspect

import torch

from mvfm.envs.procroom.catalog import CLASS_ID
from mvfm.perception.heads import available_heads, head_class

FEATURE_CHANNELS = 16
"""f_im channels in the tests (the real backbone gives 1024); heads take it as in_channels."""

SMALL_HEAD_KWARGS: dict[str, dict] = {
    "seg": {"aspp_channels": 16, "embedding_channels": 8},
    "dep": {"decoder_channels": (32, 16, 16, 8, 8), "embedding_channels": 8},
    "det": {
        "hidden_channels": 16,
        "rpn_channels": 16,
        "embedding_channels": 8,
        "anchor_sizes_px": (16, 32, 64),
        "pre_nms_proposals": 400,
        "rois_per_image": 32,
    },
    "edges": {"hidden_channels": 16, "embedding_channels": 8},
}
"""Narrow versions of the known heads (speed); any other installed head gets only ``in_channels``."""


def head_cases() -> list[tuple[str, dict]]:
    """(name, constructor kwargs) of every installed head, plus the stereo mode of ``dep``."""
    cases = []
    for name in available_heads():
        kwargs = dict(SMALL_HEAD_KWARGS.get(name, {}))
        try:
            params = inspect.signature(head_class(name).__init__).parameters
        except Exception:  # a broken plugin: let the test report it
            params = {}
        if "in_channels" in params:
            kwargs["in_channels"] = FEATURE_CHANNELS
        cases.append((name, kwargs))
        if name == "dep":
            cases.append((name, {**kwargs, "mode": "stereo"}))
    return cases


def case_id(case: tuple[str, dict]) -> str:
    name, kwargs = case
    return f"{name}-{kwargs['mode']}" if "mode" in kwargs else name


def make_batch(batch_size: int = 2, size_px: int = 64, seed: int = 0) -> dict:
    """A batch with every ground truth of the contract, simple enough to be learnt in a few steps.

    The top half is wall at 4 m; the bottom-left quadrant a table at 2 m and the bottom-right a fridge at
    1 m (so depth edges lie on the quadrant borders); each object is boxed. The right stereo view is the
    left one shifted by 2 pixels.
    """
    g = torch.Generator().manual_seed(seed)
    h = w = size_px
    rgb = torch.randn(batch_size, 3, h, w, generator=g)
    semantic = torch.full((batch_size, h, w), CLASS_ID["wall"], dtype=torch.long)
    depth = torch.full((batch_size, h, w), 4.0)
    semantic[:, h // 2 :, : w // 2] = CLASS_ID["table"]
    semantic[:, h // 2 :, w // 2 :] = CLASS_ID["fridge"]
    depth[:, h // 2 :, : w // 2] = 2.0
    depth[:, h // 2 :, w // 2 :] = 1.0
    rgb[:, 0][semantic == CLASS_ID["table"]] += 2.0
    rgb[:, 1][semantic == CLASS_ID["fridge"]] += 2.0
    boxes = [torch.tensor([[0.0, h / 2, w / 2, h], [w / 2, h / 2, w, h]]) for _ in range(batch_size)]
    labels = [torch.tensor([CLASS_ID["table"], CLASS_ID["fridge"]]) for _ in range(batch_size)]
    return {
        "rgb": rgb,
        "rgb_right": torch.roll(rgb, shifts=-2, dims=-1),
        "semantic": semantic,
        "depth": depth,
        "boxes": boxes,
        "box_labels": labels,
        "focal_px": float(w) / 2,
        "stereo_baseline_m": 0.1,
    }


def make_features(batch_size: int = 2, size_px: int = 64, seed: int = 0) -> torch.Tensor:
    """A fixed random f_im for a frame of ``size_px`` (stride 16), correlated with ``make_batch``'s layout."""
    g = torch.Generator().manual_seed(seed + 1)
    cells = size_px // 16
    f = torch.randn(batch_size, FEATURE_CHANNELS, cells, cells, generator=g) * 0.5
    f[:, 0, cells // 2 :, : cells // 2] += 2.0  # table cells
    f[:, 1, cells // 2 :, cells // 2 :] += 2.0  # fridge cells
    return f
