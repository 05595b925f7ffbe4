"""Pretraining datasets: rendered once from ProcRoom's *train* floor plans, stored as checksummed shards.

Layout of one dataset (``<cache_dir>/procroom-<key>/``, ``key`` = a hash of every parameter that changes the
frames, so the same parameters reuse the same folder across runs)::

    manifest.json        parameters, rooms per part, shard list with sample counts and sha256, array dtypes
    train-00000.npz ...  training frames (N samples per shard, uncompressed numpy arrays)
    holdout-00000.npz    held-out frames for validation

Training frames come from *train* floor plans only. Held-out frames come from floor plans the heads never see:
other train plans (``holdout_split="train"``) or the val plans (``holdout_split="val"``, so that every train plan
can serve training), never from the test split, on which navigation is evaluated. Frames from unseen floor plans
measure generalisation rather than memorised layouts. The splits are checked at build time and again at every
load.

Writing is atomic: the whole dataset is written into a temporary sibling folder and moved into place with
``os.replace`` after its manifest, so a half-written dataset is never taken for a complete one. Every load
verifies each shard's size and sha256; a corrupted or truncated shard raises :class:`DatasetError` naming the
shard and the fix (delete the folder or pass ``--rebuild``).
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
import socket
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mvfm.checksums import sha256_file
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


def param_key(params: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


HOLDOUT_SPLITS = ("train", "val")
"""Where held-out frames may come from: other train floor plans, or the val plans (never the test plans)."""


def select_rooms(
    room_types: Sequence[str], rooms_per_type: int | None, holdout_rooms_per_type: int, seed: int,
    holdout_split: str = "train",
) -> tuple[list[str], list[str]]:
    """Disjoint (training rooms, held-out rooms); training rooms from the *train* split only.

    Per room type the train floor plans are shuffled with ``seed``. With ``holdout_split="train"`` the first
    ``holdout_rooms_per_type`` are held out and the next ``rooms_per_type`` (all remaining when None) are used for
    training; with ``holdout_split="val"`` the held-out rooms are ``holdout_rooms_per_type`` val plans (shuffled
    with the same seed) and every train plan is available for training.
    """
    from mvfm.envs.procroom.catalog import room_ids

    if holdout_split not in HOLDOUT_SPLITS:
        raise ValueError(f"holdout_split must be one of {', '.join(HOLDOUT_SPLITS)}, got {holdout_split!r}")
    source_plans = len(SPLITS[holdout_split])
    top = source_plans - 1 if holdout_split == "train" else source_plans
    if holdout_rooms_per_type < 1 or holdout_rooms_per_type > top:
        raise ValueError(f"holdout_rooms_per_type must be 1..{top} with holdout_split={holdout_split}, "
                         f"got {holdout_rooms_per_type}")
    rng = np.random.default_rng(seed)
    train, holdout = [], []
    for room_type in room_types:
        plans = room_ids("train", [room_type])
        order = [plans[i] for i in rng.permutation(len(plans))]
        if holdout_split == "train":
            holdout += order[:holdout_rooms_per_type]
            rest = order[holdout_rooms_per_type:]
        else:
            val = room_ids("val", [room_type])
            holdout += [val[i] for i in rng.permutation(len(val))[:holdout_rooms_per_type]]
            rest = order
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


def assert_no_test_rooms(rooms: Iterable[str], where: str) -> None:
    """Raise :class:`DatasetError` if any room is a test floor plan (held-out frames: train or val plans)."""
    leaked = sorted(f"{r} (test)" for r in rooms if split_of(r) == "test")
    if leaked:
        raise DatasetError(
            f"{where} include test floor plans: {', '.join(leaked)}; held-out frames come from train or val plans "
            f"(the test plans are for evaluating navigation). Rebuild the dataset without them."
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
    holdout_object_view_fraction: float | None = None
    """Object-view fraction of the held-out frames (None: ``object_view_fraction``); 0 gives the agent's views."""
    views_per_arrangement: int = 20
    """Frames rendered from one random arrangement before the next is drawn."""

    def __post_init__(self) -> None:
        for rid in (*self.train_rooms, *self.holdout_rooms):
            parse_room_id(rid)
        assert_train_rooms_only(self.train_rooms, "the training rooms")
        assert_no_test_rooms(self.holdout_rooms, "the held-out rooms")
        overlap = sorted(set(self.train_rooms) & set(self.holdout_rooms))
        if overlap:
            raise ValueError(f"held-out rooms {overlap} are also training rooms; they must be disjoint")
        if self.train_views_per_room < 1 or self.holdout_views_per_room < 1:
            raise ValueError("train_views_per_room and holdout_views_per_room must be at least 1")
        if self.shard_size < 1:
            raise ValueError(f"shard_size must be at least 1, got {self.shard_size}")
        if self.views_per_arrangement < 1:
            raise ValueError(f"views_per_arrangement must be at least 1, got {self.views_per_arrangement}")

    def params(self) -> dict[str, Any]:
        out = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        # options at their defaults stay out of the hash, so datasets rendered before an option existed keep it
        for key, default in (("object_view_fraction", 0.0), ("holdout_object_view_fraction", None),
                             ("views_per_arrangement", 20)):
            if out[key] == default:
                del out[key]
        return out

    def object_view_fraction_of(self, part: str) -> float:
        """The object-view fraction of a part's frames."""
        if part == "holdout" and self.holdout_object_view_fraction is not None:
            return self.holdout_object_view_fraction
        return self.object_view_fraction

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
    return {"file": name, "num_samples": len(samples), "bytes": path.stat().st_size, "sha256": sha256_file(path)}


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


def _temp_prefix(final: Path) -> str:
    """The start of the name of a dataset's folder while it is written (``.tmp-<key>-<host>-<pid>-<random>``)."""
    return f".tmp-{final.name}-{socket.gethostname()}-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_temps(final: Path) -> list[Path]:
    """Remove the half-written folders of ``final`` that a killed writer on this host left (its process is gone);
    a folder another live process or another host writes stays. Returns the folders removed."""
    prefix = _temp_prefix(final)
    removed = []
    for folder in final.parent.glob(f"{glob.escape(prefix)}*"):
        pid = folder.name[len(prefix):].split("-", 1)[0]
        if folder.is_dir() and pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def write_dataset(
    final: Path, parts: Mapping[str, Iterable[dict]], params: dict[str, Any], shard_size: int, extra: dict[str, Any]
) -> Path:
    final.parent.mkdir(parents=True, exist_ok=True)
    for folder in remove_stale_temps(final):
        print(f"mvfm: removed {folder}, the half-written dataset of a writer that was killed", file=sys.stderr)
    tmp = final.with_name(f"{_temp_prefix(final)}{os.getpid()}-{uuid.uuid4().hex[:8]}")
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
        options: dict[str, Any] = {}
        if spec.object_view_fraction_of(part):
            options["object_view_fraction"] = spec.object_view_fraction_of(part)
        if spec.views_per_arrangement != 20:
            options["views_per_arrangement"] = spec.views_per_arrangement
        for sample in render(
            [room], views, spec.frame_size_px, _room_seed(spec.seed, room, part), spec.modalities,
            stereo_baseline_m=spec.stereo_baseline_m, **options,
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
        stale = stale_reason(final)
        if stale is None:
            verify_dataset(final)
            return final
        print(f"mvfm: {stale}; rendering it again", file=sys.stderr)
    check_disk_space(spec, cache_dir)
    render_fn = _resolve_render(spec, render)
    if log:
        print(f"mvfm: rendering pretraining dataset {final} (written once, reused by later runs)", file=sys.stderr)
    parts = {
        "train": _render_part(spec, render_fn, "train", spec.train_rooms, spec.train_views_per_room, log),
        "holdout": _render_part(spec, render_fn, "holdout", spec.holdout_rooms, spec.holdout_views_per_room, log),
    }
    rooms = {"train": list(spec.train_rooms), "holdout": list(spec.holdout_rooms)}
    return write_dataset(final, parts, spec.params(), spec.shard_size,
                         {"kind": "procroom", "render_version": _render_version(), "rooms": rooms})


def _render_version() -> int:
    from mvfm.envs.procroom.renderer import RENDER_VERSION

    return RENDER_VERSION


def frame_bytes(spec: RenderSpec) -> int:
    """Bytes one rendered sample takes in a shard (uncompressed arrays), by the spec's modalities."""
    pixels = spec.frame_size_px ** 2
    size = 3 * pixels + 64  # rgb, pose and room index
    for modality, per_pixel in (("depth", 4), ("semantic", 1), ("instance", 2)):
        if modality in spec.modalities:
            size += per_pixel * pixels
    if "boxes" in spec.modalities:
        size += 32 * (16 + 2)  # (32, 4) float32 boxes and (32,) int16 classes
    if spec.stereo_baseline_m is not None:
        size += 3 * pixels + 8
    return size


def check_disk_space(spec: RenderSpec, cache_dir: str | Path) -> None:
    """Raise :class:`DatasetError` before rendering when the dataset cannot fit on the disk of ``cache_dir``."""
    frames = len(spec.train_rooms) * spec.train_views_per_room + len(spec.holdout_rooms) * spec.holdout_views_per_room
    need = int(frames * frame_bytes(spec) * 1.05) + (1 << 20)
    folder = Path(cache_dir)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    free = shutil.disk_usage(folder).free
    if need > free:
        raise DatasetError(
            f"the pretraining dataset needs about {need / 2**30:.2f} GiB ({frames} frames of "
            f"{spec.frame_size_px}x{spec.frame_size_px}) but {folder} has {free / 2**30:.2f} GiB free; free space, "
            f"set data.cache_dir to a larger disk, or render fewer views (data.train_views_per_room)")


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


def stale_reason(folder: str | Path) -> str | None:
    """Why a rendered dataset no longer matches what the simulator renders (another render version), or None."""
    manifest = read_manifest(folder)
    if manifest.get("kind") != "procroom" or "render_version" not in manifest:
        return None
    if manifest["render_version"] != _render_version():
        return (f"dataset {folder} was rendered by version {manifest['render_version']} of the simulator, which "
                f"now renders version {_render_version()}: it is stale")
    return None


def verify_dataset(folder: str | Path) -> dict[str, Any]:
    """Check the manifest, every shard's size and sha256, the rooms of each part, the simulator version and the
    frame size."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    stale = stale_reason(folder)
    if stale is not None:
        raise DatasetError(f"{stale}; {_fix(folder)}")
    size = manifest.get("params", {}).get("frame_size_px")
    shape = manifest.get("arrays", {}).get("rgb", {}).get("shape")
    if size is not None and shape is not None and list(shape[:2]) != [size, size]:
        raise DatasetError(f"dataset {folder} holds {shape[0]}x{shape[1]} frames but its parameters say {size}x{size} "
                           f"(data.frame_size_px); {_fix(folder)}")
    for part, entry in manifest["parts"].items():
        if manifest.get("kind") == "procroom":
            check = assert_train_rooms_only if part == "train" else assert_no_test_rooms
            check(entry.get("rooms", []), f"the {part} frames of dataset {folder}")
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
            digest = sha256_file(path)
            if digest != shard["sha256"]:
                raise DatasetError(
                    f"dataset shard {path} is corrupted (sha256 {digest[:12]}..., manifest says "
                    f"{shard['sha256'][:12]}...); {_fix(folder)}"
                )
    return manifest


def _part_entry(folder: Path, manifest: dict[str, Any], part: str) -> dict[str, Any]:
    if part not in manifest["parts"]:
        raise DatasetError(f"dataset {folder} has no {part!r} part (parts: {', '.join(manifest['parts'])})")
    return manifest["parts"][part]


def load_shard(folder: str | Path, shard: dict[str, Any]) -> dict[str, np.ndarray]:
    """One shard's arrays (``shard``: its manifest entry), checked to hold the samples the manifest records."""
    folder = Path(folder)
    path = folder / shard["file"]
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except Exception as exc:
        raise DatasetError(f"dataset shard {path} is unreadable ({exc}); {_fix(folder)}") from exc
    if any(len(v) != shard["num_samples"] for v in arrays.values()):
        raise DatasetError(f"dataset shard {path} does not hold {shard['num_samples']} samples; {_fix(folder)}")
    return arrays


def part_shards(folder: str | Path, part: str, verify: bool = True) -> list[dict[str, Any]]:
    """The manifest entries of one part's shards (every shard's size and sha256 checked first when ``verify``)."""
    folder = Path(folder)
    manifest = verify_dataset(folder) if verify else read_manifest(folder)
    return list(_part_entry(folder, manifest, part)["shards"])


def load_part(folder: str | Path, part: str, verify: bool = True) -> dict[str, np.ndarray]:
    """All samples of one part as stacked arrays (for parts that fit in memory; see :func:`load_sample`)."""
    chunks = [load_shard(folder, shard) for shard in part_shards(folder, part, verify)]
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}


def load_sample(folder: str | Path, part: str, max_frames: int, verify: bool = False) -> dict[str, np.ndarray]:
    """At most about ``max_frames`` samples of a part, from shards spread evenly over it (deterministic): what
    statistics of a part need, in bounded memory."""
    shards = part_shards(folder, part, verify)
    per_shard = max(1, shards[0]["num_samples"])
    count = min(len(shards), max(1, max_frames // per_shard))
    picks = sorted({int(i) for i in np.linspace(0, len(shards) - 1, count).round()})
    chunks = [load_shard(folder, shards[i]) for i in picks]
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
