"""The paper's qualitative figures from checkpoints, on one evaluation episode.

- :func:`trajectories_png` (paper Fig. 4): several agents on the same episode, their paths on one top-down map.
- :func:`frame_strip_png` (paper Fig. 5): the egocentric frames of one agent at chosen steps, each with what
  every perception head of the agent predicts on it (the heads' own :meth:`~mvfm.perception.head.Head.preview`).

Both play the episode through the evaluator's :func:`~mvfm.evaluation.runner.run_episode`, with the env the
evaluator would build for the agent (:func:`~mvfm.evaluation.runner.eval_env_factory`, the agent's frame size
and env options), so a figure shows the episode ``mvfm rl eval`` scores. A step ``t`` is the frame observed
before the ``t``-th action (``t = 0`` is the start frame); a path has one point per step plus the start.
Figures are drawn on a plain ``matplotlib.figure.Figure`` (no pyplot state), with fixed sizes in inches at
``FIGURE_DPI``, so the PNG's pixel size follows from the layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mvfm.evaluation.episodes import EvalEpisode

FIGURE_DPI = 100
"""Pixels per inch of the written PNGs."""
TOPDOWN_SIZE_IN = (9.0, 6.0)
"""Fig. 4: width and height of the figure (the map, and the legend on its right)."""
STRIP_CELL_IN = 2.0
"""Fig. 5: width and height of one picture of the strip."""
STRIP_TITLE_IN = 0.6
"""Fig. 5: height of the strip's title band."""
STRIP_LEGEND_IN = 0.7
"""Fig. 5: height of the band under the strip that holds the class legend (strips with a class-map row)."""
STRIP_COLORBAR_IN = 0.8
"""Fig. 5: width of the band right of the strip that holds the depth colour bar (strips with a depth row)."""
DEFAULT_STRIP_STEPS = 5
"""Fig. 5: steps shown when none are chosen (evenly spaced over the episode)."""
PATH_OFFSET_M = 0.04
"""Paths of different agents are drawn this far apart (they share the grid and would hide each other); the
returned paths are exact."""


@dataclass
class _Recorder:
    """The env as :func:`run_episode` sees it, keeping every info, action and (optionally) observed frame with the
    ground truth of its view (where the env has ``ground_truth()``, as ProcRoom)."""

    env: Any
    keep_frames: bool = False
    infos: list[dict[str, Any]] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    truths: list[dict[str, np.ndarray]] = field(default_factory=list)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.infos, self.actions, self.frames, self.truths = [info], [], [], []
        self._keep(obs)
        return obs, info

    def step(self, action: int):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.actions.append(int(action))
        self.infos.append(info)
        self._keep(obs)
        return obs, reward, terminated, truncated, info

    def _keep(self, obs: Any) -> None:
        if self.keep_frames:
            self.frames.append(np.array(obs["rgb"] if isinstance(obs, dict) else obs))
            truth = getattr(getattr(self.env, "unwrapped", self.env), "ground_truth", None)
            self.truths.append(truth() if callable(truth) else {})

    def __getattr__(self, name: str) -> Any:  # oracle_action, scene, unwrapped, ...
        return getattr(self.env, name)


@dataclass
class _Play:
    agent: Any
    env: Any
    result: Any
    record: _Recorder

    @property
    def said_done(self) -> bool:
        from mvfm.envs.contract import DONE

        return bool(self.record.actions) and self.record.actions[-1] == DONE

    def path(self) -> list[list[float]]:
        try:
            return [[float(i["pose"]["x_m"]), float(i["pose"]["z_m"])] for i in self.record.infos]
        except KeyError as exc:
            raise KeyError(f"the env's info has no pose ({exc}); trajectories need info['pose'] with x_m and z_m, "
                           "as ProcRoom reports it (mvfm/envs/contract.py)") from None


def _agent_and_env(checkpoint: str | None, label: str, env_name: str, max_steps: int, seed: int):
    """The agent of ``checkpoint`` (or the reference agent ``label``) and the env the evaluator gives it."""
    from mvfm.evaluation.agents import REFERENCE_AGENTS, REFERENCE_FRAME_SIZE_PX, make_reference_agent
    from mvfm.evaluation.runner import eval_env_factory

    if checkpoint is None:
        if label not in REFERENCE_AGENTS:
            raise ValueError(f"agent {label!r} has no checkpoint; only the reference agents "
                             f"({', '.join(REFERENCE_AGENTS)}) run without one")
        env = eval_env_factory(env_name, split="test", max_steps=max_steps, frame_size_px=REFERENCE_FRAME_SIZE_PX,
                               modalities=None)()
        return make_reference_agent(label, env, seed=seed), env
    from mvfm.rl.agent import load_agent

    agent = load_agent(checkpoint, seed=seed)
    env = eval_env_factory(env_name, split="test", max_steps=max_steps,
                           frame_size_px=getattr(agent, "frame_size_px", None),
                           modalities=getattr(agent, "modalities", None),
                           options=getattr(agent, "env_options", None) or None)()
    return agent, env


def _play(checkpoint: str | None, label: str, episode: EvalEpisode, env_name: str, max_steps: int, seed: int,
          keep_frames: bool = False) -> _Play:
    from mvfm.evaluation.runner import run_episode

    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    agent, env = _agent_and_env(checkpoint, label, env_name, max_steps, seed)
    record = _Recorder(env, keep_frames)
    result = run_episode(record, agent, episode, max_steps)
    return _Play(agent, env, result, record)


def _save(fig, out_path: str) -> tuple[int, int]:
    """Write atomically; the PNG's (width, height) in pixels."""
    from mvfm.files import atomic_save

    atomic_save(out_path, lambda f: fig.savefig(f, format="png", dpi=FIGURE_DPI))
    width, height = fig.get_size_inches() * FIGURE_DPI
    return int(round(width)), int(round(height))


def trajectories_png(agents: list[tuple[str, str | None]], episode: EvalEpisode, out_path: str, env_name: str = "procroom",
                     max_steps: int = 100, seed: int = 0) -> dict:
    """Paper Fig. 4: every agent on the same episode, their paths on one top-down map of the room.

    Args:
        agents: (label, checkpoint path) pairs; ``("oracle", None)`` is the shortest-path oracle and
            ``("random", None)`` the random agent.
        episode: the episode (e.g. one of :func:`mvfm.evaluation.episodes.evaluation_episodes`); every agent's
            env is reset the same way.
        out_path: the PNG to write (``TOPDOWN_SIZE_IN`` at ``FIGURE_DPI``).
        env_name: a registered env with a top-down map (``env.scene``, as ProcRoom) and ``info["pose"]``.
        max_steps: the episode is cut after this many actions (no Done: a failure).
        seed: the agents' sampling seed.

    Returns:
        ``{label: {"success": bool, "steps": int, "path": [[x_m, z_m], ...]}}``: ``path`` starts at the start
        pose and has one point per step after it (``steps + 1`` points).

    The map marks the start (arrow: the heading), the target instances (stars), each agent's path in its own
    colour and where it ended: a filled circle for a successful Done, a cross for a Done that failed, a hollow
    square where the episode was cut at ``max_steps``.
    """
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from mvfm.envs.procroom.viz import draw_topdown

    labels = [label for label, _ in agents]
    if not agents:
        raise ValueError("give at least one (label, checkpoint) agent")
    if len(set(labels)) != len(labels):
        raise ValueError(f"agent labels must be unique, got {labels}")
    plays = {label: _play(ckpt, label, episode, env_name, max_steps, seed) for label, ckpt in agents}
    first = next(iter(plays.values()))
    scene = getattr(first.env.unwrapped if hasattr(first.env, "unwrapped") else first.env, "scene", None)
    if scene is None:
        raise TypeError(f"env {env_name!r} has no top-down map (env.scene); trajectories_png draws ProcRoom rooms")
    start = first.record.infos[0]
    pose = start["pose"]
    target = str(start.get("target_name", ""))

    fig = Figure(figsize=TOPDOWN_SIZE_IN)
    ax = fig.subplots()
    handles = draw_topdown(ax, scene, pose=(pose["x_m"], pose["z_m"], pose["rotation_deg"]), target=target or None,
                           agent_label="start", legend=False)  # the map's marks, then the agents
    targets = [((i.lo[0] + i.hi[0]) / 2, (i.lo[2] + i.hi[2]) / 2) for i in scene.instances if i.category == target]
    if targets:
        t = np.asarray(targets)
        ax.scatter(t[:, 0], t[:, 1], marker="*", s=260, color="#d62728", edgecolor="k", zorder=6)
        handles.append(Line2D([], [], color="#d62728", marker="*", markeredgecolor="k", ms=12, ls="",
                              label=f"target centre: {target}"))
    colors = [c["color"] for c in matplotlib.rcParams["axes.prop_cycle"]]
    out: dict[str, dict[str, Any]] = {}
    for k, (label, play) in enumerate(plays.items()):
        path = play.path()
        color = colors[k % len(colors)]
        drawn = np.asarray(path) + PATH_OFFSET_M * (k - (len(plays) - 1) / 2)
        ax.plot(drawn[:, 0], drawn[:, 1], color=color, lw=2, alpha=0.9, zorder=7)
        success = bool(play.result.success)
        if play.said_done:
            marker, fill, end = ("o", color, "success") if success else ("X", color, "Done, failed")
        else:
            marker, fill, end = "s", "none", f"no Done in {max_steps}"
        ax.scatter(drawn[-1, 0], drawn[-1, 1], marker=marker, s=140, facecolors=fill, edgecolors=color if fill ==
                   "none" else "k", linewidths=1.5, zorder=8)
        handles.append(Line2D([], [], color=color, lw=2, marker=marker, markerfacecolor=fill,
                              markeredgecolor=color if fill == "none" else "k", ms=9,
                              label=f"{label}: {end}, {play.result.steps} steps"))
        out[label] = {"success": success, "steps": int(play.result.steps), "path": path}
        play.env.close()
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0)
    ax.set_title(f"{start.get('scene_id', '')}: find the {target} (episode {episode.index})", fontsize=10)
    fig.tight_layout()
    _save(fig, out_path)
    return out


def _strip_steps(steps: list[int] | None, episode_steps: int) -> list[int]:
    if episode_steps < 1:
        raise ValueError("the episode has no step to show")
    if steps is None:
        count = min(DEFAULT_STRIP_STEPS, episode_steps)
        return sorted({int(s) for s in np.linspace(0, episode_steps - 1, count).round()})
    if not steps:
        raise ValueError("steps is empty: give the steps to show or None for evenly spaced ones")
    bad = [s for s in steps if not 0 <= int(s) < episode_steps]
    if bad:
        raise ValueError(f"steps {bad} are outside the episode, which has steps 0..{episode_steps - 1} "
                         f"({episode_steps} actions)")
    return [int(s) for s in steps]


def head_panels(backbone: Any, heads: Any, frame: np.ndarray, truth: dict[str, np.ndarray] | None = None
                ) -> dict[str, list[tuple[str, str, np.ndarray]]]:
    """Each head's pictures of one (H, W, 3) uint8 frame as ``(title, kind, picture)``, by head name: the
    head's :meth:`~mvfm.perception.head.Head.preview_panels` (kind ``mask``, ``depth`` or ``boxes``; a
    ground-truth panel first where ``truth`` holds what the head compares with), or for a head that only has
    ``preview``, its pictures with kind ``image``.

    Args:
        backbone: the feature extractor the heads were trained on (:class:`~mvfm.perception.backbone.Backbone`:
            ``normalize`` and ``forward``), e.g. ``agent.model.backbone`` or a pretraining run's backbone.pt.
        heads: name -> head (``agent.model.heads``); empty: ``{}``.
        frame: the frame.
        truth: the frame's ground truth (``semantic`` class ids, ``depth`` metres), or None.
    """
    import torch

    if not len(heads or {}):
        return {}
    params = [*backbone.parameters(), *(p for h in heads.values() for p in h.parameters())]
    device = params[0].device if params else torch.device("cpu")
    # a model with bf16 frozen weights (model.frozen_precision) keeps its trainable layers in fp32: autocast runs
    # the mixed layers as the policy's bf16 path does
    low = next((p.dtype for p in params if p.dtype in (torch.bfloat16, torch.float16)), None)
    rgb = torch.as_tensor(np.ascontiguousarray(frame), device=device)[None]
    out: dict[str, list[tuple[str, str, np.ndarray]]] = {}
    with torch.no_grad(), torch.autocast(device.type, dtype=low or torch.bfloat16, enabled=low is not None):
        f_im = backbone(backbone.normalize(rgb))
        for name, head in heads.items():
            head.eval()
            if hasattr(head, "preview_panels"):
                out[name] = head.preview_panels(f_im, frame, truth)
            else:
                out[name] = [(title, "image", picture) for title, picture in (head.preview(f_im, frame) or {}).items()]
    return out


def head_previews(backbone: Any, heads: Any, frame: np.ndarray, truth: dict[str, np.ndarray] | None = None
                  ) -> dict[str, dict[str, np.ndarray] | None]:
    """Each head's :meth:`~mvfm.perception.head.Head.preview` of one (H, W, 3) uint8 frame, by head name
    (:func:`head_panels` without the kinds; None for a head without pictures)."""
    return {name: {title: picture for title, _, picture in panels} or None
            for name, panels in head_panels(backbone, heads, frame, truth).items()}


def _strip_rows(head_names: list[str], panels: list[dict[str, list[tuple[str, str, np.ndarray]]]]
                ) -> list[tuple[str, str, int]]:
    """The strip's rows after the frame: ``(row name, head, index of the head's panel)``: per head a ground-truth
    row where a shown step has a ground-truth panel, then its prediction (the head's last panel)."""
    rows: list[tuple[str, str, int]] = []
    for name in head_names:
        truth = any(len(p.get(name, [])) > 1 and "ground truth" in p[name][0][0] for p in panels)
        if truth:
            rows.append((f"{name}: ground truth", name, 0))
        rows.append((name, name, -1))
    return rows


def _class_legend(fig, heads: Any, shown: list[tuple[str, str, np.ndarray]], height_in: float) -> None:
    """Under the strip: a patch per class that a shown class-map picture holds, in its colour, named."""
    from matplotlib.patches import Patch

    from mvfm.perception.preview import label_colors

    handles, seen = [], set()
    for name, kind, picture in shown:
        names = list(getattr(heads[name], "class_names", None) or [])
        if kind != "mask" or not names:
            continue
        colors = label_colors(names)
        present = {tuple(c) for c in np.unique(picture.reshape(-1, 3), axis=0)}
        for label, color in zip(names, colors):
            if tuple(color) in present and label not in seen:
                seen.add(label)
                handles.append(Patch(facecolor=color / 255.0, edgecolor="k", lw=0.5, label=label))
    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 8), fontsize=7, frameon=False,
                   bbox_to_anchor=(0.5, 0.02 / height_in), title="classes in the class maps", title_fontsize=7)


def frame_strip_png(checkpoint: str, episode: EvalEpisode, out_path: str, steps: list[int] | None = None,
                    env_name: str = "procroom", max_steps: int = 100, seed: int = 0) -> dict:
    """Paper Fig. 5: the agent's frames at chosen steps of an episode, each with its heads' predictions.

    One column per chosen step (titled with the step and the action taken there), one row for the observed
    frame and per perception head of the agent a row of its prediction (its
    :meth:`~mvfm.perception.head.Head.preview`; a head without one shows an empty panel), after a row of the
    ground truth it is compared with where the env gives it (ProcRoom's ``ground_truth()``: class ids and depth of
    the view; the seg and dep heads draw them). A strip with a class map gets a legend of the classes shown under
    it, one with a depth map a colour bar in metres on its right. A model without heads (A3C, SAVN) gets only the
    frame row.

    Args:
        checkpoint: an ``mvfm rl fit`` checkpoint.
        episode: the episode to play.
        out_path: the PNG to write: (columns x ``STRIP_CELL_IN``, + ``STRIP_COLORBAR_IN`` with a depth row) by
            (rows x ``STRIP_CELL_IN`` + ``STRIP_TITLE_IN``, + ``STRIP_LEGEND_IN`` with a class-map row) inches at
            ``FIGURE_DPI``.
        steps: steps to show (0 = the start frame, before the first action); None: ``DEFAULT_STRIP_STEPS``
            evenly spaced over the episode.
        env_name, max_steps, seed: as :func:`trajectories_png`.

    Returns:
        ``{"steps": [...], "actions": [action name at each shown step], "rows": ["rgb", *row names],
        "success": bool, "episode_steps": int, "size_px": [width, height]}``; a head's rows are
        ``"<head>: ground truth"`` (where there is one) and ``"<head>"``.
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    from mvfm.envs.contract import ACTIONS
    from mvfm.envs.procroom.viz import DEPTH_COLORMAP
    from mvfm.perception.preview import DEPTH_PICTURE_MAX_M

    play = _play(checkpoint, "agent", episode, env_name, max_steps, seed, keep_frames=True)
    play.env.close()
    shown = _strip_steps(steps, play.result.steps)
    names = tuple(getattr(play.env, "action_names", ACTIONS))
    actions = [names[play.record.actions[s]] for s in shown]
    model = getattr(play.agent, "model", None)
    head_names = list(getattr(model, "heads", None) or {})
    panels = [head_panels(model.backbone, model.heads, play.record.frames[s], play.record.truths[s] or None)
              if model is not None and head_names else {} for s in shown]  # head names come from the model
    head_rows = _strip_rows(head_names, panels)
    rows = ["rgb", *(r[0] for r in head_rows)]

    drawn: list[tuple[str, str, np.ndarray]] = []  # (head, kind, picture) of every picture drawn
    grid: list[list[tuple[str, str, np.ndarray] | None]] = []
    for _, head, index in head_rows:
        cells = []
        for c in range(len(shown)):
            mine = panels[c].get(head, [])
            if index == 0:
                cell = mine[0] if len(mine) > 1 and "ground truth" in mine[0][0] else None
            else:
                cell = mine[-1] if mine else None
            cells.append(cell)
            if cell is not None:
                drawn.append((head, cell[1], cell[2]))
        grid.append(cells)
    legend = any(kind == "mask" for _, kind, _ in drawn)
    colorbar = any(kind == "depth" for _, kind, _ in drawn)

    cols = len(shown)
    width_in = cols * STRIP_CELL_IN + (STRIP_COLORBAR_IN if colorbar else 0.0)
    height_in = len(rows) * STRIP_CELL_IN + STRIP_TITLE_IN + (STRIP_LEGEND_IN if legend else 0.0)
    fig = Figure(figsize=(width_in, height_in))
    axes = fig.subplots(len(rows), cols, squeeze=False)
    for c, s in enumerate(shown):
        axes[0, c].imshow(play.record.frames[s])
        axes[0, c].set_title(f"step {s}: {actions[c]}", fontsize=8)
    for r, ((_, head, _), cells) in enumerate(zip(head_rows, grid), start=1):
        title = f"{head}: no preview"
        for c, cell in enumerate(cells):
            if cell is not None:
                axes[r, c].imshow(cell[2])
                title = title if title != f"{head}: no preview" else cell[0]
        axes[r, 0].text(-0.08, 0.5, title, transform=axes[r, 0].transAxes, rotation=90, ha="right", va="center",
                        fontsize=8)
    axes[0, 0].text(-0.08, 0.5, "observed frame", transform=axes[0, 0].transAxes, rotation=90, ha="right",
                    va="center", fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    start = play.record.infos[0]
    verdict = "success" if play.result.success else "failure"
    fig.suptitle(f"{getattr(play.agent, 'name', 'agent')} - {start.get('scene_id', '')}, target "
                 f"{start.get('target_name', '')}: {verdict} in {play.result.steps} steps", fontsize=9,
                 y=1 - 0.06 / height_in, va="top")
    right = 1 - ((STRIP_COLORBAR_IN if colorbar else 0.0) + 0.05) / width_in
    bottom = ((STRIP_LEGEND_IN if legend else 0.0) + 0.05) / height_in
    fig.subplots_adjust(left=0.3 / width_in, right=right, bottom=bottom, wspace=0.05, hspace=0.14,
                        top=1 - STRIP_TITLE_IN / height_in)
    if colorbar:
        depth_axes = [axes[r, -1] for r, cells in enumerate(grid, start=1)
                      if any(cell is not None and cell[1] == "depth" for cell in cells)]
        low = min(ax.get_position().y0 for ax in depth_axes)
        high = max(ax.get_position().y1 for ax in depth_axes)
        cax = fig.add_axes((1 - (STRIP_COLORBAR_IN - 0.1) / width_in, low, 0.12 / width_in, high - low))
        bar = fig.colorbar(ScalarMappable(Normalize(0.0, DEPTH_PICTURE_MAX_M), cmap=DEPTH_COLORMAP), cax=cax)
        bar.set_label("depth (m)", fontsize=8)
        bar.ax.tick_params(labelsize=7)
    if legend and model is not None:  # a class map comes only from a model with heads
        _class_legend(fig, model.heads, drawn, height_in)
    size = _save(fig, out_path)
    return {"steps": shown, "actions": actions, "rows": rows, "success": bool(play.result.success),
            "episode_steps": int(play.result.steps), "size_px": list(size)}
