"""The example head plugs into mvfm's pretraining unchanged: only its entry point connects them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mvfm.perception.heads import available_heads, load_head_checkpoint


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def render_boxes(room_ids, num_views, frame_size_px, seed, modalities, stereo_baseline_m=None):
    """A stand-in for ProcRoom's render_views: a red block 1.5 m away in front of a wall 4 m away."""
    rng = np.random.default_rng(seed)
    s = frame_size_px
    for _ in range(num_views):
        depth = np.full((s, s), 4.0, np.float32)
        rgb = np.full((s, s, 3), 90, np.uint8)
        x0, y0 = (int(v) for v in rng.integers(0, s // 2, 2))
        depth[y0 : y0 + s // 3, x0 : x0 + s // 3] = 1.5
        rgb[y0 : y0 + s // 3, x0 : x0 + s // 3] = (200, 60, 60)
        yield {"rgb": rgb, "depth": depth}


def test_edges_is_discovered_through_its_entry_point():
    assert "edges" in available_heads()


def test_edges_keeps_the_head_contract_and_takes_the_fast_path():
    """mvfm's shipped check, as any head plugin runs it; narrow widths keep it quick."""
    import warnings

    from mvfm_head_edges.model import EdgesHead

    from mvfm.contracts import ContractWarning, check_head

    with warnings.catch_warnings():
        warnings.simplefilter("error", ContractWarning)
        check_head(EdgesHead, hidden_channels=8, embedding_channels=8)


def test_edges_pretrains_with_the_shared_lightning_module_and_exports_a_loadable_checkpoint(tmp_path):
    import lightning

    from mvfm.perception.datamodule import collate_frames
    from mvfm.perception.lightning import PretrainModule, export_artifacts

    lightning.seed_everything(0, verbose=False)
    module = PretrainModule(
        backbone_name="resnet18",
        backbone_out_channels=32,
        heads={"edges": {"hidden_channels": 8}},
        learning_rate=3e-3,
        max_steps=6,
    )
    frames = list(render_boxes(["kitchen_01"], 8, 64, 0, ("depth",)))
    loader = torch.utils.data.DataLoader(frames, batch_size=4, collate_fn=collate_frames)
    trainer = lightning.Trainer(
        max_steps=6,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(tmp_path),
    )
    trainer.fit(module, train_dataloaders=loader)
    assert trainer.global_step == 6
    exported = export_artifacts(module, tmp_path / "out")
    head, extra = load_head_checkpoint(exported["heads"]["edges"])
    assert (
        extra["backbone_name"] == "resnet18"
        and extra["backbone_fingerprint"] == exported["backbone_fingerprint"]
    )
    features = torch.randn(1, 32, 4, 4)
    module.heads["edges"].eval()
    with torch.no_grad():
        torch.testing.assert_close(head(features)[0], module.heads["edges"](features)[0])


def test_mvfm_pretrain_edges_end_to_end(tmp_path):
    from mvfm.perception import pretrain
    from mvfm.perception.recipe import load_recipe

    recipe = load_recipe(
        None,
        [
            "trainer.max_steps=4",
            "data.frame_size_px=64",
            "data.train_views_per_room=4",
            "data.holdout_views_per_room=2",
            "data.rooms_per_type=1",
            "data.holdout_rooms_per_type=1",
            "data.batch_size=4",
            "data.room_types=[kitchen]",
            "data.modalities=[depth]",
            "trainer.progress_bar=false",
            "trainer.val_every_n_steps=2",
            "trainer.checkpoint_every_n_steps=2",
            "trainer.warmup_steps=1",
            "heads.edges.hidden_channels=8",
            "backbone.out_channels=32",
        ],
    )
    options = pretrain.RunOptions(runs_dir=str(tmp_path / "runs"), tracking_uri="none")
    summary = pretrain.run_pretraining("edges", recipe, options, render=render_boxes)
    assert summary["heads"] == ["edges"] and set(summary["metrics"]["edges"]) == {"edge_f1", "edge_iou"}
    head, _ = load_head_checkpoint(summary["exported"]["heads"]["edges"])
    assert head.hparams()["hidden_channels"] == 8


def test_mvfm_rl_fit_uses_edges_next_to_a_built_in_head(tmp_path, capsys):
    import json
    from pathlib import Path

    from mvfm.cli import main

    tiny = Path(__file__).resolve().parents[3] / "configs" / "tiny.yaml"
    rc = main(
        [
            "rl",
            "fit",
            "--heads",
            "det,edges",
            "--config",
            str(tiny),
            "rl.num_envs=1",
            "rl.vector_env=sync",
            "rl.rollout_steps=4",
            "trainer.max_steps=1",
            f"trainer.run_dir={tmp_path}",
            "trainer.tracking_uri=null",
            "trainer.progress_bar=false",
            "env.offline_cache_dir=null",
            "env.rooms=[kitchen_01]",
            "heads.options={edges: {hidden_channels: 8}, det: {hidden_channels: 16, rpn_channels: 16}}",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    result = json.loads(out[out.index("{") :])
    assert result["updates"] == 1 and Path(result["run_dir"]).name.startswith("det+edges")
    assert any(Path(c).is_file() for c in result["checkpoints"])
