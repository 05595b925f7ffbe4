"""``<runs-dir>/pretrain/latest.json``: the newest pretrained backbone and the heads trained on it.

One reader (:func:`read_latest`) and one writer (:func:`write_latest`) for every stage that uses the file.
The writer stores paths relative to the file's own folder, so the runs folder can be moved or read from any
working directory. The reader resolves a relative path against that folder; a relative path that exists only
from the working directory (files written before paths were relative to the file) and an absolute path are
taken as they are.

The file is a JSON object::

    {"run": "<run folder>", "backbone": "<run>/backbone.pt", "backbone_name": "...",
     "backbone_fingerprint": "...", "heads": {"<head>": "<run>/<head>.pt", ...}, "updated": "<UTC time>"}

A file with only ``run`` (the oldest form) is valid too.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from mvfm.files import atomic_write_text

LATEST_FILE = "latest.json"
"""The file's name inside ``<runs-dir>/pretrain``."""
_FIX = "run `mvfm pretrain` again to rewrite it, or pass the run folder (runs/pretrain/<run>)"


class LatestError(ValueError):
    """A latest.json that cannot be used; the message names the file and the fix."""


@dataclass(frozen=True)
class LatestPretrained:
    """A read latest.json, its paths resolved (see the module docstring)."""

    path: Path
    """The latest.json itself."""
    run: Path | None = None
    """The run folder of the newest pretraining run."""
    backbone: Path | None = None
    """The backbone checkpoint the heads were trained on."""
    backbone_name: str | None = None
    """The backbone's architecture name."""
    backbone_fingerprint: str | None = None
    """The backbone's fingerprint, which each head checkpoint records."""
    heads: dict[str, Path] = field(default_factory=dict)
    """Head name -> head checkpoint, for every head trained on ``backbone``."""


def _resolve(folder: Path, value: str) -> Path:
    path = Path(value)
    if path.is_absolute():
        return path
    beside = folder / path
    if not beside.exists() and path.exists():
        return path  # written relative to the working directory of the run that wrote the file
    return beside


def _text(path: Path, data: Mapping, key: str) -> str | None:
    value = data.get(key)
    if value is not None and not isinstance(value, str):
        raise LatestError(f"{path}: {key!r} must be a string, got {type(value).__name__}; {_FIX}")
    return value or None


def read_latest(path: str | os.PathLike, *, missing_ok: bool = False) -> LatestPretrained | None:
    """Read and check a latest.json. A missing file raises FileNotFoundError, or gives None with ``missing_ok``;
    a file that is not valid JSON or holds wrong types raises :class:`LatestError`."""
    path = Path(path)
    if not path.is_file():
        if missing_ok:
            return None
        raise FileNotFoundError(f"{path} does not exist; run `mvfm pretrain all` first or pass the run folder "
                                "(runs/pretrain/<run>)")
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise LatestError(f"{path} is not valid JSON ({exc}); {_FIX}") from None
    if not isinstance(data, dict):
        raise LatestError(f"{path} holds a JSON {type(data).__name__}, not an object; {_FIX}")
    heads = data.get("heads") or {}
    if not isinstance(heads, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in heads.items()):
        raise LatestError(f"{path}: 'heads' must map head names to checkpoint files; {_FIX}")
    folder = path.parent
    run, backbone = _text(path, data, "run"), _text(path, data, "backbone")
    return LatestPretrained(
        path=path, run=None if run is None else _resolve(folder, run),
        backbone=None if backbone is None else _resolve(folder, backbone),
        backbone_name=_text(path, data, "backbone_name"), backbone_fingerprint=_text(path, data, "backbone_fingerprint"),
        heads={name: _resolve(folder, file) for name, file in heads.items()})


def _relative(folder: Path, path: str | os.PathLike) -> str:
    try:
        return os.path.relpath(os.path.abspath(path), os.path.abspath(folder))
    except ValueError:  # another drive (Windows): no relative path exists
        return os.path.abspath(path)


def write_latest(path: str | os.PathLike, *, run: str | os.PathLike, backbone: str | os.PathLike,
                 backbone_name: str, backbone_fingerprint: str, heads: Mapping[str, str | os.PathLike]) -> Path:
    """Write a latest.json atomically, each path relative to the file's folder."""
    path = Path(path)
    folder = path.parent
    latest = {
        "run": _relative(folder, run), "backbone": _relative(folder, backbone), "backbone_name": backbone_name,
        "backbone_fingerprint": backbone_fingerprint, "heads": {k: _relative(folder, v) for k, v in heads.items()},
        "updated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    return atomic_write_text(path, json.dumps(latest, indent=1))


def resolve_pretrained(value: str) -> str:
    """``--pretrained``: a pretraining run folder, a ``latest.json`` or ``latest`` (runs/pretrain/latest.json). A
    latest.json with a ``heads`` map stays as it is (each head is found through that map, :func:`mvfm.rl.build.
    pretrained_files`); an older one that names only its ``run`` becomes that folder. ``mvfm rl fit`` and ``mvfm
    ablate`` resolve their ``--pretrained`` with it."""
    path = os.path.join("runs", "pretrain", LATEST_FILE) if value == "latest" else value
    if os.path.isdir(path) or not path.endswith(".json"):
        return path
    try:
        latest = read_latest(path)
    except (FileNotFoundError, LatestError) as exc:
        raise type(exc)(f"--pretrained {value}: {exc}") from None
    if latest is not None and latest.heads and latest.backbone is not None:
        return path
    if latest is None or latest.run is None:
        raise ValueError(f"--pretrained {value}: {path} names no 'run' folder; pass the run folder instead")
    return str(latest.run)


__all__ = ["LATEST_FILE", "LatestError", "LatestPretrained", "read_latest", "resolve_pretrained", "write_latest"]
