"""``mvfm demo``: what its stages run, and the seed reaching both trained stages."""

from __future__ import annotations

import json

import pytest

from mvfm.cli import build_parser
from mvfm.commands import demo


@pytest.mark.parametrize("seed", [None, 4])
def test_the_seed_reaches_pretraining_and_rl_fit_and_the_record(tmp_path, monkeypatch, seed):
    commands = []
    monkeypatch.setattr(demo, "_run", lambda cmd, log: commands.append(cmd))
    argv = ["demo", "--stages", "pretrain,fit", "--out", str(tmp_path), *(["--seed", str(seed)] if seed else [])]
    args = build_parser().parse_args(argv)
    assert args.handler(args) == 0
    assert [c[:2] for c in commands] == [["pretrain", "all"], ["rl", "fit"]]
    expected = f"trainer.seed={seed or 0}"
    assert all(sum(item.startswith("trainer.seed=") for item in c) == 1 and expected in c for c in commands)
    assert json.loads((tmp_path / "demo.json").read_text())["seed"] == (seed or 0)


def test_a_finished_demo_folder_names_its_pretraining_run_policy_and_room(tmp_path):
    from mvfm.perception.latest import write_latest

    out = tmp_path / "demo"
    assert demo.finished_demo(out) is None  # no folder
    run = out / "runs" / "pretrain" / "all-1"
    run.mkdir(parents=True)
    write_latest(out / "runs" / "pretrain" / "latest.json", run=run, backbone=run / "backbone.pt",
                 backbone_name="resnet18", backbone_fingerprint="f", heads={"seg": run / "seg.pt"})
    assert demo.finished_demo(out) is None  # pretrained, but no policy yet
    checkpoint = out / "runs" / "rl" / "demo" / "checkpoints" / "last.ckpt"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_bytes(b"x")
    found = demo.finished_demo(out)
    assert found == demo.FinishedDemo(run, checkpoint, "bathroom_01")
    moved = tmp_path / "moved"
    out.rename(moved)  # latest.json's paths are relative to its own folder: a moved demo folder still resolves
    assert demo.finished_demo(moved) == demo.FinishedDemo(moved / "runs" / "pretrain" / "all-1",
                                                          moved / "runs" / "rl" / "demo" / "checkpoints" / "last.ckpt",
                                                          "bathroom_01")
    (moved / "runs" / "pretrain" / "all-1").rename(moved / "runs" / "pretrain" / "gone")
    assert demo.finished_demo(moved) is None  # latest.json names a run folder that is not there


def test_the_expected_range_the_demo_prints_is_that_of_its_recorded_seeds():
    from pathlib import Path

    runs = Path(__file__).resolve().parents[2] / "docs/results/data/demos"
    seen = [json.loads((d / "eval/seen_mvfm.json").read_text())["overall"]["success_rate"] for d in runs.iterdir()
            if (d / "demo.json").is_file() and isinstance(json.loads((d / "demo.json").read_text()).get("seed"), int)]
    assert len(seen) >= 5, "five seeds of the demo are recorded"
    assert demo.EXPECTED_SEEN_SR_PCT == (round(100 * min(seen), 1), round(100 * max(seen), 1))
    assert demo.EXPECTED_SEEN_SR_PCT[0] >= 60.0
