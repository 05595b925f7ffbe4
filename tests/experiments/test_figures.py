"""Paper Fig. 4 and Fig. 5 from real (tiny) checkpoints on a fixed ProcRoom episode."""

from __future__ import annotations

import matplotlib.image
import pytest

from mvfm.experiments import figures


def _png_size(path) -> tuple[int, int]:
    height, width = matplotlib.image.imread(str(path)).shape[:2]
    return width, height


def test_trajectories_of_an_agent_and_the_oracle_on_one_episode(tiny_checkpoints, room_episodes, tmp_path):
    episode = room_episodes[0]
    stored = episode.options["episode"]
    out = tmp_path / "fig4.png"
    result = figures.trajectories_png([("D", tiny_checkpoints["det,seg,dep"]), ("oracle", None)], episode,
                                      str(out), max_steps=30)
    assert set(result) == {"D", "oracle"}
    width_in, height_in = figures.TOPDOWN_SIZE_IN
    assert _png_size(out) == (width_in * figures.FIGURE_DPI, height_in * figures.FIGURE_DPI)
    for label, run in result.items():
        assert run["path"][0] == [stored.x_m, stored.z_m], label  # the same reset for every agent
        assert len(run["path"]) == run["steps"] + 1, label  # the start, then one point per step
        assert 1 <= run["steps"] <= 30
    oracle = result["oracle"]
    assert oracle["success"] and oracle["steps"] == stored.optimal_steps + 1  # the shortest path, then Done
    # the oracle walks the shortest path: its last point is the success state it said Done at, reached by the
    # path it walked (each point one grid move or a turn from the one before)
    moves = [((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5 for a, b in zip(oracle["path"], oracle["path"][1:])]
    assert all(m < 0.36 for m in moves)
    assert sum(moves) == pytest.approx(stored.optimal_path_length_m, abs=1e-6)


def test_trajectories_refuse_duplicate_labels_and_missing_checkpoints(room_episodes, tmp_path):
    with pytest.raises(ValueError, match="unique"):
        figures.trajectories_png([("oracle", None), ("oracle", None)], room_episodes[0], str(tmp_path / "a.png"))
    with pytest.raises(ValueError, match="no checkpoint"):
        figures.trajectories_png([("mine", None)], room_episodes[0], str(tmp_path / "a.png"))


def _strip_layout(columns: int, rows: int, bands: bool = False) -> tuple[int, int]:
    """The strip's size in pixels; ``bands``: with the class legend under it and the depth colour bar beside it."""
    return (round((columns * figures.STRIP_CELL_IN + bands * figures.STRIP_COLORBAR_IN) * figures.FIGURE_DPI),
            round((rows * figures.STRIP_CELL_IN + figures.STRIP_TITLE_IN + bands * figures.STRIP_LEGEND_IN)
                  * figures.FIGURE_DPI))


HEAD_ROWS = ["rgb", "det", "seg: ground truth", "seg", "dep: ground truth", "dep"]


def test_frame_strip_has_a_column_per_step_and_rows_of_truth_and_prediction_per_head(tiny_checkpoints, room_episodes,
                                                                                    tmp_path, monkeypatch):
    import matplotlib.figure

    saved = []
    save = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: saved.append(self) or save(self, *a, **k))
    out = tmp_path / "fig5.png"
    result = figures.frame_strip_png(tiny_checkpoints["det,seg,dep"], room_episodes[0], str(out), max_steps=12)
    n = result["episode_steps"]
    assert result["rows"] == HEAD_ROWS
    assert len(result["steps"]) == min(figures.DEFAULT_STRIP_STEPS, n) and result["steps"][0] == 0
    assert result["steps"][-1] == n - 1 and len(result["actions"]) == len(result["steps"])
    assert _png_size(out) == tuple(result["size_px"]) == _strip_layout(len(result["steps"]), 6, bands=True)

    fig = saved[-1]
    (legend,) = fig.legends  # the classes of the class maps, named
    from mvfm.envs.procroom.catalog import CLASS_ID

    names = [t.get_text() for t in legend.get_texts()]
    assert names and set(names) <= {"background", *CLASS_ID}
    (bar,) = [ax for ax in fig.axes if ax.get_ylabel() == "depth (m)"]  # the colour bar, in metres from 0
    from mvfm.perception.preview import DEPTH_PICTURE_MAX_M

    assert bar.get_ylim() == (0.0, DEPTH_PICTURE_MAX_M)
    labels = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert "seg: ground truth" in labels and "dep: ground truth (m)" in labels

    chosen = [n - 1, 0]
    again = figures.frame_strip_png(tiny_checkpoints["det,seg,dep"], room_episodes[0], str(out), steps=chosen,
                                    max_steps=12)
    assert again["steps"] == chosen and again["actions"] == [result["actions"][-1], result["actions"][0]]
    assert _png_size(out) == _strip_layout(2, 6, bands=True)


def test_the_ground_truth_row_shows_the_views_true_classes(tiny_checkpoints):
    import numpy as np

    from mvfm.perception.preview import label_colors
    from mvfm.rl.agent import load_agent

    model = load_agent(tiny_checkpoints["det,seg,dep"]).model
    frame = np.zeros((64, 64, 3), dtype=np.uint8)
    seg = model.heads["seg"]
    semantic = np.zeros((64, 64), dtype=np.int64)
    ids = np.flatnonzero(seg.lookup.cpu().numpy() > 0)
    semantic[:, 32:] = ids[0]  # the right half: the head's first class after background
    depth = np.full((64, 64), 2.0, dtype=np.float32)
    panels = figures.head_panels(model.backbone, model.heads, frame, {"semantic": semantic, "depth": depth})
    (title, kind, truth), _ = panels["seg"]
    colors = label_colors(list(seg.class_names))
    label = int(seg.lookup[ids[0]])
    assert (title, kind) == ("seg: ground truth", "mask")
    assert (truth[:, 32:] == colors[label]).all() and (truth[:, :32] == colors[0]).all()
    assert [p[0] for p in panels["dep"]] == ["dep: ground truth (m)", "dep: prediction (m)"]
    assert [p[0] for p in panels["det"]] == ["det: prediction"]  # det's truth is boxes: not given here


def test_strip_steps_default_to_evenly_spaced_and_must_lie_in_the_episode():
    assert figures._strip_steps(None, 41) == [0, 10, 20, 30, 40]
    assert figures._strip_steps(None, 2) == [0, 1]
    with pytest.raises(ValueError, match=r"outside the episode, which has steps 0\.\.4"):
        figures._strip_steps([2, 5], 5)


def test_frame_strip_of_a_model_without_heads_shows_only_the_frames(tiny_checkpoints, room_episodes, tmp_path):
    out = tmp_path / "fig5.png"
    result = figures.frame_strip_png(tiny_checkpoints["none"], room_episodes[1], str(out), steps=[0], max_steps=5)
    assert result["rows"] == ["rgb"]  # no head: no legend, no colour bar
    assert _png_size(out) == _strip_layout(1, 1)


def test_head_previews_use_each_heads_own_preview(tiny_checkpoints):
    import numpy as np

    from mvfm.rl.agent import load_agent

    model = load_agent(tiny_checkpoints["det,seg,dep"]).model
    frame = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    previews = figures.head_previews(model.backbone, model.heads, frame)
    assert list(previews) == ["det", "seg", "dep"]
    for name, pictures in previews.items():
        (title, picture), = pictures.items()
        assert title.startswith(f"{name}:") and picture.dtype == np.uint8 and picture.shape[2] == 3
    plain = load_agent(tiny_checkpoints["none"]).model
    assert figures.head_previews(plain.backbone, plain.heads, frame) == {}


def test_head_previews_of_a_model_with_bf16_frozen_weights(tiny_checkpoints):
    import numpy as np
    import torch

    from mvfm.perception.inference import cast_frozen
    from mvfm.rl.agent import load_agent

    model = load_agent(tiny_checkpoints["det,seg,dep"]).model
    frame = np.random.default_rng(1).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    fp32 = figures.head_previews(model.backbone, model.heads, frame)
    for module in (model.backbone, *model.heads.values()):  # as model.frozen_precision=bf16 stores them
        cast_frozen(module, torch.bfloat16)
    bf16 = figures.head_previews(model.backbone, model.heads, frame)
    for name, pictures in fp32.items():
        (title, picture), = pictures.items()
        assert bf16[name][title].shape == picture.shape and bf16[name][title].dtype == np.uint8
