"""Inference preparation of the frozen stack: BatchNorm folding, bf16 weights, trainable layers untouched."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from mvfm.perception.backbone import Backbone
from mvfm.perception.heads import create_head
from mvfm.perception.inference import fold_batchnorm, input_dtype, prepare_frozen


def _randomise_bn(module: nn.Module) -> None:
    """Non-trivial running statistics and affine terms, so that folding has something to fold."""
    g = torch.Generator().manual_seed(0)
    for m in module.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=g) * 0.1)


@pytest.fixture(scope="module")
def backbone():
    torch.manual_seed(0)
    b = Backbone("resnet18", out_channels=64).eval().requires_grad_(False)
    _randomise_bn(b)
    return b


def test_folding_removes_every_batchnorm_and_keeps_the_output(backbone):
    x = torch.randn(2, 3, 64, 64).contiguous(memory_format=torch.channels_last)
    before = sum(isinstance(m, nn.BatchNorm2d) for m in backbone.modules())
    folded, n = fold_batchnorm(backbone, probe=lambda m: m(x))
    assert n == before == 21  # resnet18: stem + 2 per basic block x 8 + 3 downsamples + the reduction conv's
    assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in backbone.modules())  # the original is untouched
    with torch.inference_mode():
        torch.testing.assert_close(folded(x), backbone(x), rtol=1e-4, atol=1e-4)


def test_a_fold_that_changes_the_output_is_refused():
    class Odd(nn.Module):  # conv1/bn1 by name, but forward does not run them back to back
        def __init__(self):
            super().__init__()
            self.conv1 = nn.Conv2d(3, 4, 3, padding=1)
            self.bn1 = nn.BatchNorm2d(4)

        def forward(self, x):
            return self.bn1(torch.relu(self.conv1(x)))

    odd = Odd().eval().requires_grad_(False)
    _randomise_bn(odd)
    x = torch.randn(1, 3, 8, 8)
    module, n = fold_batchnorm(odd, probe=lambda m: m(x))
    assert n == 0 and module is odd


def test_trainable_layers_are_neither_folded_nor_cast(backbone):
    head = create_head("seg", in_channels=64, aspp_channels=16).eval()
    policy = {id(p) for p in head.policy_parameters()}
    for p in head.parameters():
        p.requires_grad_(id(p) in policy)
    prepared, _ = prepare_frozen(head, "bf16")
    trainable = [p for p in prepared.parameters() if p.requires_grad]
    frozen = [p for p in prepared.parameters() if not p.requires_grad]
    assert trainable and all(p.dtype == torch.float32 for p in trainable)
    assert frozen and all(p.dtype == torch.bfloat16 for p in frozen)


def test_bf16_stack_is_close_to_fp32(backbone):
    x = torch.randn(1, 3, 64, 64).contiguous(memory_format=torch.channels_last)
    prepared, n = prepare_frozen(backbone, "bf16", probe=lambda m: m(x))
    assert n == 21 and input_dtype(prepared) == torch.bfloat16
    with torch.inference_mode():
        ref, got = backbone(x), prepared(x.to(torch.bfloat16)).float()
    assert float((got - ref).norm() / ref.norm()) < 0.03


def test_unknown_precision_is_named(backbone):
    with pytest.raises(ValueError, match="precision must be one of fp32, bf16"):
        prepare_frozen(backbone, "fp8")
