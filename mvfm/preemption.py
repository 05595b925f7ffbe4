"""Preemption: SIGTERM or SIGUSR1 during training -> stop soon, checkpoint, exit 0; ``--resume`` continues.

What a cluster sends before it takes a node back: SIGTERM (Kubernetes, most schedulers, SLURM at the time limit) and
SIGUSR1 (SLURM's ``--signal=USR1@<seconds>`` warning). Lightning's own SIGTERM handling only records the signal and
raises its exit at the end of an epoch, without a checkpoint; ``rl fit``'s single epoch never ends and its learner
waits on the rollout collector. :class:`Preemption` installs a handler for both signals for the duration of
``trainer.fit`` (Lightning composes its SIGTERM handler with it) that sets ``trainer.should_stop`` and calls the
caller's ``on_signal`` (``rl fit``: stop the collector at its next env step or table-fill batch); the checkpoint is
written in ``on_train_epoch_end``, before Lightning raises its SIGTERM exit, which :meth:`Preemption.fit` absorbs.

With several processes (DDP) a signal may reach one rank (the launching process, where Lightning's own launcher
started the others) or every rank (SLURM, a process group). A rank that stopped alone would leave the others
waiting in the next collective, so the stop is agreed: the handler only records the signal and calls ``on_signal``
(``rl fit``: the collector of that rank stops; the update then skips on every rank, ``MVFMLightning.training_step``),
and at the end of every batch the ranks all-reduce the signal they received (:meth:`Preemption.agree`); once one
did, every rank sets ``trainer.should_stop`` after that same batch and writes the checkpoint together (Lightning's
``save_checkpoint`` is collective: rank 0 writes the file). Lightning's own SIGTERM handler broadcasts from inside
the handler, a collective that the other ranks do not match; with several ranks :class:`Preemption` puts its own
handler back at ``on_train_start`` (after Lightning installed its own), so that one never runs.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

SIGNALS = ("SIGTERM", "SIGUSR1")


def ignore_in_worker() -> None:
    """Set SIGTERM and SIGUSR1 to ``SIG_IGN`` in this (worker) process.

    A preempted job's signal goes to the whole process group: worker processes (env workers, DataLoader workers)
    get it too, and one that dies of it can bring the main process down before :class:`Preemption` has written
    its checkpoint. The main process stops and closes its workers itself, so workers ignore both signals.
    """
    for name in SIGNALS:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)


def install_handler(handler: Callable[[int, Any], None]) -> dict[int, Any]:
    """``handler`` for SIGTERM and SIGUSR1 (in the main thread: signal handlers live there only; elsewhere nothing);
    returns the handlers it replaced, for :func:`restore_handlers`."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for name in SIGNALS:
            if hasattr(signal, name):
                signum = getattr(signal, name)
                previous[signum] = signal.signal(signum, handler)
    return previous


def restore_handlers(previous: dict[int, Any]) -> None:
    """Put back the handlers :func:`install_handler` replaced."""
    for signum, handler in previous.items():
        signal.signal(signum, handler)


class Preemption:
    """The signal handler, the checkpoint callback and the closing line of a preempted run.

    Args:
        trainer: the Lightning Trainer.
        save: writes the checkpoint of the last completed step and returns its path.
        on_signal: called from the handler (keep it short: set events and flags).
        stopping: what the first line says is being stopped ("the collector", "pretraining").
    """

    def __init__(self, trainer, save: Callable[[], Path], on_signal: Callable[[], None] | None = None,
                 stopping: str = "training") -> None:
        self.trainer, self.save, self.on_signal, self.stopping = trainer, save, on_signal, stopping
        self.signal_name: str | None = None
        """SIGTERM or SIGUSR1 once one arrived (at any rank, once agreed), else None."""
        self._signum = 0
        """The signal this process received (0: none)."""
        self.checkpoint: Path | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> Preemption:
        self._previous = install_handler(self._handle)
        return self

    def __exit__(self, *exc) -> None:
        restore_handlers(self._previous)
        self._previous = {}

    def _install(self) -> None:
        install_handler(self._handle)  # over Lightning's; the handlers before fit stay in self._previous

    def _handle(self, signum: int, frame) -> None:
        # the trainer's world size is known from its construction on, before the process group exists: a rank of
        # a DDP run never stops on its own, even when the signal comes while the ranks are still starting
        world = int(self.trainer.world_size)
        if not self._signum:
            self._signum = int(signum)
            name = signal.Signals(signum).name
            rank = f" by rank {self.trainer.global_rank} of {world}" if world > 1 else ""
            print(f"mvfm: {name} received{rank}: stopping {self.stopping}, writing a checkpoint", file=sys.stderr,
                  flush=True)
            if world == 1:
                self.signal_name = name
        if world == 1:  # several ranks stop together, at the batch end they agree on (agree)
            self.trainer.should_stop = True
        if self.on_signal is not None:
            self.on_signal()

    def agree(self) -> None:
        """With several ranks: all-reduce the signal each received (a collective: every rank calls it at the same
        batch end); once any did, every rank stops after this batch. A no-op in a single process."""
        import torch.distributed as dist

        if int(self.trainer.world_size) == 1 or not (dist.is_available() and dist.is_initialized()):
            return
        import torch

        code = torch.tensor([self._signum], dtype=torch.int64, device=self.trainer.strategy.root_device)
        dist.all_reduce(code, op=dist.ReduceOp.MAX)  # SIGTERM (15) wins over SIGUSR1 (10) where both arrived
        if int(code.item()) and self.signal_name is None:
            self.signal_name = signal.Signals(int(code.item())).name
            self.trainer.should_stop = True
            if not self._signum and self.on_signal is not None:  # a rank the signal did not reach stops too
                self.on_signal()

    def callback(self):
        """The Lightning callback that writes the checkpoint at the end of the stopped epoch."""
        from lightning.pytorch.callbacks import Callback

        preemption = self

        class _CheckpointOnPreemption(Callback):
            def on_train_start(self, trainer, pl_module) -> None:
                # several ranks: ours again, over the handler Lightning installed in fit (the module docstring); one
                # process keeps Lightning's too, whose SIGTERM exit also cuts pretraining's validation short
                if preemption._previous and int(trainer.world_size) > 1:
                    preemption._install()

            def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
                preemption.agree()

            def on_train_epoch_end(self, trainer, pl_module) -> None:
                if preemption.signal_name is not None and preemption.checkpoint is None:
                    preemption.checkpoint = preemption.save()

        return _CheckpointOnPreemption()

    def fit(self, fit: Callable[[], Any]) -> None:
        """Run ``fit()`` (``trainer.fit(...)``) with the handler installed; Lightning's SIGTERM exit after a
        preemption returns normally."""
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        self.trainer.callbacks.append(self.callback())
        with self:
            try:
                fit()
            except SIGTERMException:
                if self.signal_name is None:
                    raise

    def finish(self, mlflow_logger, resume_command: str, at: str) -> None:
        """After a preempted fit: the checkpoint (if the epoch end was missed), the MLflow run KILLED, one line."""
        if self.checkpoint is None:
            self.checkpoint = self.save()
        if not self.trainer.is_global_zero:  # rank 0 says it, once
            return
        if mlflow_logger is not None:
            from lightning.pytorch.loggers import MLFlowLogger

            if isinstance(mlflow_logger, MLFlowLogger):
                mlflow_logger.experiment.set_terminated(mlflow_logger.run_id, "KILLED")
        print(f"mvfm: preempted by {self.signal_name} at {at}: wrote {self.checkpoint}; continue with "
              f"`{resume_command}`", file=sys.stderr, flush=True)


class StageStopped(Exception):
    """A stage's process ended after a SIGTERM or SIGUSR1 reached the process that started it: the stage wrote its
    checkpoint and is not finished; running the same command again continues it."""

    def __init__(self, signal_name: str, what: str, returncode: int) -> None:
        super().__init__(f"{what} stopped by {signal_name} (exit {returncode})")
        self.signal_name, self.what, self.returncode = signal_name, what, returncode


class StageSignals:
    """SIGTERM and SIGUSR1 sent on to the stage processes a command starts (``mvfm pipeline``, ``mvfm ablate``).

    A scheduler may signal only the process it started (``kill PID``, Kubernetes), or the whole process group
    (SLURM). Either way the stage (``rl fit``, ``pretrain``) must get the signal, so that it checkpoints, and the
    command that started it must not take its exit 0 for a finished stage. While active (entered in the main
    thread), a signal is recorded and sent on to every stage :meth:`run` started (a stage that got it from the
    scheduler too handles it once); :meth:`run` then raises :class:`StageStopped` once its stage ended, and starts no
    stage after that. Entered in another thread it records nothing, and :meth:`run` only runs the stage.
    """

    def __init__(self) -> None:
        self.received: str | None = None
        self._children: set[Any] = set()
        self._lock = threading.RLock()  # the handler runs in the main thread, which may hold it already
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StageSignals:
        self._previous = install_handler(self._handle)
        return self

    def __exit__(self, *exc) -> None:
        restore_handlers(self._previous)
        self._previous = {}

    def _handle(self, signum: int, frame) -> None:
        name = signal.Signals(signum).name
        with self._lock:
            if self.received is None:
                self.received = name
                print(f"mvfm: {name} received: sent on to the running stage, which writes its checkpoint and stops",
                      file=sys.stderr, flush=True)
            for proc in list(self._children):
                if proc.poll() is None:
                    proc.send_signal(signum)

    def run(self, argv: list[str], what: str = "stage", **popen: Any) -> int:
        """Run ``argv`` to its end and return its exit code; :class:`StageStopped` where a signal arrived before or
        while it ran. A Ctrl-C (SIGINT, which the terminal sends to the stage too) waits for the stage once more."""
        import subprocess

        with self._lock:
            if self.received is not None:
                raise StageStopped(self.received, what, 0)
            proc = subprocess.Popen(argv, **popen)
            self._children.add(proc)
        try:
            try:
                code = proc.wait()
            except KeyboardInterrupt:
                code = proc.wait()
        finally:
            if proc.poll() is None:  # a second Ctrl-C, or an error in this process: the stage does not outlive it
                proc.kill()
                proc.wait()
            with self._lock:
                self._children.discard(proc)
        if self.received is not None:
            raise StageStopped(self.received, what, code)
        return code
