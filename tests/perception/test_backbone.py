"""The backbone M_ext: where f_im is taken (``feature_stage``), and backbone.pt keeping it."""

import pytest
import torch

from mvfm.perception.backbone import Backbone, load_backbone_checkpoint, save_backbone_checkpoint


def _gflop(module, x) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter, torch.no_grad():
        module(x)
    return counter.get_total_flops() / 1e9


def test_conv4_gives_the_same_f_im_shape_without_the_dilated_last_stage():
    x = torch.randn(2, 3, 64, 64)
    conv5 = Backbone("resnet18", out_channels=32).eval()
    conv4 = Backbone("resnet18", out_channels=32, feature_stage="conv4").eval()
    with torch.no_grad():
        assert conv5(x).shape == conv4(x).shape == (2, 32, 4, 4)
    assert any(k.startswith("trunk.layer4") for k in conv5.state_dict())
    assert not any(k.startswith("trunk.layer4") for k in conv4.state_dict())
    # resnet18 at stride 16: the dilated layer4 (512 channels on the 4x4 map) is over half of the FLOPs
    assert _gflop(conv4, x) < 0.5 * _gflop(conv5, x)


def test_backbone_pt_keeps_the_stage_and_old_files_load_as_conv5(tmp_path):
    conv4 = Backbone("resnet18", out_channels=16, feature_stage="conv4")
    fingerprint = save_backbone_checkpoint(conv4, tmp_path / "backbone.pt")
    loaded, loaded_fingerprint = load_backbone_checkpoint(tmp_path / "backbone.pt")
    assert loaded.feature_stage == "conv4" and loaded_fingerprint == fingerprint

    conv5 = Backbone("resnet18", out_channels=16)
    save_backbone_checkpoint(conv5, tmp_path / "old.pt")
    payload = torch.load(tmp_path / "old.pt", weights_only=True)
    del payload["feature_stage"]  # a file written before the option existed
    torch.save(payload, tmp_path / "old.pt")
    assert load_backbone_checkpoint(tmp_path / "old.pt")[0].feature_stage == "conv5"


def test_an_unknown_stage_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="feature_stage must be one of conv5, conv4, got 'conv3'"):
        Backbone("resnet18", feature_stage="conv3")


def test_rl_config_and_recipe_check_the_stage():
    from mvfm.perception.recipe import RecipeError, load_recipe
    from mvfm.rl.config import load_config

    assert load_config(None, ["model.backbone_stage=conv4"]).model.backbone_stage == "conv4"
    with pytest.raises(ValueError, match="model.backbone_stage must be one of conv5, conv4"):
        load_config(None, ["model.backbone_stage=layer3"])
    assert load_recipe(None, ["backbone.feature_stage=conv4"]).backbone.feature_stage == "conv4"
    with pytest.raises(RecipeError, match="backbone.feature_stage"):
        load_recipe(None, ["backbone.feature_stage=layer3"])
