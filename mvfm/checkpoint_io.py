"""The checkpoint IO of both Lightning stages: atomic writes, and resume loads that never run pickled code."""

from __future__ import annotations

from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from mvfm.files import atomic_save
from mvfm.safe_load import load_checkpoint


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint IO that writes next to the target and renames, and loads only tensors and plain values.

    Lightning's default (fsspec transaction) stages the file in the system temp folder and then moves it,
    which is a copy, not an atomic rename, whenever ``$TMPDIR`` and the runs folder are on different
    filesystems; this plugin always renames within the checkpoint's own folder.

    Loading (``trainer.fit(ckpt_path=...)``, i.e. every resume) goes through :func:`mvfm.safe_load.load_checkpoint`
    whatever ``weights_only`` Lightning passes: Lightning forwards ``None`` by default, which a
    ``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD`` environment (or torch < 2.6) turns into a full, code-running unpickle.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options")
        atomic_save(path, lambda f: torch.save(checkpoint, f))

    def load_checkpoint(self, path, map_location: Any | None = None, weights_only: bool | None = None) -> dict[str, Any]:
        """Lightning's resume load, always ``weights_only`` (a crafted file raises CheckpointLoadError)."""
        del weights_only  # never False: a resumed file may come from anywhere
        return load_checkpoint(path, map_location=map_location or "cpu", what="checkpoint to resume from")


__all__ = ["AtomicCheckpointIO"]
