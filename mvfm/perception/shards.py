"""Pretraining datasets: rendered once from ProcRoom's *train* floor plans, stored as checksummed shards.

Layout of one dataset (``<cache_dir>/procroom-<key>/``, ``key`` = a hash of every parameter that changes the
frames, so the same parameters reuse the same folder across runs)::

    manifest.json        parameters, rooms per part, shard list with sample counts and sha256, array dtypes
    train-00000.npz ...  training frames (N samples per shard, uncompressed numpy arrays)
    holdout-00000.npz    held-out frames for validation

Held-out frames come from *different train floor plans* (``holdout_rooms``), never from the val/test split:
validation during pretraining must not see the rooms the navigation policy is evaluated in, and frames from
unseen floor plans measure generalisation rather than memorised layouts. Both parts are checked to hold
train rooms only, at build time and again at every load.

Writing is atomic: the whole dataset is written into a temporary sibling folder and moved into place with
``os.replace`` after its manifest, so a half-written dataset is never taken for a complete one. Every load
verifies each shard's size and sha256; a corrupted or truncated shard raises :class:`DatasetError` naming the
shard and the fix (delete the folder or pass ``--rebuild``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mvfm.envs.procroom.catalog import SPLITS, parse_room_id, split_of
from mvfm.files import atomic_write, atomic_write_json

MANIFEST = "manifest.json"
FORMAT = "mvfm-pretrain-shards/1"
PARTS = ("train", "holdout")
GROUND_TRUTH_MODALITY = {"semantic": "semantic", "depth": "depth", "boxes": "boxes", "instance": "instance"}
"""Head ground-truth key -> simulator modality that provides it (``rgb_right`` comes from stereo rendering)."""

RENDER_FOV_DEG = 90.0
"""Horizontal field of view of render_views' camera (its default), for the stereo rig's focal length."""
RenderFn = Callable[..., Iterable[dict[str, np.ndarray]]]


class DatasetError(RuntimeError):
    """A dataset on disk is incomplete, corrupted or leaks non-train rooms; the message says how to fix it."""


def _sha256(path: Path) -> str:
    from mvfm.checksums import sha256_file

    return sha256_file(path)


def param_key(params: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


def select_rooms(
    room_types: Sequence[str], rooms_per_type: int | None, holdout_rooms_per_type: int, seed: int
) -> tuple[list[str], list[str]]:
    """Disjoint (training rooms, held-out rooms), both drawn from the *train* split only.

    Per room type the train floor plans are shuffled with ``seed``; the first ``holdout_rooms_per_type`` are
    held out and the next ``rooms_per_type`` (all remaining when None) are used for training.
    """
    from mvfm.envs.procroom.catalog import room_ids

    train_plans = len(SPLITS["train"])
    if holdout_rooms_per_type < 1 or holdout_rooms_per_type >= train_plans:
        raise ValueError(f"holdout_rooms_per_type must be 1..{train_plans - 1}, got {holdout_rooms_per_type}")
    rng = np.random.default_rng(seed)
    train, holdout = [], []
    for room_type in room_types:
        plans = room_ids("train", [room_type])
        order = [plans[i] for i in rng.permutation(len(plans))]
        holdout += order[:holdout_rooms_per_type]
        rest = order[holdout_rooms_per_type:]
        if rooms_per_type is not None:
            if not 1 <= rooms_per_type <= len(rest):
                raise ValueError(f"rooms_per_type must be 1..{len(rest)} with {holdout_rooms_per_type} held out, "
                                 f"got {rooms_per_type}")
            rest = rest[:rooms_per_type]
        train += rest
    return sorted(train), sorted(holdout)


def assert_train_rooms_only(rooms: Iterable[str], where: str) -> None:
    """Raise :class:`DatasetError` if any room is not a train floor plan (val/test rooms must never leak)."""
    leaked = sorted(f"{r} ({split_of(r)})" for r in rooms if split_of(r) != "train")
    if leaked:
        raise DatasetError(
            f"{where} include rooms outside the train split: {', '.join(leaked)}; pretraining may only use train floor "
            f"plans (val/test rooms are for evaluating navigation). Rebuild the dataset with train rooms."
        )


@dataclass(frozen=True)
class RenderSpec:
    """Everything that determines a rendered pretraining dataset (its hash is the dataset's folder name)."""

    train_rooms: tuple[str, ...]
    holdout_rooms: tuple[str, ...]
    train_views_per_room: int
    holdout_views_per_room: int
    frame_size_px: int
    seed: int
    modalities: tuple[str, ...]
    stereo_baseline_m: float | None = None
    shard_size: int = 256
    source: str = "mvfm.envs.procroom.dataset:render_views"
    object_view_fraction: float = 0.0

    def __post_init__(self) -> None:
        for rid in (*self.train_rooms, *self.holdout_rooms):
            parse_room_id(rid)
        assert_train_rooms_only(self.train_rooms, "the training rooms")
        assert_train_rooms_only(self.holdout_rooms, "the held-out rooms")
        overlap = sorted(set(self.train_rooms) & set(self.holdout_rooms))
        if overlap:
            raise ValueError(f"held-out rooms {overlap} are also training rooms; they must be disjoint")
        if self.train_views_per_room < 1 or self.holdout_views_per_room < 1:
            raise ValueError("train_views_per_room and holdout_views_per_room must be at least 1")
        if self.shard_size < 1:
            raise ValueError(f"shard_size must be at least 1, got {self.shard_size}")

    def params(self) -> dict[str, Any]:
        out = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        if not self.object_view_fraction:  # datasets rendered before the option existed keep their hash
            del out["object_view_fraction"]
        return out

    def key(self) -> str:
        return param_key({"format": FORMAT, **self.params()})


def _room_seed(seed: int, room: str, part: str) -> int:
    return int.from_bytes(hashlib.sha256(f"{seed}:{part}:{room}".encode()).digest()[:4], "little")


def _stack(samples: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    keys = set(samples[0])
    for s in samples:
        if set(s) != keys:
            raise ValueError(f"samples disagree on their arrays: {sorted(keys)} vs {sorted(s)}")
    return {k: np.stack([np.asarray(s[k]) for s in samples]) for k in sorted(keys)}


def _write_shard(folder: Path, name: str, samples: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    arrays = _stack(samples)
    with atomic_write(folder / name) as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as if they could bind allow_pickle
    path = folder / name
    return {"file": name, "num_samples": len(samples), "bytes": path.stat().st_size, "sha256": _sha256(path)}


def _write_parts(
    folder: Path, parts: Mapping[str, Iterable[dict[str, np.ndarray]]], shard_size: int
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Write every part's samples into shards; returns (part entries, array dtype/shape table)."""
    entries: dict[str, Any] = {}
    arrays: dict[str, Any] = {}
    for part, samples in parts.items():
        shards: list[dict[str, Any]] = []
        buffer: list[dict[str, np.ndarray]] = []
        total = 0
        for sample in samples:
            if not arrays:
                arrays = {k: {"dtype": str(np.asarray(v).dtype), "shape": list(np.shape(v))} for k, v in sample.items()}
            buffer.append(sample)
            if len(buffer) == shard_size:
                shards.append(_write_shard(folder, f"{part}-{len(shards):05d}.npz", buffer))
                total += len(buffer)
                buffer = []
        if buffer:
            shards.append(_write_shard(folder, f"{part}-{len(shards):05d}.npz", buffer))
            total += len(buffer)
        if total == 0:
            raise ValueError(f"the {part} part of the dataset received no samples")
        entries[part] = {"num_samples": total, "shards": shards}
    return entries, arrays


def _publish(tmp: Path, final: Path, manifest: dict[str, Any]) -> None:
    """Write the manifest last, then move the finished folder into place in one rename."""
    atomic_write_json(tmp / MANIFEST, manifest, indent=1)
    if final.exists():  # --rebuild: move the old one aside first (os.replace cannot replace a non-empty dir)
        trash = final.with_name(f".trash-{final.name}-{uuid.uuid4().hex[:8]}")
        os.replace(final, trash)
        shutil.rmtree(trash, ignore_errors=True)
    try:
        os.replace(tmp, final)
    except OSError:
        # Another process published the same dataset first: keep theirs if it is complete.
        shutil.rmtree(tmp, ignore_errors=True)
        verify_dataset(final)


def write_dataset(
    final: Path, parts: Mapping[str, Iterable[dict]], params: dict[str, Any], shard_size: int, extra: dict[str, Any]
) -> Path:
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".tmp-{final.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    tmp.mkdir()
    try:
        entries, arrays = _write_parts(tmp, parts, shard_size)
        manifest = {
            "format": FORMAT,
            "key": final.name,
            "params": params,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "arrays": arrays,
            "parts": entries,
            **{k: v for k, v in extra.items() if k != "rooms"},
        }
        for part, rooms in extra.get("rooms", {}).items():
            entries[part]["rooms"] = rooms
        _publish(tmp, final, manifest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def _resolve_render(spec: RenderSpec, render: RenderFn | None) -> RenderFn:
    if render is not None:
        return render
    from mvfm.registry import load_attr

    try:
        return load_attr(spec.source)
    except (ImportError, AttributeError) as exc:
        raise RuntimeError(f"the dataset source {spec.source} is not available ({exc})") from exc


def _render_part(
    spec: RenderSpec, render: RenderFn, part: str, rooms: Sequence[str], views: int, log: bool
) -> Iterator[dict[str, np.ndarray | np.generic]]:
    for index, room in enumerate(rooms):
        if log:
            print(f"  rendering {part} room {room} ({index + 1}/{len(rooms)}, {views} views)", file=sys.stderr)
        count = 0
        for sample in render(
            [room], views, spec.frame_size_px, _room_seed(spec.seed, room, part), spec.modalities,
            stereo_baseline_m=spec.stereo_baseline_m,
            **({"object_view_fraction": spec.object_view_fraction} if spec.object_view_fraction else {}),
        ):
            out: dict[str, np.ndarray | np.generic] = {
                k: np.asarray(v) for k, v in sample.items() if k not in ("room", "room_id")}
            out["room_index"] = np.int16(index)
            if spec.stereo_baseline_m is not None:
                # The stereo rig, per frame, so a self-supervised depth head can turn disparity into metres.
                out["stereo_baseline_m"] = np.float32(spec.stereo_baseline_m)
                out["focal_px"] = np.float32(spec.frame_size_px / 2 / np.tan(np.radians(RENDER_FOV_DEG) / 2))
            count += 1
            yield out
        if count != views:
            raise RuntimeError(f"the renderer yielded {count} views for room {room}, {views} were asked for")


def dataset_dir(cache_dir: str | Path, spec: RenderSpec) -> Path:
    """The folder a rendered dataset lives in: ``<cache_dir>/procroom-<hash of its parameters>``."""
    return Path(cache_dir) / f"procroom-{spec.key()}"


def build_dataset(
    spec: RenderSpec, cache_dir: str | Path, *, rebuild: bool = False, render: RenderFn | None = None,
    log: bool = True,
) -> Path:
    """Render ``spec`` once into ``cache_dir`` (or reuse the complete, verified copy already there).

    Args:
        spec: the dataset parameters.
        cache_dir: the parent folder of datasets.
        rebuild: render again even if a dataset with these parameters exists (the fix for a corrupted one).
        render: a ``render_views``-compatible callable; default: ``spec.source``.
        log: print one line per rendered room to stderr.
    """
    final = dataset_dir(cache_dir, spec)
    if final.exists() and not rebuild:
        verify_dataset(final)
        return final
    render_fn = _resolve_render(spec, render)
    if log:
        print(f"mvfm: rendering pretraining dataset {final} (written once, reused by later runs)", file=sys.stderr)
    parts = {
        "train": _render_part(spec, render_fn, "train", spec.train_rooms, spec.train_views_per_room, log),
        "holdout": _render_part(spec, render_fn, "holdout", spec.holdout_rooms, spec.holdout_views_per_room, log),
    }
    rooms = {"train": list(spec.train_rooms), "holdout": list(spec.holdout_rooms)}
    return write_dataset(final, parts, spec.params(), spec.shard_size, {"kind": "procroom", "rooms": rooms})


def _fix(folder: Path) -> str:
    return f"delete {folder} or rerun with --rebuild"


def read_manifest(folder: str | Path) -> dict[str, Any]:
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise DatasetError(f"dataset {folder} is incomplete (no {MANIFEST}); {_fix(folder)}")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"dataset manifest {path} is unreadable ({exc}); {_fix(folder)}") from exc
    if manifest.get("format") != FORMAT:
        raise DatasetError(f"dataset {folder} has format {manifest.get('format')!r}, expected {FORMAT}; {_fix(folder)}")
    return manifest


def verify_dataset(folder: str | Path) -> dict[str, Any]:
    """Check the manifest, every shard's size and sha256, and that only train rooms are used."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    for part, entry in manifest["parts"].items():
        if manifest.get("kind") == "procroom":
            assert_train_rooms_only(entry.get("rooms", []), f"the {part} frames of dataset {folder}")
        for shard in entry["shards"]:
            path = folder / shard["file"]
            if not path.is_file():
                raise DatasetError(f"dataset shard {path} is missing; {_fix(folder)}")
            size = path.stat().st_size
            if size != shard["bytes"]:
                raise DatasetError(
                    f"dataset shard {path} is truncated or corrupted ({size} bytes, manifest says "
                    f"{shard['bytes']}); {_fix(folder)}"
                )
            digest = _sha256(path)
            if digest != shard["sha256"]:
                raise DatasetError(
                    f"dataset shard {path} is corrupted (sha256 {digest[:12]}..., manifest says "
                    f"{shard['sha256'][:12]}...); {_fix(folder)}"
                )
    return manifest


def load_part(folder: str | Path, part: str, verify: bool = True) -> dict[str, np.ndarray]:
    """All samples of one part as stacked arrays (the datasets here are small enough to hold in memory)."""
    folder = Path(folder)
    manifest = verify_dataset(folder) if verify else read_manifest(folder)
    if part not in manifest["parts"]:
        raise DatasetError(f"dataset {folder} has no {part!r} part (parts: {', '.join(manifest['parts'])})")
    chunks: list[dict[str, np.ndarray]] = []
    for shard in manifest["parts"][part]["shards"]:
        path = folder / shard["file"]
        try:
            with np.load(path, allow_pickle=False) as npz:
                chunks.append({k: npz[k] for k in npz.files})
        except Exception as exc:
            raise DatasetError(f"dataset shard {path} is unreadable ({exc}); {_fix(folder)}") from exc
        if any(len(v) != shard["num_samples"] for v in chunks[-1].values()):
            raise DatasetError(f"dataset shard {path} does not hold {shard['num_samples']} samples; {_fix(folder)}")
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
