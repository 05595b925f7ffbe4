"""Fixtures of the evaluation tests: a grid-world env registered like a third-party env."""

from __future__ import annotations

import pytest

FAKE_ENV = "test-gridnav"
FAKE_ENV_SEEDED = "test-gridnav-seeded"


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def fake_env_name() -> str:
    """A grid env with a fixed episode set, registered in the env registry (as an entry point would)."""
    from mvfm.envs import ENVS
    from mvfm.evaluation.episodes import register_episode_set

    for name in (FAKE_ENV, FAKE_ENV_SEEDED):
        ENVS.register(name, "tests.evaluation.fake_env:GridNavEnv", description="grid world for eval tests",
                      override=True)
    register_episode_set(FAKE_ENV, "tests.evaluation.fake_env:load_grid_episodes")
    return FAKE_ENV
