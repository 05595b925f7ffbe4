"""Test doubles: a synthetic ``render_views`` and a tiny segmentation head following the Head protocol."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mvfm.envs.contract import boxes_from_instances
from mvfm.envs.procroom.catalog import CLASS_ID, CLASS_NAMES
from mvfm.perception.head import Head

OBJECTS = ("bed", "fridge", "sofa")
COLOURS = {"bed": (200, 40, 40), "fridge": (40, 200, 40), "sofa": (40, 40, 200)}
CALLS: list[tuple[tuple[str, ...], int, int]] = []
"""Every (room_ids, num_views, seed) the fake renderer was asked for."""


def fake_render_views(room_ids, num_views, frame_size_px, seed, modalities, stereo_baseline_m=None):
    """Frames of a wall over a floor with 1-2 coloured boxes: learnable seg/depth/boxes ground truth."""
    CALLS.append((tuple(room_ids), num_views, seed))
    rng = np.random.default_rng(seed)
    s = frame_size_px
    for _ in range(num_views):
        tint = rng.integers(60, 140, 3)
        rgb = np.zeros((s, s, 3), np.float64)
        semantic = np.zeros((s, s), np.uint8)
        instance = np.zeros((s, s), np.uint16)
        rows = np.arange(s)[:, None].repeat(s, 1)
        horizon = s // 2
        rgb[:horizon] = tint
        semantic[:horizon] = CLASS_ID["wall"]
        rgb[horizon:] = tint[::-1] * 0.6
        semantic[horizon:] = CLASS_ID["floor"]
        depth = np.where(rows < horizon, 6.0, 1.0 + 5.0 * (s - 1 - rows) / max(s - horizon, 1)).astype(np.float32)
        classes = [0]
        for k in range(int(rng.integers(1, 3))):
            name = OBJECTS[int(rng.integers(len(OBJECTS)))]
            w, h = int(rng.integers(s // 4, s // 2)), int(rng.integers(s // 4, s // 2))
            x0, y0 = int(rng.integers(0, s - w)), int(rng.integers(s // 4, s - h))
            rgb[y0 : y0 + h, x0 : x0 + w] = COLOURS[name]
            semantic[y0 : y0 + h, x0 : x0 + w] = CLASS_ID[name]
            instance[y0 : y0 + h, x0 : x0 + w] = k + 1
            depth[y0 : y0 + h, x0 : x0 + w] = float(rng.uniform(1.5, 4.0))
            classes.append(CLASS_ID[name])
        rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 0, 255).astype(np.uint8)
        out: dict[str, np.ndarray] = {"rgb": rgb}
        if "depth" in modalities:
            out["depth"] = depth
        if "semantic" in modalities:
            out["semantic"] = semantic
        if "instance" in modalities:
            out["instance"] = instance
        if "boxes" in modalities:
            boxes, box_classes, box_instances = boxes_from_instances(instance, np.array(classes), 32)
            out.update(boxes=boxes, box_classes=box_classes, box_instances=box_instances)
        if stereo_baseline_m is not None:
            out["rgb_right"] = np.roll(rgb, -2, axis=1)
        yield out


class TinySegHead(Head):
    """A 1x1-conv segmentation head over all ProcRoom classes: enough to exercise the pipeline."""

    name: ClassVar[str] = "tinyseg"
    ground_truth: ClassVar[tuple[str, ...]] = ("semantic",)

    def __init__(self, in_channels: int = 1024, embedding_channels: int = 8) -> None:
        super().__init__()
        self.embedding_channels = embedding_channels
        self.num_classes = len(CLASS_NAMES) - 1
        self.classifier = nn.Conv2d(in_channels, len(CLASS_NAMES), 1)
        self.embedding = nn.Conv2d(len(CLASS_NAMES), embedding_channels, 1)

    def forward(self, features):
        logits = self.classifier(features)
        return self.embedding(logits), {"logits": logits}

    def labels(self, semantic):
        return semantic.long()

    def _full(self, logits, size):
        return F.interpolate(logits, size=size, mode="bilinear", align_corners=False)

    def loss(self, predictions, batch):
        target = batch["semantic"]
        loss = F.cross_entropy(self._full(predictions["logits"], target.shape[-2:]), target)
        return {"loss": loss}

    def make_metrics(self):
        from torchmetrics import MetricCollection
        from torchmetrics.classification import MulticlassJaccardIndex

        return MetricCollection({"miou": MulticlassJaccardIndex(len(CLASS_NAMES), average="macro")})

    def trivial_baseline(self, train, batches):
        """The majority label of the training frames (the Head hook pretraining reports beside the learned metrics)."""
        majority = int(torch.bincount(torch.as_tensor(train["semantic"]).long().flatten()).argmax())
        metrics = self.make_metrics()
        for batch in batches:
            metrics.update(torch.full_like(batch["semantic"], majority), batch["semantic"])
        return metrics

    def update_metrics(self, metrics, predictions, batch):
        target = batch["semantic"]
        metrics.update(self._full(predictions["logits"].detach(), target.shape[-2:]).argmax(1), target)


def register_tiny_head() -> None:
    from mvfm.perception.head import HEADS

    HEADS.register("tinyseg", "tests.perception.pretrain.fakes:TinySegHead", override=True)


def fixed_torch_threads() -> None:
    torch.set_num_threads(1)
