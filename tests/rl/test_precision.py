"""model.frozen_precision=bf16: the frozen part in bfloat16, the trainable part untouched."""

from __future__ import annotations

import pytest
import torch

from mvfm.rl.build import build_model, probe_env
from mvfm.rl.config import load_config
from tests.rl.conftest import TINY


def _model(precision):
    cfg = load_config(None, [*TINY, "heads.names=[seg,dep,det]", f"model.frozen_precision={precision}"])
    torch.manual_seed(0)
    return build_model(cfg, probe_env(cfg.env), warn_random=False)


def test_bf16_frozen_features_match_fp32_and_gradients_flow():
    fp32, bf16 = _model("fp32"), _model("bf16")
    assert all(p.dtype == torch.float32 for p in bf16.parameters() if p.requires_grad)
    assert any(p.dtype == torch.bfloat16 for p in bf16.backbone.parameters())
    rgb = torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        ref, got = fp32.frozen_features(rgb), bf16.frozen_features(rgb)
    assert len(ref) == len(got) == 3
    for r, g in zip(ref, got):
        assert g.dtype == torch.float32
        assert float((g - r).norm() / r.norm()) < 0.05
    joint = bf16.embed(got)
    joint.square().mean().backward()
    trainable = [p for p in bf16.parameters() if p.requires_grad and p.grad is not None]
    assert trainable and all(p.grad.dtype == torch.float32 for p in trainable)
    state = bf16.state_dict()  # a checkpoint round trip keeps the precision
    again = _model("bf16")
    again.load_state_dict(state)
    with torch.no_grad():
        for a, b in zip(again.frozen_features(rgb), got):
            assert torch.equal(a, b)


def test_unknown_precision_is_rejected():
    with pytest.raises(ValueError, match="model.frozen_precision must be fp32 or bf16"):
        load_config(None, [*TINY, "model.frozen_precision=fp16"])


def test_bf16_with_a_trained_backbone_is_refused():
    cfg = load_config(None, [*TINY, "heads.names=[]", "model.frozen_precision=bf16", "model.train_backbone=true"])
    with pytest.raises(ValueError, match="needs a frozen backbone and head trunks"):
        build_model(cfg, probe_env(cfg.env), warn_random=False)
