"""One navigation episode of ProcRoom: the record that the env starts from and that episode files hold
(:mod:`mvfm.envs.procroom.episodes` reads, writes and generates those files)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Episode:
    """One navigation episode: room, arrangement, target and start pose, with its optimal lengths."""

    scene_id: str
    arrangement_seed: int
    target: str
    x_m: float
    z_m: float
    rotation_deg: int
    horizon_deg: int
    optimal_steps: int
    optimal_path_length_m: float

    @property
    def room_type(self) -> str:
        return self.scene_id.rpartition("_")[0]
