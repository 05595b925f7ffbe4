"""The checkpoint sweep (paper Fig. 3): one CSV row per checkpoint, sorted by step, and a PNG."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from mvfm.evaluation.agents import OracleAgent
from mvfm.evaluation.episodes import EvalEpisode
from mvfm.evaluation.sweep import (
    CSV_COLUMNS,
    checkpoint_evaluator,
    checkpoint_step,
    find_checkpoints,
    run_sweep,
)
from tests.evaluation.fake_env import GridNavEnv, load_grid_episodes


class NoisyOracle:
    """The oracle with probability 1 - epsilon, else a random action (a stand-in for a training run)."""

    def __init__(self, env, epsilon: float, seed: int = 0) -> None:
        self.name = f"noisy-{epsilon}"
        self.oracle = OracleAgent(env)
        self.epsilon = epsilon
        self.rng = np.random.default_rng(seed)

    def reset(self, obs, info) -> None:
        pass

    def act(self, obs, info) -> int:
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(7))
        return self.oracle.act(obs, info)


def make_run(tmp_path, steps=(3000, 1000, 2000)):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    for s in steps:
        (run / "checkpoints" / f"epoch=0-step={s}.ckpt").write_bytes(b"fake")
    return run


def test_checkpoint_steps_from_names_and_from_contents(tmp_path):
    import torch

    assert checkpoint_step("runs/x/epoch=3-step=12000.ckpt") == 12000
    assert checkpoint_step("step_500.pt") == 500
    assert checkpoint_step("env_steps=7.ckpt") == 7
    assert checkpoint_step("env_steps=64000-update=400.ckpt") == 64000  # mvfm rl fit's names: env steps
    assert checkpoint_step("update=400-env_steps=64000.ckpt") == 64000
    path = tmp_path / "last.ckpt"
    torch.save({"global_step": 4242, "state_dict": {}}, path)
    assert checkpoint_step(path) == 4242
    torch.save({"global_step": 10, "mvfm": {"env_steps": 200}}, path)  # mvfm rl fit: env steps preferred
    assert checkpoint_step(path) == 200
    torch.save({"state_dict": {}}, tmp_path / "weird.ckpt")
    with pytest.raises(ValueError, match="step=12000"):
        checkpoint_step(tmp_path / "weird.ckpt")


def test_find_checkpoints_sorts_and_drops_last_copy(tmp_path):
    import torch

    run = make_run(tmp_path)
    torch.save({"global_step": 30}, run / "checkpoints" / "last.ckpt")  # a copy of the newest, in updates
    found = find_checkpoints(run)
    assert [s for s, _ in found] == [1000, 2000, 3000]
    assert found[-1][1].endswith("step=3000.ckpt")
    only_last = tmp_path / "only_last"
    only_last.mkdir()
    torch.save({"global_step": 30}, only_last / "last.ckpt")
    assert find_checkpoints(only_last) == [(30, str(only_last / "last.ckpt"))]
    with pytest.raises(FileNotFoundError, match="no checkpoints"):
        find_checkpoints(_empty(tmp_path))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        find_checkpoints(tmp_path / "nope")


def _empty(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    return d


def test_sweep_writes_one_row_per_checkpoint_and_a_png(tmp_path):
    run = make_run(tmp_path)
    env = GridNavEnv()
    episodes = [EvalEpisode(i, i, {"episode": e}) for i, e in enumerate(load_grid_episodes("test"))]
    epsilon = {1000: 1.0, 2000: 0.3, 3000: 0.0}  # later checkpoints are better
    loaded = []

    def load_agent(path):
        loaded.append(path)
        return NoisyOracle(env, epsilon[checkpoint_step(path)])

    out = tmp_path / "sweep"
    points = run_sweep(run, checkpoint_evaluator(env, episodes, load_agent), out)
    assert [p.step for p in points] == [1000, 2000, 3000] and len(loaded) == 3
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(CSV_COLUMNS)
    assert [int(r["step"]) for r in rows] == [1000, 2000, 3000]
    assert all(int(r["num_episodes"]) == 12 for r in rows)
    sr = [float(r["success_rate"]) for r in rows]
    spl = [float(r["spl"]) for r in rows]
    assert sr[-1] == 1.0 and spl[-1] == pytest.approx(1.0)
    assert sr[0] < sr[-1] and spl[0] < spl[-1]
    for r in rows:
        assert float(r["spl_ci95_low"]) <= float(r["spl"]) <= float(r["spl_ci95_high"])
    png = (out / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert not [p for p in out.iterdir() if p.name.startswith(".tmp")]
