"""Behaviour of the three paper heads and the example head: label spaces, geometry, metrics in numbers."""

from __future__ import annotations

import pytest
import torch

from mvfm.envs.procroom.catalog import CLASS_ID, CLASS_NAMES, OBJECT_CLASSES
from mvfm.perception.heads import IGNORE_LABEL, create_head
from tests.perception.heads_testing import SMALL_HEAD_KWARGS, make_batch, make_features


def small(name: str, **kwargs):
    torch.manual_seed(0)
    return create_head(name, in_channels=16, **{**SMALL_HEAD_KWARGS[name], **kwargs})


# -- seg -----------------------------------------------------------------------------------------------------
def test_seg_maps_procroom_ids_to_objects_plus_background():
    head = small("seg")
    assert head.num_classes == len(OBJECT_CLASSES) and head.classifier.out_channels == len(OBJECT_CLASSES) + 1
    ids = torch.tensor(
        [
            CLASS_ID["background"],
            CLASS_ID["floor"],
            CLASS_ID["wall"],
            CLASS_ID["ceiling"],
            CLASS_ID[OBJECT_CLASSES[0]],
            CLASS_ID[OBJECT_CLASSES[-1]],
            len(CLASS_NAMES),
            -3,
        ]
    )
    assert head.labels(ids).tolist() == [0, 0, 0, 0, 1, len(OBJECT_CLASSES), IGNORE_LABEL, IGNORE_LABEL]
    assert head.class_names[head.labels(torch.tensor([CLASS_ID["fridge"]])).item()] == "fridge"
    assert head.class_names[0] == "background" and len(head.class_names) == head.num_classes + 1


def test_seg_policy_time_has_two_learnable_layers():
    head = small("seg")
    assert [tuple(p.shape) for p in head.policy_parameters()] == [
        (len(OBJECT_CLASSES) + 1, 16, 1, 1),
        (len(OBJECT_CLASSES) + 1,),
        (8, len(OBJECT_CLASSES) + 1, 1, 1),
        (8,),
    ]


def test_seg_num_classes_must_match_the_label_space():
    with pytest.raises(ValueError, match="label_space='contiguous'"):
        create_head("seg", num_classes=5)
    head = create_head("seg", in_channels=16, aspp_channels=8, num_classes=5, label_space="contiguous")
    assert head.classifier.out_channels == 6 and head.labels(torch.tensor([0, 5, 6])).tolist() == [0, 5, -100]


def test_seg_miou_is_one_for_perfect_logits_and_ignores_unknown_pixels():
    head = small("seg")
    batch = make_batch()
    labels = head.labels(batch["semantic"])
    perfect = torch.nn.functional.one_hot(labels, head.num_classes + 1).permute(0, 3, 1, 2).float() * 20
    batch["semantic"][:, 0, :] = 250  # not a class: ignored by loss and metrics
    metrics = head.make_metrics()
    head.update_metrics(metrics, {"logits": perfect}, batch)
    assert float(metrics.compute()["miou"]) == pytest.approx(1.0)
    assert float(head.loss({"logits": perfect}, batch)["loss"]) < 1e-3
    # Predicting background everywhere: IoU 1/2 for background (wall half), 0 for table and fridge.
    metrics.reset()
    head.update_metrics(
        metrics, {"logits": torch.zeros_like(perfect).index_fill_(1, torch.tensor([0]), 1.0)}, make_batch()
    )
    assert float(metrics.compute()["miou"]) == pytest.approx((0.5 + 0 + 0) / 3, abs=1e-4)


def test_seg_median_frequency_weights_in_numbers(tmp_path):
    from mvfm.perception.heads import load_head_checkpoint, save_head_checkpoint

    head = small("seg", class_weighting="median_frequency", max_class_weight=4.0).train()
    # 2 frames of 8x8: background 96 px, class 1 24 px, class 2 6 px, 2 ignored pixels.
    semantic = torch.full((2, 8, 8), CLASS_ID["wall"])
    semantic[0, :3, :] = CLASS_ID[OBJECT_CLASSES[0]]
    semantic[1, 0, :6] = CLASS_ID[OBJECT_CLASSES[1]]
    semantic[1, 7, :2] = 250
    target = head.labels(semantic)
    weight = head.class_weights(target)
    counts = head.label_counts[:3].tolist()
    assert counts == [96.0, 24.0, 6.0]
    # frequencies 96/126, 24/126, 6/126; median 24/126 -> weights 0.25, 1, 4 (4 = the bound for class 2).
    assert weight[:3].tolist() == pytest.approx([0.25, 1.0, 4.0])
    assert float(weight[3:].min()) == 4.0  # not seen yet: the bound
    # The weighted loss is what cross-entropy with these weights gives (ignored pixels left out).
    logits = torch.randn(2, head.num_classes + 1, 8, 8)
    expected = torch.nn.functional.cross_entropy(logits, target, weight=weight, ignore_index=IGNORE_LABEL)
    got = head.loss({"logits": logits}, {"semantic": semantic})["loss"]
    assert float(got) == pytest.approx(float(expected), rel=1e-5)
    assert head.label_counts[0] == 192  # the loss counted the batch again (training mode) ...
    head.eval()
    head.loss({"logits": logits}, {"semantic": semantic})
    assert head.label_counts[0] == 192  # ... evaluation does not count
    # The counts are part of the checkpoint, so a resumed or reloaded head weighs classes the same.
    save_head_checkpoint(tmp_path / "seg.pt", head)
    loaded, _ = load_head_checkpoint(tmp_path / "seg.pt")
    assert torch.equal(loaded.label_counts, head.label_counts)
    assert "label_counts" not in small("seg").state_dict()  # plain cross-entropy heads keep their keys
    with pytest.raises(ValueError, match="class_weighting"):
        small("seg", class_weighting="inverse")


def test_seg_target_weighting_weighs_target_pixels_and_keeps_the_background_at_one(tmp_path):
    from mvfm.envs.procroom.catalog import TARGET_CLASSES
    from mvfm.perception.heads import load_head_checkpoint, save_head_checkpoint

    head = small("seg", class_weighting="targets", target_class_weight=3.0)
    semantic = torch.full((2, 8, 8), CLASS_ID["floor"])
    semantic[0, :2, :] = CLASS_ID["fridge"]  # a target: 16 px
    semantic[1, :4, :] = CLASS_ID["bed"]  # furniture: 32 px
    target = head.labels(semantic)
    logits = torch.randn(2, head.num_classes + 1, 8, 8)
    per_pixel = torch.nn.functional.cross_entropy(logits, target, reduction="none")
    is_target = semantic == CLASS_ID["fridge"]
    # weighted mean: target pixels count 3 times, background and furniture once
    expected = (3 * per_pixel[is_target].sum() + per_pixel[~is_target].sum()) / (3 * 16 + (128 - 16))
    assert float(head.loss({"logits": logits}, {"semantic": semantic})["loss"]) == pytest.approx(float(expected),
                                                                                                rel=1e-5)
    weights = head.target_weights
    assert weights is not None and sorted(weights.unique().tolist()) == [1.0, 3.0]
    assert int((weights == 3.0).sum()) == len(TARGET_CLASSES) and float(weights[0]) == 1.0
    # the weights follow from the hyperparameters: not saved, and a reloaded head weighs the same
    save_head_checkpoint(tmp_path / "seg.pt", head)
    assert "target_weights" not in head.state_dict()
    loaded, _ = load_head_checkpoint(tmp_path / "seg.pt")
    assert torch.equal(loaded.target_weights, weights)
    assert small("seg").target_weights is None
    with pytest.raises(ValueError, match="label_space='procroom'"):
        create_head("seg", in_channels=16, num_classes=3, label_space="contiguous", class_weighting="targets")
    with pytest.raises(ValueError, match="target_class_weight"):
        small("seg", class_weighting="targets", target_class_weight=0)


def test_seg_decoder_gives_finer_score_maps_and_one_cached_embedding_per_cell(tmp_path):
    from mvfm.contracts import check_head
    from mvfm.perception.head_split import HeadSplit
    from mvfm.perception.heads import load_head_checkpoint, save_head_checkpoint

    head = small("seg", decoder_channels=(8, 8)).eval()
    features = torch.randn(2, 16, 3, 5)
    embedding, predictions = head(features)
    assert head.output_stride_factor == 4 and predictions["logits"].shape == (2, head.num_classes + 1, 12, 20)
    assert embedding.shape == (2, 8, 3, 5)
    pooled = torch.nn.functional.avg_pool2d(predictions["logits"], 4)  # each f_im cell: its 4x4 score pixels
    assert torch.allclose(embedding, head.embedding(pooled), atol=1e-6)
    assert torch.allclose(head.embed(features), embedding, atol=1e-6)
    # only the embedding conv trains with the policy, so the cached trunk is the pooled score maps
    assert [tuple(p.shape) for p in head.policy_parameters()] == [(8, head.num_classes + 1, 1, 1), (8,)]
    for p in head.parameters():
        p.requires_grad_(False)
    for p in head.policy_parameters():
        p.requires_grad_(True)
    split = HeadSplit(head, features)
    assert split.split_ok and [tuple(t.shape) for t in split.trunk(features)] == [(2, head.num_classes + 1, 3, 5)]
    save_head_checkpoint(tmp_path / "seg.pt", head)
    loaded, _ = load_head_checkpoint(tmp_path / "seg.pt")
    assert loaded.hparams()["decoder_channels"] == (8, 8)
    assert torch.equal(loaded.embed(features), head.embed(features))
    assert "decoder.0.1.weight" in head.state_dict() and not any(k.startswith("decoder.") for k in small("seg").state_dict())
    check_head(type(head), **{**SMALL_HEAD_KWARGS["seg"], "decoder_channels": (8,)})
    with pytest.raises(ValueError, match="decoder_channels must be positive"):
        small("seg", decoder_channels=(8, 0))


# -- dep -----------------------------------------------------------------------------------------------------
def test_dep_outputs_four_disparity_scales_and_depth_in_range():
    head = small("dep").eval()
    with torch.no_grad():
        _, pred = head(make_features(size_px=64))
    assert [tuple(d.shape) for d in pred["disparities"]] == [
        (2, 1, 8, 8),
        (2, 1, 16, 16),
        (2, 1, 32, 32),
        (2, 1, 64, 64),
    ]
    assert pred["depth"].shape == (2, 64, 64)
    assert float(pred["depth"].min()) >= 0.1 - 1e-6 and float(pred["depth"].max()) <= 10.0 + 1e-4
    assert head.sigmoid_to_depth(torch.tensor([0.0, 1.0])).tolist() == pytest.approx([10.0, 0.1])


def test_dep_stereo_mode_declares_its_ground_truth_and_predicts_left_right():
    head = small("dep", mode="stereo")
    assert head.ground_truth == ("rgb_right",) and type(head).ground_truth == ("depth",)
    _, pred = head.eval()(make_features())
    assert all(d.shape[1] == 2 for d in pred["disparities"])
    # Without the rig in the batch the head's own (baseline 0.1 m, 90 degree FOV) converts disparity.
    batch = make_batch()
    del batch["focal_px"], batch["stereo_baseline_m"]
    disparity = pred["disparities"][-1][:, 0] * head.max_disparity
    torch.testing.assert_close(head.predict_depth(pred, batch), 0.1 / (2 * disparity))
    with pytest.raises(ValueError, match="supervised"):
        create_head("dep", mode="mono")


def test_dep_disparity_to_depth_uses_the_rig():
    head = small("dep", mode="stereo")
    # 200 px wide, focal 100 px, baseline 0.1 m: a 10 px (0.05 of the width) disparity is 1 m away.
    depth = head.disparity_to_depth(torch.full((2, 4, 200), 0.05), 100.0, torch.tensor([0.1, 0.2]))
    assert depth[0].mean().item() == pytest.approx(1.0) and depth[1].mean().item() == pytest.approx(2.0)


def test_dep_stereo_photometric_loss_is_lowest_at_the_true_disparity():
    from mvfm_head_dep.model import warp_horizontal

    head = small("dep", mode="stereo")
    g = torch.Generator().manual_seed(3)
    left = torch.nn.functional.avg_pool2d(torch.rand(1, 3, 40, 80, generator=g), 3, 1, 1)
    shift_px = 4
    right = torch.roll(
        left, shifts=-shift_px, dims=-1
    )  # a point at x in the left view is at x - 4 on the right
    errors = {}
    for d_px in (0, 2, 4, 6):
        d = torch.full((1, 1, 40, 80), d_px / 80)
        errors[d_px] = float(head.photometric(warp_horizontal(right, -d)[..., 8:-8], left[..., 8:-8]))
    assert min(errors, key=errors.get) == shift_px and errors[shift_px] < 1e-4, errors


def test_dep_metrics_in_numbers():
    head = small("dep")
    batch = make_batch()
    gt = batch["depth"]
    gt[:, 0, 0] = 0.0  # invalid pixel: ignored
    pred = gt * 1.1
    pred[:, 0, 0] = 100.0
    metrics = head.make_metrics()
    head.update_metrics(metrics, {"depth": pred}, batch)
    values = {k: float(v) for k, v in metrics.compute().items()}
    valid = gt[gt > 0]
    assert values["abs_rel"] == pytest.approx(0.1, rel=1e-4)
    assert values["rmse"] == pytest.approx(float((0.1 * valid).square().mean().sqrt()), rel=1e-4)
    assert values["delta_1_25"] == pytest.approx(1.0)
    metrics.reset()
    head.update_metrics(metrics, {"depth": gt * 1.5}, make_batch())
    assert float(metrics.compute()["delta_1_25"]) == 0.0


# -- det -----------------------------------------------------------------------------------------------------
def test_det_has_nine_anchors_and_300_proposals_per_image_in_eval():
    head = small("det", pre_nms_proposals=6000).eval()
    with torch.no_grad():
        _, pred = head(torch.randn(2, 16, 14, 14))
    assert head.rpn.anchor_generator.num_anchors_per_location() == [9]
    assert [len(a) for a in pred["anchors"]] == [14 * 14 * 9] * 2
    assert [len(p) for p in pred["proposals"]] == [300, 300]
    k, c = 7, len(OBJECT_CLASSES) + 1
    assert pred["ps_cls"].shape == (2, c * k * k, 14, 14) and pred["ps_box"].shape == (2, 4 * k * k, 14, 14)
    for det in pred["detections"]:
        assert det["boxes"].shape[1] == 4 and len(det["boxes"]) <= 100
        assert bool(((det["labels"] >= 1) & (det["labels"] <= len(OBJECT_CLASSES))).all())
        assert bool((det["boxes"][:, 2:] <= 224).all()) and bool((det["boxes"] >= 0).all())


def test_det_embed_skips_the_rpn_and_position_sensitive_pooling(monkeypatch):
    import mvfm_head_det.model as det_model

    head = small("det").eval()
    features = make_features()
    expected = head(features)[0]

    def forbidden(*args, **kwargs):
        raise AssertionError("the policy path must not run the RPN or PS-RoI pooling")

    monkeypatch.setattr(head.rpn.head, "forward", forbidden)
    monkeypatch.setattr(head.cls_maps, "forward", forbidden)
    monkeypatch.setattr(det_model, "ps_roi_align", forbidden)
    torch.testing.assert_close(head.embed(features), expected)


def test_det_targets_drop_padding_and_structure_boxes():
    head = small("det")
    batch = {
        "boxes": [torch.tensor([[0, 0, 10, 10], [5, 5, 20, 30], [-1, -1, -1, -1], [0, 0, 64, 20]])],
        "box_labels": [torch.tensor([CLASS_ID["fridge"], CLASS_ID["table"], -1, CLASS_ID["wall"]])],
    }
    (target,) = head.targets(batch, torch.device("cpu"))
    fridge, table = OBJECT_CLASSES.index("fridge") + 1, OBJECT_CLASSES.index("table") + 1
    assert target["labels"].tolist() == [fridge, table]
    assert target["boxes"].tolist() == [[0, 0, 10, 10], [5, 5, 20, 30]]
    assert [head.class_names[i] for i in target["labels"].tolist()] == ["fridge", "table"]


def test_det_map_is_one_for_detections_equal_to_the_ground_truth():
    head = small("det")
    batch = make_batch()
    targets = head.targets(batch, torch.device("cpu"))
    detections = [
        {"boxes": t["boxes"], "scores": torch.ones(len(t["boxes"])), "labels": t["labels"]} for t in targets
    ]
    metrics = head.make_metrics()
    head.update_metrics(metrics, {"detections": detections, "ps_cls": torch.zeros(1)}, batch)
    values = {k: float(v) for k, v in metrics.compute().items()}
    assert values["map"] == pytest.approx(1.0) and values["map_50"] == pytest.approx(1.0)
    metrics.reset()
    shifted = [{**d, "boxes": d["boxes"] + torch.tensor([16.0, 0, 16.0, 0])} for d in detections]  # IoU 1/3
    head.update_metrics(metrics, {"detections": shifted, "ps_cls": torch.zeros(1)}, batch)
    assert float(metrics.compute()["map_50"]) == pytest.approx(0.0)


# -- edges (the example third-party head) --------------------------------------------------------------------
def test_edges_ground_truth_marks_only_depth_discontinuities():
    from mvfm_head_edges.model import depth_edges

    depth = torch.linspace(2.0, 2.2, 16).repeat(1, 8, 1)  # a smooth ramp: no edge
    depth[:, :, 10:] = 4.0  # a step from ~2.1 m to 4 m between columns 9 and 10
    depth[:, 0, 0] = 0.0  # invalid
    edges = depth_edges(depth, 0.15)
    cols = torch.where(edges[0].any(0))[0].tolist()
    assert cols == [9, 10] and int(edges.sum()) == 16


def test_edges_logits_are_at_frame_resolution():
    head = small("edges").eval()
    _, pred = head(make_features(size_px=96))
    assert pred["edge_logits"].shape == (2, 96, 96)


def test_det_trains_on_images_without_any_box():
    head = small("det").train()
    batch = make_batch()
    batch["boxes"][1] = torch.zeros(0, 4)
    batch["box_labels"][1] = torch.zeros(0, dtype=torch.long)
    parts = head.loss(head(make_features())[1], batch)
    assert torch.isfinite(parts["loss"]) and float(parts["roi_classification"]) > 0


def test_seg_training_on_a_single_frame_says_why_it_cannot():
    head = small("seg").train()
    with pytest.raises(ValueError, match="batch of one frame.*head.eval"):
        head(make_features(batch_size=1))
    head.eval()
    assert head.embed(make_features(batch_size=1)).shape == (1, 8, 4, 4)


def test_det_keeps_boxes_in_float32_under_bf16_autocast():
    head = small("det").eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        _, pred = head(make_features())
    assert all(p.dtype == torch.float32 for p in pred["proposals"]) and len(pred["proposals"][0]) > 0
    assert all(d["boxes"].dtype == torch.float32 for d in pred["detections"])
