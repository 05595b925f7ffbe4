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
