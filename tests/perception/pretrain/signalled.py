"""A pretraining run that a real SIGUSR1 to its process group stops at step 2, run in a process of its own.

``python -m tests.perception.pretrain.signalled TMP`` runs the tiny recipe of ``test_pretrain.quick_run`` under
``TMP`` and prints one JSON line: the run's summary, the SIGUSR1 handler before and after the run, and any signal
that reached the process outside mvfm's handler. The test that starts it (``test_pretrain``) gives it a session of
its own, so the signal reaches this process and its DataLoader workers, as a scheduler's does, and nothing else.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
from pathlib import Path


def main(tmp: Path) -> None:
    import torch

    from mvfm.perception.lightning import PretrainModule
    from tests.perception.pretrain.fakes import register_tiny_head
    from tests.perception.pretrain.test_pretrain import quick_run

    torch.set_num_threads(1)
    register_tiny_head()
    step = PretrainModule.training_step
    stray: list[str] = []
    problems: list[str] = []

    def fallback(signum, frame):  # a signal that finds no handler of mvfm's is recorded, not fatal
        stray.append(signal.Signals(signum).name)

    def signalled(self, batch, batch_idx):
        if self.global_step == 2:
            handler = signal.getsignal(signal.SIGUSR1)
            if handler is fallback:
                problems.append(f"no preemption handler for SIGUSR1 at step 2 (thread "
                                f"{threading.current_thread().name})")
            os.killpg(os.getpgid(0), signal.SIGUSR1)  # the whole process group, as a scheduler signals a job
        return step(self, batch, batch_idx)

    signal.signal(signal.SIGUSR1, fallback)
    PretrainModule.training_step = signalled
    extra = ["trainer.max_steps=8", "trainer.val_every_n_steps=8", "trainer.checkpoint_every_n_steps=8"]
    summary = quick_run(tmp, run_name="tinyseg-p", extra=extra)
    restored = signal.getsignal(signal.SIGUSR1) is fallback
    print(json.dumps({"summary": summary, "handler_restored": restored, "stray": stray, "problems": problems},
                     default=str))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
