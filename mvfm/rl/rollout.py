"""Rollout collection: the collector and the one IterableDataset adapter (feature stores: :mod:`mvfm.rl.features`)."""

from __future__ import annotations

import copy
import itertools
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.utils.data

from mvfm.envs.task import EpisodeStats as EpisodeStats  # the task layer's record, read here
from mvfm.rl import a3c
from mvfm.rl.envs import split_observation

# the feature stores lived here before rl/features.py: re-exported for older imports
from mvfm.rl.features import FeatureCache as FeatureCache
from mvfm.rl.features import FeatureTable as FeatureTable
from mvfm.rl.features import Preempted as Preempted
from mvfm.rl.features import _flushes_denormals as _flushes_denormals
from mvfm.rl.features import frozen_fingerprint as frozen_fingerprint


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
    truncated_values: Any = None
    """(T, B): the value of the final observation where the step limit cut an episode at step t, else 0 (the
    return is bootstrapped there; only a Done or a real termination ends it)."""
    oracle_actions: Any = None
    """(T, B) long: the env's shortest-path action for each observation acted on (-1: unknown)."""
    episodes: list[EpisodeStats] = field(default_factory=list)
    """The episodes finished in this rollout."""
    collect_s: float = 0.0
    stats: dict[str, float] = field(default_factory=dict)


class Collector:
    """Steps the vector env with the current policy and returns Rollouts (the agent side of A3C)."""

    def __init__(self, model, venv, meta, rollout_steps: int, cache: FeatureCache | None, device="cpu",
                 generator=None, table: FeatureTable | None = None) -> None:
        self.model, self.venv, self.meta = model, venv, meta
        self.rollout_steps = rollout_steps
        self.cache = cache
        self.table = table
        self.device = torch.device(device)
        self.generator = generator
        self.num_envs = venv.num_envs
        self.obs: Any = None
        """The last observations (None: not started)."""
        self.keys: list[str] | None = None
        self.frames: tuple[list[str], np.ndarray] | None = None
        self.oracle: np.ndarray | None = None
        self.state: a3c.RecurrentState | None = None
        self.expert_prob = 0.0
        self._expert_steps = np.zeros(self.num_envs, np.int64)
        """Per env: steps of the current episode the oracle acted (DAgger), for the policy-only rolling SR."""
        """DAgger's beta: the probability of executing the oracle's action instead of the policy's sample."""
        self.stop: threading.Event | None = None
        """Set to abandon the rollout in progress at the next env step (:class:`Preempted` is raised)."""
        self.max_start_steps: int | None = None
        """The start-distance cap of the episodes that start from now on (set by the learner between updates,
        ``rl.curriculum_*``; None: the env's own starts, never sent to an env that has no curriculum)."""
        self._applied_cap: int | None = None

    def _remember(self, obs, info) -> None:
        n = self.num_envs
        # copies, never views: with ``copy=False`` vector envs the next step overwrites the env's buffers
        self.obs, self.keys = obs, list(info.get("state_key", [""] * n))
        self.frames = (list(info.get("frame_table", [""] * n)), np.array(info.get("frame_index", [-1] * n)))
        self.oracle = np.array(info.get("oracle_action", [-1] * n), dtype=np.int64)
        self.episode = episode_info(info, n) if self.model.episode_inputs else None

    def _apply_curriculum(self) -> None:
        """Pass the learner's start cap to every env when it changed (between rollouts: the collector's thread)."""
        if self.max_start_steps == self._applied_cap:
            return
        try:
            self.venv.call("set_max_start_steps", self.max_start_steps)
        except AttributeError:
            raise ValueError("rl.curriculum_start_steps needs an env that can cap the start distance "
                             "(a set_max_start_steps method, as ProcRoom has); this env has none: set "
                             "rl.curriculum_start_steps=0") from None
        self._applied_cap = self.max_start_steps

    def start(self, seed: int | None = None) -> None:
        self._apply_curriculum()
        obs, info = self.venv.reset(seed=seed)
        self._remember(obs, info)
        self.state = a3c.initial_state(self.model, self.num_envs, self.meta, self.device)

    def frozen(self, rgb_np: np.ndarray | None, keys: list[str], frames=None) -> tuple:
        """Frozen features of a batch: from the whole-scene table where the env names one, else from the
        per-state cache by state key where possible, else computed (``rgb_np`` None: the frames must be found)."""
        model = self.model
        if self.table is not None and model.frozen_is_constant and frames is not None:
            paths, indices = frames
            if all(paths) and all(self.table.fits(p) for p in dict.fromkeys(paths)):
                return self.table.lookup(paths, indices)
        if rgb_np is None:
            cached = [self.cache.get(k) if self.cache is not None and k else None for k in keys]
            hits = [e for e in cached if e is not None]
            if len(hits) == len(cached):
                return tuple(torch.stack([e[n] for e in hits]).float() for n in range(len(hits[0])))
            raise ValueError("this model reads the target image: the env must report target_frame_index "
                             "(offline-graph mode) or observe 'target_rgb' (add it to the env's modalities)")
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
        filled = [e for e in entries if e is not None]
        assert len(filled) == len(entries)  # every miss was computed above
        return tuple(torch.stack([e[n] for e in filled]).float() for n in range(len(filled[0])))

    def observed(self, obs, keys: list[str], frames, episode) -> tuple:
        """Everything the model reads of a batch of observations: the frozen features of the frames, then the
        episode inputs (the target images' features, from the same table / cache, and the scene indices)."""
        rgb, _ = split_observation(obs)
        parts = self.frozen(rgb, keys, frames)
        if episode is None:
            return parts
        target_keys, target_frames, scene_ids = episode
        target_parts = None
        if "target_f_im" in self.model.episode_inputs:
            target_rgb = obs.get("target_rgb") if isinstance(obs, dict) else None
            target_parts = self.frozen(target_rgb, target_keys, target_frames)
        return parts + self.model.episode_features(target_parts, scene_ids)

    def collect(self) -> Rollout:
        model = self.model
        if self.obs is None:
            self.start()
        self._apply_curriculum()
        assert self.state is not None and self.keys is not None and self.oracle is not None  # set by start()
        t0 = time.perf_counter()
        init = self.state.detached(requires_grad=self.meta is not None)
        state = init.detached(requires_grad=self.meta is not None)
        T, B = self.rollout_steps, self.num_envs
        parts_seq, rgb_seq, tgt_seq = [], [], []
        actions = torch.zeros(T, B, dtype=torch.long)
        oracle = torch.full((T, B), -1, dtype=torch.long)
        trunc_values = torch.zeros(T, B)
        rewards = torch.zeros(T, B)
        dones = torch.zeros(T, B, dtype=torch.bool)
        episodes: list[EpisodeStats] = []
        inner = []
        grad_ctx = torch.enable_grad if self.meta is not None else torch.no_grad
        for t in range(T):
            if self.stop is not None and self.stop.is_set():
                raise Preempted(f"rollout abandoned at step {t}/{T}")
            rgb, target = split_observation(self.obs)
            parts = self.observed(self.obs, self.keys, self.frames, self.episode)
            # a copy: ``target`` is a view of the vector env's observation buffer, which the next step overwrites
            target_t = None if target is None else torch.tensor(np.array(target), dtype=torch.long)
            oracle[t] = torch.from_numpy(self.oracle)
            with grad_ctx():
                with torch.no_grad():
                    joint = model.embed(parts)
                logits, _value, state, stats = a3c.step(
                    model, joint, model.target_vectors(target_t), state, self.meta, False, collecting=True)
            if "interaction_loss" in stats:
                inner.append(stats["interaction_loss"])
            # from the collector's own generator, never torch's global one: with rl.overlap the learner's thread
            # draws from that one (the DataLoader's base seed, at each start of its iterator) at times that vary
            # from run to run, which would change the actions a seeded run samples
            action = torch.multinomial(torch.softmax(logits.detach().float().cpu(), -1), 1,
                                       generator=self.generator).squeeze(1)
            if self.expert_prob > 0.0:  # DAgger's mixture: act as the oracle with probability beta
                expert = (torch.rand(B, generator=self.generator) < self.expert_prob) & (oracle[t] >= 0)
                action = torch.where(expert, oracle[t], action)
                self._expert_steps += expert.numpy().astype(np.int64)
            obs, reward, _term, _trunc, info = self.venv.step(action.numpy())
            done = np.asarray(info["episode_done"], dtype=bool)
            cut = np.flatnonzero(np.asarray(info.get("episode_truncated", np.zeros(B, bool)), dtype=bool))
            if len(cut):
                trunc_values[t, cut] = self._final_values(info, cut, target_t, state, action)
            if model.frozen_is_constant:
                parts_seq.append(parts)
            else:
                rgb_seq.append(torch.as_tensor(np.array(rgb)))
            tgt_seq.append(target_t)
            actions[t] = action
            rewards[t] = torch.as_tensor(np.asarray(reward, dtype=np.float32))
            dones[t] = torch.as_tensor(done)
            inner_counts = state.counted() if self.meta is not None else None
            for i in np.flatnonzero(done):
                length = int(info["episode_length"][i])
                episodes.append(EpisodeStats(
                    success=bool(info["episode_success"][i]), length=length,
                    episode_return=float(info["episode_return"][i]), spl=float(info["episode_spl"][i]),
                    inner_steps=math.nan if inner_counts is None else float(inner_counts[i]),
                    expert_share=float(self._expert_steps[i]) / max(1, length)))
                self._expert_steps[i] = 0
            state = a3c.reset_done(model, state, action, dones[t], self.meta, collecting=True)
            self._remember(obs, info)
        _, target = split_observation(self.obs)
        parts = self.observed(self.obs, self.keys, self.frames, self.episode)
        target_t = None if target is None else torch.tensor(np.array(target), dtype=torch.long)
        with torch.no_grad():
            _, bootstrap, _, _ = a3c.core_forward(model, model.embed(parts), model.target_vectors(target_t),
                                                  state, detach_theta=True)
        self.state = state
        stacked = None
        if parts_seq:
            stacked = tuple(torch.stack([p[n] for p in parts_seq]) for n in range(len(parts_seq[0])))
        targets = None
        if tgt_seq[0] is not None:
            present = [t for t in tgt_seq if t is not None]
            assert len(present) == T  # an env observes a target at every step or at none
            targets = torch.stack(present)
        stats = {}
        if inner:
            stats["interaction_loss"] = float(np.mean(inner))
        if self.table is not None and self.table.fills:
            stats["table_states"] = float(len(self.table))
            stats["table_fill_s"] = self.table.fill_s
        if self.cache is not None:
            stats["cache_hit_rate"] = self.cache.hits / max(1, self.cache.hits + self.cache.misses)
            stats["cache_states"] = float(len(self.cache))
        return Rollout(stacked, torch.stack(rgb_seq) if rgb_seq else None, targets, actions, rewards, dones,
                       init, bootstrap.detach(), T * B, trunc_values, oracle, episodes, time.perf_counter() - t0,
                       stats)

    def _final_values(self, info, rows: np.ndarray, target_t, state, action) -> torch.Tensor:
        """Values of the final observations of the episodes in ``rows`` that the step limit cut (before reset)."""
        obs = {"rgb": np.stack([np.asarray(info["final_obs"][i]) for i in rows])}
        if "final_target_rgb" in info:
            obs["target_rgb"] = np.stack([np.asarray(info["final_target_rgb"][i]) for i in rows])
        keys = [str(info["final_state_key"][i] or "") for i in rows]
        frames = None
        if "final_frame_table" in info:
            frames = ([str(info["final_frame_table"][i] or "") for i in rows],
                      np.array([int(info["final_frame_index"][i]) for i in rows]))
        episode = None
        if self.episode is not None:
            final = {k[len("final_"):]: [info[k][i] for i in rows] for k in info if k.startswith("final_")}
            episode = episode_info(final, len(rows))
        sub = state.rows(torch.as_tensor(rows), action[rows])
        tgt = None if target_t is None else target_t[rows]
        with torch.no_grad():
            parts = self.observed(obs, keys, frames, episode)
            _, value, _, _ = a3c.core_forward(self.model, self.model.embed(parts), self.model.target_vectors(tgt),
                                              sub, detach_theta=True)
        return value.detach().float()


def episode_info(info, n: int) -> tuple[list[str], tuple[list[str], np.ndarray], list[str]]:
    """(target state keys, target frames (frame tables, target rows; "" where there is no row), scene ids) of a
    batch's info: where an episode input (the target image, the scene) is found."""
    keys = [str(k or "") for k in info.get("target_state_key", [""] * n)]
    rows = np.array([int(i) for i in info.get("target_frame_index", [-1] * n)], dtype=np.int64)
    tables = [str(p or "") if r >= 0 else "" for p, r in zip(info.get("frame_table", [""] * n), rows)]
    return keys, (tables, rows), [str(s or "") for s in info.get("scene_id", [""] * n)]


class RolloutDataset(torch.utils.data.IterableDataset):
    """The one IterableDataset adapter: iterating it collects rollouts with the current policy, forever.

    The LightningModule's ``training_step`` pulls from it through ``dataloader_iter`` and calls
    :meth:`publish` after every optimizer step.

    - ``overlap=False``: each rollout is collected, in the learner's thread, with the parameters of the latest
      update (strictly on-policy).
    - ``overlap=True``: a background thread collects rollout ``j`` with a copy of the policy at version
      ``j - 1`` (the parameters after ``j - 1`` updates) while the learner updates on rollout ``j - 1``: the
      environment side and the learner run on different cores, and the rollouts lag the learner by exactly one
      update (as A3C's asynchronous workers lag the shared model), deterministically. Exceptions in the
      collector thread are re-raised in the learner.
    """

    def __init__(self, collector_factory, overlap: bool = False) -> None:
        super().__init__()
        self.collector_factory = collector_factory
        self.overlap = overlap
        self.collector: Collector | None = None
        self._thread: threading.Thread | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._cv = threading.Condition()
        self._versions: dict[int, dict[str, torch.Tensor]] = {}
        self._published = 0
        self._stop = threading.Event()
        self.preempted = threading.Event()
        """Set by :meth:`preempt`: collection stops within one env step (or one table-fill batch), iteration ends."""

    def preempt(self) -> None:
        """Stop collecting as soon as possible (safe to call from a signal handler): the rollout or table fill in
        progress is abandoned at its next env step or batch, and iterating ends (the learner's next ``next()`` raises
        StopIteration, which ends Lightning's epoch)."""
        self.preempted.set()

    def __iter__(self) -> Iterator[Rollout]:
        if self.preempted.is_set():
            return
        if self.collector is None:
            try:
                self.collector = self.collector_factory()
            except Preempted:
                return
        self.collector.stop = self.preempted
        if self.collector.table is not None:
            self.collector.table.stop = self.preempted
        if not self.overlap:
            while not self.preempted.is_set():
                try:
                    rollout = self.collector.collect()
                except Preempted:
                    return
                rollout.stats["policy_version"] = float(self._published)
                yield rollout
            return
        if self._thread is None:
            self._start_thread()
        while True:
            item = self._wait_for_rollout()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise RuntimeError(f"the rollout collector thread failed: {type(item).__name__}: {item}") from item
            yield item

    def _wait_for_rollout(self) -> Rollout | BaseException | None:
        """The collector thread's next rollout (or its exception); None once preempted."""
        while True:
            if self.preempted.is_set():
                return None
            try:
                item = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            if isinstance(item, Preempted):
                return None
            return item

    def _start_thread(self) -> None:
        collector = self.collector
        assert collector is not None  # __iter__ creates it before the thread
        self._names = [n for n, p in collector.model.named_parameters() if p.requires_grad]
        collector.model = copy.deepcopy(collector.model)  # the collector's own policy copy
        self._flush_denormal = _flushes_denormals()
        self._thread = threading.Thread(target=self._collect_forever, name="mvfm-rollouts", daemon=True)
        self._thread.start()

    def _collect_forever(self) -> None:
        torch.set_flush_denormal(self._flush_denormal)  # a per-thread CPU flag: inherit the learner's setting
        collector = self.collector
        assert collector is not None  # __iter__ creates it before the thread
        params = dict(collector.model.named_parameters())
        try:
            for j in itertools.count():
                need = j - 1
                if need >= 1:
                    with self._cv:
                        while self._published < need and not self._stop.is_set():
                            self._cv.wait(timeout=0.5)
                        if self._stop.is_set():
                            return
                        version = self._versions[need]
                    with torch.no_grad():
                        for name, value in version.items():
                            params[name].copy_(value)
                if self.preempted.is_set():
                    return
                rollout = collector.collect()
                rollout.stats["policy_version"] = float(max(0, need))
                while not self._stop.is_set():
                    try:
                        self._queue.put(rollout, timeout=0.5)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
        except Preempted:
            return  # the learner stops waiting on its own (it watches the same event)
        except BaseException as exc:  # handed to the learner, which re-raises it
            self._queue.put(exc)

    def publish(self, model) -> None:
        """Tell the collector that one more update is done (overlap: hand it a copy of the new parameters)."""
        if not self.overlap or self._thread is None:
            self._published += 1
            return
        named = dict(model.named_parameters())
        version = {n: named[n].detach().clone() for n in self._names}
        with self._cv:
            self._published += 1
            self._versions[self._published] = version
            for old in [v for v in self._versions if v < self._published - 1]:
                del self._versions[old]
            self._cv.notify_all()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            with self._cv:
                self._cv.notify_all()
            self._thread.join(timeout=30)
            self._thread = None
        if self.collector is not None:
            self.collector.venv.close()
            self.collector = None


class RollingEpisodes:
    """Rolling success rate / length over the last N finished episodes."""

    def __init__(self, window: int) -> None:
        self.episodes: deque[EpisodeStats] = deque(maxlen=window)
        self.total = 0

    def extend(self, episodes: Sequence[EpisodeStats]) -> None:
        self.episodes.extend(episodes)
        self.total += len(episodes)

    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    def count(self) -> int:
        """Finished episodes in the window (what the rolling rates are taken over)."""
        return len(self.episodes)

    def policy_count(self) -> int:
        """Episodes in the window the policy acted in alone (what the policy-only rates are taken over)."""
        return len(self._policy_acted())

    def mean_length(self) -> float:
        return float(np.mean([e.length for e in self.episodes])) if self.episodes else 0.0

    def _inner(self) -> list[float]:
        return [e.inner_steps for e in self.episodes if not math.isnan(e.inner_steps)]

    def inner_steps(self) -> float | None:
        """Mean inner meta-SGD steps per finished episode (None: meta-learning off, or none recorded)."""
        values = self._inner()
        return float(np.mean(values)) if values else None

    def unadapted_share(self) -> float | None:
        """Share of finished episodes that got no inner step (None: meta-learning off)."""
        values = self._inner()
        return float(np.mean([v == 0 for v in values])) if values else None

    def _policy_acted(self) -> list[EpisodeStats]:
        """Episodes the policy acted in alone (no DAgger step by the oracle)."""
        return [e for e in self.episodes if e.expert_share == 0.0]

    def policy_success_rate(self) -> float | None:
        """Rolling SR of the episodes the policy acted in alone (None: none yet, e.g. early in a DAgger stage)."""
        eps = self._policy_acted()
        return float(np.mean([e.success for e in eps])) if eps else None

    def policy_spl(self) -> float | None:
        """Rolling SPL of the episodes the policy acted in alone (None: none with a path length yet)."""
        values = [e.spl for e in self._policy_acted() if not math.isnan(e.spl)]
        return float(np.mean(values)) if values else None

    def spl(self) -> float:
        """Rolling SPL (episodes of envs without path lengths, and records without SPL, left out)."""
        values = [e.spl for e in self.episodes if not math.isnan(e.spl)]
        return float(np.mean(values)) if values else 0.0
