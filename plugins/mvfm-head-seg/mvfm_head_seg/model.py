"""DeepLab-style segmentation head on f_im (paper III-C.2).

ASPP (torchvision's DeepLabv3 module, atrous rates 6/12/18 at output stride 16) on f_im, then the randomly
initialised 1x1 convolution producing C+1 score maps (C object categories + background). For the policy the
per-pixel softmax is replaced by a pointwise convolution on the score maps that produces the segment
embedding; the score-map conv and the embedding conv are the two layers trained at policy time.

Score maps at stride 16 limit what a segmentation resolves: up-sampled bilinearly, even the true label fractions
of each 16 x 16 cell give a low mIoU on small frames (``mvfm.perception.navmetrics`` reports this cell oracle
beside the head's figures). ``decoder_channels`` adds an up-sampling decoder on f_im alone (each stage:
x2 bilinear up-sampling, 3x3 conv, BatchNorm, ReLU; DeepLabv3+'s decoder without its low-level skip, which the
head protocol does not provide): the score maps then come at stride 16 / 2^k. The policy still reads one
embedding per f_im cell: the score maps average-pooled back to f_im's grid, then the embedding conv. In that
mode only the embedding conv trains at policy time (the score-map conv runs at the decoder's resolution, so the
frozen part the policy caches per state stays f_im-sized).

Label space. ``label_space="procroom"`` (default): ``batch["semantic"]`` holds ProcRoom class ids (indices
into ``mvfm.envs.procroom.catalog.CLASS_NAMES``) and are mapped to head labels with a lookup table: background
and the structure classes (floor, wall, ceiling) -> 0, ``OBJECT_CLASSES[i]`` -> ``i + 1``;
``num_classes`` must then be ``len(OBJECT_CLASSES)``. ``label_space="contiguous"``: the mask already holds
head labels ``0..num_classes`` (0 = background), e.g. for an external dataset. Pixels with any other value
are ignored.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.segmentation.deeplabv3 import ASPP

from mvfm.perception.head import Head
from mvfm.perception.heads import IGNORE_LABEL, label_lookup, label_names


class SegHead(Head):
    """ASPP + (C+1) score maps; the pointwise ``embedding`` conv replaces DeepLab's softmax."""

    name: ClassVar[str] = "seg"
    ground_truth: ClassVar[tuple[str, ...]] = ("semantic",)
    lookup: Tensor
    """Buffer: ProcRoom class id -> head label."""
    label_counts: Tensor
    """Buffer of the label counts (registered only with ``class_weighting="median_frequency"``)."""
    target_weights: Tensor | None
    """Buffer of the per-label loss weights of ``class_weighting="targets"`` (None otherwise; not saved)."""

    def __init__(
        self,
        in_channels: int = 1024,
        embedding_channels: int = 64,
        num_classes: int | None = None,
        aspp_channels: int = 256,
        atrous_rates: tuple[int, int, int] = (6, 12, 18),
        label_space: Literal["procroom", "contiguous"] = "procroom",
        class_weighting: Literal["none", "median_frequency", "targets"] = "none",
        max_class_weight: float = 10.0,
        target_class_weight: float = 4.0,
        decoder_channels: tuple[int, ...] = (),
    ) -> None:
        """Build the head.

        Args:
            in_channels: channels of f_im (1024 for the paper's backbone).
            embedding_channels: channels of the segment embedding fused by the policy.
            num_classes: object categories C (the head predicts C+1 maps); None: ProcRoom's object classes.
            aspp_channels: width of the ASPP branches.
            atrous_rates: ASPP dilation rates (DeepLabv3's 6/12/18 at output stride 16).
            label_space: how ``batch["semantic"]`` ids map to head labels (see the module docstring).
            class_weighting: ``"none"`` (DeepLab's plain cross-entropy, the default) or ``"median_frequency"``
                (SegNet's median frequency balancing: class c's pixels weigh median_f / f_c, with f_c its pixel
                frequency in the training batches seen so far, counted in the ``label_counts`` buffer, which
                checkpoints keep). Rare object classes then count more than the background that fills most
                ProcRoom frames. ``"targets"``: the navigation-target classes (``catalog.TARGET_CLASSES``) weigh
                ``target_class_weight``, every other label 1 (the background is not weighed down, as it is under
                median frequency); ProcRoom labels only.
            max_class_weight: upper bound of a median-frequency weight (a class seen in a few pixels would
                otherwise weigh thousands of times more than the background).
            target_class_weight: the weight of a target class's pixels with ``class_weighting="targets"``.
            decoder_channels: widths of the decoder's up-sampling stages (each halves the stride of the score
                maps); ``()`` (the default): the score maps are at f_im's stride, as in the paper.
        """
        super().__init__()
        self.lookup: Tensor
        lookup = label_lookup(label_space, num_classes)
        num_classes = int(lookup.max()) if num_classes is None else int(num_classes)
        if class_weighting not in ("none", "median_frequency", "targets"):
            raise ValueError(f"class_weighting must be 'none', 'median_frequency' or 'targets', got {class_weighting!r}")
        if not max_class_weight >= 1.0:
            raise ValueError(f"max_class_weight must be >= 1 (it bounds weights around the median), got {max_class_weight}")
        if not target_class_weight > 0.0:
            raise ValueError(f"target_class_weight must be > 0, got {target_class_weight}")
        if class_weighting == "targets" and label_space != "procroom":
            raise ValueError("class_weighting='targets' weighs ProcRoom's navigation-target classes and needs "
                             f"label_space='procroom', got {label_space!r}: use 'median_frequency' or 'none'")
        self.class_weighting, self.max_class_weight = class_weighting, float(max_class_weight)
        self.target_class_weight = float(target_class_weight)
        self.num_classes = num_classes
        self.class_names = label_names(label_space, num_classes)
        """Name of each head label (index 0: background)."""
        self.embedding_channels = embedding_channels
        self.register_buffer("lookup", lookup, persistent=False)
        self.aspp = ASPP(in_channels, list(atrous_rates), out_channels=aspp_channels)
        if any(int(c) < 1 for c in decoder_channels):
            raise ValueError(f"decoder_channels must be positive widths, got {tuple(decoder_channels)}")
        stages: list[nn.Module] = []
        width = aspp_channels
        for channels in decoder_channels:
            stages.append(nn.Sequential(
                nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                nn.Conv2d(width, int(channels), kernel_size=3, padding=1, bias=False),
                nn.BatchNorm2d(int(channels)), nn.ReLU(inplace=True)))
            width = int(channels)
        self.decoder = nn.Sequential(*stages)
        self.output_stride_factor = 2 ** len(stages)
        """How many score-map pixels an f_im cell spans per side (1 without a decoder)."""
        self.classifier = nn.Conv2d(width, num_classes + 1, kernel_size=1)
        self.embedding = nn.Conv2d(num_classes + 1, embedding_channels, kernel_size=1)
        weights = None
        if class_weighting == "targets":
            from mvfm.envs.procroom.catalog import TARGET_CLASSES

            weights = torch.ones(num_classes + 1)
            weights[[self.class_names.index(n) for n in TARGET_CLASSES]] = self.target_class_weight
        self.register_buffer("target_weights", weights, persistent=False)
        if class_weighting == "median_frequency":  # only then, so checkpoints of plain heads keep their keys
            self.register_buffer("label_counts", torch.zeros(num_classes + 1, dtype=torch.float64))

    def forward(self, features: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """f_im -> (embedding (B, E, h, w), {"logits": (B, C+1, h, w)} at f_im resolution)."""
        _check_batch(self, features)
        logits = self.classifier(self.decoder(self.aspp(features)))
        return self.embedding(self._cell_scores(logits)), {"logits": logits}

    def embed(self, features: Tensor) -> Tensor:
        """The policy path: ASPP, the decoder, the score maps (pooled to f_im's grid) and the embedding conv."""
        _check_batch(self, features)
        return self.embedding(self._cell_scores(self.classifier(self.decoder(self.aspp(features)))))

    def _cell_scores(self, logits: Tensor) -> Tensor:
        """Score maps at f_im resolution: the decoder's average-pooled over each f_im cell."""
        if self.output_stride_factor == 1:
            return logits
        return F.avg_pool2d(logits, self.output_stride_factor)

    def policy_parameters(self) -> list[nn.Parameter]:
        """The paper's two learnable layers at policy time: the score-map conv and the embedding conv (with a
        decoder, the embedding conv alone: module docstring)."""
        if self.output_stride_factor > 1:
            return list(self.embedding.parameters())
        return [*self.classifier.parameters(), *self.embedding.parameters()]

    def labels(self, semantic: Tensor) -> Tensor:
        """Map ``batch["semantic"]`` ids to head labels 0..C (others -> IGNORE_LABEL)."""
        ids = semantic.long()
        inside = (ids >= 0) & (ids < len(self.lookup))
        return torch.where(inside, self.lookup[ids.clamp(0, len(self.lookup) - 1)], IGNORE_LABEL)

    def _full_resolution(self, logits: Tensor, size: tuple[int, ...]) -> Tensor:
        if tuple(logits.shape[-2:]) == tuple(size):
            return logits
        return F.interpolate(logits, size=size, mode="bilinear", align_corners=False)

    def loss(self, predictions: dict[str, Tensor], batch: dict[str, Any]) -> dict[str, Tensor]:
        """Per-pixel cross-entropy on logits upsampled to the mask's resolution."""
        target = self.labels(_require(batch, "semantic"))
        logits = self._full_resolution(predictions["logits"], target.shape[-2:])
        weight = self.class_weights(target) if self.class_weighting == "median_frequency" else self.target_weights
        loss = F.cross_entropy(logits, target, weight=weight, ignore_index=IGNORE_LABEL)
        return {"loss": loss, "cross_entropy": loss.detach()}

    def class_weights(self, target: Tensor) -> Tensor:
        """Median frequency balancing: weight_c = median_f / f_c over the classes seen, clamped to
        [1 / max_class_weight, max_class_weight]; classes not seen yet weigh max_class_weight.

        In training mode the batch's labels are counted first (so the first batch is already balanced).
        """
        if self.training:
            valid = target[target != IGNORE_LABEL]
            self.label_counts += torch.bincount(valid.flatten(), minlength=self.num_classes + 1).to(self.label_counts)
        counts = self.label_counts
        seen = counts > 0
        if not bool(seen.any()):
            return torch.ones(self.num_classes + 1, device=target.device)
        freq = counts / counts.sum()
        weight = torch.full_like(freq, self.max_class_weight)
        weight[seen] = (freq[seen].median() / freq[seen]).clamp(1.0 / self.max_class_weight, self.max_class_weight)
        return weight.float().to(target.device)

    def make_metrics(self):
        """mIoU over the C+1 classes (torchmetrics' multiclass Jaccard index, macro average)."""
        from torchmetrics import MetricCollection
        from torchmetrics.classification import MulticlassAccuracy, MulticlassJaccardIndex

        return MetricCollection(
            {
                "miou": MulticlassJaccardIndex(
                    self.num_classes + 1, average="macro", ignore_index=IGNORE_LABEL
                ),
                "pixel_accuracy": MulticlassAccuracy(
                    self.num_classes + 1, average="micro", ignore_index=IGNORE_LABEL
                ),
            }
        )

    def show_panels(self, predictions, batch, score_threshold=0.3):
        """The arg-max label of every pixel (logits upsampled to the frame), and the ground truth when the batch
        has ``semantic``."""
        logits = self._full_resolution(predictions["logits"].detach().float(), batch["rgb"].shape[-2:])
        panels = [(f"{self.name}: prediction", "mask", logits.argmax(1).cpu().numpy())]
        if "semantic" in batch:
            panels.insert(0, (f"{self.name}: ground truth", "mask", self.labels(batch["semantic"]).clamp_min(0).cpu().numpy()))
        return panels

    def trivial_baseline(self, train, batches):
        """Every pixel gets the training frames' majority label."""
        labels = self.labels(torch.as_tensor(train["semantic"]).long())
        majority = int(torch.bincount(labels[labels >= 0].flatten()).argmax())
        metrics = self.make_metrics()
        for batch in batches:
            target = self.labels(batch["semantic"])
            metrics.update(torch.full_like(target, majority), target)
        return metrics

    def update_metrics(self, metrics, predictions: dict[str, Tensor], batch: dict[str, Any]) -> None:
        """Update the metrics with the arg-max of the full-resolution logits."""
        target = self.labels(_require(batch, "semantic"))
        logits = self._full_resolution(predictions["logits"].detach(), target.shape[-2:])
        metrics.update(logits.argmax(1), target)


def _check_batch(head: nn.Module, features: Tensor) -> None:
    if head.training and features.shape[0] == 1:
        raise ValueError(
            "the seg head cannot train on a batch of one frame: the image-pooling branch of ASPP normalises a "
            "1x1 map with BatchNorm; use batches of 2 or more, or call head.eval() (the policy's embedding "
            "layers still train in eval mode)"
        )


def _require(batch: dict[str, Any], key: str) -> Any:
    if key not in batch:
        raise KeyError(f"the seg head trains on batch[{key!r}] but the batch has only {sorted(batch)}")
    return batch[key]
