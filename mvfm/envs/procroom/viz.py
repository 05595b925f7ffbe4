"""Pictures of ProcRoom: a sheet of every modality with a legend, top-down maps, and oracle walks as video."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from mvfm.envs.procroom.catalog import CLASS_NAMES

DEPTH_COLORMAP = "magma_r"
"""The one colour map of depth in every picture mvfm draws (near bright, far dark): sheets, previews, Fig. 5,
pretraining's --show."""


def class_palette(n: int = len(CLASS_NAMES)) -> np.ndarray:
    """A fixed, distinguishable RGB colour per class id (uint8, (n, 3))."""
    rng = np.random.default_rng(7)
    pal = rng.integers(40, 255, (n, 3)).astype(np.uint8)
    pal[0] = 0
    return pal


def colorize_depth(depth: np.ndarray, max_m: float | None = None) -> np.ndarray:
    import matplotlib

    vmax = max_m or float(np.percentile(depth, 99)) or 1.0
    return (matplotlib.colormaps[DEPTH_COLORMAP](np.clip(depth / vmax, 0, 1))[..., :3] * 255).astype(np.uint8)


def colorize_instances(instance: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(3)
    pal = rng.integers(30, 255, (int(instance.max()) + 1, 3)).astype(np.uint8)
    pal[0] = 0
    return pal[instance]


TARGET_COLOR, STATIC_COLOR, MOVABLE_COLOR = "#d62728", "#8c6d31", "#1f77b4"
GRID_COLOR, PATH_COLOR, AGENT_COLOR = "#7fbf7f", "#ff7f0e", "#9467bd"


def draw_topdown(ax, scene, pose=None, path: Sequence[tuple[float, float]] | None = None, target: str | None = None,
                 agent_label: str = "agent", legend: bool = True) -> list:
    """Draw the room outline, reachable grid, objects (labelled), target, path and agent on a matplotlib axis, with
    a legend of what each mark is (``legend=False``: only return its handles, for a figure that draws its own)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import FancyArrow, Patch, Rectangle

    from mvfm.envs.procroom.floorplan import GRID_M

    plan = scene.plan
    for (ax0, az0), (bx, bz), _ in plan.wall_segments():
        ax.plot([ax0, bx], [az0, bz], color="k", lw=2)
    pos = scene.positions_m
    ax.scatter(pos[:, 0], pos[:, 1], s=3, color=GRID_COLOR, label="reachable", zorder=1)
    for inst in scene.instances:
        if inst.category in ("floor", "wall", "ceiling"):
            continue
        is_target = target is not None and inst.category == target
        color = TARGET_COLOR if is_target else (STATIC_COLOR if inst.static else MOVABLE_COLOR)
        ax.add_patch(Rectangle((inst.lo[0], inst.lo[2]), inst.hi[0] - inst.lo[0], inst.hi[2] - inst.lo[2],
                               fc=color, ec="k", alpha=0.55 if inst.static else 0.9, lw=0.5, zorder=2))
        ax.text((inst.lo[0] + inst.hi[0]) / 2, (inst.lo[2] + inst.hi[2]) / 2, inst.category, fontsize=5,
                ha="center", va="center", zorder=4)
    if path:
        p = np.asarray(path)
        ax.plot(p[:, 0], p[:, 1], color=PATH_COLOR, lw=1.5, zorder=3, label="path")
    if pose is not None:
        x, z, rot = pose[0], pose[1], np.deg2rad(pose[2])
        ax.add_patch(FancyArrow(x, z, 0.3 * np.sin(rot), 0.3 * np.cos(rot), width=0.06, color=AGENT_COLOR, zorder=5))
    handles = [Line2D([], [], color=GRID_COLOR, marker=".", ls="", label=f"reachable positions ({GRID_M:g} m grid)"),
               Patch(fc=STATIC_COLOR, ec="k", alpha=0.55, label="furniture"),
               Patch(fc=MOVABLE_COLOR, ec="k", alpha=0.9, label="object")]
    if target is not None:
        handles.append(Patch(fc=TARGET_COLOR, ec="k", label=f"target: {target}"))
    if path:
        handles.append(Line2D([], [], color=PATH_COLOR, lw=1.5, label="path"))
    if pose is not None:
        handles.append(Line2D([], [], color=AGENT_COLOR, marker=">", ls="", label=f"{agent_label} (arrow: heading)"))
    if legend:
        ax.legend(handles=handles, fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0), borderaxespad=0)
    ax.set_aspect("equal")
    ax.set_xlim(-0.2, plan.width_m + 0.2)
    ax.set_ylim(-0.2, plan.depth_m + 0.2)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    return handles


def render_sheet(env, out_path: str) -> str:
    """Write a PNG with RGB, depth, semantic (with legend), instances and the top-down map of the current state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    frame = env.render_state(env.scene, env.graph, env.state, ("rgb", "depth", "semantic", "instance"))
    pal = class_palette()
    fig, axes = plt.subplots(1, 5, figsize=(22, 4.8))
    axes[0].imshow(frame["rgb"])
    axes[0].set_title(f"RGB  {env.scene.key}")
    im = axes[1].imshow(frame["depth"], cmap=DEPTH_COLORMAP)
    fig.colorbar(im, ax=axes[1], fraction=0.046, label="depth (m)")
    axes[1].set_title("depth")
    axes[2].imshow(pal[frame["semantic"]])
    present = np.unique(frame["semantic"])
    axes[2].legend(handles=[Patch(color=pal[c] / 255, label=CLASS_NAMES[c]) for c in present], fontsize=6,
                   loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axes[2].set_title("semantic")
    axes[3].imshow(colorize_instances(frame["instance"]))
    axes[3].set_title(f"instances ({len(np.unique(frame['instance']))})")
    for a in axes[:4]:
        a.axis("off")
    draw_topdown(axes[4], env.scene, env.graph.pose(env.state), target=env.episode.target)
    axes[4].set_title(f"top-down, target: {env.episode.target}")
    fig.tight_layout()
    os.makedirs(os.path.dirname(out_path) or ".", exist_ok=True)
    fig.savefig(out_path, dpi=110, bbox_inches="tight")  # the map's legend sits right of it
    plt.close(fig)
    return out_path


def write_video(frames: Sequence[np.ndarray], path: str, fps: int = 5) -> str:
    """Write RGB frames as an H.264 mp4 (yuv420p, which browsers play) through imageio-ffmpeg's ffmpeg, written
    atomically; frames of an odd size are padded by one black row or column. Without imageio-ffmpeg: OpenCV's
    MPEG-4 Part 2 (mp4v), with a one-line warning."""
    if not frames:
        raise ValueError(f"no frame to write to {path}")
    try:
        import imageio_ffmpeg
    except ImportError:
        import warnings

        warnings.warn(f"imageio-ffmpeg is not installed: {path} is MPEG-4 Part 2, which browsers do not play; "
                      "`pip install imageio-ffmpeg` writes H.264", RuntimeWarning, stacklevel=2)
        return _write_mp4v(frames, path, fps)
    import tempfile

    h, w = frames[0].shape[:2]
    even_h, even_w = h + h % 2, w + w % 2  # yuv420p halves both sizes
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp.mp4", dir=folder)
    mask = os.umask(0)
    os.umask(mask)
    os.fchmod(fd, 0o666 & ~mask)  # as a plain open() would (mkstemp's 0600 hides it from other users)
    os.close(fd)
    try:
        writer = imageio_ffmpeg.write_frames(tmp, (even_w, even_h), fps=fps, codec="libx264", pix_fmt_in="rgb24",
                                             pix_fmt_out="yuv420p", macro_block_size=2, ffmpeg_log_level="error",
                                             output_params=["-movflags", "+faststart"])
        writer.send(None)  # start ffmpeg
        for f in frames:
            padded = np.zeros((even_h, even_w, 3), np.uint8)
            padded[:h, :w] = f[..., :3]
            writer.send(padded)
        writer.close()
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _write_mp4v(frames: Sequence[np.ndarray], path: str, fps: int) -> str:
    """OpenCV's mp4v writer (MPEG-4 Part 2): :func:`write_video` without imageio-ffmpeg."""
    import cv2

    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(path, cv2.VideoWriter.fourcc(*"mp4v"), fps, (w, h))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV could not open a video writer for {path}")
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def captioned(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` (H, W, 3 uint8) with a black band under it that holds ``text`` in white (a walk's step and
    action), its height and letters scaled to the frame's width."""
    import cv2

    h, w = frame.shape[:2]
    band = max(12, round(w / 14))
    out = np.zeros((h + band, w, 3), np.uint8)
    out[:h] = frame
    scale = band / 30
    cv2.putText(out, text, (max(2, band // 6), h + round(band * 0.72)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                (255, 255, 255), max(1, round(scale * 1.5)), cv2.LINE_AA)
    return out


def walk_oracle(env, out_dir: str, fps: int = 5) -> dict:
    """Follow the oracle from the current state; save each frame captioned with its step and the action taken
    next (``step 3 -> MoveAhead``; the last: ``step N: end``), an mp4 of them, and the top-down map with the path."""
    import cv2
    import matplotlib

    from mvfm.envs.contract import ACTIONS

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    frames, path = [env.render_state(env.scene, env.graph, env.state, ("rgb",))["rgb"]], [env.graph.pose(env.state)[:2]]
    info = {}
    actions: list[str] = []
    names = tuple(getattr(env, "action_names", ACTIONS))
    while True:
        action = env.oracle_action()
        actions.append(names[int(action)])
        obs, _, term, trunc, info = env.step(action)
        frames.append(obs["rgb"])
        path.append((info["pose"]["x_m"], info["pose"]["z_m"]))
        if term or trunc:
            break
    frames = [captioned(f, f"step {i} -> {actions[i]}" if i < len(actions) else f"step {i}: end")
              for i, f in enumerate(frames)]
    for i, f in enumerate(frames):
        cv2.imwrite(os.path.join(out_dir, f"frame_{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    video = write_video(frames, os.path.join(out_dir, "walk.mp4"), fps)
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_topdown(ax, env.scene, env.graph.pose(env.state), path=path, target=env.episode.target)
    ax.set_title(f"{env.scene.key}: oracle to {env.episode.target} ({len(frames) - 1} actions)")
    topdown = os.path.join(out_dir, "topdown.png")
    fig.savefig(topdown, dpi=120, bbox_inches="tight")  # the legend sits right of the map
    plt.close(fig)
    return {"frames": len(frames), "actions": actions, "video": video, "topdown": topdown, "success": info.get("success"),
            "path_length_m": info.get("path_length_m"), "optimal_path_length_m": info.get("optimal_path_length_m")}
