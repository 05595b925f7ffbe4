"""The head plugin protocol and the head registry (entry-point group ``mvfm.heads``).

A head maps the backbone's feature map f_im ``(B, C_in, h, w)`` to ``(embedding, predictions)``: the embedding
``(B, embedding_channels, h, w)`` at f_im resolution is what the navigation policy fuses; the predictions are
task outputs used by the head's own pretraining loss and metrics. The contract (checked by
:func:`mvfm.contracts.check_head`, which a plugin's own tests call):

- ``name`` (class attribute, the registry name, equal to the entry-point name);
- ``ground_truth`` (class attribute): the observation-contract keys it trains on, a non-empty subset of
  :data:`GROUND_TRUTH_KEYS` (e.g. ``("semantic",)``); an instance may set its own (``dep`` in stereo mode trains
  on ``("rgb_right",)``), and the pretraining data follow the instance's;
- ``metric_ground_truth`` (instance attribute, default ``()``): keys its metrics read beyond ``ground_truth``
  (a stereo ``dep`` is scored against ``depth``);
- a constructor with explicit keyword arguments that takes ``in_channels`` (the channels of f_im: pretraining and
  the policy build every head with ``create_head(name, in_channels=<backbone channels>, ...)``); the arguments are
  recorded as :meth:`Head.hparams`;
- ``embedding_channels`` (instance attribute; the fusion's input channels are summed from these) and
  ``embedding``, the pointwise (1x1) conv that produces the embedding;
- ``loss(predictions, batch)`` -> dict with a scalar ``"loss"`` (and any named parts),
- ``make_metrics()`` -> a ``torchmetrics.MetricCollection`` and ``update_metrics(metrics, predictions, batch)``,
- ``policy_parameters()``: the parameters trainable at policy time (by default the embedding layer),
- ``embed(features)``: the embedding only. For the fast path of the policy it must be traceable by
  ``torch.fx.symbolic_trace`` (no Python control flow on tensor values): the policy then caches the frozen part
  per simulator state and runs only the trainable layers each step (:mod:`mvfm.perception.head_split`). An
  untraceable ``embed`` still works, uncached and slower; ``check_head`` warns about it;
- optional hooks: ``trivial_baseline(train, batches)`` (metrics of a trivial predictor) and
  ``show_panels(predictions, batch)``, the one hook that pictures the predictions: the ``mvfm pretrain --show``
  figure draws its panels, and :meth:`Head.preview` (the figures of ``mvfm report``) draws its prediction panels.

A pretraining batch is a dict of tensors keyed like the observation contract: ``rgb`` (B, 3, H, W) float
normalised images, and the ground truth the head asked for: ``semantic`` (B, H, W) int64, ``depth``
(B, H, W) float32 metres, ``boxes`` a list of (N_i, 4) float tensors (x0, y0, x1, y1 pixels) with
``box_labels`` a list of (N_i,) int64, ``instance`` (B, H, W) int64, and for stereo ``rgb_right`` (B, 3, H, W).
"""

from __future__ import annotations

import abc
import functools
import inspect
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any, ClassVar, cast

import numpy as np
import torch
from torch import Tensor, nn

from mvfm.perception.preview import panel_picture
from mvfm.registry import PluginRegistry

if TYPE_CHECKING:
    from torchmetrics import MetricCollection

GROUND_TRUTH_KEYS = ("semantic", "depth", "boxes", "instance", "rgb_right")
SHOW_KINDS = ("mask", "depth", "boxes")
"""How a ``--show`` panel is drawn (:meth:`Head.show_panels`)."""
ShowPanel = tuple[str, str, Any]
"""``(title, kind, per-frame data)`` of one ``--show`` panel."""


def _plain(value: Any) -> Any:
    """A constructor argument as stored in ``hparams`` (lists as tuples, as the heads always stored them)."""
    return tuple(value) if isinstance(value, list) else value


def _recording(init: Any) -> Any:
    """Wrap a head's ``__init__`` so that the constructor arguments it was called with are its ``hparams``."""
    signature = inspect.signature(init)
    if any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in signature.parameters.values()):
        raise TypeError(f"{init.__qualname__}: a head's constructor takes keyword arguments, not *args "
                        "(they are stored by name in checkpoints)")

    @functools.wraps(init)
    def __init__(self: Head, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **kwargs)
        if type(self).__init__ is not __init__:  # a subclass's constructor called this one: it records
            return
        bound = signature.bind(self, *args, **kwargs)
        bound.apply_defaults()
        recorded: dict[str, Any] = {}
        for name, value in list(bound.arguments.items())[1:]:
            if signature.parameters[name].kind is inspect.Parameter.VAR_KEYWORD:
                recorded.update(value)
            else:
                recorded[name] = value
        self._hparams = {k: _plain(v) for k, v in recorded.items()}

    return __init__


class Head(nn.Module, metaclass=abc.ABCMeta):
    """Base class of every perception head plugin.

    Subclasses implement the abstract methods (a class that misses one cannot be built, and the registry
    refuses it by name). The arguments a head is constructed with are recorded automatically (every
    ``__init__`` of a subclass is wrapped in ``__init_subclass__``): :meth:`hparams` is exactly what rebuilds the
    head from a checkpoint, so no argument can be left out by hand.
    """

    name: ClassVar[str] = ""
    """The registry name (equal to the entry-point name)."""
    ground_truth: ClassVar[tuple[str, ...]] = ()
    """Ground truth the head trains on (:data:`GROUND_TRUTH_KEYS`); an instance may set its own in ``__init__``."""
    metric_ground_truth: tuple[str, ...] = ()
    """Ground truth the metrics read beyond ``ground_truth`` (an instance attribute where it depends on options)."""
    embedding_channels: int
    """Channels of the embedding (an instance attribute, set in ``__init__``)."""
    embedding: nn.Module
    """The pointwise conv that produces the embedding (``policy_parameters`` by default)."""
    _hparams: dict[str, Any]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.__init__ = _recording(cls.__dict__["__init__"])  # type: ignore[method-assign]

    @abc.abstractmethod
    def forward(self, features: Tensor) -> tuple[Tensor, Any]:
        """f_im (B, C_in, h, w) -> (embedding (B, embedding_channels, h, w), task predictions)."""

    def embed(self, features: Tensor) -> Tensor:
        """Only the embedding; heads override this to skip prediction branches the policy does not use.

        Traceable by ``torch.fx`` for the policy's fast path (module docstring)."""
        return self.forward(features)[0]

    @abc.abstractmethod
    def loss(self, predictions: Any, batch: dict[str, Any]) -> dict[str, Tensor]:
        """The pretraining loss: a dict with a scalar ``"loss"`` (and any named parts)."""

    @abc.abstractmethod
    def make_metrics(self) -> MetricCollection:
        """Fresh held-out metrics of this head."""

    @abc.abstractmethod
    def update_metrics(self, metrics: MetricCollection, predictions: Any, batch: dict[str, Any]) -> None:
        """Accumulate one batch into ``metrics`` (from :meth:`make_metrics`)."""

    def trivial_baseline(self, train: Mapping[str, Any], batches: Iterable[dict[str, Any]]) -> MetricCollection | None:
        """Optional hook: this head's metrics for a trivial predictor, the bar pretraining must clear.

        ``train`` holds the training frames' ground truth (numpy arrays keyed like the contract, e.g. ``semantic``,
        ``depth``), to fit the predictor (a majority label, a mean depth); ``batches`` are the held-out batches
        to score it on. ``None`` (the default): the head has no trivial predictor and ``metrics.json`` shows none.
        """
        return None

    def show_panels(self, predictions: Any, batch: dict[str, Any], score_threshold: float = 0.3) -> list[ShowPanel]:
        """Optional hook: pictures of the predictions (and of the ground truth the batch holds) for a batch.

        Each panel is ``(title, kind, per_frame)``, the title starting with ``"<name>:"`` and ``kind`` one of
        ``mask`` (an (N, H, W) int array of labels, indices into the head's ``class_names`` where it has them),
        ``depth`` ((N, H, W) metres) or ``boxes`` (per frame a pair of (K, 4) boxes in the pixels of
        ``batch["rgb"]`` and (K,) labels); detections below ``score_threshold`` are left out. A ground-truth panel
        comes only when the batch holds that ground truth: ``batch`` may hold ``rgb`` alone (:meth:`preview`).
        ``[]`` (the default): the head adds no panel.
        """
        return []

    def policy_parameters(self) -> list[nn.Parameter]:
        """Parameters trained with the policy (the pointwise embedding conv by default)."""
        return list(self.embedding.parameters())

    def preview(self, features: Tensor, frame: np.ndarray, truth: dict[str, np.ndarray] | None = None
                ) -> dict[str, np.ndarray] | None:
        """Pictures of the predictions on one frame, for figures (``mvfm.experiments.figures``): the panels of
        :meth:`show_panels` for a batch holding the frame (and ``truth``), drawn by
        :func:`mvfm.perception.preview.panel_picture`.

        Not a hook of its own: a head implements ``show_panels`` (a head that overrides ``preview`` still works).

        Args:
            features: f_im of the frame, (1, C_in, h, w) (under bf16 autocast for a model with bf16 frozen weights).
            frame: the frame itself, (H, W, 3) uint8.
            truth: ground truth of the frame by batch key (``semantic``: (H, W) class ids, ``depth``: (H, W)
                metres), for the ground-truth panels of the heads that draw them; None: predictions only.

        Returns:
            ``{title: (H', W', 3) uint8 image}``, or None: the head has no panels. Called under ``torch.no_grad()``
            with the head in eval mode.
        """
        pictures = {title: picture for title, _, picture in self.preview_panels(features, frame, truth)}
        return pictures or None

    def preview_panels(self, features: Tensor, frame: np.ndarray, truth: dict[str, np.ndarray] | None = None
                       ) -> list[tuple[str, str, np.ndarray]]:
        """:meth:`preview`'s pictures as ``(title, kind, picture)``, ``kind`` the :meth:`show_panels` kind (``mask``,
        ``depth``, ``boxes``), so that a figure can add a legend or a colour bar."""
        rgb = torch.as_tensor(np.ascontiguousarray(frame), device=features.device).permute(2, 0, 1)[None].float()
        batch: dict[str, Any] = {"rgb": rgb}
        for key, value in (truth or {}).items():
            batch[key] = torch.as_tensor(np.ascontiguousarray(value), device=features.device)[None]
        panels = self.show_panels(self.forward(features)[1], batch)
        names = tuple(getattr(self, "class_names", ()) or ())
        return [(title, kind, panel_picture(kind, data[0], frame, names)) for title, kind, data in panels]

    def hparams(self) -> dict[str, Any]:
        """Constructor keyword arguments that rebuild this head (recorded at construction; stored in checkpoints)."""
        return dict(getattr(self, "_hparams", {}))


def heads_in(modules: nn.ModuleDict) -> dict[str, Head]:
    """The entries of a ``nn.ModuleDict`` that holds heads only, typed as heads (``nn.ModuleDict`` is not generic
    in torch's stubs: its values are plain Modules)."""
    return cast("dict[str, Head]", dict(modules.items()))


def validate_head_class(name: str, cls: Any) -> None:
    """Check that an entry point loads to a complete Head subclass with the declared interface."""
    if not isinstance(cls, type) or not issubclass(cls, Head):
        raise TypeError(f"head {name!r} must point at a subclass of mvfm.perception.head.Head, got {cls!r}")
    if cls.name != name:
        raise TypeError(f"head class {cls.__qualname__} declares name {cls.name!r} but is registered as {name!r}")
    bad = [k for k in cls.ground_truth if k not in GROUND_TRUTH_KEYS]
    if not cls.ground_truth or bad:
        raise TypeError(
            f"head {name!r} must declare ground_truth as a non-empty subset of {GROUND_TRUTH_KEYS}, got {cls.ground_truth}"
        )
    if inspect.isabstract(cls):
        missing = ", ".join(f"{m}()" for m in sorted(cls.__abstractmethods__))
        raise TypeError(f"head {name!r} does not implement {missing}")


HEADS = PluginRegistry("head", "mvfm.heads", "mvfm heads list", validate=validate_head_class)
