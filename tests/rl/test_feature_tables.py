"""Whole-scene feature tables on disk (``rl.feature_table_dir``): reuse, keys, corruption, the size bound."""

from __future__ import annotations

import copy
import json
import os
import re
import warnings

import numpy as np
import pytest
import torch

from mvfm.rl.build import build_model, probe_env
from mvfm.rl.config import load_config, to_dict
from mvfm.rl.features import frozen_fingerprint
from mvfm.rl.model import MVFMModel
from mvfm.rl.rollout import FeatureTable
from tests.rl import conftest
from tests.rl.conftest import TINY
from tests.rl.toy_env import ToyRoomEnv


def _frames(tmp_path, width=2, length=3) -> str:
    tmp_path.mkdir(parents=True, exist_ok=True)
    return ToyRoomEnv(frame_size_px=64, width=width, length=length, frame_table_dir=str(tmp_path)).frame_table


class _Counter:
    """Counts the frames that go through the frozen backbone (``MVFMModel.frozen_backbone``, which
    ``frozen_features`` runs too; any instance, the fill copy included)."""

    def __init__(self, monkeypatch) -> None:
        self.frames = 0
        original = MVFMModel.frozen_backbone

        def counted(model_self, rgb):
            self.frames += rgb.shape[0]
            return original(model_self, rgb)

        monkeypatch.setattr(MVFMModel, "frozen_backbone", counted)


def test_a_filled_table_is_stored_and_reused_without_the_frozen_forward(model, tmp_path, monkeypatch, capfd):
    frames, store = _frames(tmp_path), tmp_path / "tables"
    counter = _Counter(monkeypatch)
    first = FeatureTable(model, 64, disk_dir=str(store))
    filled = first.table(frames)
    assert first.computed == 1 and first.loaded == 0 and counter.frames == 24  # every state, once
    err = capfd.readouterr().err
    assert "24/24" in err or "24 states filled" in err
    assert "states/s" in err and "saved to" in err
    (side,) = store.glob("*.json")
    meta = json.loads(side.read_text())
    assert meta["batchnorms_folded"] > 20 and meta["key"]["frozen_fingerprint"]  # filled with BatchNorm folded
    assert [p["dtype"] for p in meta["parts"]] == ["float16"] * len(filled)
    for p, part in zip(meta["parts"], filled):
        arr = np.load(store / p["file"], allow_pickle=False)
        assert arr.dtype == np.float16 and list(arr.shape) == p["shape"] == list(part.shape)
    # the folded fill matches the model's own (unfolded) frozen forward
    with torch.no_grad():
        direct = model.frozen_features(torch.from_numpy(np.load(frames)))
    for got, ref in zip(filled, direct):
        torch.testing.assert_close(got.float(), ref, rtol=2e-3, atol=2e-3)

    counter.frames = 0
    second = FeatureTable(copy.deepcopy(model), 64, disk_dir=str(store))  # another run, same frozen weights
    loaded = second.table(frames)
    assert counter.frames == 0 and second.loaded == 1 and second.computed == 0 and second.fills == 1
    assert "loaded from" in capfd.readouterr().err
    assert len(loaded) == len(filled)
    for a, b in zip(loaded, filled):
        assert a.dtype == torch.float16 and torch.equal(a, b)


def test_other_frozen_weights_do_not_reuse_the_table(model, tmp_path, monkeypatch):
    frames, store = _frames(tmp_path), tmp_path / "tables"
    FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    other = copy.deepcopy(model)
    with torch.no_grad():
        other.backbone.reduce[0].weight.mul_(1.5)  # a frozen weight changed: another fingerprint
    counter = _Counter(monkeypatch)
    table = FeatureTable(other, 64, disk_dir=str(store), progress=False)
    table.table(frames)
    assert table.computed == 1 and table.loaded == 0 and counter.frames == 24
    assert len(list(store.glob("*.json"))) == 2


@pytest.mark.parametrize("damage", ["bit_flip", "sidecar_shape"])
def test_a_damaged_table_is_named_deleted_and_recomputed(model, tmp_path, damage):
    frames, store = _frames(tmp_path), tmp_path / "tables"
    good = FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    (side,) = store.glob("*.json")
    meta = json.loads(side.read_text())
    part = store / meta["parts"][0]["file"]
    if damage == "bit_flip":
        data = bytearray(part.read_bytes())
        data[len(data) // 2] ^= 0x10  # one bit in the middle of the float16 payload
        part.write_bytes(bytes(data))
        named = part.name
    else:
        meta["parts"][0]["shape"][0] += 1
        side.write_text(json.dumps(meta))
        named = side.name
    table = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    named = re.escape(named)
    with pytest.warns(UserWarning, match=f"feature table .*(damaged.*{named}|{named}.*damaged)"):
        again = table.table(frames)
    assert table.computed == 1 and table.loaded == 0
    for a, b in zip(again, good):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-3)
    fresh = FeatureTable(model, 64, disk_dir=str(store), progress=False)  # rewritten intact
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fresh.table(frames)
    assert fresh.loaded == 1


def test_the_disk_bound_deletes_the_least_recently_used_tables(model, tmp_path):
    store = tmp_path / "tables"
    a = _frames(tmp_path / "a", 2, 3)  # 24 states
    b = _frames(tmp_path / "b", 1, 3)  # 12 states
    c = _frames(tmp_path / "c", 2, 2)  # 16 states
    per_state = FeatureTable(model, 64).entry_bytes()
    bound_mb = per_state * 45 / 2**20  # room for a + c (40 states) or a + b (36), not for all three (52)
    table = FeatureTable(model, 64, disk_dir=str(store), disk_megabytes=bound_mb, progress=False)
    table.table(a)
    table.table(b)
    user = FeatureTable(model, 64, disk_dir=str(store), disk_megabytes=bound_mb, progress=False)
    user.table(a)  # a is used again: b is now the least recently used
    assert user.loaded == 1
    table.table(c)
    assert table.store.evicted == 1
    kept = {json.loads(p.read_text())["key"]["frames_shape"][0] for p in store.glob("*.json")}
    assert kept == {24, 16}
    assert sum(p.stat().st_size for p in store.glob("*.npy")) <= bound_mb * 2**20
    tiny = FeatureTable(model, 64, disk_dir=str(tmp_path / "small"), disk_megabytes=per_state * 10 / 2**20,
                        progress=False)
    tiny.table(a)  # larger than the whole bound: kept in memory, not written
    assert tiny.computed == 1 and not list((tmp_path / "small").glob("*.json"))


def test_rl_fit_modules_share_tables_through_the_folder(tmp_path):
    from mvfm.rl.lightning import MVFMLightning

    cfg = load_config(None, [*TINY, "rl.vector_env=sync", "rl.num_envs=2", "heads.names=[]", "rl.overlap=false",
                             f"env.options={{width: 2, length: 3, fixed_heading: false, frame_table_dir: {tmp_path}}}",
                             f"rl.feature_table_dir={tmp_path / 'tables'}"])
    counts = []
    for seed in (0, 1):  # two runs (seeds) on the same scene with the same frozen weights
        cfg.trainer.seed = seed
        torch.manual_seed(0)
        module = MVFMLightning(to_dict(cfg), probe_env(cfg.env).to_dict())
        collector = module._collector()
        try:
            collector.collect()
            counts.append((collector.table.computed, collector.table.loaded))
        finally:
            collector.venv.close()
    assert counts == [(1, 0), (0, 1)]


def test_frames_digest_is_cached_per_file_version(tmp_path):
    from mvfm.rl import tables

    frames = _frames(tmp_path)
    digests = tmp_path / "digests"
    first = tables.frames_sha256(frames, digests)
    tables._DIGESTS.clear()
    record = next(digests.glob("*.json"))
    data = json.loads(record.read_text())
    data["sha256"] = "f" * 64  # a cached digest is used as long as path, size, mtime and inode match
    record.write_text(json.dumps(data))
    assert tables.frames_sha256(frames, digests) == "f" * 64
    tables._DIGESTS.clear()
    arr = np.load(frames)
    arr[0, 0, 0, 0] ^= 1
    np.save(frames + ".new.npy", arr)
    os.replace(frames + ".new.npy", frames)  # a frame table rendered again gets a new digest
    assert tables.frames_sha256(frames, digests) not in (first, "f" * 64)


def test_an_evaluation_agent_looks_features_up_and_acts_as_with_computed_features(model, tmp_path, monkeypatch):
    """``mvfm rl eval --offline-cache-dir``: the agent's frozen features come from the table (no per-step
    backbone) and its greedy actions equal those on the computed features."""
    from mvfm.rl.agent import MVFMAgent

    cfg = load_config(None, [*TINY, "heads.names=[seg]", "rl.meta=false"])
    env_info = probe_env(cfg.env)
    (tmp_path / "frames").mkdir()
    env = ToyRoomEnv(frame_size_px=64, width=2, length=3, frame_table_dir=str(tmp_path / "frames"))

    def play(agent, seed):
        return conftest.play(agent, env, seed, 8)

    computed = MVFMAgent(model, cfg, env_info, greedy=True)
    looked_up = MVFMAgent(model, cfg, env_info, greedy=True)
    looked_up.use_feature_tables(str(tmp_path / "tables"))
    # fill first (and size an entry: one zero frame), then count the per-step frozen forwards
    looked_up.feature_table.table(env.frame_table)
    assert looked_up.feature_table.fits(env.frame_table)
    expected = [play(computed, seed) for seed in range(4)]
    counter = _Counter(monkeypatch)
    assert [play(looked_up, seed) for seed in range(4)] == expected
    assert counter.frames == 0
    assert looked_up.table_steps == sum(map(len, expected)) and computed.table_steps == 0


def test_an_evaluation_agent_bounds_the_table_folder_as_its_run_did(model, tmp_path):
    """An evaluation shares the folder with the runs that filled it: its bound is the checkpoint's
    ``rl.feature_table_dir_mb`` (a smaller default bound evicted a sweep's training tables)."""
    from mvfm.rl.agent import MVFMAgent

    cfg = load_config(None, [*TINY, "heads.names=[seg]", "rl.meta=false", "rl.feature_table_dir_mb=20480"])
    agent = MVFMAgent(model, cfg, probe_env(cfg.env), greedy=True)
    agent.use_feature_tables(str(tmp_path / "tables"))
    assert agent.feature_table.store.max_bytes == 20480 * 2**20
    assert agent.feature_table.f_im_store.max_bytes == 20480 * 2**20


def _on_the_backbone_of(model, *overrides: str) -> MVFMModel:
    """Another model (random trainable part) on ``model``'s frozen backbone weights."""
    cfg = load_config(None, [*TINY, *overrides])
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        other = build_model(cfg, probe_env(cfg.env), warn_random=False)
    with torch.no_grad():
        other.backbone.load_state_dict(model.backbone.state_dict())
    return other


def test_head_sets_on_one_backbone_share_its_f_im_table(model, tmp_path, monkeypatch):
    """A second head set on the same backbone fills its table from the stored f_im (no backbone pass), and gets
    what its own frozen forward computes; another backbone does not reuse it."""
    from mvfm.rl.features import f_im_fingerprint

    other_heads = _on_the_backbone_of(model, "heads.names=[det,seg]", "model.fuse_backbone=true")
    assert f_im_fingerprint(other_heads) == f_im_fingerprint(model)
    assert frozen_fingerprint(other_heads) != frozen_fingerprint(model)
    frames, store = _frames(tmp_path), tmp_path / "tables"
    counter = _Counter(monkeypatch)
    FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    assert counter.frames == 24 and len(list((store / "f_im").glob("*.json"))) == 1

    counter.frames = 0
    second = FeatureTable(other_heads, 64, disk_dir=str(store), progress=False)
    parts = second.table(frames)
    assert counter.frames == 0 and second.computed == 1 and second.f_im_loaded == 1
    assert len(list(store.glob("*.json"))) == 2  # its own table beside the first model's
    with torch.no_grad():
        direct = other_heads.frozen_features(torch.from_numpy(np.load(frames)))
    assert len(parts) == len(direct) == 3  # f_im (fused beside the heads), det, seg
    for got, ref in zip(parts, direct):
        torch.testing.assert_close(got.float(), ref, rtol=5e-3, atol=5e-3)

    moved = copy.deepcopy(other_heads)
    counter.frames = 0
    with torch.no_grad():
        moved.backbone.reduce[0].weight.mul_(1.5)
    third = FeatureTable(moved, 64, disk_dir=str(store), progress=False)
    third.table(frames)
    assert counter.frames == 24 and third.f_im_loaded == 0


def test_a_backbone_only_model_uses_the_f_im_table_of_a_head_set(model, tmp_path, monkeypatch):
    """savn/a3c-style models (frozen part = the backbone) read the f_im table a head set filled, with no backbone
    pass and no table of their own, and get their own frozen forward; filled by them first, a head set reuses it."""
    plain = _on_the_backbone_of(model, "heads.names=[]")
    assert plain.frozen_is_f_im and not model.frozen_is_f_im
    frames, store = _frames(tmp_path), tmp_path / "tables"
    counter = _Counter(monkeypatch)
    FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    assert counter.frames == 24
    counter.frames = 0
    reader = FeatureTable(plain, 64, disk_dir=str(store), progress=False)
    (got,) = reader.table(frames)
    assert counter.frames == 0 and reader.loaded == 1 and reader.computed == 0
    assert len(list(store.glob("*.json"))) == 1 and len(list((store / "f_im").glob("*.json"))) == 1
    with torch.no_grad():
        (direct,) = plain.frozen_features(torch.from_numpy(np.load(frames)))
    assert got.shape == direct.shape
    torch.testing.assert_close(got.float(), direct.float(), rtol=5e-3, atol=5e-3)

    other = _frames(tmp_path / "other", width=3, length=2)  # another scene: the backbone-only model fills it
    first = FeatureTable(plain, 64, disk_dir=str(store), progress=False)
    counter.frames = 0
    first.table(other)
    assert counter.frames == np.load(other).shape[0] and first.computed == 1 and len(list((store / "f_im").glob("*.json"))) == 2
    counter.frames = 0
    heads = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    heads.table(other)
    assert counter.frames == 0 and heads.f_im_loaded == 1


def test_a_fill_uses_every_core_unless_omp_num_threads_caps_it(model, tmp_path, monkeypatch):
    from mvfm.rl import features

    monkeypatch.setattr(os, "cpu_count", lambda: 6)
    for value, expected in ((None, 6), ("2", 2), ("0", 6), ("two", 6)):
        if value is None:
            monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
        else:
            monkeypatch.setenv("OMP_NUM_THREADS", value)
        assert features.fill_threads() == expected, value
    seen = []
    frozen = MVFMModel.frozen_backbone

    def counting(self, rgb):
        seen.append(torch.get_num_threads())
        return frozen(self, rgb)

    monkeypatch.setattr(MVFMModel, "frozen_backbone", counting)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    torch.set_num_threads(1)
    FeatureTable(model, 64).table(_frames(tmp_path))
    assert seen and set(seen) == {3} and torch.get_num_threads() == 1  # the learner's threads are restored


def test_fuse_backbone_on_and_off_keep_tables_of_their_own(model, tmp_path, monkeypatch):
    """The same frozen weights with and without f_im among the parts (``model.fuse_backbone``): two layouts, two
    fingerprints, and each run loads its own table instead of deleting the other's as a mismatch."""
    cfg = load_config(None, [*TINY, "heads.names=[seg]", "model.fuse_backbone=true"])
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fused = build_model(cfg, probe_env(cfg.env), warn_random=False)
    own = fused.state_dict()
    fused.load_state_dict({k: v for k, v in model.state_dict().items() if own[k].shape == v.shape}, strict=False)
    assert fused.frozen_layout == ("f_im", "seg.trunk") and model.frozen_layout == ("seg.trunk",)
    assert frozen_fingerprint(fused) != frozen_fingerprint(model)

    frames, store = _frames(tmp_path), tmp_path / "tables"
    plain_parts = FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    fused_parts = FeatureTable(fused, 64, disk_dir=str(store), progress=False).table(frames)
    assert len(plain_parts) == 1 and len(fused_parts) == 2
    assert len(list(store.glob("*.json"))) == 2  # both tables stay on disk
    counter = _Counter(monkeypatch)
    again = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    assert torch.equal(again.table(frames)[0], plain_parts[0]) and again.loaded == 1 and counter.frames == 0


# --- memory-mapped tables and their stamps ------------------------------------------------------------------


class _Hashes:
    """Counts the files that the stamp check hashes in full (``mvfm.checksums.verified_sha256``'s reads)."""

    def __init__(self, monkeypatch) -> None:
        from mvfm import checksums

        self.files: list[str] = []
        original = checksums.sha256_file

        def counted(path, *args):
            if re.search(r"\.p\d+\.npy$", str(path)):  # a table's part (not a frame table)
                self.files.append(os.path.basename(path))
            return original(path, *args)

        monkeypatch.setattr(checksums, "sha256_file", counted)
        monkeypatch.setattr(checksums, "_VERIFIED", set())  # a fresh process: nothing hashed yet


def _new_process(monkeypatch) -> None:
    from mvfm import checksums

    monkeypatch.setattr(checksums, "_VERIFIED", set())


def test_a_stored_table_is_hashed_at_most_once_over_opens_and_processes(model, tmp_path, monkeypatch):
    import shutil

    frames, store = _frames(tmp_path), tmp_path / "tables"
    hashes = _Hashes(monkeypatch)
    FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    assert hashes.files == []  # hashed as it was written, stamped once in place
    for _ in range(2):  # two later runs
        _new_process(monkeypatch)
        run = FeatureTable(model, 64, disk_dir=str(store), progress=False)
        run.table(frames)
        assert run.loaded == 1 and run.store.hashed == 0
    assert hashes.files == []

    copy_dir = tmp_path / "copied"
    shutil.copytree(store, copy_dir)  # another disk or machine: same mtimes (copy2), other inodes and ctimes
    (side,) = copy_dir.glob("*.json")
    parts = [p["file"] for p in json.loads(side.read_text())["parts"]]
    for _ in range(3):
        _new_process(monkeypatch)
        run = FeatureTable(model, 64, disk_dir=str(copy_dir), progress=False)
        run.table(frames)
        assert run.loaded == 1 and run.computed == 0
    assert sorted(hashes.files) == sorted(parts)  # each part of the copy hashed once, by its first open
    assert all(p["stamp"] for p in json.loads(side.read_text())["parts"])


def test_a_sidecar_without_stamps_is_hashed_once_then_stamped(model, tmp_path, monkeypatch):
    """A table written before stamps existed still opens: its parts are hashed at the first open only."""
    frames, store = _frames(tmp_path), tmp_path / "tables"
    FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    (side,) = store.glob("*.json")
    meta = json.loads(side.read_text())
    for p in meta["parts"]:
        del p["stamp"]
    side.write_text(json.dumps(meta))
    hashes = _Hashes(monkeypatch)
    for _ in range(2):
        _new_process(monkeypatch)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            run = FeatureTable(model, 64, disk_dir=str(store), progress=False)
            run.table(frames)
        assert run.loaded == 1
    assert len(hashes.files) == len(meta["parts"])


@pytest.mark.parametrize("mtime", ["moved", "set_back"])
def test_a_part_changed_after_its_stamp_is_named_deleted_and_filled_again(model, tmp_path, monkeypatch, mtime):
    """Same size, other bytes: with a new mtime, or with the stamp's mtime written back (the ctime still moves)."""
    frames, store = _frames(tmp_path), tmp_path / "tables"
    good = FeatureTable(model, 64, disk_dir=str(store), progress=False).table(frames)
    good = tuple(t.clone() for t in good)
    run = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    run.table(frames)  # opened once intact in this process: the stamp check must not trust that open later
    (side,) = store.glob("*.json")
    entry = json.loads(side.read_text())["parts"][-1]
    part = store / entry["file"]
    before = part.stat()
    data = bytearray(part.read_bytes())
    data[-7] ^= 0x01  # one bit of the last row
    with open(part, "r+b") as f:  # in place: same inode, same size
        f.write(bytes(data))
    if mtime == "moved":
        os.utime(part, ns=(before.st_atime_ns, before.st_mtime_ns + 10**9))
    else:
        os.utime(part, ns=(before.st_atime_ns, before.st_mtime_ns))
    after = part.stat()
    assert (after.st_size, after.st_ino) == (before.st_size, before.st_ino)
    table = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    with pytest.warns(UserWarning, match=f"feature table .*damaged.*{re.escape(part.name)} has sha256 .*changed"):
        again = table.table(frames)
    assert table.computed == 1 and table.loaded == 0
    for a, b in zip(again, good):
        assert torch.equal(a, b)  # filled again, as before the change
    fresh = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fresh.table(frames)
    assert fresh.loaded == 1


def _mapped_file(tensor: torch.Tensor) -> str | None:
    """The file whose mapping holds ``tensor``'s data (Linux's /proc/self/maps), or None."""
    address = tensor.data_ptr()
    with open("/proc/self/maps") as f:
        for line in f:
            fields = line.split(maxsplit=5)
            start, stop = (int(a, 16) for a in fields[0].split("-"))
            if start <= address < stop:
                return fields[5].strip() if len(fields) == 6 and fields[5].startswith("/") else None
    return None


def test_mapped_tables_give_the_features_of_tables_read_whole(model, tmp_path, monkeypatch):
    frames, store = _frames(tmp_path), tmp_path / "tables"
    filled = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    filled.table(frames)
    (side,) = store.glob("*.json")
    whole = tuple(torch.from_numpy(np.load(store / p["file"], allow_pickle=False))  # the former loading
                  for p in json.loads(side.read_text())["parts"])
    mapped = FeatureTable(model, 64, disk_dir=str(store), progress=False)
    parts = mapped.table(frames)
    assert mapped.loaded == 1 and mapped.bytes == 0  # mapped: nothing held in memory
    for got, ref in zip(parts, whole):
        if os.path.exists("/proc/self/maps"):
            assert _mapped_file(got) == str(store / os.path.basename(_mapped_file(got) or "-"))  # a file mapping
        assert got.dtype == ref.dtype == torch.float16 and torch.equal(got, ref)
    from mvfm.rl import tables

    real_load = np.load
    with monkeypatch.context() as m:  # the former loading: every part read whole into memory
        m.setattr(tables.np, "load", lambda path, mmap_mode=None, **kw: real_load(path, **kw))
        read_whole = FeatureTable(model, 64, disk_dir=str(store), progress=False)
        read_whole.table(frames)
    assert read_whole.loaded == 1
    idx = np.array([0, 23, 5, 5, 17])
    for a, b, c in zip(mapped.lookup([frames] * 5, idx), read_whole.lookup([frames] * 5, idx),
                       (w.index_select(0, torch.as_tensor(idx)).float() for w in whole)):
        assert a.dtype == torch.float32 and torch.equal(a, b) and torch.equal(a, c)


def test_a_stored_table_is_used_beyond_the_memory_bound(model, tmp_path):
    frames = _frames(tmp_path)
    bound_mb = FeatureTable(model, 64).entry_bytes() * 4 / 2**20  # four states' worth: the scene has 24
    assert not FeatureTable(model, bound_mb).fits(frames)  # held in memory: over the bound, per-state cache
    mapped = FeatureTable(model, bound_mb, disk_dir=str(tmp_path / "tables"), progress=False)
    assert mapped.fits(frames)
    mapped.table(frames)
    assert len(mapped) == 24 and mapped.bytes == 0


_RSS_PROBE = """
import json, sys
import numpy as np, torch
from mvfm.rl.tables import TableStore

def rss_kib():
    with open("/proc/self/status") as f:
        return {n: int(v.split()[0]) for n, _, v in (line.partition(":") for line in f) if n in ("RssAnon", "RssFile")}

folder, rows, n_tables = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
store = TableStore(folder, max_megabytes=1024)
keys = [(f"scene{k}", {"scene": k, "frames_shape": [rows, 64, 64, 3]}) for k in range(n_tables)]
idx = torch.as_tensor(np.random.default_rng(0).integers(0, rows, size=256))
out = {}
for name, n in (("one", 1), ("all", n_tables)):  # mapped: nothing large is allocated or freed here
    before = rss_kib()
    opened = [store.load(stem, key) for stem, key in keys[:n]]
    sums = [t[0].index_select(0, idx).float().sum() for t in opened]
    after = rss_kib()
    out[name] = {k: (after[k] - before[k]) / 1024 for k in after}
    out[name]["opened"] = len(sums)
before = rss_kib()  # the control, last: read whole, as tables were before they were mapped
whole = [np.load(store.part_path(stem, 0), allow_pickle=False) for stem, _ in keys[:2]]
out["whole_two"] = {k: (v - before[k]) / 1024 for k, v in rss_kib().items()}
print(json.dumps(out))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads Linux's /proc/self/status")
def test_resident_memory_does_not_grow_with_the_tables_read(tmp_path):
    """Eight synthetic 8 MiB tables opened and looked up together hold no more anonymous memory (what the kernel
    cannot drop) than one does; read whole, two hold their 16 MiB (the control: the measure sees tables held in
    memory). Measured in a fresh process, whose allocator has no freed memory to hand out again."""
    import subprocess
    import sys

    from mvfm.rl.tables import TableStore

    store = TableStore(tmp_path / "tables", max_megabytes=1024)
    rows, width, n_tables = 8192, 512, 8  # 8 MiB of float16 per table
    rng = np.random.default_rng(0)
    for k in range(n_tables):
        part = torch.from_numpy(rng.standard_normal((rows, width)).astype(np.float16))
        assert store.save(f"scene{k}", {"scene": k, "frames_shape": [rows, 64, 64, 3]}, (part,)) is not None
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    probe = subprocess.run([sys.executable, "-c", _RSS_PROBE, str(store.folder), str(rows), str(n_tables)],
                           capture_output=True, text=True, env=env, timeout=300)
    assert probe.returncode == 0, probe.stderr
    got = json.loads(probe.stdout.strip().splitlines()[-1])
    assert got["one"]["opened"] == 1 and got["all"]["opened"] == n_tables
    # MiB: less than one copy of one table (8; all of them: 64), beside the interpreter's own small allocations
    assert got["all"]["RssAnon"] < 6, got
    assert got["all"]["RssAnon"] - got["one"]["RssAnon"] < 6, got
    # the rest is file pages of the mapped tables (the kernel maps pages around each row read): clean pages of
    # the page cache, which it drops under memory pressure and reads again; never more than the tables' files
    assert got["all"]["RssFile"] <= n_tables * 8 + 1, got
    assert got["whole_two"]["RssAnon"] > 15, got
