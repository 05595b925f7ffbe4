"""Crafted checkpoints for the safe-loading tests: files whose pickle would run code when fully unpickled.

The payload creates a marker file (``pathlib.Path.touch``) instead of running a shell command, so a test
that fails leaves only an empty file behind; a test asserts the marker does not exist after the load.
"""

from __future__ import annotations

import pathlib
from pathlib import Path
from typing import Any

import torch


class TouchOnUnpickle:
    """Unpickling this calls ``Path(marker).touch()``: what any function a crafted file names would do."""

    def __init__(self, marker: str | Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def write_crafted(path: str | Path, marker: str | Path, legacy: bool = False, extra: dict[str, Any] | None = None) \
        -> Path:
    """A checkpoint that looks like an ``mvfm rl fit``/Lightning one and carries the payload.

    ``legacy``: torch's pre-1.6 raw-pickle format instead of the zip (torch.load reads both, so both must be refused).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    content = {"global_step": 3, "state_dict": {"w": torch.zeros(2)},
               "mvfm": {"format": "mvfm.rl.agent", "env_steps": 24}, "payload": TouchOnUnpickle(marker), **(extra or {})}
    torch.save(content, path, _use_new_zipfile_serialization=not legacy)
    return path


def write_truncated(path: str | Path) -> Path:
    """The first half of a genuine zip checkpoint (a copy or a write cut short)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"global_step": 3, "state_dict": {"w": torch.arange(4096.0)}}, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def one_line_error(stderr: str) -> str:
    """The CLI's one ``mvfm: error:`` line (asserting there is exactly one, and no traceback)."""
    errors = [line for line in stderr.splitlines() if line.startswith("mvfm: error: ")]
    assert len(errors) == 1 and "Traceback" not in stderr, stderr
    return errors[0]


def flip_bytes(path: str | Path, count: int = 4096) -> Path:
    """Invert ``count`` bytes in the middle of ``path`` (a disk or copy error; the file keeps its size)."""
    path = Path(path)
    data = bytearray(path.read_bytes())
    start = max(0, len(data) // 2 - count // 2)
    for i in range(start, min(len(data), start + count)):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    return path
