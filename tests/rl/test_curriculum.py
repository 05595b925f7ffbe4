"""The start-distance curriculum (``rl.curriculum_*``): its schedule, how the collector hands the cap to the envs,
and the clear error for an env that cannot cap its starts. ProcRoom's cap itself: tests/envs/test_procroom.py."""

from __future__ import annotations

import pytest
import torch

from mvfm.rl.config import load_config
from tests.rl.test_targets import _module
from tests.rl.toy_env import ToyRoomEnv

CURRICULUM = ("rl.curriculum_start_steps=2", "rl.curriculum_end_steps=8", "rl.curriculum_updates=4")


def test_the_cap_rises_linearly_then_is_removed():
    module = _module("rl.meta=false", *CURRICULUM)
    assert [module.max_start_steps(u) for u in range(6)] == [2, 4, 6, 8, None, None]
    assert _module("rl.meta=false").max_start_steps(0) is None  # off by default


@pytest.mark.parametrize("bad, message", [
    (("rl.curriculum_start_steps=-1",), "must be >= 0"),
    (("rl.curriculum_start_steps=3", "rl.curriculum_updates=0"), "needs rl.curriculum_updates >= 1"),
    (("rl.curriculum_start_steps=9", "rl.curriculum_end_steps=4", "rl.curriculum_updates=5"), "curriculum_end_steps"),
])
def test_bad_curricula_are_refused(bad, message):
    with pytest.raises(ValueError, match=message):
        load_config(None, list(bad))


def test_the_collector_hands_each_new_cap_to_every_env(monkeypatch):
    received: list[int | None] = []
    monkeypatch.setattr(ToyRoomEnv, "set_max_start_steps", lambda self, n: received.append(n), raising=False)
    torch.manual_seed(0)
    module = _module("rl.vector_env=sync", "rl.num_envs=3", "rl.rollout_steps=4", "rl.meta=false", *CURRICULUM)
    collector = module._collector()
    try:
        assert received == [2, 2, 2]  # before the first reset
        collector.collect()
        assert received == [2, 2, 2]  # unchanged cap: not sent again
        for update in (1, 4):  # what training_step sets after each update
            collector.max_start_steps = module.max_start_steps(update)
            collector.collect()
        assert received == [2, 2, 2, 4, 4, 4, None, None, None]
    finally:
        collector.venv.close()


def test_an_env_without_a_start_cap_gets_one_clear_error():
    module = _module("rl.vector_env=sync", "rl.num_envs=2", "rl.meta=false", *CURRICULUM)
    with pytest.raises(ValueError, match="needs an env that can cap the start distance.*rl.curriculum_start_steps=0"):
        module._collector()
