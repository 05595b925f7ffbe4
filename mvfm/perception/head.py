"""The head plugin protocol and the head registry (entry-point group ``mvfm.heads``).

A head maps the backbone's feature map f_im ``(B, C_in, h, w)`` to ``(embedding, predictions)``: the embedding
``(B, embedding_channels, h, w)`` at f_im resolution is what the navigation policy fuses; the predictions are
task outputs used by the head's own pretraining loss and metrics. A head declares:

- ``name`` (the registry name), ``ground_truth`` (the observation-contract keys it trains on, e.g.
  ``("semantic",)``, ``("depth",)``, ``("boxes",)``),
- ``embedding_channels`` (an instance attribute; the fusion's input channels are summed from these),
- ``loss(predictions, batch)`` -> dict with a scalar ``"loss"`` (and any named parts),
- ``make_metrics()`` -> a ``torchmetrics.MetricCollection`` and ``update_metrics(metrics, predictions, batch)``,
- ``policy_parameters()``: the parameters trainable at policy time (by default the embedding layer),
- optionally ``preview(features, frame)``: pictures of its predictions on one frame for figures (default None).

A pretraining batch is a dict of tensors keyed like the observation contract: ``rgb`` (B, 3, H, W) float
normalised images, and the ground truth the head asked for: ``semantic`` (B, H, W) int64, ``depth``
(B, H, W) float32 metres, ``boxes`` a list of (N_i, 4) float tensors (x0, y0, x1, y1 pixels) with
``box_labels`` a list of (N_i,) int64, and for stereo ``rgb_right`` (B, 3, H, W).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

from torch import Tensor, nn

from mvfm.registry import PluginRegistry

if TYPE_CHECKING:
    import numpy as np

GROUND_TRUTH_KEYS = ("semantic", "depth", "boxes", "instance", "rgb_right")


class Head(nn.Module):
    """Base class of every perception head plugin."""

    name: ClassVar[str] = ""
    ground_truth: ClassVar[tuple[str, ...]] = ()
    embedding_channels: int

    def forward(self, features: Tensor) -> tuple[Tensor, Any]:  # pragma: no cover - abstract
        """f_im (B, C_in, h, w) -> (embedding (B, embedding_channels, h, w), task predictions)."""
        raise NotImplementedError

    def embed(self, features: Tensor) -> Tensor:
        """Only the embedding; heads override this to skip prediction branches the policy does not use."""
        return self.forward(features)[0]

    def loss(self, predictions: Any, batch: dict[str, Any]) -> dict[str, Tensor]:  # pragma: no cover
        raise NotImplementedError

    def make_metrics(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def update_metrics(self, metrics, predictions: Any, batch: dict[str, Any]) -> None:  # pragma: no cover
        raise NotImplementedError

    def policy_parameters(self) -> list[nn.Parameter]:
        """Parameters trained with the policy (the pointwise embedding conv by default)."""
        return list(self.embedding.parameters())

    def preview(self, features: Tensor, frame: np.ndarray) -> dict[str, np.ndarray] | None:
        """Pictures of the predictions on one frame, for figures (``mvfm.experiments.figures``).

        Args:
            features: f_im of the frame, (1, C_in, h, w) (under bf16 autocast for a model with bf16 frozen weights).
            frame: the frame itself, (H, W, 3) uint8.

        Returns:
            ``{title: (H', W', 3) uint8 image}`` (usually one picture), or None: this head shows nothing (the
            default). Called under ``torch.no_grad()`` with the head in eval mode.
        """
        return None

    def hparams(self) -> dict[str, Any]:
        """Constructor keyword arguments that rebuild this head (stored in checkpoints)."""
        return dict(getattr(self, "_hparams", {}))


REQUIRED = ("forward", "embed", "loss", "make_metrics", "update_metrics", "policy_parameters")


def validate_head_class(name: str, cls: Any) -> None:
    """Check that an entry point loads to a Head subclass with the declared interface."""
    if not isinstance(cls, type) or not issubclass(cls, Head):
        raise TypeError(f"head {name!r} must point at a subclass of mvfm.perception.head.Head, got {cls!r}")
    if cls.name != name:
        raise TypeError(f"head class {cls.__qualname__} declares name {cls.name!r} but is registered as {name!r}")
    bad = [k for k in cls.ground_truth if k not in GROUND_TRUTH_KEYS]
    if not cls.ground_truth or bad:
        raise TypeError(
            f"head {name!r} must declare ground_truth as a non-empty subset of {GROUND_TRUTH_KEYS}, got {cls.ground_truth}"
        )
    for method in REQUIRED:
        if getattr(cls, method) is getattr(Head, method) and method not in ("embed", "policy_parameters"):
            raise TypeError(f"head {name!r} does not implement {method}()")


HEADS = PluginRegistry("head", "mvfm.heads", "mvfm heads list", validate=validate_head_class)
