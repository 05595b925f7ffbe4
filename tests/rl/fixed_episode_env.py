"""ProcRoom replaying one fixed episode (one small room, fixed target and start): the learning-signal task."""

from __future__ import annotations

import gymnasium

from mvfm.envs.procroom.env import ProcRoomEnv
from mvfm.envs.procroom.episodes import load_episodes


def pick_episode(split: str = "val", room_type: str = "bathroom", optimal_steps: int = 3):
    """The first episode of ``split`` in a room of ``room_type`` with exactly ``optimal_steps``."""
    for ep in load_episodes(split):
        if ep.scene_id.startswith(room_type) and ep.optimal_steps == optimal_steps:
            return ep
    raise LookupError(f"no {split} episode in a {room_type} with {optimal_steps} optimal steps")


class FixedEpisodeEnv(gymnasium.Wrapper):
    """Every reset replays the same ProcRoom episode."""

    def __init__(self, frame_size_px: int = 64, max_steps: int = 10, optimal_steps: int = 3,
                 offline_cache_dir: str | None = None) -> None:
        self.episode = pick_episode(optimal_steps=optimal_steps)
        env = ProcRoomEnv(rooms=[self.episode.scene_id], frame_size_px=frame_size_px, max_steps=max_steps,
                          offline_cache_dir=offline_cache_dir)
        super().__init__(env)
        self.class_names = env.class_names
        self.max_steps = max_steps

    def reset(self, *, seed=None, options=None):
        return self.env.reset(seed=seed, options={"episode": self.episode})
