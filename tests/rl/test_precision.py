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


@pytest.fixture
def native_bf16(monkeypatch):
    """Pretend this CPU computes bf16 natively (the bf16 path is tested on any CPU)."""
    import mvfm.perception.inference as inference

    monkeypatch.setattr(inference, "native_bf16", lambda *a: True)


def test_bf16_frozen_features_match_fp32_and_gradients_flow(native_bf16):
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


def test_bf16_without_native_support_falls_back_to_fp32_with_one_warning(monkeypatch):
    import mvfm.perception.inference as inference

    monkeypatch.setattr(inference, "native_bf16", lambda *a: False)
    monkeypatch.setattr(inference, "_warned_fallback", False)
    with pytest.warns(UserWarning, match=r"bf16 requested, but this CPU .* has no native bf16.*using fp32") as rec:
        model = _model("bf16")
        _model("bf16")  # a second model in the same process: no second warning
    assert sum("bf16 requested" in str(w.message) for w in rec) == 1
    assert "\n" not in str(rec[0].message)
    assert model.frozen_precision == "fp32"
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert inference.resolve_precision("bf16", "cuda") == "bf16"  # the fallback is for CPUs only
    assert inference.resolve_precision("fp32", "cpu") == "fp32"
    monkeypatch.setattr(inference, "native_bf16", lambda *a: True)
    assert inference.resolve_precision("bf16", "cpu") == "bf16"


def test_native_bf16_reads_the_cpu_flags(tmp_path):
    from mvfm.perception.inference import cpu_flags, cpu_model_name, native_bf16

    avx2 = tmp_path / "epyc"
    avx2.write_text("processor\t: 0\nmodel name\t: AMD EPYC 7551 32-Core Processor\nflags\t\t: fpu sse avx avx2\n")
    spr = tmp_path / "spr"
    spr.write_text("model name\t: Intel(R) Xeon(R) Platinum 8480+\nflags\t\t: avx2 avx512f avx512_bf16 amx_bf16\n")
    arm = tmp_path / "arm"
    arm.write_text("processor\t: 0\nFeatures\t: fp asimd sve bf16\n")
    assert cpu_model_name(avx2) == "AMD EPYC 7551 32-Core Processor" and not native_bf16(avx2)
    assert cpu_flags(spr) >= {"avx512_bf16", "amx_bf16"} and native_bf16(spr)
    assert native_bf16(arm)


def test_unknown_precision_is_rejected():
    with pytest.raises(ValueError, match="model.frozen_precision must be fp32 or bf16"):
        load_config(None, [*TINY, "model.frozen_precision=fp16"])


def test_bf16_with_a_trained_backbone_is_refused(native_bf16):
    cfg = load_config(None, [*TINY, "heads.names=[]", "model.frozen_precision=bf16", "model.train_backbone=true"])
    with pytest.raises(ValueError, match="needs a frozen backbone and head trunks"):
        build_model(cfg, probe_env(cfg.env), warn_random=False)
