"""Tiny ``mvfm rl fit`` checkpoints in one small ProcRoom room (64 px, narrow heads) and episodes in it."""

from __future__ import annotations

import pytest
import torch

ROOM = "bathroom_01"
TINY_FIT = [
    "--env", "procroom", "--no-meta", f"env.rooms=[{ROOM}]", "env.frame_size_px=64", "env.offline_cache_dir=null",
    "model.backbone=resnet18", "model.backbone_channels=32", "model.fused_channels=8", "model.target_channels=8",
    "model.joint_channels=8", "model.lstm_input_size=16", "model.hidden_size=16", "rl.num_envs=1",
    "rl.vector_env=sync", "rl.rollout_steps=4", "rl.feature_table_dir=null", "trainer.max_steps=1",
    "trainer.checkpoint_every_n_steps=1", "trainer.tracking_uri=null", "trainer.progress_bar=false",
    "heads.options={seg: {aspp_channels: 8, embedding_channels: 4}, dep: {decoder_channels: [16, 8, 8, 8, 8], "
    "embedding_channels: 4}, det: {hidden_channels: 8, rpn_channels: 8, embedding_channels: 4, "
    "pre_nms_proposals: 200}}",
]
"""One update of a tiny model: a checkpoint with the real format and the real heads, in seconds."""


def tiny_checkpoint(run_dir, heads: str) -> str:
    """``mvfm rl fit --heads HEADS`` for one update (random heads); the path of its last.ckpt."""
    from mvfm.cli import main

    name = heads.replace(",", "-")
    assert main(["rl", "fit", "--heads", heads, *TINY_FIT, f"trainer.run_dir={run_dir}",
                 f"trainer.run_name={name}"]) == 0
    return str(run_dir / name / "checkpoints" / "last.ckpt")


@pytest.fixture(scope="session")
def tiny_checkpoints(tmp_path_factory):
    """{"det,seg,dep": path, "none": path} of two tiny checkpoints."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("fit")
    try:
        return {heads: tiny_checkpoint(root, heads) for heads in ("det,seg,dep", "none")}
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def room_episodes(tmp_path_factory):
    """Three fixed episodes in the tiny checkpoints' room, as :func:`evaluation_episodes` gives them."""
    from mvfm.envs.procroom.episodes import room_episodes, write_episodes
    from mvfm.evaluation.episodes import evaluation_episodes

    path = tmp_path_factory.mktemp("episodes") / "episodes.json"
    write_episodes(room_episodes([ROOM], 3, seed=0, arrangements=1), path, "rooms", 0)
    return evaluation_episodes("procroom", episodes_file=str(path))
