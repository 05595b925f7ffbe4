"""Pictures read without the code: one depth colour map everywhere (the sheet, previews, --show) and maps with a legend."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
import torch

from mvfm.envs.procroom.viz import DEPTH_COLORMAP, colorize_depth


def test_colorized_depth_is_the_depth_colour_map_near_bright_far_dark():
    rgb = colorize_depth(np.array([[0.0, 2.0]], np.float32), max_m=2.0)
    expected = (matplotlib.colormaps[DEPTH_COLORMAP]([0.0, 1.0])[:, :3] * 255).astype(np.uint8)
    assert np.array_equal(rgb[0], expected)
    assert rgb[0, 0].astype(int).sum() > rgb[0, 1].astype(int).sum()  # near is brighter than far


class _DepthHead:
    def show_panels(self, prediction, batch, score_threshold):
        return [("depth (m)", "depth", np.linspace(0, 3, 2 * 8 * 8, dtype=np.float32).reshape(2, 8, 8))]


class _Module:
    heads = {"dep": _DepthHead()}

    def prepare_batch(self, frames):
        return {"rgb": torch.zeros(len(frames), 3, 8, 8), "rgb_uint8": torch.zeros(len(frames), 8, 8, 3, dtype=torch.uint8)}

    def eval(self):
        return self

    def __call__(self, rgb):
        return {"dep": None}


class _Data:
    holdout_set = [{"i": 0}, {"i": 1}]


def test_pretraining_show_draws_depth_in_the_same_map_with_one_colourbar(tmp_path, monkeypatch):
    import matplotlib.axes

    from mvfm.perception import datamodule, pretrain

    monkeypatch.setattr(datamodule, "collate_frames", lambda frames: frames)
    cmaps: list[str] = []
    imshow = matplotlib.axes.Axes.imshow

    def recording(self, data, *args, **kwargs):
        cmaps.append(kwargs.get("cmap"))
        return imshow(self, data, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "imshow", recording)
    colorbars: list[str] = []
    colorbar = matplotlib.figure.Figure.colorbar
    monkeypatch.setattr(matplotlib.figure.Figure, "colorbar",
                        lambda self, mappable, **kw: colorbars.append(kw.get("label")) or colorbar(self, mappable, **kw))
    path = pretrain.write_show_png(_Module(), _Data(), tmp_path / "show.png", num_frames=2)
    assert path.is_file()
    assert [c for c in cmaps if c is not None] == [DEPTH_COLORMAP, DEPTH_COLORMAP]  # one per frame; rgb has none
    assert colorbars == ["depth (m)"]


def test_a_top_down_map_has_a_legend_of_its_marks():
    from matplotlib.figure import Figure

    from mvfm.envs.procroom.env import ProcRoomEnv
    from mvfm.envs.procroom.viz import draw_topdown

    env = ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=16, fixed_arrangement=True, modalities=["rgb"])
    env.reset(seed=0)
    ax = Figure().subplots()
    pose = env.graph.pose(env.state)
    handles = draw_topdown(ax, env.scene, pose, path=[pose[:2], (pose[0] + 0.25, pose[1])], target=env.episode.target)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["reachable positions (0.25 m grid)", "furniture", "object", f"target: {env.episode.target}",
                      "path", "agent (arrow: heading)"]
    assert [h.get_label() for h in handles] == labels
    bare = Figure().subplots()
    assert [h.get_label() for h in draw_topdown(bare, env.scene, legend=False)] == labels[:3]
    assert bare.get_legend() is None
    env.close()


def test_an_oracle_walk_s_frames_carry_their_step_and_action(tmp_path):
    import cv2

    from mvfm.envs.contract import ACTIONS
    from mvfm.envs.procroom.env import ProcRoomEnv
    from mvfm.envs.procroom.viz import captioned, walk_oracle

    env = ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=64, fixed_arrangement=True, modalities=["rgb"])
    env.reset(seed=0)
    first = env.render_state(env.scene, env.graph, env.state, ("rgb",))["rgb"]
    walk = walk_oracle(env, str(tmp_path))
    env.close()
    assert walk["frames"] == len(walk["actions"]) + 1 and walk["actions"][-1] == "Done"
    assert set(walk["actions"]) <= set(ACTIONS)
    saved = cv2.cvtColor(cv2.imread(str(tmp_path / "frame_0000.png")), cv2.COLOR_BGR2RGB)
    assert np.array_equal(saved, captioned(first, f"step 0 -> {walk['actions'][0]}"))
    assert saved.shape == (64 + 12, 64, 3) and np.array_equal(saved[:64], first)  # the frame, untouched, above
    assert saved[64:].max() == 255  # white letters in the band
    assert not np.array_equal(captioned(first, "step 0 -> MoveAhead"), captioned(first, "step 0 -> RotateLeft"))


def _codec(path) -> str:
    import imageio_ffmpeg

    frames = imageio_ffmpeg.read_frames(str(path))
    meta = next(frames)  # ffmpeg's description of the stream
    frames.close()
    return meta["codec"]


def test_walk_videos_are_h264_that_browsers_play(tmp_path):
    import imageio_ffmpeg

    from mvfm.envs.procroom.viz import write_video

    frames = [np.full((77, 65, 3), 30 * i, np.uint8) for i in range(5)]  # odd sizes: padded for yuv420p
    path = write_video(frames, str(tmp_path / "walk.mp4"), fps=5)
    reader = imageio_ffmpeg.read_frames(path)
    meta = next(reader)
    decoded = [np.frombuffer(f, np.uint8).reshape(78, 66, 3) for f in reader]
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p") and meta["size"] == (66, 78)
    assert len(decoded) == 5 and abs(int(decoded[4][:77, :65].mean()) - 120) <= 2
    assert [p.name for p in tmp_path.iterdir()] == ["walk.mp4"]  # no temporary file left


def test_without_imageio_ffmpeg_a_walk_video_is_mp4v_with_one_warning(tmp_path, monkeypatch):
    import sys

    from mvfm.envs.procroom.viz import write_video

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # `import imageio_ffmpeg` raises ImportError
    frames = [np.full((64, 64, 3), 30 * i, np.uint8) for i in range(3)]
    with pytest.warns(RuntimeWarning, match="imageio-ffmpeg is not installed") as caught:
        write_video(frames, str(tmp_path / "walk.mp4"))
    assert len(caught) == 1 and "\n" not in str(caught[0].message)
    monkeypatch.undo()
    assert _codec(tmp_path / "walk.mp4") == "mpeg4"
