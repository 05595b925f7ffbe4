"""The feature extraction modality M_ext (paper III-C.1).

A timm backbone with output stride 16 (dilated last stage, the "holing algorithm"), followed by a randomly
initialised 3x3 dilated convolution that reduces the channels to 1024; the classifier is gone. Output f_im:
``(B, 1024, H/16, W/16)``.

``feature_stage="conv4"`` (a CPU option, not the paper's) ends the trunk at the last stage that is natively at
stride 16 (ResNet's ``layer3``) instead of dilating the last one: the same f_im shape, without the dilated
``conv5`` that costs ResNet-18 about half of its forward time at stride 16.

Its checkpoint ``backbone.pt`` (:func:`save_backbone_checkpoint`, :func:`load_backbone_checkpoint`) holds the
architecture name, the channels, the state dict and a fingerprint of the weights (:func:`backbone_fingerprint`),
which every head exported beside it records, so the RL stage can check that a head is paired with its backbone.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mvfm.files import atomic_save
from mvfm.safe_load import load_checkpoint

FEATURE_CHANNELS = 1024
FEATURE_STRIDE = 16
FEATURE_STAGES = ("conv5", "conv4")
"""Where f_im is taken: ``conv5`` (the paper: the last stage, dilated to stride 16) or ``conv4`` (the last stage
that is natively at stride 16; later stages are not built)."""
BACKBONE_FORMAT = "mvfm-backbone/1"


class Backbone(nn.Module):
    """timm ``features_only`` model at output stride 16 + a 3x3 dilated reduction conv to ``out_channels``."""

    mean: torch.Tensor
    std: torch.Tensor
    """ImageNet statistics (non-persistent buffers) used by :meth:`normalize`."""

    def __init__(
        self,
        name: str = "resnet50",
        out_channels: int = FEATURE_CHANNELS,
        weights_path: str | None = None,
        channels_last: bool = True,
        feature_stage: str = "conv5",
    ) -> None:
        super().__init__()
        import timm

        if feature_stage not in FEATURE_STAGES:
            raise ValueError(f"feature_stage must be one of {', '.join(FEATURE_STAGES)}, got {feature_stage!r}")
        self.name = name
        self.out_channels = out_channels
        self.feature_stage = feature_stage
        try:
            self.trunk = timm.create_model(
                name, pretrained=False, features_only=True, output_stride=FEATURE_STRIDE,
                out_indices=(-1,) if feature_stage == "conv5" else (_native_stride16_index(name),),
            )
        except Exception as exc:
            raise ValueError(
                f"backbone {name!r} is not a timm model that supports features_only and output_stride=16 ({exc}); "
                "try resnet18, resnet50 or another timm ResNet"
            ) from exc
        if weights_path is not None:
            self.load_trunk_weights(weights_path)
        # a features_only model carries timm's FeatureInfo (create_model is typed as returning a plain Module)
        feature_info: Any = self.trunk.feature_info
        in_ch = feature_info.channels()[-1]
        # The paper's randomly initialised 3x3 conv with holes (dilation 2) appended to conv5, 2048 -> 1024.
        self.reduce = nn.Sequential(
            nn.Conv2d(in_ch, out_channels, 3, padding=2, dilation=2, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)
        if channels_last:
            self.to(memory_format=torch.channels_last)

    def load_trunk_weights(self, path: str) -> None:
        """Load ImageNet-style weights for the trunk from a local file (a timm/torchvision state dict)."""
        file = Path(path)
        if not file.is_file():
            raise FileNotFoundError(f"backbone weights file {path} does not exist (nothing is downloaded)")
        state = load_checkpoint(file, what="backbone weights file")
        if isinstance(state, dict) and "state_dict" in state:
            state = state["state_dict"]
        missing, _unexpected = self.trunk.load_state_dict(state, strict=False)
        if len(missing) == len(list(self.trunk.state_dict())):
            raise ValueError(f"no tensor in {path} matches backbone {self.name!r}: is it the right architecture?")

    def normalize(self, rgb_uint8: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 frames -> normalised (B, 3, H, W) float, channels-last."""
        x = rgb_uint8.permute(0, 3, 1, 2).float().div_(255.0)
        x = (x - self.mean) / self.std
        return x.contiguous(memory_format=torch.channels_last)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Normalised (B, 3, H, W) images -> f_im (B, out_channels, H/16, W/16)."""
        return self.reduce(self.trunk(images)[-1])


def _native_stride16_index(name: str) -> int:
    """The feature index of ``name``'s first stage at stride 16 (timm's FeatureInfo, before any dilation)."""
    import timm

    probe = timm.create_model(name, pretrained=False, features_only=True)
    feature_info: Any = probe.feature_info  # timm's FeatureInfo (create_model is typed as a plain Module)
    reductions = list(feature_info.reduction())
    if FEATURE_STRIDE not in reductions:
        raise ValueError(f"backbone {name!r} has no stage at stride {FEATURE_STRIDE} (strides {reductions}): "
                         "use feature_stage=conv5")
    return reductions.index(FEATURE_STRIDE)


# -- backbone.pt --------------------------------------------------------------------------------------------
def backbone_fingerprint(backbone: nn.Module) -> str:
    """A short sha256 of the backbone's architecture name and every tensor of its state dict."""
    digest = hashlib.sha256(str(getattr(backbone, "name", type(backbone).__name__)).encode())
    for key, tensor in sorted(backbone.state_dict().items()):
        digest.update(key.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def save_backbone_checkpoint(backbone: Backbone, path: str | Path) -> str:
    """Write ``backbone.pt`` atomically; returns its fingerprint."""
    fingerprint = backbone_fingerprint(backbone)
    payload = {
        "format": BACKBONE_FORMAT,
        "name": backbone.name,
        "out_channels": backbone.out_channels,
        "feature_stage": backbone.feature_stage,
        "state_dict": {k: v.detach().cpu() for k, v in backbone.state_dict().items()},
        "fingerprint": fingerprint,
    }
    atomic_save(path, lambda f: torch.save(payload, f))
    return fingerprint


def load_backbone_checkpoint(path: str | Path) -> tuple[Backbone, str]:
    """Rebuild a Backbone from ``backbone.pt``; returns (backbone, fingerprint) after checking the fingerprint."""
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"backbone checkpoint {file} does not exist; `mvfm pretrain all` writes one")
    data = load_checkpoint(file, what="backbone checkpoint")
    if not isinstance(data, dict) or data.get("format") != BACKBONE_FORMAT:
        raise ValueError(f"{file} is not an mvfm backbone checkpoint (format {BACKBONE_FORMAT})")
    # files written before feature_stage existed are conv5 backbones
    backbone = Backbone(data["name"], out_channels=data["out_channels"], feature_stage=data.get("feature_stage", "conv5"))
    backbone.load_state_dict(data["state_dict"])
    fingerprint = backbone_fingerprint(backbone)
    if fingerprint != data["fingerprint"]:
        raise ValueError(f"backbone checkpoint {file} is corrupted: its weights do not match its fingerprint")
    return backbone, fingerprint
