"""Frozen features for RL: the per-state LRU cache and the whole-scene feature tables (offline-graph envs).

Moved out of :mod:`mvfm.rl.rollout` (which re-exports the names), so the collector and the feature stores
can be read apart.
"""

from __future__ import annotations

import os
import threading
import time
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch

if TYPE_CHECKING:
    from mvfm.perception.engines import Selection
    from mvfm.rl.model import MVFMModel


class Preempted(Exception):
    """Collection was stopped on request (SIGTERM/SIGUSR1: :meth:`RolloutDataset.preempt`); the partial rollout or
    table is dropped, the learner ends the run at the last completed update."""


def _nbytes(parts) -> int:
    return sum(p.numel() * p.element_size() for p in parts)


class FeatureCache:
    """LRU cache of frozen features per state key, bounded in bytes (stored in float16)."""

    def __init__(self, max_megabytes: float) -> None:
        self.max_bytes = int(max_megabytes * 2**20)
        self.bytes = 0
        self.hits = 0
        self.misses = 0
        self._data: OrderedDict[str, tuple] = OrderedDict()

    def __len__(self) -> int:
        return len(self._data)

    def get(self, key: str):
        entry = self._data.get(key)
        if entry is None:
            self.misses += 1
            return None
        self._data.move_to_end(key)
        self.hits += 1
        return entry

    def put(self, key: str, parts: tuple) -> None:
        if key in self._data:
            return
        size = _nbytes(parts)
        if size > self.max_bytes:
            return
        self._data[key] = parts
        self.bytes += size
        while self.bytes > self.max_bytes:
            _, old = self._data.popitem(last=False)
            self.bytes -= _nbytes(old)


class _Entry(NamedTuple):
    """An open whole-scene table."""

    parts: tuple[torch.Tensor, ...]
    held: int
    """Bytes it holds in memory: 0 for a table memory-mapped from the store."""
    sidecar: Path | None
    """The stored table it is mapped from (None: in memory only)."""


class FeatureTable:
    """Frozen features of every state of an offline-graph scene, computed in one batched pass per scene.

    Offline-graph envs report in ``info`` that an observation's frame is row ``frame_index`` of the
    ``(N, H, W, 3)`` uint8 ``.npy`` at ``frame_table``. The first time a table is seen, all N frames go through
    the frozen part (``batch`` frames at a time, no autograd, BatchNorm folded: :func:`mvfm.rl.tables.fill_model`)
    with a progress line on stderr, and the result is kept as float16 ``(N, ...)`` tensors; afterwards every
    lookup is one ``index_select`` per part, with no per-state Python work and no misses.

    With ``disk_dir``, every filled table is also stored there (:class:`mvfm.rl.tables.TableStore`, bounded by
    ``disk_megabytes``), keyed by :func:`frozen_fingerprint` and the frame table's sha256, and loaded from there
    instead of filled whenever the same frozen weights meet the same frames again (another run, resume, seed).
    A stored table, loaded or just filled, is memory-mapped from its files: lookups read the rows they index, so
    resident memory grows by the pages in use, not by the number of scenes, and any table within the disk bound
    is used, however large. Tables held in memory (no ``disk_dir``, a table over the disk bound or a folder that
    cannot be written) are bounded by ``max_megabytes``: least recently used first, they are dropped (a table over
    the bound falls back to the per-state cache: :meth:`fits`). ``fills`` counts tables brought into use,
    ``computed`` and ``loaded`` how; ``fill_s`` is their time.

    Head sets share the backbone pass: a model with head trunks (or a core's derived inputs) computes them from
    the scene's f_im table, kept in ``<disk_dir>/f_im/`` under :func:`f_im_fingerprint` (same bound), so the
    models of a comparison on one pretrained stack (A, B, C, D, RPLS, SP ...) run the backbone, most of a fill's
    cost, over a scene once. The trunks always read f_im rounded to float16, the precision tables store, so a
    table does not depend on which model filled f_im first.
    A model whose frozen part is the backbone alone (a3c, savn, tdrl) uses the scene's f_im table as its table.
    """

    def __init__(self, model, max_megabytes: float, batch: int = 64, device="cpu", disk_dir: str | None = None,
                 disk_megabytes: float = 8192, progress: bool = True, engine: str = "eager") -> None:
        self.model = model
        self.max_bytes = int(max_megabytes * 2**20)
        self.batch = batch
        self.device = torch.device(device)
        self.fills = 0
        self.computed = 0
        self.loaded = 0
        self.fill_s = 0.0
        self.lookups = 0
        self.progress = progress
        self._tables: OrderedDict[str, _Entry] = OrderedDict()
        self._rows: dict[str, int] = {}
        self.store = None
        self.f_im_store = None
        if disk_dir is not None:
            from mvfm.rl.tables import TableStore

            self.store = TableStore(disk_dir, disk_megabytes)
            self.f_im_store = TableStore(os.path.join(disk_dir, "f_im"), disk_megabytes)
        self.f_im_loaded = 0
        """f_im tables read from the store instead of running the backbone (another head set filled them)."""
        record_dir = os.path.join(disk_dir, "engines") if disk_dir is not None else None
        self.engine = FrozenEngine(engine, record_dir, self.device)
        """The engine the frozen stack fills tables on (``model.frozen_engine``; chosen at the first fill)."""
        self.table_engines: dict[str, int] = {}
        """Tables brought into use, by the engine that filled them (loaded ones: the one their key names)."""
        self._filler: MVFMModel | None = None
        """The BatchNorm-folded copy of the model that fills tables (made at the first fill)."""
        self._folds = 0
        self._f_im_engine = "eager"
        """The engine of the f_im table read or filled last."""
        self._fingerprint: str | None = None
        self.stop: threading.Event | None = None
        """Set (by a SIGTERM/SIGUSR1 handler) to abandon a fill between two batches: :class:`Preempted` is raised."""

    def __len__(self) -> int:
        return sum(e.parts[0].shape[0] for e in self._tables.values())

    @property
    def bytes(self) -> int:
        """Bytes of the open tables held in memory (the memory-mapped ones hold none), at most ``max_megabytes``
        but for the table in use."""
        return sum(e.held for e in self._tables.values())

    def share(self, other: FeatureTable) -> None:
        """Use ``other``'s tables (same frozen weights required: checked by :func:`frozen_fingerprint`)."""
        if frozen_fingerprint(self.model) != frozen_fingerprint(other.model):
            raise ValueError("feature tables can only be shared between models with identical frozen weights")
        self._tables = other._tables

    def fits(self, path: str) -> bool:
        """Whether the table at ``path`` is used (else per-state caching is): it is open, or it will be stored in
        ``disk_dir`` (within its bound: memory-mapped, whatever its size), or it fits the memory bound."""
        if path in self._tables:
            return True
        if path not in self._rows:
            self._rows[path] = _table_rows(path)
        size = self.entry_bytes() * self._rows[path]
        return size <= self.max_bytes or (self.store is not None and self.store.holds(size))

    def entry_bytes(self) -> int:
        if not hasattr(self, "_entry_bytes"):
            h, w = self.model.frame_hw
            with torch.inference_mode():
                parts = self.model.frozen_features(torch.zeros(1, h, w, 3, dtype=torch.uint8, device=self.device))
            self._part_shapes = [tuple(p.shape[1:]) for p in parts]
            self._entry_bytes = sum(p[0].numel() * 2 for p in parts)
        return self._entry_bytes

    def fingerprint(self) -> str:
        if self._fingerprint is None:
            self._fingerprint = frozen_fingerprint(self.model)
        return self._fingerprint

    def table(self, path: str) -> tuple[torch.Tensor, ...]:
        entry = self._tables.get(path)
        if entry is not None:
            self._tables.move_to_end(path)
            return entry.parts
        t0 = time.perf_counter()
        frames = np.load(path, mmap_mode="r")
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"frame table {path} holds {frames.dtype} {frames.shape}, expected (N, H, W, 3) uint8 "
                             "frames; delete the offline cache folder so that the env renders it again")
        self._drop_deleted()
        sidecar: Path | None = None
        if self.store is None:
            parts, _ = self._compute(path, frames)
            self._count_engine(self.engine.engine or "eager")
        elif self.model.frozen_is_f_im:  # its table is the scene's f_im table, shared with every head set
            f_im, stored, sidecar = self._f_im(path, frames, whole_table=True)
            parts = (f_im if sidecar is not None else f_im.to(self.device),)
            if stored:
                self._say_loaded(path, frames, "the f_im tables", t0, self._f_im_engine)
            else:
                self.computed += 1
            self._count_engine(self._f_im_engine)
        else:
            from mvfm.rl.tables import FILL_RECIPE_SHARED_F_IM

            precision = getattr(self.model, "frozen_precision", "fp32")

            def key(engine: str) -> tuple[str, dict]:
                assert self.store is not None
                return self.store.key(self.fingerprint(), precision, path, frames.shape, fill=FILL_RECIPE_SHARED_F_IM,
                                      engine=engine)

            with self.store.lock(key("eager")[0]):  # eager's stem locks the scene's table on every engine
                for engine in self.engine.readable():
                    stem, ingredients = key(engine)
                    loaded = self.store.load(stem, ingredients, getattr(self, "_part_shapes", None))
                    if loaded is not None:
                        parts, sidecar = loaded, self.store.sidecar(stem)
                        self._say_loaded(path, frames, str(sidecar), t0, engine)
                        break
                else:
                    engine = self._choose(frames)
                    stem, ingredients = key(engine)
                    parts, sidecar = self._compute(path, frames, self.store, stem, ingredients)
            self._count_engine(engine)
        self._tables[path] = _Entry(parts, 0 if sidecar is not None else _nbytes(parts), sidecar)
        while self.bytes > self.max_bytes:  # in-memory tables, least recently used first, never the one in use
            victim = next((p for p, e in self._tables.items() if e.held and p != path), None)
            if victim is None:
                break
            del self._tables[victim]
        self.fills += 1
        self.fill_s += time.perf_counter() - t0
        return parts

    def _drop_deleted(self) -> None:
        """Close the mapped tables whose files were deleted (evicted by the disk bound, here or by another run): a
        mapping keeps a deleted file's disk space in use. A scene of one of them is opened (or filled) again."""
        for path, entry in list(self._tables.items()):
            if entry.sidecar is not None and not entry.sidecar.exists():
                del self._tables[path]

    def _say_loaded(self, path: str, frames: np.ndarray, source: str, t0: float, engine: str = "eager") -> None:
        """Count a table read from disk instead of filled, with its progress line (naming an engine other than
        eager that filled it)."""
        self.loaded += 1
        if self.progress:  # once per table and source: every agent of a parallel evaluation loads the same ones
            from mvfm.console import once

            by = "" if engine == "eager" else f" (filled on {engine})"
            once(f"feature table {path} {source}", f"feature table {os.path.basename(os.path.dirname(path))}: "
                 f"{frames.shape[0]} states loaded from {source}{by} in {time.perf_counter() - t0:.1f} s")

    def _count_engine(self, engine: str) -> None:
        self.table_engines[engine] = self.table_engines.get(engine, 0) + 1

    def _fill_model(self) -> MVFMModel:
        """The BatchNorm-folded copy of the model that fills tables (made once)."""
        if self._filler is None:
            from mvfm.rl.tables import fill_model

            self._filler, self._folds = fill_model(self.model)
        return self._filler

    def _choose(self, frames: np.ndarray) -> str:
        """The engine tables are filled on (chosen once, on a batch of ``frames``: :class:`FrozenEngine`)."""
        if self.engine.engine is None:
            rows = np.arange(self.batch) % frames.shape[0]  # a full batch, whatever the scene's size
            threads = torch.get_num_threads()
            torch.set_num_threads(max(threads, fill_threads()))  # what the fill runs with
            try:
                self.engine.choose(self._fill_model(), torch.from_numpy(np.array(frames[rows])).to(self.device),
                                   self.fingerprint(), max(threads, fill_threads()))
            finally:
                torch.set_num_threads(threads)
        assert self.engine.engine is not None
        return self.engine.engine

    def _compute(self, path: str, frames: np.ndarray, store=None, stem: str = "", key=None
                 ) -> tuple[tuple[torch.Tensor, ...], Path | None]:
        """All frames through the frozen part with BatchNorm folded (a progress line on stderr), float16; stored
        in ``store`` when given and mapped from there (:meth:`_keep`). A model with trunks reads the scene's f_im
        table (:meth:`_f_im`). Returns the parts and the sidecar they are mapped from (None: in memory)."""
        t0 = time.perf_counter()
        filler = self._fill_model()
        run = self.engine
        self._choose(frames)
        name = os.path.basename(os.path.dirname(path))
        if self.model.frozen_is_f_im:
            entry, progress = self._batched(name, frames.shape[0],
                                            lambda a, b: run.trunks(filler, run.backbone(filler, self._rgb(frames, a, b))))
            f_im_engine = run.engine
        else:
            f_im, stored, _ = self._f_im(path, frames)
            self.f_im_loaded += int(stored)
            f_im_engine = self._f_im_engine
            dtype = getattr(filler, "_frozen_dtype", torch.float32)
            entry, progress = self._batched(name, frames.shape[0],
                                            lambda a, b: run.trunks(filler, f_im[a:b].to(self.device, dtype)))
        note, saved = "", None
        if store is not None:
            info = {"frames_path": os.path.abspath(path), "fill_s": time.perf_counter() - t0,
                    "batchnorms_folded": self._folds, **run.info(f_im_engine)}
            entry, saved = self._keep(store, stem, key, entry, info)
            note = f", saved to {saved}" if saved is not None else ", not saved (over the disk bound, or the folder is not writable)"
        if progress is not None:
            progress.close(note)
        self.computed += 1
        return entry, saved

    @staticmethod
    def _keep(store, stem: str, key: dict, parts: tuple[torch.Tensor, ...], info: dict
              ) -> tuple[tuple[torch.Tensor, ...], Path | None]:
        """Store a filled table and map it back from its files, so that the filled tensors are freed (their sha256
        was computed as they were written and their stamps recorded: not hashed again). Returns the parts to use and their sidecar, or the
        filled parts and None where the table was not stored."""
        saved = store.save(stem, key, tuple(p.cpu() for p in parts), info)
        if saved is not None:
            mapped = store.load(stem, key)
            if mapped is not None:
                return mapped, saved
        return parts, None

    def _f_im(self, path: str, frames: np.ndarray, whole_table: bool = False
              ) -> tuple[torch.Tensor, bool, Path | None]:
        """The scene's f_im, float16 (N, C, h, w), whether it came from the f_im store (another model on this
        backbone filled it) rather than being computed (and stored), and the sidecar it is mapped from (None: in
        memory). It is the whole table of an f_im-only model (a3c, savn, tdrl; ``whole_table``: its progress line
        names the scene alone, as every table's) and the input of a model's head trunks."""
        from mvfm.rl.tables import F_IM_RECIPE

        store = self.f_im_store
        name = ("" if whole_table else "f_im ") + os.path.basename(os.path.dirname(path))  # its progress line

        def compute(stem: str = "", key: dict | None = None) -> tuple[torch.Tensor, Path | None]:
            filler = self._fill_model()
            run = self.engine
            self._choose(frames)
            (f_im,), progress = self._batched(name, frames.shape[0],
                                              lambda a, b: (run.backbone(filler, self._rgb(frames, a, b)),))
            self._f_im_engine = run.engine or "eager"
            note, saved = "", None
            if store is not None:
                assert key is not None  # given with the store
                info = {"frames_path": os.path.abspath(path), **run.info()}
                (f_im,), saved = self._keep(store, stem, key, (f_im,), info)
                note = f", saved to {saved}" if saved is not None else ", not saved (over the disk bound)"
            if progress is not None:
                progress.close(note)
            return f_im, saved

        if store is None:
            return compute()[0], False, None
        precision = getattr(self.model, "frozen_precision", "fp32")

        def key(engine: str) -> tuple[str, dict]:
            assert store is not None
            return store.key(f_im_fingerprint(self.model), precision, path, frames.shape, fill=F_IM_RECIPE,
                             engine=engine)

        with store.lock(key("eager")[0]):  # eager's stem locks the scene's f_im table on every engine
            for engine in self.engine.readable():
                stem, ingredients = key(engine)
                loaded = store.load(stem, ingredients)
                if loaded is not None:
                    self._f_im_engine = engine
                    return loaded[0], True, store.sidecar(stem)
            f_im, saved = compute(*key(self._choose(frames)))
            return f_im, False, saved

    def _rgb(self, frames: np.ndarray, start: int, stop: int) -> torch.Tensor:
        return torch.from_numpy(np.array(frames[start:stop])).to(self.device)

    def _batched(self, name: str, total: int, compute) -> tuple[tuple[torch.Tensor, ...], Any]:
        """``compute(start, stop)`` over all rows, ``batch`` at a time, no autograd, float16, with the preemption
        check; returns the parts and the open progress line (None without progress), which the caller closes."""
        from mvfm.rl.tables import FillProgress

        progress = FillProgress(name, int(total)) if self.progress else None
        chunks: list[tuple[torch.Tensor, ...]] = []
        threads = torch.get_num_threads()
        torch.set_num_threads(max(threads, fill_threads()))  # the learner waits for the table anyway
        try:
            with torch.inference_mode():
                for start in range(0, total, self.batch):
                    if self.stop is not None and self.stop.is_set():
                        if progress is not None:
                            progress.abandon(start)
                        raise Preempted(f"feature table {name}: fill abandoned at {start}/{total} states")
                    parts = compute(start, min(start + self.batch, total))
                    chunks.append(tuple(p.to(torch.float16) for p in parts))
                    if progress is not None:
                        progress.update(min(start + self.batch, total))
        finally:
            torch.set_num_threads(threads)
        return tuple(torch.cat([c[n] for c in chunks]) for n in range(len(chunks[0]))), progress

    def lookup(self, paths: list[str], indices: np.ndarray) -> tuple[torch.Tensor, ...]:
        """Features (float32, on ``device``) of the states ``indices[i]`` of tables ``paths[i]``: the rows are
        gathered from the table (a mapped one reads just those pages) before they are converted and moved."""
        self.lookups += len(paths)
        idx = torch.as_tensor(np.asarray(indices, dtype=np.int64))
        first = paths[0]
        if all(p == first for p in paths):
            return tuple(self._rows_of(t, idx) for t in self.table(first))
        out = None
        for path in dict.fromkeys(paths):
            rows = torch.as_tensor([i for i, p in enumerate(paths) if p == path])
            parts = tuple(self._rows_of(t, idx[rows]) for t in self.table(path))
            if out is None:
                out = [torch.empty(len(paths), *p.shape[1:], device=self.device) for p in parts]
            for o, p in zip(out, parts):
                o[rows.to(self.device)] = p
        assert out is not None  # paths is not empty (paths[0] above)
        return tuple(out)

    def _rows_of(self, part: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        return part.index_select(0, idx.to(part.device)).to(self.device, torch.float32)


class FrozenEngine:
    """The engine a model's frozen stack runs on (``model.frozen_engine``: :mod:`mvfm.perception.engines`).

    ``eager`` runs the model's own ``frozen_backbone`` / ``frozen_from_f_im`` (the tables of today, bit for bit).
    Another request is resolved at the first batch (:meth:`choose`): ``auto`` calibrates the stack (backbone and
    head trunks as one module) on that batch or reads the recorded choice; a named engine is built and checked
    against eager. The backbone and the trunks are then each built on the chosen engine (the fill runs them apart:
    the trunks read the scene's float16 f_im table). Engines other than eager run fp32 stacks on the CPU only: a
    bf16 stack or another device runs eager (a named engine there is an error). A named engine that is not
    installed is an error at construction, naming the extra to install.

    Tables filled on an engine other than eager are keyed by it (:meth:`mvfm.rl.tables.TableStore.key`) and name
    it in their sidecar. A run on eager reads eager's tables only; a run on ``auto`` or a named engine reads a
    stored table of any engine (:meth:`readable`, eager's first): each is within
    :data:`~mvfm.perception.engines.ENGINE_TOLERANCE` of eager's (checked when the engine was chosen), the same
    order as the float16 rounding every table has, so such a run may mix tables of several engines;
    :attr:`FeatureTable.table_engines` counts them."""

    def __init__(self, requested: str = "eager", record_dir: str | None = None, device="cpu") -> None:
        from mvfm.perception import engines

        self.requested = engines.resolve_request(requested)
        if self.requested in engines.EXTRAS and not engines.installed(self.requested):
            raise engines.EngineUnavailable(f"model.frozen_engine={self.requested}: {self.requested} is not "
                                            f"installed; {engines.install_hint(self.requested)} (or use "
                                            "model.frozen_engine=auto)")
        self.record_dir = record_dir
        self.device = torch.device(device)
        self.engine: str | None = "eager" if self.requested == "eager" else None
        """The engine in use (None until :meth:`choose`)."""
        self.selection: Selection | None = None
        """What :func:`mvfm.perception.engines.select` returned (None: eager without selecting)."""
        self._calls: dict[str, Any] = {}

    def readable(self) -> list[str]:
        """The engines whose stored tables this run reads, in the order it looks for them."""
        from mvfm.perception.engines import ENGINES

        return ["eager"] if self.requested == "eager" else list(ENGINES)

    def _usable(self, model) -> bool:
        fp32 = getattr(model, "_frozen_dtype", torch.float32) == torch.float32
        if fp32 and self.device.type == "cpu":
            return True
        if self.requested != "auto":
            raise ValueError(f"model.frozen_engine={self.requested} runs fp32 stacks on the CPU; this one is "
                             f"{getattr(model, 'frozen_precision', 'fp32')} on {self.device}: use auto or eager")
        return False

    def choose(self, model, rgb: torch.Tensor, fingerprint: str, threads: int) -> str:
        """Resolve the engine on a batch of (B, H, W, 3) uint8 frames and build the stack on it (once)."""
        if self.engine is not None:
            return self.engine
        if not self._usable(model):
            self.engine = "eager"
            return self.engine
        import warnings

        from mvfm.perception.engines import build, select

        with torch.inference_mode():
            x = model.backbone.normalize(rgb).float()
            f_im = model.backbone(x).to(torch.float16).float()  # what the fill's trunks read
        self.selection = select(self.requested, _FrozenPart(model, "stack"), x, fingerprint, threads, self.record_dir)
        engine = self.selection.engine
        if engine != "eager":
            try:
                self._calls["stack"] = self.selection.call
                self._calls["backbone"] = build(engine, _FrozenPart(model, "backbone"), x, threads)
                if not model.frozen_is_f_im:
                    self._calls["trunks"] = build(engine, _FrozenPart(model, "trunks"), f_im, threads)
            except Exception as exc:
                if self.requested != "auto":
                    raise
                warnings.warn(f"frozen engine {engine} failed to build a part of the stack ({type(exc).__name__}: "
                              f"{exc}); using eager", stacklevel=2)
                engine, self._calls = "eager", {}
        self.engine = engine
        return engine

    def backbone(self, model, rgb: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 frames -> f_im (``model.frozen_backbone`` on eager)."""
        if self.engine in (None, "eager"):
            return model.frozen_backbone(rgb)
        return self._calls["backbone"](model.backbone.normalize(rgb).float())[0]

    def trunks(self, model, f_im: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """f_im -> the frozen features (``model.frozen_from_f_im`` on eager)."""
        if self.engine in (None, "eager") or model.frozen_is_f_im:
            return model.frozen_from_f_im(f_im)
        return self._calls["trunks"](f_im)

    def features(self, model, rgb: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(B, H, W, 3) uint8 frames -> the frozen features in one call of the stack (``model.frozen_features``
        on eager; the engine is chosen on the first call's frames)."""
        if self.engine is None:
            self.choose(model, rgb, frozen_fingerprint(model), torch.get_num_threads())
        if self.engine == "eager":
            return model.frozen_features(rgb)
        return self._calls["stack"](model.backbone.normalize(rgb).float())

    def info(self, f_im_engine: str | None = None) -> dict[str, Any]:
        """What a table's sidecar records of the engine that filled it."""
        from mvfm.perception.engines import version

        engine = self.engine or "eager"
        out: dict[str, Any] = {"engine": engine, "engine_version": version(engine), "engine_requested": self.requested}
        if f_im_engine is not None:
            out["f_im_engine"] = f_im_engine
        return out


class _FrozenPart(torch.nn.Module):
    """A part of a model's frozen stack as a module of one tensor, for the engines: ``backbone`` (normalised frames
    -> f_im), ``trunks`` (f_im -> the frozen features) or ``stack`` (both)."""

    def __init__(self, model, part: str) -> None:
        super().__init__()
        self.model, self.part = model, part

    def forward(self, x: torch.Tensor):
        if self.part == "backbone":
            return self.model.backbone(x)
        if self.part == "trunks":
            return self.model.frozen_from_f_im(x)
        return self.model.frozen_from_f_im(self.model.backbone(x))


def fill_threads() -> int:
    """Threads of a table fill: every core, or ``OMP_NUM_THREADS`` where it is set (a share of a shared machine:
    more threads than cores, with other processes busy, spin against each other and are slower than one)."""
    limit = os.environ.get("OMP_NUM_THREADS", "")
    return int(limit) if limit.isdigit() and int(limit) > 0 else (os.cpu_count() or 1)


def _flushes_denormals() -> bool:
    """Whether this thread flushes denormal floats to zero (``torch.set_flush_denormal``)."""
    tiny = torch.tensor([1e-39], dtype=torch.float32)
    return bool((tiny * 1.0).item() == 0.0)


def frozen_fingerprint(model) -> str:
    """A digest of the frozen parameters and buffers (what a feature table depends on), the frame size and the
    table's layout (:attr:`MVFMModel.frozen_layout`: whether f_im is a part, which head trunks follow).

    The policy core's buffers (SP's graph) never enter the frozen features, so they are left out: models that
    differ only there (RPLS and SP on one pretrained stack) share their tables. Models on the same weights whose
    tables hold other parts (``model.fuse_backbone`` on and off) get tables of their own."""
    import hashlib

    digest = hashlib.sha256(repr((tuple(model.frame_hw), tuple(model.frozen_layout))).encode())
    for name, t in [*model.named_parameters(), *model.named_buffers()]:
        if (isinstance(t, torch.nn.Parameter) and t.requires_grad) or name.startswith("core."):
            continue
        digest.update(name.encode())
        digest.update(t.detach().float().cpu().numpy().tobytes())
    return digest.hexdigest()[:16]


def f_im_fingerprint(model) -> str:
    """A digest of the frozen backbone's parameters and buffers, its precision and the frame size: the key of the
    f_im tables that every head set on that backbone shares."""
    import hashlib

    digest = hashlib.sha256(repr((tuple(model.frame_hw), str(getattr(model, "_frozen_dtype", "")))).encode())
    for name, t in [*model.backbone.named_parameters(), *model.backbone.named_buffers()]:
        digest.update(name.encode())
        digest.update(t.detach().float().cpu().numpy().tobytes())
    return digest.hexdigest()[:16]


def _table_rows(path: str) -> int:
    return int(np.load(path, mmap_mode="r").shape[0])


__all__ = ["FeatureCache", "FeatureTable", "FrozenEngine", "Preempted", "f_im_fingerprint", "frozen_fingerprint"]
