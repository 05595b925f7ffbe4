"""Output that reads the same in a terminal and in a log file (``make demo``, CI).

Lightning's progress bar redraws one line with carriage returns, which a log file keeps as one endless line, so
it is shown only when stderr is a terminal (long runs print one status line per interval instead, e.g.
``mvfm.rl.lightning.StatusLines``); the lines Lightning prints as advertisements or device inventories
(``💡 Tip: ... try installing litlogger``, ``GPU available: False``) are dropped. Warnings that mvfm triggers by
design are filtered where they arise (e.g. ``mvfm/rl/lightning.py``), each with a comment saying why; the others
print as one ``mvfm: warning: ...`` line, and MLflow's lines about creating its database tables are dropped.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

QUIET_LOGGERS = ("mlflow.store.db.utils", "alembic.runtime.migration")
"""Loggers whose INFO lines narrate MLflow's database set-up (creating or upgrading its tables): kept at WARNING."""
DROPPED_PREFIXES = ("💡 Tip:", "GPU available:", "TPU available:", "HPU available:", "IPU available:")
"""Lightning ``rank_zero_info`` lines that say nothing about the run."""
LIGHTNING_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")


def interactive(stream: TextIO | None = None) -> bool:
    """Whether ``stream`` (default stderr, where progress bars draw) is a terminal."""
    stream = sys.stderr if stream is None else stream
    return bool(getattr(stream, "isatty", lambda: False)())


def progress_bar(requested: bool) -> bool:
    """Show a carriage-return progress bar only when asked for and stderr is a terminal."""
    return bool(requested) and interactive()


_SHOWN_ONCE: set[str] = set()
_HELD: list[tuple[str, str]] | None = None


def once(key: str, line: str) -> None:
    """Print ``line`` on stderr the first time ``key`` comes in this process: a feature table that every agent of an
    evaluation loads is announced once, not once per agent or worker. Inside :func:`holding_once` the line is kept
    for the parent process instead, which passes it on to its own ``once``."""
    if key in _SHOWN_ONCE:
        return
    _SHOWN_ONCE.add(key)
    if _HELD is not None:
        _HELD.append((key, line))
    else:
        print(line, file=sys.stderr, flush=True)


@contextlib.contextmanager
def holding_once() -> Iterator[list[tuple[str, str]]]:
    """Collect the :func:`once` lines of the block as ``(key, line)`` instead of printing them (an evaluation
    worker returns them with its results)."""
    global _HELD
    previous, _HELD = _HELD, []
    try:
        yield _HELD
    finally:
        _HELD = previous


def duration(seconds: float) -> str:
    """``seconds`` as a person reads a remaining time: 42s, 5m12s, 3h07m."""
    whole = max(0, round(seconds))
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def eta_s(done: float, total: float, elapsed_s: float, done_at_start: float = 0.0) -> float | None:
    """Seconds until ``done`` reaches ``total`` at the mean rate since the start, when ``done_at_start`` were done
    (a resumed run's earlier work took no time of this one); None before any progress."""
    if done <= done_at_start or elapsed_s <= 0:
        return None
    return max(0.0, total - done) * elapsed_s / (done - done_at_start)


class CountProgress:
    """One throttled progress line on stderr while ``total`` states are made: ``<label>: 1200/5184 states (23%),
    150 states/s, 8 s, ~26 s left``, redrawn in place in a terminal (every 0.5 s) and a line every 10 s in a log
    file; :meth:`close` prints ``<label>: 5184 states <verb> in 34.6 s (150 states/s)<note>``, :meth:`abandon`
    ``<label>: <work> abandoned at 1200/5184 states (nothing stored)``."""

    def __init__(self, label: str, total: int, verb: str, work: str, stream: TextIO | None = None,
                 every_s: float | None = None, clock=None) -> None:
        self.label, self.total, self.verb, self.work = label, total, verb, work
        self.stream = stream if stream is not None else sys.stderr
        self.tty = interactive(self.stream)
        self.every_s = every_s if every_s is not None else (0.5 if self.tty else 10.0)
        self.clock = clock or time.perf_counter
        self.t0 = self.t_last = self.clock()
        self.done = 0

    def _line(self) -> str:
        dt = max(self.clock() - self.t0, 1e-9)
        rate = self.done / dt
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        return (f"{self.label}: {self.done}/{self.total} states ({self.done / max(self.total, 1):.0%}), "
                f"{rate:.0f} states/s, {dt:.0f} s, ~{eta:.0f} s left")

    def update(self, done: int) -> None:
        self.done = done
        now = self.clock()
        if now - self.t_last >= self.every_s and done < self.total:
            self.t_last = now
            self._write(self._line(), final=False)

    def close(self, note: str = "") -> None:
        dt = max(self.clock() - self.t0, 1e-9)
        self._write(f"{self.label}: {self.done} states {self.verb} in {dt:.1f} s ({self.done / dt:.0f} states/s){note}",
                    final=True)

    def abandon(self, done: int) -> None:
        """The line of work stopped on request (a preempted run): nothing of it is kept."""
        self._write(f"{self.label}: {self.work} abandoned at {done}/{self.total} states (nothing stored)", final=True)

    def _write(self, line: str, final: bool) -> None:
        with contextlib.suppress(Exception):  # a closed or broken stderr must not stop the work
            if self.tty:
                self.stream.write("\r\033[K" + line + ("\n" if final else ""))
            else:
                self.stream.write(line + "\n")
            self.stream.flush()


class _DropLines(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).lstrip().startswith(DROPPED_PREFIXES)


class _WarningsAndAbove(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING


_FILTER = _DropLines()
_QUIET = _WarningsAndAbove()


def warning_line(message: Warning | str, category: type[Warning], filename: str, lineno: int) -> str:
    """A warning as mvfm prints it: ``mvfm: warning: <message>`` on one line; one that another library raised
    names its category and where it came from (``(FutureWarning from torch/nn/modules/module.py:123)``)."""
    text = " ".join(str(message).split())
    path = Path(filename)
    package = Path(__file__).resolve().parent
    try:
        path.resolve().relative_to(package)
        ours = True
    except (OSError, ValueError):
        ours = False
    if ours:
        return f"mvfm: warning: {text}" + ("" if category is UserWarning else f" ({category.__name__})")
    parts = path.parts
    where = "/".join(parts[parts.index("site-packages") + 1:]) if "site-packages" in parts else str(path)
    return f"mvfm: warning: {text} ({category.__name__} from {where}:{lineno})"


def _format_warning(message, category, filename, lineno, line=None) -> str:
    return warning_line(message, category, filename, lineno) + "\n"


_ONE_LINE = [False]
_PYTHON_FORMAT = warnings.formatwarning


def one_line_warnings(enabled: bool = True) -> None:
    """Print the warnings of this process as :func:`warning_line` (``mvfm``'s commands), or with ``enabled=False``
    in Python's form with the source line (``--debug``). Through ``warnings.formatwarning``, so that recorded
    warnings (``pytest.warns``) are still recorded; :func:`quiet_libraries` sets it again after Lightning's import
    replaced it."""
    _ONE_LINE[0] = enabled
    warnings.formatwarning = _format_warning if enabled else _PYTHON_FORMAT


def quiet_libraries() -> None:
    """Drop Lightning's tips and device inventory lines, MLflow's database set-up lines, and one deprecation that
    only Lightning can fix (idempotent)."""
    # Lightning's own pytree helper builds ``LeafSpec()``, which torch >= 2.14 deprecates; it fires on every fit,
    # says nothing about the run and a user cannot act on it (Lightning's code, not ours).
    warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated",
                            category=FutureWarning)
    for name in LIGHTNING_LOGGERS:
        logger = logging.getLogger(name)
        if _FILTER not in logger.filters:
            logger.addFilter(_FILTER)
    if _ONE_LINE[0]:
        warnings.formatwarning = _format_warning
    for name in QUIET_LOGGERS:  # a logger's filters outlive a library's logging set-up (levels may not)
        logger = logging.getLogger(name)
        if _QUIET not in logger.filters:
            logger.addFilter(_QUIET)


__all__ = ["CountProgress", "duration", "eta_s", "holding_once", "interactive", "once", "one_line_warnings",
           "progress_bar", "quiet_libraries", "warning_line"]
