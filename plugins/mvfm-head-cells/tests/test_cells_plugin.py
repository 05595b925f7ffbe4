"""The cells head predicts the ground-truth backbone's cell map, trains on it, and feeds the policy that layout."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from mvfm_head_cells.model import CellsHead

from mvfm.contracts import ContractWarning, check_head, make_batch, make_features
from mvfm.envs.ground_truth import encode_ground_truth
from mvfm.envs.procroom.catalog import CLASS_ID, CLASS_NAMES, TARGETS
from mvfm.perception.ground_truth import DEPTH_STEP_M, GroundTruthBackbone
from mvfm.perception.heads import available_heads, create_head, load_head_checkpoint

REPO = Path(__file__).resolve().parents[3]
SMALL = {"hidden_channels": 16, "num_layers": 2}
NUM_CLASSES = len(CLASS_NAMES)


def test_cells_is_in_the_head_registry():
    assert "cells" in available_heads()
    assert isinstance(create_head("cells", in_channels=16, **SMALL), CellsHead)


def test_cells_keeps_the_head_contract_and_takes_the_fast_path():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ContractWarning)
        check_head(CellsHead, **SMALL)


def test_the_ground_truth_is_the_ground_truth_backbones_f_im():
    """On random encoded frames, the head's ground truth of the decoded maps equals the bound's f_im exactly."""
    rng = np.random.default_rng(1)
    encoded = np.stack([encode_ground_truth(rng.integers(0, NUM_CLASSES, (64, 96)), rng.uniform(0.2, 9.0, (64, 96)))
                        for _ in range(4)])
    backbone = GroundTruthBackbone(NUM_CLASSES)
    f_im = backbone(backbone.normalize(torch.from_numpy(encoded)))
    batch = {"semantic": torch.from_numpy(encoded[..., 0].astype(np.int64)),
             "depth": torch.from_numpy(encoded[..., 1].astype(np.float32)) * DEPTH_STEP_M}
    head = CellsHead(in_channels=16, **SMALL)
    assert torch.equal(head.targets(batch), f_im)


def test_the_embedding_is_a_cell_map_in_the_ground_truth_backbones_layout():
    head = CellsHead(in_channels=16, **SMALL).eval()
    with torch.no_grad():
        cells = head.embed(make_features(batch_size=2, size_px=96))
    assert head.embedding_channels == NUM_CLASSES + 2 == GroundTruthBackbone(NUM_CLASSES).out_channels
    assert cells.shape == (2, NUM_CLASSES + 2, 96 // 16, 96 // 16)
    torch.testing.assert_close(cells[:, :NUM_CLASSES].sum(1), torch.ones(2, 6, 6))
    assert bool((cells[:, NUM_CLASSES:] > 0).all())


def test_training_on_a_fixed_batch_lowers_the_loss_and_the_cell_errors_below_the_trivial_predictor():
    torch.manual_seed(0)
    head = CellsHead(in_channels=16, **SMALL)
    features, batch = make_features(batch_size=2, size_px=64), make_batch(batch_size=2, size_px=64)
    optimizer = torch.optim.Adam(head.parameters(), lr=1e-2)
    with torch.no_grad():
        before = float(head.loss(head(features)[1], batch)["loss"])
    for _ in range(60):
        parts = head.loss(head(features)[1], batch)
        optimizer.zero_grad()
        parts["loss"].backward()
        optimizer.step()
    assert float(parts["loss"].detach()) < 0.5 * before and float(parts["fraction_kl"]) < 0.1
    head.eval()
    metrics = head.make_metrics()
    with torch.no_grad():
        head.update_metrics(metrics, head(features)[1], batch)
    learned = {k: float(v) for k, v in metrics.compute().items()}
    assert set(learned) == {"cell_fraction_l1", "cell_mean_depth_abs_rel", "cell_min_depth_abs_rel"}
    # a trivial predictor fitted on frames whose layout is flipped upside down cannot know this layout
    flipped = {k: batch[k].flip(1).numpy() for k in ("semantic", "depth")}
    trivial = {k: float(v) for k, v in head.trivial_baseline(flipped, [batch]).compute().items()}
    assert all(learned[k] < 0.5 * trivial[k] for k in learned), (learned, trivial)


def test_the_trivial_predictor_is_the_per_cell_mean_of_the_training_frames():
    batch = make_batch(batch_size=2, size_px=64)
    train = {k: batch[k].numpy() for k in ("semantic", "depth")}
    head = CellsHead(in_channels=16, **SMALL)
    values = {k: float(v) for k, v in head.trivial_baseline(train, [batch]).compute().items()}
    assert values == {"cell_fraction_l1": 0.0, "cell_mean_depth_abs_rel": 0.0, "cell_min_depth_abs_rel": 0.0}


def test_the_cell_errors_are_the_navigation_metrics_definitions():
    head = CellsHead(in_channels=16, **SMALL)
    truth = head.targets(make_batch(batch_size=1, size_px=32))  # 2x2 cells: wall at 4 m above, table/fridge below
    predicted = truth.clone()
    predicted[:, NUM_CLASSES] *= 1.5  # every mean depth 50% off
    predicted[:, :NUM_CLASSES] = 0.0
    predicted[:, CLASS_ID["floor"]] = 1.0  # every cell all floor: an L1 of 2 per cell
    metrics = head.make_metrics()
    metrics.update(predicted, truth)
    values = {k: round(float(v), 6) for k, v in metrics.compute().items()}
    assert values == {"cell_fraction_l1": 2.0, "cell_mean_depth_abs_rel": 0.5, "cell_min_depth_abs_rel": 0.0}


def test_frames_not_divisible_by_the_stride_use_the_whole_cells():
    head = CellsHead(in_channels=16, **SMALL)
    batch = make_batch(batch_size=2, size_px=100)  # 6x6 whole cells
    predictions = head(torch.randn(2, 16, 7, 7))[1]  # f_im of a 100 px frame: ceil(100 / 16) = 7
    assert head.targets(batch).shape[-2:] == (6, 6) and torch.isfinite(head.loss(predictions, batch)["loss"])


def render_block(room_ids, num_views, frame_size_px, seed, modalities, stereo_baseline_m=None):
    """A stand-in for ProcRoom's render_views: a target object 1.5 m away in front of a wall 4 m away."""
    rng = np.random.default_rng(seed)
    s = frame_size_px
    target = CLASS_ID[TARGETS["kitchen"][0]]
    for _ in range(num_views):
        depth = np.full((s, s), 4.0, np.float32)
        semantic = np.full((s, s), CLASS_ID["wall"], np.int32)
        rgb = np.full((s, s, 3), 90, np.uint8)
        x0, y0 = (int(v) for v in rng.integers(0, s // 2, 2))
        block = (slice(y0, y0 + s // 3), slice(x0, x0 + s // 3))
        depth[block], semantic[block], rgb[block] = 1.5, target, (200, 60, 60)
        yield {"rgb": rgb, "depth": depth, "semantic": semantic}


def test_mvfm_pretrain_cells_reports_the_navigation_cell_figures_beside_the_trivial_predictor(tmp_path):
    from mvfm.perception import pretrain
    from mvfm.perception.recipe import load_recipe

    recipe = load_recipe(None, [
        "trainer.max_steps=4", "data.frame_size_px=64", "data.train_views_per_room=4", "data.holdout_views_per_room=2",
        "data.rooms_per_type=1", "data.holdout_rooms_per_type=1", "data.batch_size=4", "data.room_types=[kitchen]",
        "trainer.progress_bar=false", "trainer.val_every_n_steps=2", "trainer.checkpoint_every_n_steps=2",
        "trainer.warmup_steps=1", "heads.cells.hidden_channels=8", "heads.cells.num_layers=1",
        "backbone.out_channels=32",
    ])
    options = pretrain.RunOptions(runs_dir=str(tmp_path / "runs"), tracking_uri="none")
    summary = pretrain.run_pretraining("cells", recipe, options, render=render_block)
    figures = {"cell_fraction_l1", "cell_mean_depth_abs_rel", "cell_min_depth_abs_rel", "target_cell_ap"}
    assert summary["heads"] == ["cells"]
    assert set(summary["metrics"]["cells"]) == figures and set(summary["trivial"]["cells"]) == figures
    assert all(np.isfinite(v) for v in summary["metrics"]["cells"].values())
    head, _ = load_head_checkpoint(summary["exported"]["heads"]["cells"])
    assert isinstance(head, CellsHead) and head.hparams()["hidden_channels"] == 8


def test_the_recipe_configs_and_pipeline_load():
    from mvfm.experiments.pipeline import load_pipeline
    from mvfm.perception.recipe import load_recipe
    from mvfm.rl.config import load_config

    recipe = load_recipe("pretrain/cells.yaml")
    nav = load_recipe("pretrain/nav.yaml")
    assert "cells" in recipe.heads and recipe.data == nav.data and recipe.backbone == nav.backbone
    cfg = load_config(str(REPO / "configs" / "cells_nav.yaml"))
    gt = load_config(str(REPO / "configs" / "gt_nav.yaml"))
    assert cfg.heads.names == ["cells"] and cfg.model.backbone != "ground_truth"
    assert not cfg.env.options.get("ground_truth_frames") and not cfg.model.fuse_backbone and not cfg.model.embed_norm
    assert cfg.rl == gt.rl and cfg.model.hidden_size == gt.model.hidden_size
    pipeline = load_pipeline(REPO / "configs" / "pipelines" / "cells.yaml")
    assert pipeline.pretrain is not None and pipeline.pretrain.target == "cells"
    assert pipeline.fit.heads == "cells" and pipeline.fit.config.endswith("cells_nav.yaml")


def test_the_policy_on_cells_fuses_only_the_cell_map(tmp_path):
    """configs/cells_nav.yaml's policy input: the cells head's embedding alone, the bound's 46 channels."""
    from mvfm.rl.build import build_model, probe_env
    from mvfm.rl.config import load_config

    cfg = load_config(str(REPO / "configs" / "cells_nav.yaml"), [
        "env.rooms=[bathroom_01]", "env.offline_cache_dir=null", "model.backbone_channels=16",
        "heads.options={cells: {hidden_channels: 8, num_layers: 1}}"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random heads: no --pretrained folder
        model = build_model(cfg, probe_env(cfg.env))
    assert model.fusion_in_channels == NUM_CLASSES + 2 and not model.fuse_backbone




def test_mvfm_rl_fit_trains_a_policy_on_the_cells_head(tmp_path, capsys):
    import json

    from mvfm.cli import main

    rc = main(["rl", "fit", "--heads", "cells", "--config", str(REPO / "configs" / "tiny.yaml"), "rl.num_envs=1",
               "rl.vector_env=sync", "rl.rollout_steps=4", "trainer.max_steps=1", f"trainer.run_dir={tmp_path}",
               "trainer.tracking_uri=null", "trainer.progress_bar=false", "env.offline_cache_dir=null",
               "env.rooms=[kitchen_01]", "heads.options={cells: {hidden_channels: 8}}"])
    assert rc == 0
    out = capsys.readouterr().out
    result = json.loads(out[out.index("{"):])
    assert result["updates"] == 1 and Path(result["run_dir"]).name.startswith("cells")
