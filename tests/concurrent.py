"""Start several forked processes at the same instant (a barrier) and collect what each returned or raised."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from typing import Any


def _run(target: Callable[..., Any], args: tuple, barrier, results) -> None:
    try:
        barrier.wait()
        results.put(("ok", target(*args)))
    except Exception as exc:  # noqa: BLE001 - the test reports what went wrong
        results.put(("error", f"{type(exc).__name__}: {exc}"))


def at_once(target: Callable[..., Any], per_process_args: list[tuple], timeout_s: float = 300) -> list[tuple[str, Any]]:
    """Run ``target(*args)`` in one forked process per entry of ``per_process_args``, all released together;
    returns ``("ok", value)`` or ``("error", message)`` per process (import what the target needs before)."""
    ctx = multiprocessing.get_context("fork")
    barrier, results = ctx.Barrier(len(per_process_args)), ctx.Queue()
    procs = [ctx.Process(target=_run, args=(target, args, barrier, results)) for args in per_process_args]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=timeout_s)
    return [results.get(timeout=5) for _ in procs]
