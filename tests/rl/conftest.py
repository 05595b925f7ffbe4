"""Fixtures of the RL tests: one torch thread, the toy grid env, a tiny head, tiny configs."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import pytest
import torch
from torch import nn

from mvfm.perception.head import Head

TOY_ENV = "tests.rl.toy_env:ToyRoomEnv"
TINY = [
    f"env.name={TOY_ENV}", "env.frame_size_px=64", "model.backbone=resnet18", "model.fused_channels=16",
    "model.target_channels=8", "model.joint_channels=16", "model.lstm_input_size=32", "model.hidden_size=32",
    "rl.num_envs=2", "rl.rollout_steps=8", "trainer.tracking_uri=null", "trainer.progress_bar=false",
    "rl.feature_table_dir=null",
]

TOY_GRAPH = str(Path(__file__).with_name("toy_scene_graph.json"))
MODEL_OVERRIDES = {"sp": [f"model.graph_path={TOY_GRAPH}"], "tdrl": ["env.options.modalities=[rgb,target_rgb]"]}
"""What a named model needs beside its preset on the toy env (SP: an object-relation graph over its classes; TDRL:
the target image, observed, since the toy env has no frame table by default)."""


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)
    yield


class TinyHead(Head):
    """A two-layer head: a frozen trunk conv and a trainable pointwise embedding."""

    name: ClassVar[str] = "tiny"
    ground_truth: ClassVar[tuple[str, ...]] = ("semantic",)

    def __init__(self, in_channels: int = 1024, embedding_channels: int = 8) -> None:
        super().__init__()
        self.embedding_channels = embedding_channels
        self.trunk = nn.Sequential(nn.Conv2d(in_channels, 16, 1), nn.ReLU())
        self.embedding = nn.Conv2d(16, embedding_channels, 1)

    def forward(self, features):
        return self.embedding(self.trunk(features)), {}

    def loss(self, predictions, batch: dict[str, Any]):  # pragma: no cover - unused by RL
        raise NotImplementedError

    def make_metrics(self):  # pragma: no cover
        raise NotImplementedError

    def update_metrics(self, metrics, predictions, batch) -> None:  # pragma: no cover
        raise NotImplementedError


def train(module, collector, updates: int, max_grad_norm: float = 40.0) -> list[dict]:
    """``updates`` A3C updates of ``module`` on rollouts of ``collector`` (the learner loop without a Trainer)."""
    opt = module.configure_optimizers()
    outs = []
    for _ in range(updates):
        out = module.rollout_loss(collector.collect())
        opt.zero_grad()
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(module.model.parameters(), max_grad_norm)
        opt.step()
        outs.append({k: float(v.detach()) for k, v in out.items()})
    return outs


def play(agent, env, seed: int, steps: int) -> list[int]:
    """The actions of ``agent`` in one episode of ``env`` from ``seed``, at most ``steps``."""
    obs, info = env.reset(seed=seed)
    agent.reset(obs, info)
    actions: list[int] = []
    for _ in range(steps):
        actions.append(agent.act(obs, info))
        obs, _, term, trunc, info = env.step(actions[-1])
        if term or trunc:
            break
    return actions


def pretrained_runs(tmp_path):
    """Run ``all-1`` (backbone + det), run ``edges-1`` (the third-party edges head on all-1's frozen backbone), the
    latest.json `mvfm pretrain` leaves behind, and a ``foreign`` run with its own backbone. The backbone is timm's
    small lcnet_050 with 64 channels (the pretraining tests' choice): a resnet18 file takes seconds to write."""
    import json

    from mvfm.perception.backbone import Backbone, save_backbone_checkpoint
    from mvfm.perception.heads import create_head, save_head_checkpoint

    root = tmp_path / "runs" / "pretrain"
    torch.manual_seed(0)
    fingerprint = save_backbone_checkpoint(Backbone("lcnet_050", out_channels=64), root / "all-1" / "backbone.pt")
    heads = {"det": create_head("det", in_channels=64), "edges": create_head("edges", in_channels=64)}
    for name, run in (("det", "all-1"), ("edges", "edges-1")):
        save_head_checkpoint(root / run / f"{name}.pt", heads[name],
                             extra={"backbone_fingerprint": fingerprint, "run": str(root / run)})
    latest = {"run": str(root / "edges-1"), "backbone": str(root / "all-1" / "backbone.pt"),
              "backbone_fingerprint": fingerprint,
              "heads": {"det": str(root / "all-1" / "det.pt"), "edges": str(root / "edges-1" / "edges.pt")}}
    (root / "latest.json").write_text(json.dumps(latest))
    foreign = save_backbone_checkpoint(Backbone("lcnet_050", out_channels=64), root / "foreign" / "backbone.pt")
    save_head_checkpoint(root / "foreign" / "edges.pt", heads["edges"],
                         extra={"backbone_fingerprint": foreign, "run": str(root / "foreign")})
    return root, heads, fingerprint, foreign


@pytest.fixture(scope="module")
def model():
    """resnet18 (BatchNorm everywhere) + the seg head (BatchNorm in its frozen trunk), random weights: the frozen
    stack of the feature-table and engine tests."""
    import warnings

    import torch

    from mvfm.rl.build import build_model, probe_env
    from mvfm.rl.config import load_config

    cfg = load_config(None, [*TINY, "heads.names=[seg]"])
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return build_model(cfg, probe_env(cfg.env), warn_random=False)
