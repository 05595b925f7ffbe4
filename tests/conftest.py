"""Shared fixtures: small ProcRoom configurations that run in seconds on a CPU."""

from __future__ import annotations

import os
import sys

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")

_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    # pytest-xdist workers share the cores: each gets its share of OpenMP (torch intra-op) threads, and so do the
    # processes it starts. More threads than cores spin against each other: on the 2-core test machine (with a
    # training job beside) two concurrent resnet18 forward loops took 54-93 s with 2 threads each, 5-10 s with 1.
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // _WORKERS)))
    if "torch" in sys.modules:  # imported before this file (by a pytest plugin): too late for the variable
        sys.modules["torch"].set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


SLOWEST_FILES = (
    "tests/perception/pretrain/test_learning.py",  # 350 s (one worker on a shared 2-core machine)
    "tests/rl/test_fit.py",  # 90 s
    "tests/rl/test_learning.py",  # 90 s
    "tests/rl/test_lifecycle.py",  # 80 s
    "tests/experiments/test_mlflow_server.py",  # 55 s
    "tests/test_notebooks.py",  # 45 s
    "tests/bench/test_bench_rl.py",  # 35 s
    "tests/rl/test_targets.py",  # 35 s
    "tests/experiments/test_ablate.py",  # 30 s
    "tests/rl/test_feature_tables.py",  # 30 s
    "tests/evaluation/test_eval_runner.py",  # 25 s
    "tests/envs/test_procroom.py",  # 25 s
    "tests/evaluation/test_eval_cli.py",  # 25 s
    "tests/perception/pretrain/test_pretrain.py",  # 20 s
    "tests/envs/test_third_party_env.py",  # 20 s
    "tests/envs/test_gym_wrapper.py",  # 20 s
)
"""Test files that run longest, longest first: they start first, so that `make test`'s workers (``-n 2 --dist
loadfile``: a file runs on one worker) do not end on one of them while the other worker is idle. Within a file, and
among the other files, the collection order is kept (module-scoped fixtures stay shared)."""


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOWEST_FILES)}
    items.sort(key=lambda item: rank.get(item.nodeid.partition("::")[0], len(rank)))  # stable: the rest keep order


@pytest.fixture(scope="session")
def tiny_procroom_kwargs():
    """A 64x64 ProcRoom on two small rooms with all modalities."""
    return {"rooms": ["bathroom_01", "kitchen_02"], "frame_size_px": 64,
            "modalities": ["rgb", "depth", "semantic", "instance", "boxes"], "max_steps": 200}
