"""Helpers of the perception tests: tiny head configs; the synthetic batch and f_im are the shipped contract's."""

from __future__ import annotations

import inspect

from mvfm.contracts import FEATURE_CHANNELS, make_batch, make_features
from mvfm.perception.heads import available_heads, head_class

__all__ = ["FEATURE_CHANNELS", "SMALL_HEAD_KWARGS", "case_id", "head_cases", "make_batch", "make_features"]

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
    "cells": {"hidden_channels": 16, "num_layers": 2},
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
