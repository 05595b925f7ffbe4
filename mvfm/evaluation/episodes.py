"""Which episodes an evaluation runs: an env's fixed val/test set, or seeded resets for other envs.

Envs with fixed evaluation episodes are listed in ``EPISODE_SETS`` (a lazy ``"module:function"`` taking the
split and returning episodes with a ``scene_id``); the episode is passed to ``env.reset(options={"episode":
ep})``. Every other env is evaluated on ``env.reset(seed=base_seed + i)`` for ``i in range(N)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mvfm.config_files import shipped_file
from mvfm.envs.procroom.catalog import parse_room_id
from mvfm.registry import load_attr

EPISODE_SETS: dict[str, str] = {"procroom": "mvfm.envs.procroom.episodes:load_episodes"}
"""Env name -> ``"module:function(split) -> list[Episode]"`` of its fixed evaluation episodes."""
SPLITS = ("test", "val")
DEFAULT_SEEDED_EPISODES = 100
DEFAULT_BASE_SEED = 1_000_000
"""Seeded episodes start far from the small seeds training runs tend to use."""


@dataclass(frozen=True)
class EvalEpisode:
    """One episode to run: how to reset the env for it, and the room type it counts under."""

    index: int
    seed: int | None
    options: dict[str, Any] | None
    room_type: str | None = None
    """None: taken from the env's ``scene_id`` after reset (see :func:`room_type_of`)."""
    source: str | None = None
    """Where a fixed episode comes from, for the messages (``episode 17 of configs/episodes.json``); None for a
    seeded reset."""


def register_episode_set(env_name: str, entry_point: str) -> None:
    """Declare that ``env_name`` has fixed evaluation episodes at ``entry_point`` (``"module:function"``)."""
    EPISODE_SETS[env_name] = entry_point


def room_type_of(scene_id: str) -> str:
    """``kitchen_07`` -> ``kitchen`` (ProcRoom ids); other ids lose a trailing ``_<digits>`` if they have one."""
    try:
        return parse_room_id(scene_id)[0]
    except ValueError:
        pass
    if scene_id.startswith("FloorPlan"):  # AI2-THOR / SAVN numbering: kitchens 1-30, living 201-230, ...
        from mvfm.envs.savn.format import room_type_of as thor_room_type

        room_type = thor_room_type(scene_id)
        if room_type is not None:
            return room_type
    base, sep, num = scene_id.rpartition("_")
    return base if sep and base and num.isdigit() else scene_id


def balanced_subset(items: Sequence[Any], key: Callable[[Any], str], limit: int | None) -> list[Any]:
    """The first ``limit`` items taken round-robin over groups (in file order): deterministic and balanced.

    ``limit=8`` over four room types gives the first two episodes of each type.
    """
    if limit is None or limit >= len(items):
        return list(items)
    groups: dict[str, list[Any]] = {}
    for item in items:
        groups.setdefault(key(item), []).append(item)
    out: list[Any] = []
    depth = 0
    while len(out) < limit:
        for members in groups.values():
            if depth < len(members) and len(out) < limit:
                out.append(members[depth])
        depth += 1
    order = {id(x): i for i, x in enumerate(items)}
    return sorted(out, key=lambda x: order[id(x)])


def fixed_episodes(env_name: str, split: str, episodes_file: str | None = None) -> list[Any] | None:
    """The env's fixed episodes of ``split`` (or of ``episodes_file``), or None when it has no fixed set."""
    if split not in SPLITS:
        raise ValueError(f"unknown evaluation split {split!r}; choose from {', '.join(SPLITS)}")
    base = env_name.partition(":")[0]
    entry = EPISODE_SETS.get(base)
    if entry is None:
        if episodes_file is not None:
            raise ValueError(
                f"env {env_name!r} has no episode-file loader (known: {', '.join(sorted(EPISODE_SETS))}); "
                f"drop --episodes-file to evaluate on seeded resets"
            )
        return None
    loader = load_attr(entry)
    if episodes_file is not None:
        episodes_file = shipped_file(episodes_file)  # configs/compare_episodes.json from a wheel too
    episodes = list(loader(split) if episodes_file is None else loader(split, path=episodes_file))
    if not episodes:
        raise ValueError(f"env {env_name!r} returned no {split} episodes from {entry}")
    return episodes


def evaluation_episodes(
    env_name: str,
    split: str = "test",
    num_episodes: int | None = None,
    base_seed: int = DEFAULT_BASE_SEED,
    episodes_file: str | None = None,
) -> list[EvalEpisode]:
    """The episodes ``mvfm rl eval`` runs on ``env_name``.

    Args:
        env_name: a registered env name.
        split: ``test`` or ``val`` (envs with fixed episode sets).
        num_episodes: a deterministic subset (balanced over room types) of the fixed set; for envs
            without fixed episodes, how many seeded resets (default 100).
        base_seed: first reset seed (envs without fixed episodes; fixed episodes are seeded the same way
            so that any randomness of the env itself is reproducible).
        episodes_file: an episode file to read instead of the env's shipped set (its loader gets
            ``path=episodes_file``).
    """
    if num_episodes is not None and num_episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {num_episodes}")
    fixed = fixed_episodes(env_name, split, episodes_file)
    if fixed is None:
        n = DEFAULT_SEEDED_EPISODES if num_episodes is None else num_episodes
        return [EvalEpisode(i, base_seed + i, None) for i in range(n)]
    chosen = balanced_subset(fixed, lambda ep: room_type_of(ep.scene_id), num_episodes)
    in_file = {id(ep): k for k, ep in enumerate(fixed)}
    where = episodes_file or f"the {split} episodes of {env_name}"
    return [
        EvalEpisode(i, base_seed + i, {"episode": ep}, room_type_of(ep.scene_id), f"episode {in_file[id(ep)]} of {where}")
        for i, ep in enumerate(chosen)
    ]
