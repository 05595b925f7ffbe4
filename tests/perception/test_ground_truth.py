"""Ground-truth perception: the policy gets exactly the env's semantic and depth ground truth."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from mvfm.envs.procroom.env import ProcRoomEnv
from mvfm.perception.ground_truth import DEPTH_STEP_M, GroundTruthBackbone
from mvfm.rl.build import build_model, probe_env
from mvfm.rl.config import load_config


def test_policy_input_is_exactly_the_ground_truth_channels(tmp_path):
    kwargs = {"rooms": ["bathroom_01"], "frame_size_px": 64}
    truth = ProcRoomEnv(modalities=["rgb", "semantic", "depth"], **kwargs)
    encoded = ProcRoomEnv(ground_truth_frames=True, **kwargs)
    cfg = load_config(None, ["env.name=procroom", "env.rooms=[bathroom_01]", "env.frame_size_px=64",
                             "env.options={ground_truth_frames: true}", "model.backbone=ground_truth",
                             "heads.names=[]", "rl.meta=false", "env.offline_cache_dir=null"])
    model = build_model(cfg, probe_env(cfg.env))
    assert isinstance(model.backbone, GroundTruthBackbone) and model.fusion_in_channels == 44 + 2
    for seed in range(3):
        obs_t, _ = truth.reset(seed=seed)
        obs_e, _ = encoded.reset(seed=seed)
        for _ in range(5):
            a = int(np.random.default_rng(seed).integers(6))
            obs_t, *_ = truth.step(a)
            obs_e, *_ = encoded.step(a)
        (f_im,) = model.frozen_features(torch.from_numpy(obs_e["rgb"])[None])
        semantic = torch.from_numpy(obs_t["semantic"].astype(np.int64))
        depth = torch.from_numpy(obs_t["depth"])[None, None]
        fractions = F.avg_pool2d(F.one_hot(semantic, 44).permute(2, 0, 1)[None].float(), 16)
        torch.testing.assert_close(f_im[:, :44], fractions, rtol=0, atol=1e-6)  # class fractions, exact
        # depth is quantised to 4 cm steps
        torch.testing.assert_close(f_im[:, 44:45], F.avg_pool2d(depth, 16), rtol=0, atol=DEPTH_STEP_M / 2 + 1e-6)
        torch.testing.assert_close(f_im[:, 45:], -F.max_pool2d(-depth, 16), rtol=0, atol=DEPTH_STEP_M / 2 + 1e-6)
        assert f_im.shape == (1, 46, 4, 4)


def test_ground_truth_backbone_refuses_heads():
    import pytest

    cfg = load_config(None, ["env.rooms=[bathroom_01]", "env.frame_size_px=64", "model.backbone=ground_truth",
                             "env.options={ground_truth_frames: true}", "env.offline_cache_dir=null"])
    with pytest.raises(ValueError, match="--heads none"):
        build_model(cfg, probe_env(cfg.env))


def _reference_f_im(frames: torch.Tensor, num_classes: int) -> torch.Tensor:
    """GroundTruthBackbone's f_im written out on its own: the decoding and pooling the backbone must keep."""
    semantic = frames[:, 0].long().clamp(0, num_classes - 1)
    depth = frames[:, 1:2] * DEPTH_STEP_M
    onehot = F.one_hot(semantic, num_classes).permute(0, 3, 1, 2).float()
    return torch.cat([F.avg_pool2d(onehot, 16), F.avg_pool2d(depth, 16), -F.max_pool2d(-depth, 16)], 1)


def test_ground_truth_backbone_is_cell_features_of_the_decoded_frames_bit_for_bit():
    """The backbone and the cells head's ground truth share cell_features; the backbone's output is unchanged."""
    from mvfm.envs.ground_truth import encode_ground_truth
    from mvfm.perception.ground_truth import cell_features

    rng = np.random.default_rng(0)
    num_classes = 44
    encoded = np.stack([encode_ground_truth(rng.integers(0, 50, (80, 64)), rng.uniform(0.0, 12.0, (80, 64)))
                        for _ in range(3)])  # ids past num_classes and depths past the encoding's range included
    backbone = GroundTruthBackbone(num_classes)
    frames = backbone.normalize(torch.from_numpy(encoded))
    f_im = backbone(frames)
    assert f_im.shape == (3, 46, 5, 4) and torch.equal(f_im, _reference_f_im(frames, num_classes))
    semantic, depth_m = frames[:, 0].long(), frames[:, 1] * DEPTH_STEP_M
    assert torch.equal(cell_features(semantic, depth_m, num_classes), f_im)
    torch.testing.assert_close(f_im[:, :num_classes].sum(1), torch.ones(3, 5, 4))
