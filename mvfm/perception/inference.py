"""Inference-time preparation of the frozen perception stack: BatchNorm folding, channels-last, bfloat16.

The frozen backbone and head trunks run every policy step (and once per state when feature tables are
filled), so they are prepared for inference:

- **BatchNorm folding** (:func:`fold_batchnorm`): every ``Conv2d`` directly followed by an eval-mode
  ``BatchNorm2d`` (inside an ``nn.Sequential``, or as the ``convN``/``bnN`` children that timm and torchvision
  ResNets use) becomes one conv with the BatchNorm folded into its weight and bias (the arithmetic is
  ``torch.nn.utils.fusion.fuse_conv_bn_eval``); the BatchNorm becomes ``nn.Identity``. Which pairs are adjacent
  in ``forward`` cannot be read from the module tree alone, so the folded copy is checked against the original
  on a probe input and the original is kept when they differ.
- **bfloat16 weights** (:func:`prepare_frozen` with ``precision="bf16"``): the frozen parameters are stored in
  bfloat16, so oneDNN runs the convolutions on AMX / AVX-512-BF16 units where the CPU has them (about 2x faster
  than fp32 at 224x224 here). ``torch.autocast`` gives the same numerics but re-casts the weights on every call,
  which costs most of the gain at batch 1. Outputs differ from fp32 by about 0.5% (relative L2, measured by
  ``mvfm bench heads``).
- **channels-last** memory format for the convolutions.

Trainable parameters are never touched: only modules whose parameters are all frozen are folded or cast.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

PRECISIONS = ("fp32", "bf16")
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def _frozen(module: nn.Module) -> bool:
    return not any(p.requires_grad for p in module.parameters())


def _fold_children(parent: nn.Module) -> int:
    """Fold the adjacent conv/bn children of one module (not recursive); returns the number folded."""
    folded = 0
    if isinstance(parent, nn.Sequential):
        items = list(parent._modules.items())
        for (name, conv), (bn_name, bn) in zip(items, items[1:]):
            if _foldable(conv, bn):
                parent._modules[name] = fuse_conv_bn_eval(conv, bn)
                parent._modules[bn_name] = nn.Identity()
                folded += 1
        return folded
    children = dict(parent.named_children())
    for name, conv in children.items():
        if not name.startswith("conv"):
            continue
        bn_name = "bn" + name[len("conv"):]
        bn = children.get(bn_name)
        if bn is not None and _foldable(conv, bn):
            setattr(parent, name, fuse_conv_bn_eval(conv, bn))
            setattr(parent, bn_name, nn.Identity())
            folded += 1
    return folded


def _foldable(conv: nn.Module, bn: nn.Module) -> bool:
    return (
        type(conv) is nn.Conv2d
        and type(bn) is nn.BatchNorm2d
        and not bn.training
        and bn.track_running_stats
        and bn.num_features == conv.out_channels
        and _frozen(conv)
        and _frozen(bn)
    )


def fold_batchnorm(module: nn.Module, probe: Callable[[nn.Module], Tensor] | None = None,
                   rtol: float = 1e-3, atol: float = 1e-4) -> tuple[nn.Module, int]:
    """A copy of ``module`` (in eval mode) with its frozen conv+BatchNorm pairs folded.

    ``probe(m)`` runs ``m`` on a fixed input; when given, the folded copy must reproduce the original's output
    (within ``rtol``/``atol``) or the unfolded original is returned with 0 folds. Returns ``(module, folds)``.
    """
    module = module.eval()
    folded_module = copy.deepcopy(module)
    folds = sum(_fold_children(m) for m in list(folded_module.modules()))
    if folds == 0:
        return module, 0
    if probe is not None:
        with torch.inference_mode():
            ref, got = probe(module), probe(folded_module)
        refs, gots = (ref, got) if isinstance(ref, tuple) else ((ref,), (got,))
        for r, g in zip(refs, gots):
            if isinstance(r, Tensor) and not torch.allclose(r.float(), g.float(), rtol=rtol, atol=atol):
                return module, 0
    return folded_module, folds


def cast_frozen(module: nn.Module, dtype: torch.dtype) -> nn.Module:
    """Cast the parameters and floating buffers of every fully frozen leaf module to ``dtype`` (in place)."""
    for m in module.modules():
        if next(m.children(), None) is not None or not _frozen(m):
            continue
        for p in m.parameters(recurse=False):
            p.data = p.data.to(dtype)
        for name, b in list(m.named_buffers(recurse=False)):
            if b is not None and b.is_floating_point():
                setattr(m, name, b.to(dtype))
    return module


def prepare_frozen(module: nn.Module, precision: str = "fp32", fold: bool = True,
                   probe: Callable[[nn.Module], Tensor] | None = None) -> tuple[nn.Module, int]:
    """Fold BatchNorm (``fold``), make channels-last and store frozen weights in ``precision``.

    Returns ``(prepared copy, number of folded BatchNorms)``; the input module is left unchanged.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    folds = 0
    if fold:
        module, folds = fold_batchnorm(module, probe)
    if folds == 0:
        module = copy.deepcopy(module).eval()
    module = module.to(memory_format=torch.channels_last)
    if precision != "fp32":
        cast_frozen(module, DTYPES[precision])
    return module, folds


def input_dtype(module: nn.Module) -> torch.dtype:
    """The dtype a prepared module's first frozen weight is stored in (what its input must be cast to)."""
    for p in module.parameters():
        if not p.requires_grad and p.is_floating_point():
            return p.dtype
    return torch.float32


__all__ = ["PRECISIONS", "cast_frozen", "fold_batchnorm", "input_dtype", "prepare_frozen"]
