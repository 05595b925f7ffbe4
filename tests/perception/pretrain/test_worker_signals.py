"""DataLoader workers of pretraining ignore the process-group preemption signals (SIGTERM, SIGUSR1).

A preempted job's signal reaches every process in its group; a DataLoader worker killed by it makes the loader
raise in the main process before the checkpoint is written (mvfm.preemption).
"""

import signal

import numpy as np
import torch.utils.data as tud

from mvfm.perception.datamodule import PretrainDataModule, PretrainDataSpec, collate_frames
from tests.perception.pretrain.test_data import small_spec

NAMES = ("SIGTERM", "SIGUSR1")


class SignalReport:
    """Each item: the worker's current handler of each preemption signal, as an int (SIG_DFL 0, SIG_IGN 1)."""

    def __len__(self) -> int:
        return 2

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        return {name: np.array(int(signal.getsignal(getattr(signal, name)))) for name in NAMES}


def _reported(loader) -> dict[str, set[int]]:
    batches = list(loader)
    return {name: {int(v) for b in batches for v in b[name]} for name in NAMES}


def test_pretraining_loader_workers_ignore_preemption_signals(tmp_path):
    spec = PretrainDataSpec(render=small_spec(), cache_dir=str(tmp_path), ground_truth=(), batch_size=1,
                            num_workers=1)
    dm = PretrainDataModule(spec, log=False)
    dm.train_set, dm.holdout_set = SignalReport(), SignalReport()
    ignored = {name: {int(signal.SIG_IGN)} for name in NAMES}
    assert _reported(dm.train_dataloader()) == ignored
    assert _reported(dm.val_dataloader()) == ignored
    for name in NAMES:  # the main process keeps its handlers
        assert signal.getsignal(getattr(signal, name)) != signal.SIG_IGN


def test_without_the_init_fn_a_worker_keeps_the_default_handlers():
    # the control: the check above can tell, a plain worker loader does not ignore the signals
    loader = tud.DataLoader(SignalReport(), batch_size=1, num_workers=1, collate_fn=collate_frames)
    assert all(int(signal.SIG_IGN) not in values for values in _reported(loader).values())
