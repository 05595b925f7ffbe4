"""Held-out metrics that say what navigation needs from the heads, each beside a trivial predictor's.

The pretraining's own head metrics (``Head.make_metrics``) average over every label. A navigator needs less and
more: its targets (24 small object classes) must be visible to the heads, and the policy reads per stride-16 cell
what the ground-truth backbone (:mod:`mvfm.perception.ground_truth`) gives the bound: class fractions, the mean
and the nearest depth. :func:`navigation_metrics` measures, on the held-out frames of a pretraining dataset:

- seg: mIoU over the labels present in the held-out frames (``miou_present``), over the navigation-target labels
  present (``miou_targets``) and over the object labels present, background left out (``miou_objects``); per
  cell the L1 error of the label fractions (``cell_fraction_l1``, 0..2) and the average precision of "the target
  class is in this cell" over the targets of each frame's room type (``target_cell_ap``);
- dep: per cell the relative error of the mean and of the nearest depth (``cell_mean_depth_abs_rel``,
  ``cell_min_depth_abs_rel``), beside the per-pixel ``abs_rel`` of the head's own metrics;
- det: mAP@50 over every object class (``map50_objects``) and over the target classes present
  (``map50_targets``);
- cells (the ``cells`` head plugin, which predicts the ground-truth backbone's cell map itself): ``target_cell_ap``
  as seg's, scored by the predicted fraction of the target class, in ProcRoom's class ids (its ``cell_fraction_l1``
  and cell depth errors are the head's own metrics, under the names above; its fractions are over ProcRoom's
  classes, background and structure apart, so its ``cell_fraction_l1`` is not seg's, which merges them).

Trivial predictors, from statistics of the training frames: seg the majority label everywhere (mIoU) and the
mean label fractions of each cell position (cell L1; their per-cell frequency as the target-cell score); dep
the mean cell depth of each cell position; det the prior-box predictor (each class's mean box, scored by the
fraction of training frames that hold the class); cells the per-cell frequency of each class as its target-cell
score. Labels are the heads' label spaces (seg: background and
structure are label 0); class ids of the frames are ProcRoom's.

A cell oracle beside them (:func:`seg_cell_oracle`): a seg head's score maps have a stride (16, f_im's, unless its
decoder up-samples them), and score maps at stride s, up-sampled bilinearly, resolve little that is smaller than a
cell. The cell oracle knows the true label fractions of every s x s cell, up-samples them the same way and takes
the arg-max per pixel: its mIoU figures say what score maps at that stride can reach (a reference, not a strict
bound: other score values per cell may place the up-sampled boundaries differently).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from mvfm.envs.procroom.catalog import CLASS_ID, TARGETS, parse_room_id
from mvfm.perception.ground_truth import cell_features

NAVIGATION_HEADS = ("seg", "dep", "det", "cells")
"""The heads :func:`navigation_metrics` measures (by registry name)."""
CELL_PX = 16
"""Pixels per cell side: the backbone's stride, the ground-truth backbone's cell."""
BATCH = 64


def _cells(x: torch.Tensor) -> torch.Tensor:
    """(B, K, H, W) -> (B, K, H/16, W/16) cell means."""
    return F.avg_pool2d(x, CELL_PX)


def _min_cells(depth: torch.Tensor) -> torch.Tensor:
    """(B, H, W) metres -> (B, H/16, W/16) nearest depth per cell."""
    return -F.max_pool2d(-depth[:, None], CELL_PX)[:, 0]


def _onehot(labels: torch.Tensor, num_labels: int) -> torch.Tensor:
    """(B, H, W) labels -> (B, L, H, W) one-hot, all zero at ignored (negative) pixels."""
    valid = (labels >= 0)[:, None].float()
    return F.one_hot(labels.clamp_min(0), num_labels).permute(0, 3, 1, 2).float() * valid


def _room_targets(head, rooms: list[str], room_index: np.ndarray) -> torch.Tensor:
    """(N, C+1) bool: the labels of the navigation targets of each frame's room type."""
    out = torch.zeros(len(room_index), head.num_classes + 1, dtype=torch.bool)
    per_room = []
    for room in rooms:
        ids = torch.tensor([CLASS_ID[t] for t in TARGETS[parse_room_id(room)[0]]])
        per_room.append(head.labels(ids))
    for i, r in enumerate(room_index):
        out[i, per_room[int(r)]] = True
    return out


def _room_target_classes(num_classes: int, rooms: list[str], room_index: np.ndarray) -> torch.Tensor:
    """(N, num_classes) bool: the class ids of the navigation targets of each frame's room type."""
    per_room = [torch.tensor([CLASS_ID[t] for t in TARGETS[parse_room_id(room)[0]] if CLASS_ID[t] < num_classes],
                             dtype=torch.long) for room in rooms]
    out = torch.zeros(len(room_index), num_classes, dtype=torch.bool)
    for i, r in enumerate(room_index):
        out[i, per_room[int(r)]] = True
    return out


def _average_precision(scores: list[torch.Tensor], positives: list[torch.Tensor]) -> float:
    """Average precision of the concatenated scores against the positives (NaN without a positive)."""
    from torchmetrics.functional.classification import binary_average_precision

    score, positive = torch.cat(scores), torch.cat(positives)
    return float(binary_average_precision(score, positive.long())) if bool(positive.any()) else float("nan")


def target_labels(head) -> torch.Tensor:
    """The head labels of every navigation-target class."""
    return torch.unique(head.labels(torch.tensor(sorted({CLASS_ID[t] for ts in TARGETS.values() for t in ts}))))


class _Seg:
    """Accumulates the seg figures of a predictor given as per-pixel label probabilities."""

    def __init__(self, num_labels: int) -> None:
        from torchmetrics.classification import MulticlassConfusionMatrix

        self.num_labels = num_labels
        self.confusion = MulticlassConfusionMatrix(num_labels, ignore_index=-100)
        self.l1_sum, self.cells = 0.0, 0
        self.scores: list[torch.Tensor] = []
        self.positives: list[torch.Tensor] = []

    def update(self, pixel_labels: torch.Tensor, cell_fractions: torch.Tensor, cell_scores: torch.Tensor,
               labels: torch.Tensor, allowed: torch.Tensor) -> None:
        """One batch: predicted labels (B, H, W), predicted label fractions per cell (B, L, h, w), the score of
        "label in this cell" (B, L, h, w), true labels (B, H, W; -100 ignored) and the labels to score (B, L)."""
        self.confusion.update(pixel_labels, labels)
        truth = _cells(_onehot(labels, self.num_labels))
        self.l1_sum += float((truth - cell_fractions).abs().sum(1).sum())
        self.cells += truth.shape[0] * truth.shape[2] * truth.shape[3]
        mask = allowed[:, :, None, None].expand_as(truth)
        self.scores.append(cell_scores[mask])
        self.positives.append((truth > 0)[mask])

    def compute(self, present: torch.Tensor, targets: torch.Tensor) -> dict[str, float]:
        cm = self.confusion.compute().double()
        tp = cm.diag()
        iou = tp / (cm.sum(0) + cm.sum(1) - tp).clamp_min(1)
        objects = present.clone()
        objects[0] = False
        target_present = present & torch.isin(torch.arange(self.num_labels), targets)
        ap = _average_precision(self.scores, self.positives)
        return {
            "miou_present": float(iou[present].mean()),
            "miou_targets": float(iou[target_present].mean()) if bool(target_present.any()) else float("nan"),
            "miou_objects": float(iou[objects].mean()) if bool(objects.any()) else float("nan"),
            "cell_fraction_l1": self.l1_sum / max(self.cells, 1),
            "target_cell_ap": ap,
        }


class _CellTargets:
    """Accumulates ``target_cell_ap`` of a predictor given as per-cell class scores (the cells head's fractions)."""

    def __init__(self) -> None:
        self.scores: list[torch.Tensor] = []
        self.positives: list[torch.Tensor] = []

    def update(self, cell_scores: torch.Tensor, true_fractions: torch.Tensor, allowed: torch.Tensor) -> None:
        """One batch: scores and true fractions (B, C, h, w) and the classes to score (B, C)."""
        mask = allowed[:, :, None, None].expand_as(true_fractions)
        self.scores.append(cell_scores[mask])
        self.positives.append((true_fractions > 0)[mask])

    def compute(self) -> dict[str, float]:
        return {"target_cell_ap": _average_precision(self.scores, self.positives)}


def _true_cell_fractions(num_classes: int, batch: dict[str, np.ndarray]) -> torch.Tensor:
    """(B, num_classes, h, w): the class fractions of the ground-truth backbone's cell map of a batch's frames."""
    cells = cell_features(torch.from_numpy(batch["semantic"]), torch.from_numpy(batch["depth"]).float(), num_classes)
    return cells[:, :num_classes]


class _Depth:
    """Accumulates the relative error of each cell's mean and nearest depth."""

    def __init__(self) -> None:
        self.mean_sum = self.min_sum = 0.0
        self.count = 0

    def update(self, cell_mean: torch.Tensor, cell_min: torch.Tensor, depth: torch.Tensor) -> None:
        truth_mean, truth_min = _cells(depth[:, None])[:, 0], _min_cells(depth)
        valid = truth_min > 0
        self.mean_sum += float(((cell_mean - truth_mean).abs() / truth_mean.clamp_min(1e-6))[valid].sum())
        self.min_sum += float(((cell_min - truth_min).abs() / truth_min.clamp_min(1e-6))[valid].sum())
        self.count += int(valid.sum())

    def compute(self) -> dict[str, float]:
        n = max(self.count, 1)
        return {"cell_mean_depth_abs_rel": self.mean_sum / n, "cell_min_depth_abs_rel": self.min_sum / n}


class _Det:
    """mAP@50 over every class and over the target classes (torchmetrics, per-class results)."""

    def __init__(self, targets: torch.Tensor) -> None:
        from torchmetrics.detection import MeanAveragePrecision

        self.metric = MeanAveragePrecision(box_format="xyxy", iou_type="bbox", iou_thresholds=[0.5],
                                           class_metrics=True, backend="pycocotools", max_detection_thresholds=[1, 10, 100])
        self.targets = targets

    def update(self, detections: list[dict[str, torch.Tensor]], truth: list[dict[str, torch.Tensor]]) -> None:
        self.metric.update(detections, truth)

    def compute(self) -> dict[str, float]:
        result = self.metric.compute()
        per_class, classes = result["map_per_class"].reshape(-1), result["classes"].reshape(-1)
        is_target = torch.isin(classes, self.targets) & (per_class >= 0)
        return {
            "map50_objects": float(result["map_50"]),
            "map50_targets": float(per_class[is_target].mean()) if bool(is_target.any()) else float("nan"),
        }


def _batches(arrays: dict[str, np.ndarray], key: str = "rgb") -> Iterator[dict[str, np.ndarray]]:
    n = len(arrays[key])
    for start in range(0, n, BATCH):
        yield {k: v[start:start + BATCH] for k, v in arrays.items()}


def _box_truth(head, batch: dict[str, np.ndarray]) -> list[dict[str, torch.Tensor]]:
    return head.targets({"boxes": [torch.from_numpy(b) for b in batch["boxes"]],
                         "box_labels": [torch.from_numpy(c) for c in batch["box_classes"]]}, torch.device("cpu"))


def seg_cell_oracle(seg, holdout: dict[str, np.ndarray], stride_px: int) -> dict[str, float]:
    """The pixel figures (``miou_present``, ``miou_targets``, ``miou_objects``) of the cell oracle at score-map
    stride ``stride_px`` (module docstring) on the held-out frames, in ``seg``'s label space."""
    labels_all = seg.labels(torch.from_numpy(holdout["semantic"]).long())
    num_labels = seg.num_classes + 1
    present = torch.bincount(labels_all[labels_all >= 0].flatten(), minlength=num_labels) > 0
    accumulator = _Seg(num_labels)
    for start in range(0, len(labels_all), BATCH):
        labels = labels_all[start:start + BATCH]
        fractions = F.avg_pool2d(_onehot(labels, num_labels), stride_px)
        if stride_px > 1:
            fractions = F.interpolate(fractions, size=labels.shape[-2:], mode="bilinear", align_corners=False)
        cells = _cells(_onehot(labels, num_labels))
        accumulator.update(fractions.argmax(1), cells, cells, labels, torch.ones(len(labels), num_labels, dtype=torch.bool))
    figures = accumulator.compute(present, target_labels(seg))
    return {k: figures[k] for k in ("miou_present", "miou_targets", "miou_objects")}


def seg_stride_px(seg) -> int:
    """The stride of a seg head's score maps in frame pixels: f_im's 16, divided by its decoder's up-sampling."""
    return max(CELL_PX // int(getattr(seg, "output_stride_factor", 1)), 1)


def train_priors(heads: dict[str, Any], train: dict[str, np.ndarray]) -> dict[str, Any]:
    """Statistics of the training frames the trivial predictors use."""
    priors: dict[str, Any] = {}
    if "seg" in heads and "semantic" in train:
        seg = heads["seg"]
        labels = seg.labels(torch.from_numpy(train["semantic"]).long())
        priors["majority_label"] = int(torch.bincount(labels[labels >= 0].flatten()).argmax())
        fractions = presence = None  # per-cell sums over the frames, a batch of one-hot maps at a time
        for start in range(0, len(labels), BATCH):
            cells = _cells(_onehot(labels[start:start + BATCH], seg.num_classes + 1))
            fractions = cells.sum(0) if fractions is None else fractions + cells.sum(0)
            presence = (cells > 0).float().sum(0) if presence is None else presence + (cells > 0).float().sum(0)
        assert fractions is not None and presence is not None, "no training frames to take statistics of"
        priors["cell_fractions"] = fractions / len(labels)  # (L, h, w)
        priors["cell_presence"] = presence / len(labels)
    if "dep" in heads and "depth" in train:
        depth = torch.from_numpy(train["depth"]).float()
        priors["cell_mean_depth"] = _cells(depth[:, None])[:, 0].mean(0)  # (h, w)
        priors["cell_min_depth"] = _min_cells(depth).mean(0)
    if "det" in heads and "boxes" in train:
        priors["boxes"] = prior_boxes(heads["det"], train)
    if "cells" in heads and "semantic" in train and "depth" in train:
        num_classes = heads["cells"].num_classes
        presence = None
        for batch in _batches({k: train[k] for k in ("semantic", "depth")}, key="semantic"):
            present = (_true_cell_fractions(num_classes, batch) > 0).float().sum(0)
            presence = present if presence is None else presence + present
        assert presence is not None, "no training frames to take statistics of"
        priors["cells_presence"] = presence / len(train["semantic"])  # (C, h, w)
    return priors


def prior_boxes(det, train: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """The prior-box predictor of a detection head: one box per class seen in the training frames, the class's
    mean box, scored by the fraction of training frames that hold the class (``boxes``, ``scores``, ``labels``
    in the head's label space)."""
    truth = _box_truth(det, train)
    boxes = torch.cat([t["boxes"] for t in truth]) if truth else torch.zeros(0, 4)
    labels = torch.cat([t["labels"] for t in truth]) if truth else torch.zeros(0, dtype=torch.long)
    means, scores, kept = [], [], []
    for label in torch.unique(labels):
        frames_with = sum(bool((t["labels"] == label).any()) for t in truth)
        means.append(boxes[labels == label].mean(0))
        scores.append(frames_with / max(len(truth), 1))
        kept.append(int(label))
    return {"boxes": torch.stack(means) if means else torch.zeros(0, 4),
            "scores": torch.tensor(scores, dtype=torch.float32), "labels": torch.tensor(kept, dtype=torch.long)}


@torch.no_grad()
def navigation_metrics(module, holdout: dict[str, np.ndarray], rooms: list[str],
                       train: dict[str, np.ndarray]) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """(the heads' figures, the trivial predictors' figures), {head: {metric: value}}, on the held-out frames.

    Args:
        module: a :class:`mvfm.perception.lightning.PretrainModule` with any of the seg, dep, det and cells heads.
        holdout: the held-out part's arrays (``rgb`` and the ground truth, ``room_index`` into ``rooms``).
        rooms: the held-out part's room ids.
        train: a sample of the training part's arrays, for the trivial predictors.
    """
    heads = {name: head for name, head in module.heads.items() if name in NAVIGATION_HEADS}
    priors = train_priors(heads, train)
    was_training = module.training
    module.eval()
    ours: dict[str, Any] = {}
    trivial: dict[str, Any] = {}
    seg, dep, det, cells = heads.get("seg"), heads.get("dep"), heads.get("det"), heads.get("cells")
    if seg is not None:
        labels_all = seg.labels(torch.from_numpy(holdout["semantic"]).long())
        present = torch.bincount(labels_all[labels_all >= 0].flatten(), minlength=seg.num_classes + 1) > 0
        allowed_all = _room_targets(seg, rooms, holdout["room_index"])
        ours["seg"], trivial["seg"] = _Seg(seg.num_classes + 1), _Seg(seg.num_classes + 1)
    if dep is not None:
        ours["dep"], trivial["dep"] = _Depth(), _Depth()
    if det is not None:
        det_targets = target_labels(det)
        ours["det"], trivial["det"] = _Det(det_targets), _Det(det_targets)
    if cells is not None:
        cell_allowed_all = _room_target_classes(cells.num_classes, rooms, holdout["room_index"])
        ours["cells"], trivial["cells"] = _CellTargets(), _CellTargets()
    start = 0
    for batch in _batches(holdout):
        n = len(batch["rgb"])
        prepared = module.prepare_batch({"rgb": torch.from_numpy(np.ascontiguousarray(batch["rgb"]))})
        predictions = module(prepared["rgb"])
        if seg is not None:
            labels = labels_all[start:start + n]
            allowed = allowed_all[start:start + n]
            logits = seg._full_resolution(predictions["seg"]["logits"].float(), labels.shape[-2:])
            probs = logits.softmax(1) * (labels >= 0)[:, None].float()
            fractions = _cells(probs)
            ours["seg"].update(logits.argmax(1), fractions, fractions, labels, allowed)
            valid_cells = _cells((labels >= 0)[:, None].float())  # fractions count labelled pixels only
            trivial["seg"].update(torch.full_like(labels, priors["majority_label"]),
                                  priors["cell_fractions"][None] * valid_cells,
                                  priors["cell_presence"][None].expand(n, -1, -1, -1), labels, allowed)
        if dep is not None:
            depth = torch.from_numpy(batch["depth"]).float()
            predicted_depth = dep.predict_depth(predictions["dep"], prepared).float()
            ours["dep"].update(_cells(predicted_depth[:, None])[:, 0], _min_cells(predicted_depth), depth)
            trivial["dep"].update(priors["cell_mean_depth"].expand(n, -1, -1), priors["cell_min_depth"].expand(n, -1, -1),
                                  depth)
        if det is not None:
            truth_boxes = _box_truth(det, batch)
            found = predictions["det"].get("detections") or det.detect(predictions["det"])
            ours["det"].update([{k: v.detach().cpu() for k, v in d.items()} for d in found], truth_boxes)
            trivial["det"].update([dict(priors["boxes"]) for _ in range(n)], truth_boxes)
        if cells is not None:
            fractions = _true_cell_fractions(cells.num_classes, batch)
            h, w = fractions.shape[-2:]
            predicted = predictions["cells"]["cells"][:, :cells.num_classes, :h, :w].float()
            allowed = cell_allowed_all[start:start + n]
            ours["cells"].update(predicted, fractions, allowed)
            trivial["cells"].update(priors["cells_presence"][None, :, :h, :w].expand(n, -1, -1, -1), fractions, allowed)
        start += n
    module.train(was_training)
    out: dict[str, dict[str, float]] = {}
    base: dict[str, dict[str, float]] = {}
    for name in ours:
        args = (present, target_labels(seg)) if name == "seg" else ()
        out[name], base[name] = ours[name].compute(*args), trivial[name].compute(*args)
    return out, base
