"""Fixed evaluation episodes: generated deterministically (seeded), written once, read by evaluation.

Every model is evaluated on the same episodes (paper IV-B: 1200 test episodes, 300 per room type). The
episode files ship with the package (``mvfm/envs/procroom/data/episodes_<split>.json``) and are regenerated in a
checkout with ``mvfm sim episodes --split test --out mvfm/envs/procroom/data/episodes_test.json``; a test checks the
shipped files against the simulator. Nothing writes into an installed package (:func:`write_episodes` refuses).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from mvfm.envs.procroom.catalog import ROOM_TYPES, TARGETS, parse_room_id, room_ids
from mvfm.envs.procroom.env import ProcRoomEnv
from mvfm.envs.procroom.episode import Episode

DATA_DIR = Path(__file__).parent / "data"
DEFAULT_COUNTS = {"test": 1200, "val": 400}
ARRANGEMENTS_PER_ROOM = 15
FORMAT_VERSION = 1


def episodes_path(split: str) -> Path:
    return DATA_DIR / f"episodes_{split}.json"


def load_episodes(split: str = "test", path: str | os.PathLike | None = None) -> list[Episode]:
    """The fixed episode set of ``split`` (or of an episode file at ``path``)."""
    file = Path(path) if path is not None else episodes_path(split)
    if not file.is_file() and path is not None:
        raise FileNotFoundError(
            f"episode file {file} does not exist, as a path or as a packaged name (e.g. configs/compare_episodes.json); "
            f"pass one that does, or write one with `mvfm sim episodes --out {file}` and the episodes it should hold "
            "(--split val|test: a split's fixed set; --rooms R1,R2 --episodes N: episodes in those rooms)"
        )
    if not file.is_file():  # a shipped set missing: an incomplete installation or checkout
        raise FileNotFoundError(
            f"episode file {file} does not exist; generate it with `mvfm sim episodes --split {split} --out {file}`"
        )
    fix = f"write it again with `mvfm sim episodes --split {split} --out {file}`"
    try:
        with open(file) as f:
            data = json.load(f)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"episode file {file} is not valid JSON ({exc}); {fix}") from None
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise ValueError(f"episode file {file} is not an mvfm episode file (a JSON object with 'format_version' and an "
                         f"'episodes' list); {fix}")
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"episode file {file} has format_version {data.get('format_version')!r}, and this mvfm reads "
                         f"format_version {FORMAT_VERSION}; {fix}")
    episodes = []
    for index, entry in enumerate(data["episodes"]):
        problem = episode_problem(entry)
        if problem is not None:
            raise ValueError(f"episode file {file}: episode {index} {problem}; {fix}")
        episodes.append(Episode(**entry))
    return episodes


_EPISODE_TYPES: dict[str, tuple[type, ...]] = {
    "scene_id": (str,), "arrangement_seed": (int,), "target": (str,), "x_m": (int, float), "z_m": (int, float),
    "rotation_deg": (int,), "horizon_deg": (int,), "optimal_steps": (int,), "optimal_path_length_m": (int, float)}
"""The fields of an :class:`Episode` in a file, with the JSON types each may have."""


def episode_problem(entry: Any) -> str | None:
    """What makes one entry of an episode file other than an :class:`Episode` of a ProcRoom room, or None."""
    if not isinstance(entry, dict):
        return f"is a JSON {type(entry).__name__}, not an object"
    missing = [k for k in _EPISODE_TYPES if k not in entry]
    unknown = [k for k in entry if k not in _EPISODE_TYPES]
    if missing or unknown:
        return "".join((f"lacks {', '.join(missing)}" if missing else "",
                        "; " if missing and unknown else "",
                        f"has unknown keys {', '.join(map(str, unknown))}" if unknown else ""))
    for key, types in _EPISODE_TYPES.items():
        if isinstance(entry[key], bool) or not isinstance(entry[key], types):
            return f"has {key}={entry[key]!r}, which is not {' or '.join(t.__name__ for t in types)}"
    try:
        room_type, _ = parse_room_id(entry["scene_id"])
    except ValueError:
        return f"names the room {entry['scene_id']!r}, which is no ProcRoom room (`mvfm sim rooms` lists them)"
    if entry["target"] not in TARGETS[room_type]:
        return (f"has the target {entry['target']!r}, which a {room_type} does not hold (targets: "
                f"{', '.join(TARGETS[room_type])})")
    return None


def generate_episodes(
    split: str,
    num_episodes: int,
    seed: int = 0,
    frame_size_px: int = 64,
    arrangements_per_room: int = ARRANGEMENTS_PER_ROOM,
    room_types: tuple[str, ...] = ROOM_TYPES,
    progress: bool = False,
) -> list[Episode]:
    """Sample ``num_episodes`` episodes, equally many per room type and per room, deterministically."""
    rooms_by_type = {t: room_ids(split, (t,)) for t in room_types}
    per_type = num_episodes // len(room_types)
    if per_type * len(room_types) != num_episodes:
        raise ValueError(f"num_episodes ({num_episodes}) must be a multiple of the {len(room_types)} room types")
    env = ProcRoomEnv(split=split, frame_size_px=frame_size_px, arrangements_per_room=arrangements_per_room)
    rng = np.random.default_rng(seed)
    out: list[Episode] = []
    for t in room_types:
        rooms = rooms_by_type[t]
        for k in range(per_type):
            room = rooms[k % len(rooms)]
            arrangement = int(rng.integers(arrangements_per_room))
            ep = env.sample_episode(room, arrangement, rng)
            out.append(ep)
            if progress and len(out) % 50 == 0:
                print(f"  {len(out)}/{num_episodes} episodes", flush=True)
    env.close()
    return out


def room_episodes(rooms: list[str], num_episodes: int, seed: int = 0, arrangements: int = 1,
                  frame_size_px: int = 64) -> list[Episode]:
    """``num_episodes`` episodes in the given rooms (round robin), arrangements ``0 .. arrangements-1``, e.g. the
    seen rooms of a training run (``arrangements=1`` matches ``fixed_arrangement``)."""
    if not rooms or arrangements < 1 or num_episodes < 1:
        raise ValueError("room_episodes needs at least one room, one arrangement and one episode")
    env = ProcRoomEnv(rooms=list(rooms), frame_size_px=frame_size_px, arrangements_per_room=arrangements)
    rng = np.random.default_rng(seed)
    out = [env.sample_episode(rooms[k % len(rooms)], int(rng.integers(arrangements)), rng) for k in range(num_episodes)]
    env.close()
    return out


def installed_package_dir() -> Path | None:
    """The folder of the installed ``mvfm`` package (site-packages), or None where it runs from a source checkout
    (an editable install: ``pyproject.toml`` beside the package), whose shipped files a developer regenerates."""
    package = Path(__file__).resolve().parents[2]
    return None if (package.parent / "pyproject.toml").is_file() else package


def write_episodes(episodes: list[Episode], path: str | os.PathLike, split: str, seed: int) -> Path:
    """Write an episode file atomically; never into the installed package."""
    from mvfm.files import atomic_write

    file = Path(path)
    installed = installed_package_dir()
    if installed is not None and file.resolve().is_relative_to(installed):
        raise ValueError(f"{file} is inside the installed mvfm package ({installed}), whose shipped files are never "
                         "overwritten: write the episodes elsewhere (e.g. --out outputs/episodes.json)")
    with atomic_write(file, "w") as f:
        json.dump({"format_version": FORMAT_VERSION, "split": split, "seed": seed,
                   "episodes": [asdict(e) for e in episodes]}, f, indent=0)
    return file
