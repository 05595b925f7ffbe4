"""Whole-scene feature tables on disk, the BatchNorm-folded fill model and the fill progress line.

:class:`mvfm.rl.rollout.FeatureTable` pushes every frame of an offline-graph scene through the frozen backbone
and head trunks once. :class:`TableStore` keeps the result on disk, so that every later run, resume, seed and
evaluation that uses the same frozen weights on the same frames loads it instead of filling it again.

On-disk format, in one folder (``rl.feature_table_dir``), per table ``<scene>-<key>``:

- ``<scene>-<key>.p<i>.npy``: part ``i`` of the frozen features, a plain float16 ``.npy`` of shape
  ``(N, ...)`` (row ``j``: the state in row ``j`` of the frame table), read with ``allow_pickle=False``;
- ``<scene>-<key>.json``: the sidecar, written last (an entry without it does not exist): format and version,
  the key's ingredients (frozen-weights fingerprint, precision, fill recipe, the frame table's sha256 and
  shape, and the engine that filled it where it is not eager: :class:`mvfm.rl.features.FrozenEngine`), the
  engine and its version, and for each part its file, shape, dtype, size in bytes, sha256 and stamp
  (:func:`part_stamp`).

Models with head trunks compute them from the scene's f_im table, stored the same way in ``<folder>/f_im/``
(keyed by the backbone's fingerprint, its own bound of the same size), so head sets on one backbone run the
backbone over a scene once (:class:`mvfm.rl.features.FeatureTable`); a model whose frozen part is the backbone
alone (a3c, savn, tdrl) uses that f_im table as its whole table.

``<key>`` is a sha256 of those ingredients, ``<scene>`` the frame table's folder name (readable only). Every
file is written to a temporary file in the same folder, fsynced and moved into place with ``os.replace``.
Opening a table checks the sidecar, each part's size, sha256, dtype and shape: on any mismatch it warns once,
naming the file, deletes the entry and the table is filled again (corrupted data is never used). A part's
sha256 is computed while it is written, and the sidecar records it with the part's stamp (size, mtime in ns and
inode, change time and device: :func:`part_stamp`, taken once the part is in place). An open whose part still
has its stamp trusts the recorded sha256 without reading the part; a part whose stamp differs (its bytes written
again, even with the old mtime set back, which moves the change time; the file replaced; a copy) is hashed in
full, and when it still matches, its new stamp is recorded in the sidecar, so it is hashed once. A sidecar
without stamps (written before stamps existed) has every part hashed at its first open, then stamped. What the
stamp cannot see is a change that leaves all five as they were: bytes that decay below the file system, or a
write within the same clock tick as the stamp; delete the table to have it filled again. An opened table is
memory-mapped (``np.load(mmap_mode="c")``), not read: lookups read the rows they index, the process holds no copy
of the table, and its resident memory grows by the pages in use (file pages the kernel can drop and read again),
not by the number of scenes. The folder is
bounded (``rl.feature_table_dir_mb``): after a write, the least recently used tables (the sidecar's mtime,
set on every load) are deleted. A per-table lock file (``flock``) makes concurrent runs that need the same table
wait for one fill instead of each filling it. Files are only ever replaced (``os.replace``) or deleted, never
rewritten in place, so a table mapped by a running process keeps its bytes while another refills or evicts it.
The frame table's sha256 is computed once per file and cached
in ``digests/`` (keyed by path, size, mtime and inode).
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import os
import re
import time
import warnings
from collections.abc import Set
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mvfm.checksums import sha256_file, verified_sha256
from mvfm.console import CountProgress
from mvfm.files import atomic_write, atomic_write_json

if TYPE_CHECKING:
    from mvfm.rl.model import MVFMModel

FORMAT = "mvfm.feature_table"
VERSION = 1
FILL_RECIPE = "batchnorm-folded/1"
"""The default fill recipe of :meth:`TableStore.key` (part of every key; changes whenever the way tables are
computed changes). f_im-only models read the f_im tables (``F_IM_RECIPE``)."""
FILL_RECIPE_SHARED_F_IM = "batchnorm-folded/2:trunks-on-float16-f_im"
"""Tables of models with head trunks: the trunks read the scene's f_im table (float16), shared by head sets."""
F_IM_RECIPE = "f_im/1:batchnorm-folded"
"""The f_im tables themselves (``<folder>/f_im/``, keyed by the backbone's fingerprint)."""


# --- small file helpers ---------------------------------------------------------------------------------


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class _HashingWriter:
    """A write-only file object that hashes what goes through it (so np.save is hashed while it writes)."""

    def __init__(self, f) -> None:
        self.f, self.digest, self.bytes = f, hashlib.sha256(), 0

    def write(self, data) -> int:
        data = memoryview(data).cast("B")
        self.digest.update(data)
        self.bytes += len(data)
        return self.f.write(data)

    def flush(self) -> None:
        self.f.flush()


_TMP_PREFIX = ".tmp-"
"""Name prefix of the temporary files the store writes; ``TableStore`` sweeps up those of killed writers."""


def _write_hashed(path: Path, write) -> tuple[int, str]:
    """``write(fileobj)`` into ``path`` atomically, hashing the bytes as they go; returns (bytes, sha256)."""
    with atomic_write(path, "wb", prefix=_TMP_PREFIX) as f:
        out = _HashingWriter(f)
        write(out)
    return out.bytes, out.digest.hexdigest()


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_json(path, data, indent=1, sort_keys=True, prefix=_TMP_PREFIX)


def part_stamp(path: str | Path) -> list[int]:
    """What a stored part's sha256 is trusted on without reading it again: [size, mtime_ns, ctime_ns, inode,
    device]. Rewriting the bytes moves mtime and ctime (setting the mtime back moves ctime again), replacing or
    copying the file gives it another inode, change time or device."""
    st = os.stat(path)
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev]


_DIGESTS: dict[tuple, str] = {}


def frames_sha256(path: str, digest_dir: str | Path | None = None) -> str:
    """sha256 of a frame table file, computed once per (path, size, mtime, inode): remembered in this process
    and, with ``digest_dir``, in a small JSON per file there."""
    path = os.path.abspath(path)
    st = os.stat(path)
    ident = (path, st.st_size, st.st_mtime_ns, st.st_ino)
    if ident in _DIGESTS:
        return _DIGESTS[ident]
    record = None
    if digest_dir is not None:
        record = Path(digest_dir) / f"{hashlib.sha256(path.encode()).hexdigest()[:20]}.json"
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            data = json.loads(record.read_text())
            if (data["path"], data["size"], data["mtime_ns"], data["ino"]) == ident and len(data["sha256"]) == 64:
                _DIGESTS[ident] = data["sha256"]
                return data["sha256"]
    digest = sha256_file(path)
    _DIGESTS[ident] = digest
    if record is not None:
        with contextlib.suppress(OSError):
            record.parent.mkdir(parents=True, exist_ok=True)
            _write_json(record, {"path": path, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "ino": st.st_ino,
                                 "sha256": digest})
    return digest


# --- the store ------------------------------------------------------------------------------------------


class TableError(ValueError):
    """A stored table does not match its sidecar (checksum, shape, dtype, format)."""


class TableStore:
    """Feature tables on disk in ``folder``, bounded to ``max_megabytes`` (see the module docstring)."""

    def __init__(self, folder: str | Path, max_megabytes: float) -> None:
        self.folder = Path(folder)
        self.max_bytes = int(max_megabytes * 2**20)
        self.loads = 0
        self.hashed = 0
        self.saves = 0
        self.evicted = 0
        self._warned: set[str] = set()
        self._disabled = False

    # -- keys ----------------------------------------------------------------------------------------
    def key(self, fingerprint: str, precision: str, frames_path: str, frames_shape, fill: str = FILL_RECIPE,
            engine: str = "eager") -> tuple[str, dict]:
        """(file stem, key ingredients) of the table of ``frames_path`` computed by the given frozen stack on
        ``engine`` (:mod:`mvfm.perception.engines`; eager's key has no engine entry, as before engines existed)."""
        ingredients = {
            "format": FORMAT, "version": VERSION, "fill": fill, "frozen_fingerprint": fingerprint,
            "precision": precision, "frames_sha256": frames_sha256(frames_path, self.folder / "digests"),
            "frames_shape": [int(s) for s in frames_shape],
        }
        if engine != "eager":
            ingredients["engine"] = engine
        key = hashlib.sha256(json.dumps(ingredients, sort_keys=True).encode()).hexdigest()[:24]
        scene = re.sub(r"[^A-Za-z0-9_.=+-]", "_", os.path.basename(os.path.dirname(os.path.abspath(frames_path))))
        return f"{scene[:80]}-{key}", ingredients

    def sidecar(self, stem: str) -> Path:
        return self.folder / f"{stem}.json"

    def part_path(self, stem: str, i: int) -> Path:
        return self.folder / f"{stem}.p{i}.npy"

    @contextlib.contextmanager
    def lock(self, stem: str):
        """Hold ``<stem>.lock`` (flock): one process fills a table while the others wait, then load it."""
        try:
            import fcntl

            self.folder.mkdir(parents=True, exist_ok=True)
            f = open(self.folder / f"{stem}.lock", "a+b")  # closed below
        except (ImportError, OSError):
            yield
            return
        try:
            fcntl.flock(f, fcntl.LOCK_EX)
            yield
        finally:
            with contextlib.suppress(OSError):
                fcntl.flock(f, fcntl.LOCK_UN)
            f.close()

    # -- read ----------------------------------------------------------------------------------------
    def load(self, stem: str, ingredients: dict, part_shapes: list[tuple[int, ...]] | None = None
             ) -> tuple[torch.Tensor, ...] | None:
        """The stored table, float16 CPU tensors memory-mapped from its parts, or None when there is none; a
        damaged one is deleted (warned). A part is hashed only where its stamp differs from the sidecar's (see
        the module docstring); ``hashed`` counts the parts this store has hashed."""
        side = self.sidecar(stem)
        if not side.is_file():
            return None
        try:
            parts = self._read(stem, side, ingredients, part_shapes)
        except FileNotFoundError:  # evicted or replaced while we read: fill it again
            return None
        except (TableError, OSError, ValueError, KeyError, TypeError) as exc:
            self._damaged(stem, exc)
            return None
        now = time.time_ns()
        with contextlib.suppress(OSError):
            os.utime(side, ns=(now, now))  # least recently used is what the size bound deletes first
        self.loads += 1
        return parts

    def _read(self, stem: str, side: Path, ingredients: dict, part_shapes) -> tuple[torch.Tensor, ...]:
        try:
            meta = json.loads(side.read_text())
        except json.JSONDecodeError as exc:
            raise TableError(f"{side} is not valid JSON ({exc})") from exc
        if meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise TableError(f"{side} has format {meta.get('format')!r} version {meta.get('version')!r}, "
                             f"expected {FORMAT!r} version {VERSION}")
        if meta.get("key") != ingredients:
            raise TableError(f"{side} was written for another key than its file name says")
        rows = int(ingredients["frames_shape"][0])
        entries = meta["parts"]
        if part_shapes is not None and [tuple(e["shape"]) for e in entries] != [(rows, *s) for s in part_shapes]:
            raise TableError(f"{side} holds parts {[e['shape'] for e in entries]}, the model computes "
                             f"{[[rows, *s] for s in part_shapes]}")
        out, restamped = [], False
        for i, e in enumerate(entries):
            path = self.part_path(stem, i)
            if e["file"] != path.name:
                raise TableError(f"{side} names part {i} {e['file']!r}, expected {path.name!r}")
            size = path.stat().st_size
            if size != e["bytes"]:
                raise TableError(f"{path} holds {size} bytes, its sidecar says {e['bytes']}")
            stamp = part_stamp(path)
            if e.get("stamp") != stamp:  # written, replaced or copied since its sha256 was recorded: hash it
                self.hashed += 1
                digest = verified_sha256(path, e["sha256"])
                if digest != e["sha256"]:
                    raise TableError(f"{path} has sha256 {digest[:12]}..., its sidecar says {e['sha256'][:12]}... "
                                     "(its bytes changed after the table was written)")
                e["stamp"], restamped = stamp, True
            # copy-on-write: torch wants writable memory, and a write (none is made) would stay in this process
            arr = np.load(path, mmap_mode="c", allow_pickle=False)
            if arr.dtype != np.float16 or list(arr.shape) != list(e["shape"]) or arr.shape[0] != rows:
                raise TableError(f"{path} holds {arr.dtype} {list(arr.shape)}, expected float16 {e['shape']} "
                                 f"({rows} states)")
            out.append(torch.from_numpy(arr))
        if not out:
            raise TableError(f"{side} lists no parts")
        if restamped:  # the parts hashed here are not hashed again while they keep their new stamps
            with contextlib.suppress(OSError):
                if side.exists():  # not evicted meanwhile: a sidecar must not outlive its parts
                    _write_json(side, meta)
        return tuple(out)

    def _damaged(self, stem: str, exc: BaseException) -> None:
        name = str(self.sidecar(stem))
        if name not in self._warned:
            self._warned.add(name)
            warnings.warn(f"feature table {name} is damaged ({exc}); deleting it and filling the table again",
                          stacklevel=3)
        self.delete(stem)

    # -- write ---------------------------------------------------------------------------------------
    def holds(self, nbytes: int) -> bool:
        """Whether a table of ``nbytes`` is written here (within the bound, in a folder that took every write)."""
        return not self._disabled and nbytes <= self.max_bytes

    def save(self, stem: str, ingredients: dict, parts: tuple[torch.Tensor, ...], info: dict | None = None
             ) -> Path | None:
        """Write a table (float16 parts) and its sidecar atomically, then apply the size bound. Returns the
        sidecar's path, or None when the table is larger than the bound or the folder cannot be written."""
        if not self.holds(sum(int(p.numel()) * 2 for p in parts)):
            return None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            entries = []
            for i, p in enumerate(parts):
                arr = p.detach().cpu().contiguous().numpy()
                if arr.dtype != np.float16:
                    raise TypeError(f"feature table parts must be float16, got {arr.dtype}")
                path = self.part_path(stem, i)
                size, digest = _write_hashed(path, lambda f, a=arr: np.save(f, a, allow_pickle=False))
                entries.append({"file": path.name, "shape": list(arr.shape), "dtype": "float16", "bytes": size,
                                "sha256": digest, "stamp": part_stamp(path)})  # hashed as written, stamped in place
            meta = {"format": FORMAT, "version": VERSION, "key": ingredients, "parts": entries,
                    "torch": torch.__version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **(info or {})}
            side = self.sidecar(stem)
            _write_json(side, meta)  # the commit point: an entry exists once its sidecar does
            now = time.time_ns()
            os.utime(side, ns=(now, now))
            _fsync_dir(self.folder)
        except OSError as exc:
            self._disabled = True
            warnings.warn(f"cannot write feature tables to {self.folder} ({exc}); keeping them in memory only",
                          stacklevel=3)
            return None
        self.saves += 1
        self.evict(keep={stem})
        return side

    def delete(self, stem: str) -> None:
        """Remove a table (the sidecar first, so that it stops existing before its parts go)."""
        with contextlib.suppress(OSError):
            self.sidecar(stem).unlink()
        for path in self.folder.glob(f"{glob_escape(stem)}.p*.npy"):
            with contextlib.suppress(OSError):
                path.unlink()

    def entries(self) -> list[tuple[str, int, int]]:
        """(stem, bytes, last use in ns) of every stored table."""
        out = []
        for side in self.folder.glob("*.json"):
            stem = side.name[: -len(".json")]
            try:
                used = side.stat().st_mtime_ns
                size = sum(int(e["bytes"]) for e in json.loads(side.read_text())["parts"])
            except FileNotFoundError:
                continue
            except (OSError, ValueError, KeyError, TypeError):
                size, used = sum(p.stat().st_size for p in self.folder.glob(f"{glob_escape(stem)}.p*.npy")), 0
            out.append((stem, size, used))
        return out

    def evict(self, keep: Set[str] = frozenset()) -> None:
        """Delete the least recently used tables until the folder is within its bound; also the leftovers of
        interrupted writes (temp files, parts without a sidecar) older than an hour."""
        stale = time.time() - 3600
        for path in [*self.folder.glob(f"{_TMP_PREFIX}*"), *self.folder.glob("*.p*.npy")]:
            with contextlib.suppress(OSError):
                if path.name.startswith(_TMP_PREFIX) or not self.sidecar(path.name.rsplit(".p", 1)[0]).exists():
                    if path.stat().st_mtime < stale:
                        path.unlink()
        entries = sorted(self.entries(), key=lambda e: e[2])
        total = sum(e[1] for e in entries)
        for stem, size, _used in entries:
            if total <= self.max_bytes:
                break
            if stem in keep:
                continue
            self.delete(stem)
            with contextlib.suppress(OSError):
                (self.folder / f"{stem}.lock").unlink()
            total -= size
            self.evicted += 1


def glob_escape(name: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", name)


# --- the fill model -------------------------------------------------------------------------------------


def fill_model(model: MVFMModel) -> tuple[MVFMModel, int]:
    """A copy of the policy model whose ``frozen_features`` runs with BatchNorm folded into the convolutions.

    The backbone is folded by :func:`mvfm.perception.inference.fold_batchnorm`, each head trunk (a ``torch.fx``
    graph) by ``torch.fx.experimental.optimization.fuse``; folding happens in float32 and is checked against
    the unfolded part on a probe input (a part whose check fails stays unfolded); bf16 stacks are cast back
    afterwards. Returns ``(copy, number of folded BatchNorms)``.
    """
    from mvfm.perception.inference import cast_frozen, fold_batchnorm

    dtype = getattr(model, "_frozen_dtype", torch.float32)
    m = copy.deepcopy(model)  # the whole model: its head splits keep sharing the copied modules
    h, w = m.frame_hw
    gen = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (1, h, w, 3), dtype=torch.uint8, generator=gen)
    device = next(iter(m.parameters()), torch.empty(0)).device  # a parameter-free backbone (ground truth) too
    x = m.backbone.normalize(rgb.to(device))
    backbone = m.backbone.float()
    folded, folds = fold_batchnorm(backbone, probe=lambda b: b(x))
    with torch.inference_mode():
        f_im = backbone(x)
    for split in m.splits.values():
        if not split.split_ok:
            continue
        trunk = split.trunk_fn.float()
        fused = _fuse_trunk(trunk, f_im)
        if fused is not None:
            n = _count_bn(trunk) - _count_bn(fused)
            split.trunk_fn, folds = fused, folds + n
        if dtype != torch.float32:
            cast_frozen(split.trunk_fn, dtype)
    if dtype != torch.float32:
        cast_frozen(folded, dtype)
    m.backbone = folded
    return m.eval(), folds


def _count_bn(module: torch.nn.Module) -> int:
    return sum(isinstance(x, torch.nn.modules.batchnorm._BatchNorm) for x in module.modules())


def _fuse_trunk(trunk: torch.nn.Module, f_im: torch.Tensor) -> torch.nn.Module | None:
    if _count_bn(trunk) == 0:
        return None
    try:
        from torch.fx.experimental.optimization import fuse

        fused = fuse(trunk.eval(), inplace=False)
        with torch.inference_mode():
            ref, got = trunk(f_im), fused(f_im)
        for r, g in zip(ref, got):
            if r.shape != g.shape or not torch.allclose(r.float(), g.float(), rtol=1e-3, atol=1e-4):
                return None
        return fused
    except Exception:  # an untraceable or unusual trunk: fill it unfolded
        return None


# --- progress -------------------------------------------------------------------------------------------


class FillProgress(CountProgress):
    """One throttled progress line on stderr while a table fills: states done / total and states/s."""

    def __init__(self, name: str, total: int, stream=None, every_s: float | None = None) -> None:
        super().__init__(f"feature table {name}", total, "filled", "fill", stream, every_s)


__all__ = ["FORMAT", "VERSION", "FillProgress", "TableError", "TableStore", "fill_model", "frames_sha256"]
