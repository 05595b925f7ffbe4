"""Rendered datasets: shards + manifest with sha256, reuse, atomic publication, corruption and leakage checks."""

import json

import numpy as np
import pytest

from mvfm.envs.procroom.catalog import split_of
from mvfm.perception.datamodule import PretrainDataModule, PretrainDataSpec, collate_frames
from mvfm.perception.shards import (
    DatasetError,
    RenderSpec,
    build_dataset,
    dataset_dir,
    load_part,
    select_rooms,
    verify_dataset,
)
from tests.perception.pretrain import fakes


def small_spec(**kw) -> RenderSpec:
    base = dict(
        train_rooms=("kitchen_01", "bedroom_05"), holdout_rooms=("bathroom_02",), train_views_per_room=5,
        holdout_views_per_room=3, frame_size_px=32, seed=0, modalities=("depth", "semantic", "boxes"),
        shard_size=4,
    )
    base.update(kw)
    return RenderSpec(**base)


def test_shards_manifest_and_checksums(tmp_path):
    folder = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert folder == dataset_dir(tmp_path, small_spec())
    train, holdout = manifest["parts"]["train"], manifest["parts"]["holdout"]
    assert train["num_samples"] == 10 and [s["num_samples"] for s in train["shards"]] == [4, 4, 2]
    assert holdout["num_samples"] == 3 and holdout["rooms"] == ["bathroom_02"]
    assert manifest["params"]["frame_size_px"] == 32 and all(len(s["sha256"]) == 64 for s in train["shards"])
    arrays = load_part(folder, "train")
    assert arrays["rgb"].shape == (10, 32, 32, 3) and arrays["depth"].dtype == np.float32
    assert arrays["room_index"].tolist() == [0] * 5 + [1] * 5
    assert not list(tmp_path.glob(".tmp-*"))  # nothing half-written left behind


def test_same_parameters_reuse_the_dataset_and_others_get_a_new_one(tmp_path):
    fakes.CALLS.clear()
    first = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    calls = len(fakes.CALLS)
    again = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    assert again == first and len(fakes.CALLS) == calls  # not rendered again
    other = build_dataset(small_spec(seed=1), tmp_path, render=fakes.fake_render_views, log=False)
    assert other != first
    rebuilt = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False, rebuild=True)
    assert rebuilt == first and len(fakes.CALLS) > calls + 3


def test_corrupted_shard_is_named_with_the_fix(tmp_path):
    folder = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    shard = folder / "train-00001.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"train-00001\.npz is corrupted.*--rebuild"):
        load_part(folder, "train")
    with pytest.raises(DatasetError, match="train-00001.npz"):  # also when reusing it for a new run
        build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False, rebuild=True)
    verify_dataset(folder)


def test_truncated_shard_and_missing_manifest_are_detected(tmp_path):
    folder = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    shard = folder / "holdout-00000.npz"
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(DatasetError, match=r"holdout-00000\.npz is truncated"):
        verify_dataset(folder)
    (folder / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="incomplete.*--rebuild"):
        verify_dataset(folder)


def test_a_failed_render_leaves_no_dataset(tmp_path):
    def broken(room_ids, num_views, frame_size_px, seed, modalities, stereo_baseline_m=None):
        yield from fakes.fake_render_views(room_ids, 2, frame_size_px, seed, modalities)
        raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError, match="renderer crashed"):
        build_dataset(small_spec(), tmp_path, render=broken, log=False)
    assert not dataset_dir(tmp_path, small_spec()).exists()
    assert list(tmp_path.iterdir()) == []


def test_val_and_test_rooms_never_enter_a_dataset(tmp_path):
    train, holdout = select_rooms(["kitchen", "bedroom"], None, 2, seed=3)
    assert len(train) == 40 and len(holdout) == 4 and not set(train) & set(holdout)
    assert {split_of(r) for r in train + holdout} == {"train"}
    with pytest.raises(DatasetError, match=r"outside the train split: kitchen_23 \(val\)"):
        small_spec(train_rooms=("kitchen_01", "kitchen_23"))
    with pytest.raises(DatasetError, match=r"bedroom_30 \(test\)"):
        small_spec(holdout_rooms=("bedroom_30",))
    # a manifest edited to claim a test room is refused at load time
    folder = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["parts"]["holdout"]["rooms"] = ["bathroom_28"]
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="bathroom_28"):
        load_part(folder, "train")


def test_renderer_is_asked_for_train_rooms_only(tmp_path):
    fakes.CALLS.clear()
    train, holdout = select_rooms(["living_room"], 3, 1, seed=0)
    build_dataset(small_spec(train_rooms=tuple(train), holdout_rooms=tuple(holdout)), tmp_path,
                  render=fakes.fake_render_views, log=False)
    asked = [room for rooms, _, _ in fakes.CALLS for room in rooms]
    assert sorted(asked) == sorted(train + holdout) and {split_of(r) for r in asked} == {"train"}


def test_datamodule_batches_follow_the_head_contract(tmp_path):
    spec = PretrainDataSpec(render=small_spec(), cache_dir=str(tmp_path), ground_truth=("semantic", "depth", "boxes"),
                            batch_size=4)
    dm = PretrainDataModule(spec, render=fakes.fake_render_views, log=False)
    dm.prepare_data()
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["rgb"].shape == (4, 32, 32, 3) and str(batch["rgb"].dtype) == "torch.uint8"
    assert str(batch["semantic"].dtype) == "torch.int64" and str(batch["depth"].dtype) == "torch.float32"
    assert len(batch["boxes"]) == 4 and all(b.shape[1] == 4 and (b >= 0).all() for b in batch["boxes"])
    assert all(len(b) == len(lab) for b, lab in zip(batch["boxes"], batch["box_labels"]))
    assert len(dm.holdout_set) == 3
    stats = dm.train_statistics()
    assert stats["num_train"] == 10 and stats["mean_depth_m"] > 0


def test_collate_drops_box_padding():
    item = {"rgb": np.zeros((8, 8, 3), np.uint8), "boxes": np.array([[1, 2, 3, 4], [-1, -1, -1, -1]], np.float32),
            "box_classes": np.array([5, -1], np.int16)}
    batch = collate_frames([item])
    assert batch["boxes"][0].tolist() == [[1, 2, 3, 4]] and batch["box_labels"][0].tolist() == [5]


def test_stereo_frames_carry_the_rig_and_both_eyes_get_the_same_style(tmp_path):
    from mvfm.perception.datamodule import StyleAugmentationSpec

    spec = PretrainDataSpec(
        render=small_spec(stereo_baseline_m=0.1), cache_dir=str(tmp_path), ground_truth=("rgb_right", "depth"),
        batch_size=3, style_augmentation=StyleAugmentationSpec("reinhard", probability=1.0),
    )
    dm = PretrainDataModule(spec, render=fakes.fake_render_views, log=False)
    dm.prepare_data()
    dm.setup("fit")
    raw = load_part(dm.directory, "train")
    item = dm.train_set[0]
    assert not np.array_equal(item["rgb"], raw["rgb"][0])  # restyled
    # the fake right eye is the left one shifted by 2 px; Reinhard is per-pixel, so the shift survives restyling
    np.testing.assert_array_equal(np.roll(item["rgb"], -2, axis=1), item["rgb_right"])
    batch = collate_frames([dm.train_set[i] for i in range(3)])
    assert batch["stereo_baseline_m"].tolist() == pytest.approx([0.1] * 3)
    assert batch["focal_px"].tolist() == pytest.approx([16.0] * 3)  # 32 px frame, 90 degree field of view


def test_a_stale_dataset_is_rendered_again_and_a_stale_one_named_at_load(tmp_path, monkeypatch, capsys):
    from mvfm.envs.procroom import renderer

    folder = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    assert json.loads((folder / "manifest.json").read_text())["render_version"] == renderer.RENDER_VERSION
    monkeypatch.setattr(renderer, "RENDER_VERSION", renderer.RENDER_VERSION + 1)
    with pytest.raises(DatasetError, match=r"rendered by version 1 of the simulator, which now renders version 2: "
                                           r"it is stale; delete .* or rerun with --rebuild"):
        load_part(folder, "train")
    fakes.CALLS.clear()
    again = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    assert again == folder and fakes.CALLS  # rendered anew
    assert "it is stale; rendering it again" in capsys.readouterr().err
    assert json.loads((folder / "manifest.json").read_text())["render_version"] == 2
    load_part(folder, "train")


def test_a_dataset_whose_frames_are_of_another_size_is_named(tmp_path):
    folder = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["params"]["frame_size_px"] = 64
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"holds 32x32 frames but its parameters say 64x64 \(data.frame_size_px\)"):
        load_part(folder, "train")


def test_a_dataset_larger_than_the_free_disk_is_refused_before_rendering(tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 10**5, 10**5))
    fakes.CALLS.clear()
    with pytest.raises(DatasetError, match=r"needs about .* GiB \(13 frames of 32x32\) but .* has 0.00 GiB free; "
                                           r"free space, set data.cache_dir"):
        build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    assert fakes.CALLS == [] and list(tmp_path.iterdir()) == []


def test_a_killed_writers_half_written_dataset_is_removed_and_a_live_ones_is_kept(tmp_path):
    import os
    import socket
    import subprocess
    import sys

    from mvfm.perception.shards import dataset_dir

    final = dataset_dir(tmp_path, small_spec())
    host = socket.gethostname()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()  # a pid whose process has ended
    killed = tmp_path / f".tmp-{final.name}-{host}-{dead}-0a1b2c3d"
    live = tmp_path / f".tmp-{final.name}-{host}-{os.getpid()}-4e5f6a7b"  # this process: still writing
    elsewhere = tmp_path / f".tmp-{final.name}-another-host-{dead}-8c9d0e1f"  # another host's writer
    for folder in (killed, live, elsewhere):
        folder.mkdir()
        (folder / "train-00000.npz").write_bytes(b"half")
    folder = build_dataset(small_spec(), tmp_path, render=fakes.fake_render_views, log=False)
    assert folder == final and (final / "manifest.json").is_file()
    assert not killed.exists() and live.is_dir() and elsewhere.is_dir()
