"""Rollout collection: the per-state feature cache, the collector and the one IterableDataset adapter."""

from __future__ import annotations

import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.utils.data

from mvfm.rl import a3c
from mvfm.rl.envs import split_observation


class FeatureCache:
    """LRU cache of frozen features per state key, bounded in bytes (stored in float16)."""

    def __init__(self, max_megabytes: float) -> None:
        self.max_bytes = int(max_megabytes * 2**20)
        self.bytes = 0
        self.hits = 0
        self.misses = 0
        self._data: OrderedDict[str, tuple] = OrderedDict()

    def __len__(self) -> int:
        return len(self._data)

    def get(self, key: str):
        entry = self._data.get(key)
        if entry is None:
            self.misses += 1
            return None
        self._data.move_to_end(key)
        self.hits += 1
        return entry

    def put(self, key: str, parts: tuple) -> None:
        if key in self._data:
            return
        size = sum(p.numel() * p.element_size() for p in parts)
        if size > self.max_bytes:
            return
        self._data[key] = parts
        self.bytes += size
        while self.bytes > self.max_bytes:
            _, old = self._data.popitem(last=False)
            self.bytes -= sum(p.numel() * p.element_size() for p in old)


@dataclass
class Rollout:
    """T steps of B envs, everything the recomputation at train time needs."""

    parts: tuple | None
    """Frozen features, each (T, B, ...) (None when the frozen part trains: then ``rgb`` is set)."""
    rgb: Any
    targets: Any
    actions: Any
    rewards: Any
    dones: Any
    init_state: Any
    bootstrap: Any
    env_steps: int
    episodes: list[tuple[bool, int, float]] = field(default_factory=list)
    """(success, length, return) of every episode finished in this rollout."""
    collect_s: float = 0.0
    stats: dict[str, float] = field(default_factory=dict)


class Collector:
    """Steps the vector env with the current policy and returns Rollouts (the agent side of A3C)."""

    def __init__(self, model, venv, meta, rollout_steps: int, cache: FeatureCache | None, device="cpu",
                 generator=None) -> None:
        self.model, self.venv, self.meta = model, venv, meta
        self.rollout_steps = rollout_steps
        self.cache = cache
        self.device = torch.device(device)
        self.generator = generator
        self.num_envs = venv.num_envs
        self.obs = None
        self.keys = None
        self.state = None

    def start(self, seed: int | None = None) -> None:
        obs, info = self.venv.reset(seed=seed)
        self.obs, self.keys = obs, list(info.get("state_key", [""] * self.num_envs))
        self.state = a3c.initial_state(self.model, self.num_envs, self.meta, self.device)

    def frozen(self, rgb_np: np.ndarray, keys: list[str]) -> tuple:
        """Frozen features of a batch, served from the cache by state key where possible."""
        model = self.model
        rgb = torch.as_tensor(np.ascontiguousarray(rgb_np), device=self.device)
        if self.cache is None or not model.frozen_is_constant:
            with torch.no_grad():
                return model.frozen_features(rgb)
        entries = [self.cache.get(k) if k else None for k in keys]
        miss = [i for i, e in enumerate(entries) if e is None]
        if miss:
            with torch.no_grad():
                computed = model.frozen_features(rgb[miss])
            for j, i in enumerate(miss):
                entry = tuple(p[j].to(torch.float16).clone() for p in computed)
                entries[i] = entry
                if keys[i]:
                    self.cache.put(keys[i], entry)
        return tuple(torch.stack([e[n] for e in entries]).float() for n in range(len(entries[0])))

    def collect(self) -> Rollout:
        model = self.model
        if self.obs is None:
            self.start()
        t0 = time.perf_counter()
        init = self.state.detached(requires_grad=self.meta is not None)
        state = init.detached(requires_grad=self.meta is not None)
        T, B = self.rollout_steps, self.num_envs
        parts_seq, rgb_seq, tgt_seq = [], [], []
        actions = torch.zeros(T, B, dtype=torch.long)
        rewards = torch.zeros(T, B)
        dones = torch.zeros(T, B, dtype=torch.bool)
        episodes: list[tuple[bool, int, float]] = []
        inner = []
        grad_ctx = torch.enable_grad if self.meta is not None else torch.no_grad
        for t in range(T):
            rgb, target = split_observation(self.obs)
            parts = self.frozen(rgb, self.keys)
            target_t = None if target is None else torch.as_tensor(np.asarray(target), dtype=torch.long)
            with grad_ctx():
                with torch.no_grad():
                    joint = model.embed(parts)
                logits, _value, state, stats = a3c.step(
                    model, joint, model.target_vectors(target_t), state, self.meta, False, collecting=True)
            if "interaction_loss" in stats:
                inner.append(stats["interaction_loss"])
            action = torch.distributions.Categorical(logits=logits.detach()).sample()
            obs, reward, _term, _trunc, info = self.venv.step(action.numpy())
            done = np.asarray(info["episode_done"], dtype=bool)
            if model.frozen_is_constant:
                parts_seq.append(parts)
            else:
                rgb_seq.append(torch.as_tensor(np.array(rgb)))
            tgt_seq.append(target_t)
            actions[t] = action
            rewards[t] = torch.as_tensor(np.asarray(reward, dtype=np.float32))
            dones[t] = torch.as_tensor(done)
            for i in np.flatnonzero(done):
                episodes.append((bool(info["episode_success"][i]), int(info["episode_length"][i]),
                                 float(info["episode_return"][i])))
            state = a3c.reset_done(model, state, action, dones[t], self.meta, collecting=True)
            self.obs, self.keys = obs, list(info["state_key"])
        rgb, target = split_observation(self.obs)
        parts = self.frozen(rgb, self.keys)
        target_t = None if target is None else torch.as_tensor(np.asarray(target), dtype=torch.long)
        with torch.no_grad():
            _, bootstrap, _, _ = a3c.core_forward(model, model.embed(parts), model.target_vectors(target_t),
                                                  state, detach_theta=True)
        self.state = state
        stacked = None
        if parts_seq:
            stacked = tuple(torch.stack([p[n] for p in parts_seq]) for n in range(len(parts_seq[0])))
        targets = None if tgt_seq[0] is None else torch.stack(tgt_seq)
        stats = {}
        if inner:
            stats["interaction_loss"] = float(np.mean(inner))
        if self.cache is not None:
            stats["cache_hit_rate"] = self.cache.hits / max(1, self.cache.hits + self.cache.misses)
            stats["cache_states"] = float(len(self.cache))
        return Rollout(stacked, torch.stack(rgb_seq) if rgb_seq else None, targets, actions, rewards, dones,
                       init, bootstrap.detach(), T * B, episodes, time.perf_counter() - t0, stats)


class RolloutDataset(torch.utils.data.IterableDataset):
    """The one IterableDataset adapter: iterating it collects rollouts with the current policy, forever.

    The LightningModule's ``training_step`` pulls from it through ``dataloader_iter``, so each rollout is
    collected with the parameters of the latest update (on-policy, no prefetch).
    """

    def __init__(self, collector_factory) -> None:
        super().__init__()
        self.collector_factory = collector_factory
        self.collector: Collector | None = None

    def __iter__(self) -> Iterator[Rollout]:
        if self.collector is None:
            self.collector = self.collector_factory()
        while True:
            yield self.collector.collect()

    def close(self) -> None:
        if self.collector is not None:
            self.collector.venv.close()
            self.collector = None


class RollingEpisodes:
    """Rolling success rate / length over the last N finished episodes."""

    def __init__(self, window: int) -> None:
        self.episodes: deque = deque(maxlen=window)
        self.total = 0

    def extend(self, episodes) -> None:
        self.episodes.extend(episodes)
        self.total += len(episodes)

    def success_rate(self) -> float:
        return float(np.mean([e[0] for e in self.episodes])) if self.episodes else 0.0

    def mean_length(self) -> float:
        return float(np.mean([e[1] for e in self.episodes])) if self.episodes else 0.0
