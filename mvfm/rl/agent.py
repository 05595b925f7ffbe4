"""A trained MVFM policy as an evaluation agent: ``load_agent(checkpoint) -> Agent`` with reset/act.

The agent runs the same step as training (``mvfm.rl.a3c.step``) on one env: LSTM state and meta-adaptation are
reset to theta at every episode start, and the inner meta-SGD steps (every k steps of the episode, first order:
only the values of theta' are needed) run while it acts. How an action is chosen from the policy is
``action_choice`` (:data:`mvfm.rl.action_choice.ACTION_CHOICES`): sampled (as A3C and SAVN evaluate, the default),
the most probable one, or sampled with Done said only when it is the most probable action.
"""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mvfm.envs.contract import ACTIONS, DONE
from mvfm.rl import a3c
from mvfm.rl.action_choice import check_action_choice
from mvfm.rl.build import EnvInfo
from mvfm.rl.config import FitConfig, from_dict

if TYPE_CHECKING:
    from mvfm.rl.features import FeatureTable

AGENT_ENV_OPTIONS = ("ground_truth_frames",)
"""Env options that change what the policy observes: evaluation builds its env with the agent's values."""


class MVFMAgent:
    """Evaluation wrapper of a trained :class:`mvfm.rl.model.MVFMModel` (``name``, ``reset``, ``act``)."""

    modalities: tuple[str, ...] = ("rgb",)
    env_steps: int
    """Env steps the policy was trained for (set by :func:`load_agent` from the checkpoint)."""
    global_step: int
    """Updates the policy was trained for (set by :func:`load_agent`)."""

    def __init__(self, model, config: FitConfig, env: EnvInfo, name: str = "mvfm", greedy: bool = False,
                 seed: int = 0, device: str = "cpu", action_choice: str | None = None) -> None:
        """``greedy=True`` is ``action_choice="greedy"``; ``action_choice`` (:data:`~mvfm.rl.action_choice.ACTION_CHOICES`) overrides it."""
        self.model = model.eval()
        self.config = config
        self.env = env
        self.name = name
        self.action_choice = check_action_choice(action_choice or ("greedy" if greedy else "sample"))
        if self.action_choice == "confident-done" and env.num_actions != len(ACTIONS):
            raise ValueError(f"action choice confident-done needs the navigation actions ({', '.join(ACTIONS)}, Done "
                             f"is action {DONE}); this policy has {env.num_actions}: use sample or greedy")
        self.greedy = self.action_choice == "greedy"
        self.device = torch.device(device)
        self.meta: a3c.MetaSettings | None = None
        if config.rl.meta:
            self.meta = a3c.MetaSettings(config.rl.meta_every_steps, config.rl.meta_lr, tuple(config.rl.meta_adapt),
                                         first_order=True)
        self.frame_size_px = int(env.frame_hw[0])
        self.env_config = config.env
        # env keywords the policy's inputs depend on (an evaluation env must be built with them)
        self.env_options = {k: v for k, v in config.env.options.items() if k in AGENT_ENV_OPTIONS}
        self._generator = torch.Generator().manual_seed(seed)
        self._seed = seed
        self.state: a3c.RecurrentState | None = None
        self.feature_table: FeatureTable | None = None
        self.table_steps = 0
        """Steps whose frozen features came from a feature table (the rest were computed from the frame)."""
        self._episode_parts: tuple | None = None
        from mvfm.rl.features import FrozenEngine

        # the engine of the frames computed here (not looked up): a policy whose backbone or trunks trained with it
        # has no frozen stack to hand to an engine
        self.frozen_engine = FrozenEngine(config.model.frozen_engine if model.frozen_is_constant else "eager",
                                          device=device)
        if "target_f_im" in model.episode_inputs:  # TDRL: the evaluation env must render the target image
            self.modalities = ("rgb", "target_rgb")

    def use_feature_tables(self, disk_dir: str | None, max_megabytes: float = 4096) -> None:
        """Offline-graph envs (``info["frame_table"]``): look the frozen features up in whole-scene tables, as in
        training (filled once per scene, or loaded from ``disk_dir`` where a run already filled them), instead of
        running the backbone and head trunks every step. The actions are those of the computed features up to
        float16 rounding of the stored features (training saw the same rounding); the tables are filled on the
        checkpoint's ``model.frozen_engine``, as are the frames computed here. ``disk_dir`` is bounded by the
        checkpoint's ``rl.feature_table_dir_mb``, so that an evaluation keeps the tables its run, and the other runs
        sharing the folder, rely on."""
        if not self.model.frozen_is_constant:
            return
        from mvfm.rl.features import FeatureTable

        self.feature_table = FeatureTable(self.model, max_megabytes, device=self.device, disk_dir=disk_dir,
                                          disk_megabytes=self.config.rl.feature_table_dir_mb,
                                          engine=self.config.model.frozen_engine)
        self.frozen_engine.record_dir = self.feature_table.engine.record_dir

    def reset(self, obs: dict[str, Any] | np.ndarray, info: dict[str, Any]) -> None:
        """New episode: zero LSTM state, no previous action, adaptation back to theta.

        The sampling generator is reseeded from the seed and the episode's identity, so an episode gets the
        same actions whatever subset, order or worker it is evaluated in.
        """
        pose = info.get("pose") or {}
        identity = repr((info.get("scene_id"), info.get("target_name"), sorted(pose.items())))
        self._generator = torch.Generator().manual_seed(self._seed * 1_000_003 + zlib.crc32(identity.encode("utf-8")))
        self.state = a3c.initial_state(self.model, 1, self.meta, self.device)
        self._episode_parts = None
        if self.meta is not None:
            self.state = self.state.detached(requires_grad=True)

    @property
    def inner_steps(self) -> int | None:
        """Inner meta-SGD steps taken in the current episode (None without meta-learning)."""
        if self.meta is None or self.state is None:
            return None
        return int(self.state.counted()[0])

    def act(self, obs: dict[str, Any] | np.ndarray, info: dict[str, Any]) -> int:
        """The next action index for one observation (runs the inner meta-SGD steps when due)."""
        if self.state is None:
            self.reset(obs, info)
        assert self.state is not None  # reset() sets it
        rgb = obs["rgb"] if isinstance(obs, dict) else obs
        rgb_t = torch.as_tensor(np.ascontiguousarray(rgb), device=self.device)[None]
        target = None
        if isinstance(obs, dict) and "target" in obs and self.model.target_table is not None:
            target = torch.as_tensor(np.asarray(obs["target"]), dtype=torch.long, device=self.device).reshape(1)
        with torch.no_grad():
            parts = self._frozen(rgb_t, info)
            if self.model.episode_inputs:
                parts = parts + self._episode(obs, info)
            joint = self.model.embed(parts)
        ctx = torch.enable_grad if self.meta is not None else torch.no_grad
        with ctx():
            logits, _, state, _ = a3c.step(self.model, joint, self.model.target_vectors(target), self.state,
                                           self.meta, create_graph=False, collecting=True)
        action = self._choose(logits.detach())
        self.state = a3c.reset_done(self.model, state, torch.tensor([action]), torch.tensor([False]), self.meta,
                                    collecting=True)
        if self.meta is not None:  # keep the graph to one window: cut it at every inner step
            self.state = self.state.detached(requires_grad=True) if state.tick % self.meta.every_steps == 0 \
                else self.state
        return action

    def _choose(self, logits: torch.Tensor) -> int:
        """The action of :attr:`action_choice` from one step's logits ``(1, A)``."""
        if self.action_choice == "greedy":
            return int(logits.argmax(-1))
        probs = torch.softmax(logits, -1)
        if self.action_choice == "confident-done":
            if int(logits.argmax(-1)) == DONE:
                return DONE
            probs = probs.clone()
            probs[..., DONE] = 0.0  # torch.multinomial draws in proportion to the rest (no renormalising needed)
        return int(torch.multinomial(probs, 1, generator=self._generator))

    def _episode(self, obs, info: dict[str, Any]) -> tuple:
        """The episode inputs (the target image's features, the scene), computed once per episode."""
        if self._episode_parts is None:
            target_parts = None
            if "target_f_im" in self.model.episode_inputs:
                target = obs.get("target_rgb") if isinstance(obs, dict) else None
                rows = {"frame_table": (info or {}).get("frame_table"),
                        "frame_index": int((info or {}).get("target_frame_index", -1))}  # the same table as frames
                rgb = None if target is None else torch.as_tensor(np.ascontiguousarray(target), device=self.device)[None]
                target_parts = self._frozen(rgb, rows, step=False)
            self._episode_parts = self.model.episode_features(target_parts, [str(info.get("scene_id") or "")])
        return self._episode_parts

    def _frozen(self, rgb: torch.Tensor | None, info: dict[str, Any], step: bool = True) -> tuple[torch.Tensor, ...]:
        """Frozen features of a frame: from the feature table (row ``frame_index`` of ``frame_table``) when there
        is one, else computed from ``rgb``; ``step``: it is the step's own frame (counted in ``table_steps``)."""
        table = self.feature_table
        path, index = (info or {}).get("frame_table"), int((info or {}).get("frame_index", -1))
        if table is not None and path and index >= 0 and table.fits(path):
            self.table_steps += int(step)
            return tuple(p.to(self.device) for p in table.lookup([path], np.array([index])))
        if rgb is None:
            raise ValueError(f"{self.name} reads the target image: the env must observe 'target_rgb' (the evaluator "
                             "asks for the agent's modalities) or report target_frame_index with feature tables")
        return self.frozen_engine.features(self.model, rgb)


def load_agent(checkpoint_path: str, device: str = "cpu", greedy: bool = False, seed: int = 0,
               feature_table_dir: str | None = None, feature_tables: bool = False,
               action_choice: str | None = None) -> MVFMAgent:
    """Rebuild the agent stored in an ``mvfm rl fit`` checkpoint (no pretrained files or GloVe needed). Its name
    ends in ``-<action_choice>`` unless it samples (``greedy=True`` is ``action_choice="greedy"``).

    ``feature_tables``: look frozen features up in whole-scene tables in offline-graph envs
    (:meth:`MVFMAgent.use_feature_tables`, persisted in ``feature_table_dir``)."""
    from mvfm.rl.lightning import CHECKPOINT_FORMAT
    from mvfm.rl.model import MVFMModel  # noqa: F401  (imported for the error below to name it)
    from mvfm.safe_load import load_checkpoint

    path = Path(checkpoint_path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist (`mvfm rl fit` writes <run>/checkpoints/*.ckpt)")
    ckpt = load_checkpoint(path)  # tensors and plain values only: nothing in it runs
    info = ckpt.get("mvfm") if isinstance(ckpt, dict) else None
    if not info or info.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not an `mvfm rl fit` checkpoint (no 'mvfm' entry of format {CHECKPOINT_FORMAT})")
    from mvfm.rl.build import build_model

    cfg = from_dict(info["config"])
    env = EnvInfo.from_dict(info["env"])
    shape = info.get("target_shape")
    table = torch.zeros(*shape) if shape else None
    model = build_model(cfg, env, head_hparams=info["head_hparams"], target_table=table, warn_random=False,
                        scene_graph=info.get("scene_graph"))
    state = {k[len("model."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("model.")}
    model.load_state_dict(state)
    model.to(device)
    heads = "+".join(cfg.heads.names) or "none"
    name = f"{cfg.model.arch}[{heads}{'+meta' if cfg.rl.meta else ''}]@{ckpt.get('global_step', 0)}"  # mvfm[...]
    choice = check_action_choice(action_choice or ("greedy" if greedy else "sample"))
    if choice != "sample":
        name += f"-{choice}"
    agent = MVFMAgent(model, cfg, env, name=name, seed=seed, device=device, action_choice=choice)
    agent.env_steps = int(info.get("env_steps", 0))
    agent.global_step = int(ckpt.get("global_step", 0))
    if feature_tables:
        agent.use_feature_tables(feature_table_dir)
    return agent
