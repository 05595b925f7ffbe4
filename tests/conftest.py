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
    # processes it starts. Two workers of two threads each on two cores spin against each other: two concurrent
    # resnet18 forward loops took 10x as long with 2 threads each as with 1 (measured on the 2-core test machine).
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // _WORKERS)))
    if "torch" in sys.modules:  # imported before this file (by a pytest plugin): too late for the variable
        sys.modules["torch"].set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


@pytest.fixture(scope="session")
def tiny_procroom_kwargs():
    """A 64x64 ProcRoom on two small rooms with all modalities."""
    return {"rooms": ["bathroom_01", "kitchen_02"], "frame_size_px": 64,
            "modalities": ["rgb", "depth", "semantic", "instance", "boxes"], "max_steps": 200}
