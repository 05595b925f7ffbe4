"""The contract every installed head (built-ins and third-party) must keep, parametrized over the registry."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from heads_testing import FEATURE_CHANNELS, case_id, head_cases, make_batch, make_features

from mvfm.perception.head import GROUND_TRUTH_KEYS, Head
from mvfm.perception.heads import available_heads, create_head, load_head_checkpoint, save_head_checkpoint

CASES = head_cases()


def _build(case) -> Head:
    name, kwargs = case
    torch.manual_seed(0)
    return create_head(name, **kwargs)


def test_the_built_in_heads_and_the_example_are_installed():
    assert {"seg", "dep", "det", "edges"} <= set(available_heads())


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_declares_the_protocol(case):
    head = _build(case)
    assert isinstance(head, Head) and head.name == case[0]
    assert head.ground_truth and set(head.ground_truth) <= set(GROUND_TRUTH_KEYS)
    assert isinstance(head.embedding, torch.nn.Conv2d) and head.embedding.kernel_size == (1, 1)
    assert head.embedding.out_channels == head.embedding_channels
    policy = {id(p) for p in head.policy_parameters()}
    assert {id(p) for p in head.embedding.parameters()} <= policy
    assert policy <= {id(p) for p in head.parameters()}


@pytest.mark.parametrize("size_px", [64, 96])
@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_embedding_is_at_feature_resolution_and_embed_matches_forward(case, size_px):
    head = _build(case).eval()
    features = make_features(batch_size=2, size_px=size_px)
    cells = size_px // 16
    with torch.no_grad():
        embedding, predictions = head(features)
        embedded = head.embed(features)
    assert embedding.shape == (2, head.embedding_channels, cells, cells)
    assert torch.isfinite(embedding).all()
    torch.testing.assert_close(embedded, embedding)
    metrics = head.make_metrics()
    head.update_metrics(metrics, predictions, make_batch(batch_size=2, size_px=size_px))
    values = {k: float(v) for k, v in metrics.compute().items()}
    assert values and all(math.isfinite(v) for v in values.values()), values


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_gradients_reach_the_embedding_and_the_task_layers(case):
    head = _build(case).train()
    features = make_features()
    embedding, predictions = head(features)
    embedding.square().mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.embedding.parameters())
    head.zero_grad(set_to_none=True)
    embedding, predictions = head(features)
    head.loss(predictions, make_batch())["loss"].backward()
    task = [p for n, p in head.named_parameters() if not n.startswith("embedding.")]
    reached = [p for p in task if p.grad is not None and p.grad.abs().sum() > 0]
    assert len(reached) >= len(task) // 2, f"only {len(reached)} of {len(task)} task tensors got a gradient"


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_save_load_round_trip_gives_identical_outputs(case, tmp_path):
    head = _build(case)
    # Move the weights away from their initialisation so a silent re-init would be caught.
    with torch.no_grad():
        for p in head.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    head.eval()
    path = save_head_checkpoint(tmp_path / "head.ckpt", head, {"backbone": "resnet18", "fingerprint": "abc"})
    assert [p.name for p in tmp_path.iterdir()] == ["head.ckpt"]  # no temp file left behind
    loaded, extra = load_head_checkpoint(path)
    assert extra == {"backbone": "resnet18", "fingerprint": "abc"}
    assert type(loaded) is type(head) and loaded.hparams() == head.hparams() and not loaded.training
    features = make_features(size_px=96)
    with torch.no_grad():
        a_emb, a_pred = head(features)
        b_emb, b_pred = loaded(features)
    assert torch.equal(a_emb, b_emb)
    _assert_same(a_pred, b_pred)


def _assert_same(a, b):
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    else:
        assert a == b


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_loss_decreases_on_a_fixed_batch(case):
    head = _build(case).train()
    features, batch = make_features(), make_batch()

    def loss_value() -> torch.Tensor:
        torch.manual_seed(1)  # the same anchor/RoI sampling before and after training
        return head.loss(head(features)[1], batch)["loss"]

    with torch.no_grad():
        before = float(loss_value())
    optimizer = torch.optim.Adam(head.parameters(), lr=1e-2)
    for _ in range(10):
        loss = loss_value()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        after = float(loss_value())
    assert math.isfinite(before) and after < 0.95 * before, (before, after)


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_frames_not_divisible_by_the_stride_still_train_and_evaluate(case):
    """A 100 px frame gives a 7x7 f_im (ceil(100 / 16)); predictions are matched to the 100 px ground truth."""
    head = _build(case)
    batch = make_batch(batch_size=2, size_px=100)
    features = torch.randn(2, FEATURE_CHANNELS, 7, 7)
    loss = head.train().loss(head(features)[1], batch)["loss"]
    assert torch.isfinite(loss)
    head.eval()
    with torch.no_grad():
        predictions = head(features)[1]
    metrics = head.make_metrics()
    head.update_metrics(metrics, predictions, batch)
    assert all(math.isfinite(float(v)) for v in metrics.compute().values())


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_embed_and_forward_run_under_bf16_autocast(case):
    """`mvfm bench heads --precision bf16` and a bf16 policy run the heads under CPU autocast."""
    head = _build(case).eval()
    features = make_features()
    with torch.no_grad():
        reference = head.embed(features)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            embedded = head.embed(features)
            head(features)
    assert (embedded.float() - reference).abs().max() <= 0.05 * reference.abs().max()


PREVIEWING_HEADS = ("seg", "dep", "det")
"""The built-in heads that show their predictions (``Head.preview``); other heads may return None."""


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_preview_gives_pictures_of_the_predictions_or_none(case):
    head = _build(case).eval()
    frame = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    with torch.no_grad():
        pictures = head.preview(make_features(batch_size=1, size_px=64), frame)
    if case[0] not in PREVIEWING_HEADS:
        assert pictures is None or isinstance(pictures, dict)
        return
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
