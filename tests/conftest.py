"""Shared fixtures: small ProcRoom configurations that run in seconds on a CPU."""

from __future__ import annotations

import os
import sys

import pytest

from tests.xdist_crashes import pytest_handlecrashitem  # noqa: F401 -- xdist's hook: a crashed worker's test reruns

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# model.frozen_engine=auto means eager in the tests (and the processes they start), so that their tables do not
# depend on which engine a calibration found fastest; tests/rl/test_frozen_engines.py tests auto itself.
os.environ.setdefault("MVFM_FROZEN_ENGINE", "eager")

_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    # pytest-xdist workers share the cores: each gets its share of OpenMP (torch intra-op) threads, and so do the
    # processes it starts. More threads than cores spin against each other and run many times slower
    # (docs/decisions.md, "tests/conftest.py: OpenMP threads per worker").
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // _WORKERS)))
    if "torch" in sys.modules:  # imported before this file (by a pytest plugin): too late for the variable
        sys.modules["torch"].set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


SLOWEST_FILES = (
    "tests/perception/pretrain/test_learning.py",
    "tests/rl/test_fit.py",
    "tests/rl/test_learning.py",
    "tests/rl/test_lifecycle.py",
    "tests/experiments/test_mlflow_server.py",
    "tests/test_notebooks.py",
    "tests/bench/test_bench_rl.py",
    "tests/rl/test_targets.py",
    "tests/experiments/test_ablate.py",
    "tests/experiments/test_ablate_launchers.py",
    "tests/rl/test_feature_tables.py",
    "tests/evaluation/test_eval_runner.py",
    "tests/envs/test_procroom.py",
    "tests/evaluation/test_eval_cli.py",
    "tests/perception/pretrain/test_pretrain.py",
    "tests/envs/test_third_party_env.py",
    "tests/envs/test_gym_wrapper.py",
)
"""Test files that run longest, longest first (docs/decisions.md has their times): they start first, so that `make
test`'s workers (``-n 2 --dist loadfile``: a file runs on one worker) do not end on one of them while the other worker
is idle. Within a file, and among the other files, the collection order is kept (module-scoped fixtures stay
shared)."""


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOWEST_FILES)}
    items.sort(key=lambda item: rank.get(item.nodeid.partition("::")[0], len(rank)))  # stable: the rest keep order


@pytest.fixture(scope="session")
def tiny_procroom_kwargs():
    """A 64x64 ProcRoom on two small rooms with all modalities."""
    return {"rooms": ["bathroom_01", "kitchen_02"], "frame_size_px": 64,
            "modalities": ["rgb", "depth", "semantic", "instance", "boxes"], "max_steps": 200}
