"""Navigation metrics of the heads: exact on a perfect predictor, hand-checked trivial predictors, streaming data."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from mvfm.envs.procroom.catalog import CLASS_ID
from mvfm.perception.datamodule import PretrainDataModule, PretrainDataSpec, ShardStream
from mvfm.perception.heads import create_head
from mvfm.perception.navmetrics import navigation_metrics, seg_cell_oracle, seg_stride_px, train_priors
from mvfm.perception.shards import (
    RenderSpec,
    build_dataset,
    load_part,
    load_sample,
    part_shards,
    select_rooms,
)
from tests.perception.pretrain import fakes


def _spec(**kw) -> RenderSpec:
    base = dict(train_rooms=("kitchen_01", "bedroom_05"), holdout_rooms=("kitchen_23",), train_views_per_room=6,
                holdout_views_per_room=8, frame_size_px=32, seed=0, modalities=("depth", "semantic", "boxes"),
                shard_size=4)
    base.update(kw)
    return RenderSpec(**base)


class Oracle(nn.Module):
    """A module with real seg/dep/det heads whose predictions are the held-out ground truth, in order."""

    def __init__(self, holdout: dict[str, np.ndarray]) -> None:
        super().__init__()
        self.heads = nn.ModuleDict({
            "seg": create_head("seg", in_channels=8, aspp_channels=8),
            "dep": create_head("dep", in_channels=8, decoder_channels=[8, 8, 8, 8, 8]),
            "det": create_head("det", in_channels=8, hidden_channels=8, rpn_channels=8,
                               anchor_sizes_px=[8, 16, 24]),
        })
        self.holdout, self.seen = holdout, 0

    def prepare_batch(self, batch):
        return batch

    def forward(self, rgb):
        n = len(rgb)
        part = {k: v[self.seen:self.seen + n] for k, v in self.holdout.items()}
        self.seen += n
        seg = self.heads["seg"]
        labels = seg.labels(torch.from_numpy(part["semantic"]).long())
        logits = F.one_hot(labels.clamp_min(0), seg.num_classes + 1).permute(0, 3, 1, 2).float() * 50
        truth = self.heads["det"].targets({"boxes": [torch.from_numpy(b) for b in part["boxes"]],
                                           "box_labels": [torch.from_numpy(c) for c in part["box_classes"]]},
                                          torch.device("cpu"))
        detections = [{"boxes": t["boxes"], "labels": t["labels"], "scores": torch.ones(len(t["labels"]))}
                      for t in truth]
        return {"seg": {"logits": logits}, "dep": {"depth": torch.from_numpy(part["depth"]).float()},
                "det": {"detections": detections}}


def _data(tmp_path):
    folder = build_dataset(_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    holdout = load_part(folder, "holdout")
    return holdout, load_part(folder, "train")


def test_a_perfect_predictor_scores_perfectly_and_beats_every_trivial_figure(tmp_path):
    holdout, train = _data(tmp_path)
    oracle = Oracle(holdout)
    ours, trivial = navigation_metrics(oracle, holdout, ["kitchen_23"], train)
    assert ours["seg"]["miou_present"] == pytest.approx(1.0) and ours["seg"]["miou_objects"] == pytest.approx(1.0)
    assert ours["seg"]["miou_targets"] == pytest.approx(1.0)  # the fridge, a kitchen target
    assert ours["seg"]["cell_fraction_l1"] == pytest.approx(0.0, abs=1e-6)
    assert ours["seg"]["target_cell_ap"] == pytest.approx(1.0)
    assert ours["dep"]["cell_mean_depth_abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert ours["dep"]["cell_min_depth_abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert ours["det"]["map50_objects"] == pytest.approx(1.0) and ours["det"]["map50_targets"] == pytest.approx(1.0)
    assert trivial["seg"]["miou_present"] < 0.5 and trivial["seg"]["cell_fraction_l1"] > 0.05
    assert trivial["dep"]["cell_mean_depth_abs_rel"] > 0.05
    # the prior-box predictor finds some boxes (the fake frames' objects are large), not all
    assert 0.0 < trivial["det"]["map50_objects"] < 1.0


def test_trivial_predictors_match_a_hand_computation(tmp_path):
    holdout, train = _data(tmp_path)
    seg = create_head("seg", in_channels=8, aspp_channels=8)
    priors = train_priors({"seg": seg}, train)
    labels = seg.labels(torch.from_numpy(train["semantic"]).long()).numpy()
    # the fake frames are a wall over a floor (both label 0) with 1-2 objects: label 0 is the majority
    assert priors["majority_label"] == int(np.bincount(labels.ravel()).argmax()) == 0
    cell = labels[:, :16, :16]  # the top-left cell of the 32x32 frames
    expected = np.bincount(cell.ravel(), minlength=seg.num_classes + 1) / cell.size
    assert np.allclose(priors["cell_fractions"][:, 0, 0].numpy(), expected, atol=1e-6)
    truth = seg.labels(torch.from_numpy(holdout["semantic"]).long()).numpy()
    _, trivial = navigation_metrics(Oracle(holdout), holdout, ["kitchen_23"], train)
    present = np.unique(truth)
    ious = [((truth == 0) & (c == 0)).sum() / ((truth == 0) | (c == 0)).sum() if c == 0 else 0.0 for c in present]
    assert trivial["seg"]["miou_present"] == pytest.approx(float(np.mean(ious)))
    # the majority predictor says nothing of objects
    assert trivial["seg"]["miou_objects"] == 0.0


def test_the_seg_cell_oracle_is_exact_at_pixel_stride_and_matches_a_hand_computation_at_the_cell_stride(tmp_path):
    holdout, _ = _data(tmp_path)
    seg = create_head("seg", in_channels=8, aspp_channels=8)
    assert seg_stride_px(seg) == 16 and seg_stride_px(create_head("seg", in_channels=8, aspp_channels=8,
                                                                  decoder_channels=(8, 8))) == 4
    assert seg_cell_oracle(seg, holdout, 1) == {"miou_present": pytest.approx(1.0), "miou_targets": pytest.approx(1.0),
                                            "miou_objects": pytest.approx(1.0)}
    coarse = seg_cell_oracle(seg, holdout, 16)
    labels = seg.labels(torch.from_numpy(holdout["semantic"]).long())
    onehot = F.one_hot(labels.clamp_min(0), seg.num_classes + 1).permute(0, 3, 1, 2).float()
    guess = F.interpolate(F.avg_pool2d(onehot, 16), size=labels.shape[-2:], mode="bilinear").argmax(1).numpy()
    truth = labels.numpy()
    present = np.unique(truth[truth >= 0])
    ious = [((truth == c) & (guess == c)).sum() / ((truth == c) | (guess == c)).sum() for c in present]
    assert coarse["miou_present"] == pytest.approx(float(np.mean(ious)))
    assert coarse["miou_present"] < 1.0 and coarse["miou_objects"] < coarse["miou_present"]


def test_held_out_frames_may_come_from_val_plans_but_never_from_test_plans():
    train, holdout = select_rooms(["kitchen", "bathroom"], None, 4, seed=1, holdout_split="val")
    assert len(train) == 44 and sorted(holdout) == [f"{t}_{i}" for t in ("bathroom", "kitchen") for i in range(23, 27)]
    with pytest.raises(ValueError, match="holdout_rooms_per_type must be 1..4 with holdout_split=val"):
        select_rooms(["kitchen"], None, 5, seed=1, holdout_split="val")
    _spec(holdout_rooms=("kitchen_24",))  # a val plan is accepted
    from mvfm.perception.shards import DatasetError

    with pytest.raises(DatasetError, match=r"kitchen_28 \(test\)"):
        _spec(holdout_rooms=("kitchen_28",))
    with pytest.raises(DatasetError, match=r"kitchen_24 \(val\)"):
        _spec(train_rooms=("kitchen_24",))


def test_a_large_training_part_is_streamed_in_bounded_memory_and_covers_every_frame(tmp_path):
    spec = PretrainDataSpec(render=_spec(), cache_dir=str(tmp_path), ground_truth=("semantic", "depth", "boxes"),
                            batch_size=4, max_frames_in_memory=5, stream_buffer_shards=2)
    dm = PretrainDataModule(spec, render=fakes.fake_render_views, log=False)
    dm.setup("fit")
    assert dm.streaming and isinstance(dm.train_set, ShardStream)
    loaded = []
    original = dm.train_set._load

    def counting(index):
        loaded.append(index)
        return original(index)

    dm.train_set._load = counting
    first = [item["rgb"].tobytes() for item in dm.train_set]
    second = [item["rgb"].tobytes() for item in dm.train_set]
    train = load_part(dm.directory, "train")
    every = sorted(frame.tobytes() for frame in train["rgb"])
    assert sorted(first) == every and sorted(second) == every  # each pass is every frame once
    assert first != second  # in a fresh order
    assert sorted(loaded) == sorted(list(range(3)) * 2)  # 12 frames in 3 shards, each read once per pass
    batch = next(iter(dm.train_dataloader()))
    assert batch["rgb"].shape == (4, 32, 32, 3) and len(batch["boxes"]) == 4


def test_statistics_read_a_bounded_sample_spread_over_the_part(tmp_path):
    folder = build_dataset(_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    sample = load_sample(folder, "train", max_frames=8)
    shards = part_shards(folder, "train")
    assert len(sample["rgb"]) == 8 and len(shards) == 3
    everything = load_part(folder, "train")
    assert np.array_equal(sample["rgb"][:4], everything["rgb"][:4])  # the first shard ...
    assert np.array_equal(sample["rgb"][4:], everything["rgb"][8:])  # ... and the last
    assert not math.isnan(float(sample["depth"].mean()))
    assert CLASS_ID["fridge"] in set(np.unique(everything["semantic"]))


def test_the_det_heads_trivial_baseline_is_the_prior_box_predictor(tmp_path):
    """Not "no boxes" (mAP 0 by construction): each class's mean training box at its frequency."""
    from mvfm.perception.navmetrics import prior_boxes

    holdout, train = _data(tmp_path)
    det = create_head("det", in_channels=8, hidden_channels=8, rpn_channels=8, anchor_sizes_px=[8, 16, 24])
    prior = prior_boxes(det, train)
    truth = det.targets({"boxes": [torch.from_numpy(b) for b in train["boxes"]],
                         "box_labels": [torch.from_numpy(c) for c in train["box_classes"]]}, torch.device("cpu"))
    labels = torch.cat([t["labels"] for t in truth])
    first = int(prior["labels"][0])
    assert sorted(prior["labels"].tolist()) == sorted(set(labels.tolist()))
    assert torch.allclose(prior["boxes"][0], torch.cat([t["boxes"] for t in truth])[labels == first].mean(0))
    assert float(prior["scores"][0]) == pytest.approx(sum(bool((t["labels"] == first).any()) for t in truth)
                                                      / len(truth))
    batches = [{"boxes": [torch.from_numpy(b) for b in holdout["boxes"]],
                "box_labels": [torch.from_numpy(c) for c in holdout["box_classes"]]}]
    baseline = det.trivial_baseline(train, batches).compute()
    assert 0.0 < float(baseline["map_50"]) < 1.0
