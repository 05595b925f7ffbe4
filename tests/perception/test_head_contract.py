"""The contract every installed head (built-ins and third-party) must keep, parametrized over the registry."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mvfm.perception.head import GROUND_TRUTH_KEYS, Head
from mvfm.perception.heads import available_heads, create_head, load_head_checkpoint, save_head_checkpoint
from tests.perception.heads_testing import FEATURE_CHANNELS, case_id, head_cases, make_batch, make_features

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


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_hparams_cover_every_constructor_argument_and_rebuild_the_head(case):
    """hparams are recorded from the constructor call (Head.__init_subclass__), never typed by hand."""
    import inspect

    from mvfm.perception.heads import head_class

    head = _build(case)
    params = [n for n, p in inspect.signature(head_class(case[0]).__init__).parameters.items()
              if n != "self" and p.kind is not p.VAR_KEYWORD]
    assert params and set(params) <= set(head.hparams()), set(params) - set(head.hparams())
    for key, value in case[1].items():
        assert head.hparams()[key] == (tuple(value) if isinstance(value, list) else value)
    assert create_head(case[0], **head.hparams()).hparams() == head.hparams()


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


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_the_trivial_baseline_hook_scores_with_the_heads_own_metrics(case):
    """``Head.trivial_baseline`` is optional (None); where a head defines it, its metrics are finite."""
    head = _build(case).eval()
    batch = make_batch(batch_size=2, size_px=64)
    train = {k: batch[k].numpy() for k in ("semantic", "depth") if k in batch}
    metrics = head.trivial_baseline(train, [batch])
    if case[0] in ("seg", "dep", "det"):
        assert metrics is not None
    if metrics is not None:
        values = {k: float(v) for k, v in metrics.compute().items()}
        assert values and all(math.isfinite(v) for v in values.values()), values


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_the_show_panels_hook_gives_one_array_per_frame(case):
    """``Head.show_panels`` is optional ([]); its panels are of a known kind with one entry per frame."""
    from mvfm.perception.head import SHOW_KINDS

    head = _build(case).eval()
    batch = make_batch(batch_size=2, size_px=64)
    with torch.no_grad():
        panels = head.show_panels(head(make_features(batch_size=2, size_px=64))[1], batch)
    if case[0] in ("seg", "det", "dep"):
        assert panels
    for title, kind, data in panels:
        assert title.startswith(case[0]) and kind in SHOW_KINDS and len(data) == 2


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
