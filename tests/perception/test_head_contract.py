"""The contract every installed head (built-ins and third-party) must keep, parametrized over the registry: the
shipped check (mvfm.contracts.check_head) and what the built-in heads show."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from mvfm.contracts import ContractWarning, check_head
from mvfm.perception.head import Head
from mvfm.perception.heads import (
    available_heads,
    create_head,
    head_class,
    load_head_checkpoint,
    save_head_checkpoint,
)
from tests.perception.heads_testing import case_id, head_cases, make_features

CASES = head_cases()


def _build(case) -> Head:
    name, kwargs = case
    torch.manual_seed(0)
    return create_head(name, **kwargs)


def test_the_built_in_heads_and_the_example_are_installed():
    assert {"seg", "dep", "det", "edges"} <= set(available_heads())


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_every_installed_head_passes_the_shipped_contract_check(case):
    """mvfm.contracts.check_head: declarations, shapes, gradients, checkpoint, learning, odd frames, bf16, hparams,
    the optional hooks; the built-in heads also take the policy's fast path (no ContractWarning)."""
    name, kwargs = case
    with warnings.catch_warnings():
        if name in ("seg", "dep", "det", "edges", "cells"):
            warnings.simplefilter("error", ContractWarning)
        check_head(head_class(name), **kwargs)


def test_a_head_missing_an_abstract_method_is_refused_by_name():
    from mvfm.perception.head import validate_head_class

    class Half(Head):
        name = "half"
        ground_truth = ("depth",)

        def forward(self, features):
            return features, {}

    with pytest.raises(TypeError, match=r"does not implement loss\(\), make_metrics\(\), update_metrics\(\)"):
        validate_head_class("half", Half)
    with pytest.raises(TypeError, match="abstract"):
        Half()


def test_a_subclass_records_its_own_arguments_and_its_parents():
    class Base(Head):
        name = "base"
        ground_truth = ("depth",)

        def __init__(self, in_channels: int = 4, embedding_channels: int = 2) -> None:
            super().__init__()
            self.embedding_channels = embedding_channels
            self.embedding = torch.nn.Conv2d(in_channels, embedding_channels, 1)

        def forward(self, features):
            return self.embedding(features), {}

        def loss(self, predictions, batch):
            return {"loss": torch.zeros(())}

        def make_metrics(self):
            from torchmetrics import MetricCollection

            return MetricCollection({})

        def update_metrics(self, metrics, predictions, batch):
            pass

    class Wider(Base):
        def __init__(self, scale: float = 2.0, **kwargs) -> None:
            super().__init__(**kwargs)
            self.scale = scale

    assert Base(in_channels=3).hparams() == {"in_channels": 3, "embedding_channels": 2}
    assert Wider(embedding_channels=5).hparams() == {"scale": 2.0, "embedding_channels": 5}


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_checkpoints_written_with_hand_written_hparams_still_load(case, tmp_path):
    """Checkpoints from before the automatic recording stored the same keys by hand (det: num_classes resolved)."""
    head = _build(case)
    path = save_head_checkpoint(tmp_path / "head.ckpt", head)
    payload = torch.load(path, weights_only=True)
    if case[0] == "det":
        payload["hparams"]["num_classes"] = head.num_classes
    torch.save(payload, path)
    loaded, _ = load_head_checkpoint(path)
    assert type(loaded) is type(head)


PREVIEWING_HEADS = ("seg", "dep", "det")
"""The built-in heads that show their predictions (``Head.show_panels``, drawn by ``Head.preview``)."""


@pytest.mark.parametrize("case", [c for c in CASES if c[0] in PREVIEWING_HEADS], ids=case_id)
def test_preview_draws_the_prediction_panel_of_the_built_in_heads(case):
    head = _build(case).eval()
    frame = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    with torch.no_grad():
        pictures = head.preview(make_features(batch_size=1, size_px=64), frame)
    assert isinstance(pictures, dict) and len(pictures) == 1, pictures
    (title, picture), = pictures.items()
    assert title.startswith(f"{case[0]}:")
    assert picture.dtype == np.uint8 and picture.ndim == 3 and picture.shape[2] == 3
    assert picture.shape[0] >= 64 and picture.shape[0] / picture.shape[1] == 1.0


def test_seg_preview_colours_the_arg_max_class_of_every_pixel():
    from mvfm.perception.preview import label_colors

    head = _build(next(c for c in CASES if c[0] == "seg")).eval()
    features = make_features(batch_size=1, size_px=64)
    with torch.no_grad():
        (picture,) = head.preview(features, np.zeros((64, 64, 3), np.uint8)).values()
        logits = torch.nn.functional.interpolate(head(features)[1]["logits"], size=(64, 64), mode="bilinear")
    expected = label_colors(head.class_names)[logits.argmax(1)[0].numpy()]
    np.testing.assert_array_equal(picture, expected)


def test_box_pictures_draw_each_box_where_it_is():
    from mvfm.perception.preview import boxes_picture

    frame = np.zeros((64, 64, 3), np.uint8)
    picture = boxes_picture(frame, np.array([[8.0, 16.0, 40.0, 48.0]]), ["fridge"], boxes_image_hw=(64, 64))
    assert picture.shape == (256, 256, 3)  # enlarged x4 so that names stay legible
    assert (picture[16 * 4, 8 * 4 : 40 * 4] == (255, 255, 0)).all()  # top edge, scaled
    assert not picture[100:180, 40:150].any()  # inside the box: the (black) frame


def test_label_colors_follow_procroom_palette():
    from mvfm.envs.procroom.catalog import CLASS_ID
    from mvfm.envs.procroom.viz import class_palette
    from mvfm.perception.preview import label_colors

    colors = label_colors(("background", "fridge", "not_a_class"))
    assert (colors[0] == 0).all() and (colors[1] == class_palette()[CLASS_ID["fridge"]]).all()
    assert colors.shape == (3, 3)


def test_depth_pictures_use_one_fixed_scale():
    from mvfm.perception.preview import DEPTH_PICTURE_MAX_M, depth_picture

    near, far = depth_picture(np.full((4, 4), 0.5), (8, 8)), depth_picture(np.full((4, 4), DEPTH_PICTURE_MAX_M), (8, 8))
    assert near.shape == (8, 8, 3) and int(near.sum()) > int(far.sum())  # a uniform map keeps its own shade
    assert (far == far[0, 0]).all()
