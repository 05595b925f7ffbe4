"""Shared fixtures: small ProcRoom configurations that run in seconds on a CPU."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def tiny_procroom_kwargs():
    """A 64x64 ProcRoom on two small rooms with all modalities."""
    return {"rooms": ["bathroom_01", "kitchen_02"], "frame_size_px": 64,
            "modalities": ["rgb", "depth", "semantic", "instance", "boxes"], "max_steps": 200}
