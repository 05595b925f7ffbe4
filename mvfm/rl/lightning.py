"""The Lightning wrapper of the MVFM policy: A3C + meta-SGD with manual optimisation.

Each ``training_step`` pulls one rollout from the ``RolloutDataset`` (through ``dataloader_iter``, so the rollout
is collected with the newest parameters), recomputes it with gradients (the inner meta-SGD steps included) and
takes one Adam step on the navigation loss. Counters (updates, env steps, finished episodes) live in the
checkpoint, so ``--resume`` continues them. Under DDP every rank collects from its own envs, the ranks exchange
their env steps and episodes once per update (:meth:`MVFMLightning.share`, so the counters are the whole run's)
and DDP all-reduces the gradients.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any, TextIO

import lightning as L
import torch
from lightning.pytorch.callbacks import Timer

from mvfm.rl import a3c
from mvfm.rl.build import EnvInfo, build_model, meta_settings
from mvfm.rl.config import FitConfig, from_dict, to_dict
from mvfm.rl.features import FeatureCache, FeatureTable
from mvfm.rl.rollout import Collector, EpisodeStats, RollingEpisodes, Rollout, RolloutDataset


def filter_expected_warnings() -> None:
    """Filter the warnings that rl fit triggers by design (idempotent; called at import and by ``rl fit``, since
    a filter installed at import time inside a ``warnings.catch_warnings`` block would not outlive it).

    training_step takes ``dataloader_iter`` because one "batch" is a whole rollout pulled from the collector
    (Lightning calls the flavour experimental, twice), and the frozen backbone and head trunks stay in eval mode
    while the policy trains (Lightning warns about eval-mode modules at the start of fit). The update is manual
    (one Adam step per rollout), and a checkpoint is meant to hold the state *after* update U together with the
    counters at U, which is what ModelCheckpoint writes; its note asks for the state before the optimizer step and
    prints a code sample into every run's log.
    """
    warnings.filterwarnings("ignore", message="You are using the `dataloader_iter` step flavor")
    warnings.filterwarnings("ignore", message="Found `dataloader_iter` argument in the `training_step`")
    warnings.filterwarnings("ignore", message=r"Found \d+ module\(s\) in eval mode at the start of training")
    warnings.filterwarnings("ignore", message="Using ModelCheckpoint with manual optimization and every_n_train_steps")


filter_expected_warnings()

CHECKPOINT_FORMAT = "mvfm.rl.agent"


def scene_graph_of(model) -> dict | None:
    """What the policy core keeps in checkpoints, under the key ``scene_graph`` (:meth:`mvfm.rl.model.Core.
    stored_options`: SP's object-relation graph as JSON, also written to the run folder), None for most cores."""
    return model.core.stored_options()


def _identity(x):
    return x


class StatusLines(L.Callback):
    """One status line on stderr every ``every`` updates, for a log file, where the progress bar cannot redraw:

    ``rl fit: update 40/400 (10%)  env steps 12,800  1,234 env steps/s  rolling SR 23.0% (last 100 of 311
    episodes)  ETA 5m12s``. The env steps/s are those of the interval; the rolling SR is that of the episodes that
    ended (the progress bar's); env steps, their rate and the episodes are every rank's (rank 0 prints); the ETA is
    the time to the nearest limit (``trainer.max_steps``, ``max_env_steps`` or ``max_time``, named when it is not the
    first) at this invocation's mean rate since its first update ended, so that the feature-table fill before that
    update (minutes for a large recipe) is not taken for training time.
    """

    def __init__(self, every: int, max_updates: int, max_env_steps: int | None = None, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.every, self.max_updates, self.max_env_steps = max(1, every), max_updates, max_env_steps
        self.stream, self.clock = stream, clock
        self._start: tuple[float, int, int] = (clock(), 0, 0)  # time, updates, env steps when this invocation began
        self._first: tuple[float, int, int] | None = None  # the same when its first update ended (the ETA's origin)
        self._last: tuple[float, int] = (clock(), 0)  # time and env steps of the previous line
        self._printed = -1  # the update of the previous line

    def on_train_start(self, trainer, pl_module) -> None:
        now = self.clock()
        self._start = (now, int(trainer.global_step), int(pl_module.env_steps))
        self._last = (now, int(pl_module.env_steps))

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self._first is None and int(trainer.global_step) > self._start[1]:
            self._first = (self.clock(), int(trainer.global_step), int(pl_module.env_steps))
        # a batch that took no step (the update a preemption skips) repeats no line
        if trainer.global_step % self.every == 0 and trainer.is_global_zero and trainer.global_step != self._printed:
            self._printed = int(trainer.global_step)
            print(self.line(trainer, pl_module), file=self.stream or sys.stderr, flush=True)

    def line(self, trainer, module) -> str:
        """The status after the current update (and the interval since the previous line)."""
        from mvfm.console import duration, eta_s

        now, update, env_steps = self.clock(), int(trainer.global_step), int(module.env_steps)
        sps = (env_steps - self._last[1]) / max(now - self._last[0], 1e-9)
        self._last = (now, env_steps)
        parts = [f"rl fit: update {update}/{self.max_updates} ({100 * update / max(1, self.max_updates):.0f}%)",
                 f"env steps {env_steps:,}", f"{sps:,.0f} env steps/s"]
        episodes = module.episodes
        window = len(episodes.episodes)
        if window:
            of = f" of {episodes.total}" if episodes.total > window else ""
            noun = "episode" if episodes.total == 1 else "episodes"
            parts.append(f"rolling SR {100 * episodes.success_rate():.1f}% (last {window}{of} {noun})")
        else:
            parts.append("rolling SR - (no episode has ended)")
        beta = module.imitation_beta(update)
        if beta is not None:  # DAgger: the oracle steers some steps, so the SR above is not the policy's alone
            policy = episodes.policy_success_rate()
            alone = f"{100 * policy:.1f}%" if policy is not None else "-"
            parts.append(f"imitation stage (oracle share {beta:.2f}, SR of the policy alone {alone})")
        origin = self._first if self._first is not None and update > self._first[1] else self._start
        t0, update0, env_steps0 = origin
        limits = {"": eta_s(update, self.max_updates, now - t0, update0)}
        if self.max_env_steps is not None:
            limits["max_env_steps"] = eta_s(env_steps, self.max_env_steps, now - t0, env_steps0)
        timer = next((c for c in trainer.callbacks if isinstance(c, Timer)), None)
        if timer is not None:
            limits["max_time"] = timer.time_remaining()
        known = {name: s for name, s in limits.items() if s is not None}
        if known:
            name = min(known, key=lambda k: known[k])
            parts.append(f"ETA {duration(known[name])}" + (f" ({name})" if name else ""))
        else:
            parts.append("ETA -")
        return "  ".join(parts)


class MVFMLightning(L.LightningModule):
    """A3C/meta-SGD training of :class:`mvfm.rl.model.MVFMModel` on parallel env workers.

    Args:
        config: the run's FitConfig as a plain dict (``mvfm.rl.config.to_dict``).
        env: the probed env description (``EnvInfo.to_dict``).
        head_hparams: rebuild heads from these constructor kwargs instead of files (checkpoint reload).
        target_shape: with ``head_hparams``: the stored target table's shape (the table itself is in the weights).
        scene_graph: what the core stored in the checkpoint (SP's object-relation graph; else it is built or read).
    """

    def __init__(self, config: dict[str, Any], env: dict[str, Any], head_hparams: dict | None = None,
                 target_shape: tuple[int, int] | None = None, scene_graph: dict | None = None) -> None:
        super().__init__()
        self.automatic_optimization = False
        self.cfg: FitConfig = from_dict(config)
        self.env_info = EnvInfo.from_dict(env)
        table = torch.zeros(*target_shape) if target_shape is not None else None
        self.model = build_model(self.cfg, self.env_info, head_hparams, table, warn_random=head_hparams is None,
                                 scene_graph=scene_graph)
        self.meta = meta_settings(self.cfg)
        self.env_steps = 0
        self.episodes = RollingEpisodes(self.cfg.trainer.rolling_episodes)
        self._dataset: RolloutDataset | None = None
        self._t_last: float | None = None
        self._sps: float | None = None
        self._stop_requested = False
        self.env_seeds: list[int] = []
        """The seeds of this rank's envs (set when its collector starts)."""
        self.rank_env_steps = 0
        """Env steps this rank collected in this invocation (``env_steps`` counts every rank's)."""
        self.rank_episodes = 0
        """Episodes that ended in this rank's envs in this invocation."""
        self.rollouts_digest = hashlib.sha256()
        """SHA-256 of the actions, rewards and dones of the rollouts this rank trained on in this invocation."""

    # -- data ----------------------------------------------------------------------------------------
    def _collector(self) -> Collector:
        from mvfm.rl.envs import make_vector_env

        rl = self.cfg.rl
        rank = self.global_rank if self._trainer is not None else 0
        # env i of rank r is env r * num_envs + i of the whole run, seeded trainer.seed + that index: each rank steps
        # its own envs (its own episodes, starts and scenes), and rank 0 those of a one-process run
        seed = self.cfg.trainer.seed + rank * rl.num_envs
        self.env_seeds = [seed + i for i in range(rl.num_envs)]
        venv = make_vector_env(self.env_info.factory(), rl.num_envs, seed, rl.vector_env, rl.start_method)
        use_cache = rl.feature_cache and self.model.frozen_is_constant
        cache = FeatureCache(rl.feature_cache_mb) if use_cache else None
        table = None
        if rl.feature_table and self.model.frozen_is_constant:
            table = FeatureTable(self.model, rl.feature_table_mb, device=self.device, disk_dir=rl.feature_table_dir,
                                 disk_megabytes=rl.feature_table_dir_mb, engine=self.cfg.model.frozen_engine)
        gen = torch.Generator().manual_seed(seed)
        collector = Collector(self.model, venv, self.meta, rl.rollout_steps, cache, self.device, gen, table)
        collector.expert_prob = self.imitation_beta(self._updates_done()) or 0.0
        collector.max_start_steps = self.max_start_steps(self._updates_done())
        collector.start(seed=seed)
        return collector

    def train_dataloader(self):
        self._dataset = RolloutDataset(self._collector, overlap=self.cfg.rl.overlap)
        if self._stop_requested:
            self._dataset.preempt()
        return torch.utils.data.DataLoader(self._dataset, batch_size=None, num_workers=0, collate_fn=_identity)

    def request_stop(self) -> None:
        """Stop collecting at the next env step or table-fill batch (called from a SIGTERM/SIGUSR1 handler)."""
        self._stop_requested = True
        if self._dataset is not None:
            self._dataset.preempt()

    def close_collection(self) -> None:
        """Stop the collector thread and close the env workers."""
        if self._dataset is not None:
            self._dataset.close()

    def on_train_end(self) -> None:
        self.close_collection()

    def rank_record(self) -> dict[str, Any]:
        """What this rank did in this invocation: its env seeds, env steps, episodes, the digest of the rollouts it
        trained on and of its trainable parameters (equal on every rank of a DDP run, which all-reduces the
        gradients; the rollouts differ)."""
        digest = hashlib.sha256()
        for name, p in self.model.named_parameters():
            if p.requires_grad:
                digest.update(name.encode())
                digest.update(p.detach().float().cpu().numpy().tobytes())
        return {"rank": int(self.global_rank), "world_size": self._world(), "pid": os.getpid(),
                "updates": self._updates_done(),
                "env_seeds": list(self.env_seeds), "env_steps": self.rank_env_steps, "episodes": self.rank_episodes,
                "rollouts_sha256": self.rollouts_digest.hexdigest(), "parameters_sha256": digest.hexdigest()}

    # -- optimisation --------------------------------------------------------------------------------
    def configure_optimizers(self):
        params = [p for p in self.model.parameters() if p.requires_grad]
        # fused: one kernel over all parameters instead of a loop of small ops per tensor (docs/decisions.md)
        return torch.optim.Adam(params, lr=self.cfg.rl.lr, fused=True)

    def rollout_loss(self, rollout: Rollout) -> dict[str, torch.Tensor]:
        """Recompute a rollout with gradients (inner meta steps included) and return the A3C loss parts."""
        model, meta, rl = self.model, self.meta, self.cfg.rl
        T, B = rollout.actions.shape
        if rollout.parts is not None:
            flat = tuple(p.reshape(T * B, *p.shape[2:]) for p in rollout.parts)
        else:
            flat = model.frozen_features(rollout.rgb.reshape(T * B, *rollout.rgb.shape[2:]))
        joint = model.embed(flat)
        joint = joint.reshape(T, B, *joint.shape[1:])
        targets = rollout.targets
        imitating = self._imitating(rollout)
        logits, values, inner = a3c.unroll(model, joint, targets, rollout.actions, rollout.dones,
                                           rollout.init_state, meta, create_graph=True, detach_critic=imitating)
        out = a3c.a3c_loss(logits, values, rollout.actions, rollout.rewards, rollout.dones, rollout.bootstrap,
                           rl.gamma, rl.gae_tau, rl.value_coef, rl.entropy_coef,
                           rollout.truncated_values if rl.bootstrap_truncation else None)
        if (imitating or rl.imitation_coef > 0) and rollout.oracle_actions is not None:
            out.update(a3c.imitation_loss(logits, rollout.oracle_actions))
            if imitating:  # the imitation stage: clone the oracle; the critic (alone) learns the returns it gets
                out["loss"] = out["imitation_loss"] + rl.value_coef * out["value_loss"]
            else:
                out["loss"] = out["loss"] + rl.imitation_coef * out["imitation_loss"]
        if inner:
            out["interaction_loss"] = torch.tensor(sum(inner) / len(inner))
        return out

    def _updates_done(self) -> int:
        return int(self.trainer.global_step) if self._trainer is not None else 0

    def _imitating(self, rollout: Rollout) -> bool:
        """Whether this update is in the imitation stage (and the env gave the oracle's actions)."""
        return self.imitation_beta(self._updates_done()) is not None and rollout.oracle_actions is not None

    def imitation_beta(self, update: int) -> float | None:
        """DAgger's beta at ``update`` (linear from ``imitation_beta_start`` to 0), None after the stage."""
        rl = self.cfg.rl
        if update >= rl.imitation_updates:
            return None
        return rl.imitation_beta_start * (1.0 - update / rl.imitation_updates)

    def max_start_steps(self, update: int) -> int | None:
        """The start-distance curriculum's cap at ``update`` (linear from ``rl.curriculum_start_steps`` to
        ``rl.curriculum_end_steps``), None without a curriculum or after it."""
        rl = self.cfg.rl
        if rl.curriculum_start_steps <= 0 or update >= rl.curriculum_updates:
            return None
        span = rl.curriculum_end_steps - rl.curriculum_start_steps
        return int(rl.curriculum_start_steps + span * update // max(1, rl.curriculum_updates - 1))

    def _world(self) -> int:
        return int(self.trainer.world_size) if self._trainer is not None else 1

    def share(self, rollout: Rollout | None) -> tuple[int, list[EpisodeStats]] | None:
        """(env steps, finished episodes) of this update's rollouts on every rank, in rank order; None where a
        rank has no rollout (its collection was stopped by a preemption signal), when every rank skips the update.

        With several ranks this is a collective (``all_gather_object``) at the same point of every update, before
        the backward pass whose gradients DDP all-reduces: a rank without a rollout cannot join that all-reduce.
        """
        mine = None if rollout is None else (rollout.env_steps, [e.to_stored() for e in rollout.episodes])
        if self._world() == 1:
            return None if rollout is None else (rollout.env_steps, list(rollout.episodes))
        import torch.distributed as dist

        everyone: list[Any] = [None] * self._world()
        dist.all_gather_object(everyone, mine)
        if any(part is None for part in everyone):
            return None
        return (sum(steps for steps, _ in everyone),
                [EpisodeStats.from_stored(e) for _, episodes in everyone for e in episodes])

    def training_step(self, dataloader_iter):
        try:
            rollout, _, _ = next(dataloader_iter)
        except StopIteration:  # this rank's collection was stopped (request_stop)
            rollout = None
        shared = self.share(rollout)
        if shared is None:  # every rank skips this update and stops: the last completed one is checkpointed
            self.request_stop()
            self.trainer.should_stop = True
            return None
        assert rollout is not None  # share() returns None for a missing rollout
        opt = self.optimizers()
        passes = self.cfg.rl.imitation_epochs if self._imitating(rollout) else 1
        for p in range(passes):
            out = self.rollout_loss(rollout)
            opt.zero_grad()
            self.manual_backward(out["loss"])
            self.clip_gradients(opt, gradient_clip_val=self.cfg.rl.max_grad_norm, gradient_clip_algorithm="norm")
            if p < passes - 1:  # the wrapped optimizer's step: Lightning's global_step counts rollouts (updates)
                opt.optimizer.step()
            else:
                opt.step()
        if self._dataset is not None:
            if self._dataset.collector is not None:  # the next rollouts' share of oracle actions, start cap
                self._dataset.collector.expert_prob = self.imitation_beta(self._updates_done() + 1) or 0.0
                self._dataset.collector.max_start_steps = self.max_start_steps(self._updates_done() + 1)
            self._dataset.publish(self.model)
        steps, episodes = shared  # every rank's: the counters, the rolling SR and the logged rate are the run's
        self.env_steps += steps
        self.episodes.extend(episodes)
        self.rank_env_steps += rollout.env_steps
        self.rank_episodes += len(rollout.episodes)
        for part in (rollout.actions, rollout.rewards, rollout.dones):
            self.rollouts_digest.update(part.numpy().tobytes())
        now = time.perf_counter()
        update_s = None  # wall time since the previous update ended (none for an invocation's first)
        if self._t_last is not None:  # env steps/s over the whole update (collection + learning), smoothed
            update_s = now - self._t_last
            sps = steps / max(update_s, 1e-9)
            self._sps = sps if self._sps is None else 0.8 * self._sps + 0.2 * sps
        self._t_last = now
        logs = {"env_steps": float(self.env_steps)}
        every = self.cfg.trainer.log_every_n_steps
        logs["sps"] = float(self._sps or 0.0)
        logs["sr"] = self.episodes.success_rate()
        self.log_dict(logs, prog_bar=True, on_step=True, logger=False, sync_dist=False, batch_size=1)
        if self.trainer.global_step % every == 0:
            metrics = {f"train/{k}": float(v.detach()) for k, v in out.items()}
            metrics.update({"train/rolling_success_rate": self.episodes.success_rate(),
                            "train/rolling_spl": self.episodes.spl(),
                            "train/rolling_episode_length": self.episodes.mean_length(),
                            "train/episodes": float(self.episodes.total), "train/env_steps_per_s": logs["sps"],
                            "train/rolling_episodes": float(self.episodes.count()),
                            "train/rolling_policy_episodes": float(self.episodes.policy_count()),
                            "train/env_steps": float(self.env_steps)})
            if update_s is not None:  # unsmoothed, for `mvfm bench ddp`
                metrics["train/update_s"] = update_s
            metrics.update({f"train/{k}": float(v) for k, v in rollout.stats.items()})
            policy_sr, policy_spl = self.episodes.policy_success_rate(), self.episodes.policy_spl()
            if policy_sr is not None:  # the episodes the oracle did not steer (DAgger), i.e. the policy's own skill
                metrics["train/rolling_policy_success_rate"] = policy_sr
            if policy_spl is not None:
                metrics["train/rolling_policy_spl"] = policy_spl
            inner = self.episodes.inner_steps()
            if inner is not None:  # meta-SGD: how often episodes adapt (a3c's schedule)
                metrics["train/rolling_inner_steps"] = inner
                metrics["train/rolling_unadapted_share"] = float(self.episodes.unadapted_share() or 0.0)
            metrics["train/imitation_beta"] = float(self.imitation_beta(self._updates_done() - 1) or 0.0)
            if self.cfg.rl.curriculum_start_steps > 0:  # 0 once the curriculum is over (no cap)
                metrics["train/curriculum_max_start_steps"] = float(self.max_start_steps(self._updates_done() - 1)
                                                                    or 0)
            self.log_dict(metrics, on_step=True, prog_bar=False, logger=True, sync_dist=False, batch_size=1)
        return out["loss"].detach()

    # -- checkpoints ---------------------------------------------------------------------------------
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        from mvfm.perception.head import heads_in

        heads = {name: head.hparams() for name, head in heads_in(self.model.heads).items()}
        table = self.model.target_table
        checkpoint["mvfm"] = {
            "format": CHECKPOINT_FORMAT,
            "format_version": 1,
            "config": to_dict(self.cfg),
            "env": self.env_info.to_dict(),
            "head_hparams": heads,
            "target_shape": None if table is None else list(table.shape),
            "scene_graph": scene_graph_of(self.model),
            "env_steps": self.env_steps,
            "stage": "imitation" if self.imitation_beta(self._updates_done()) is not None else "rl",
            "imitation_beta": self.imitation_beta(self._updates_done()),
            "episodes_total": self.episodes.total,
            "episodes_recent": [e.to_stored() for e in self.episodes.episodes],
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        info = checkpoint.get("mvfm", {})
        self.env_steps = int(info.get("env_steps", 0))
        self.episodes.episodes.extend(EpisodeStats.from_stored(e) for e in info.get("episodes_recent", []))
        self.episodes.total = int(info.get("episodes_total", 0))
