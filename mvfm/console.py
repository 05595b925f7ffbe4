"""Output that reads the same in a terminal and in a log file (``make demo``, CI).

Lightning's progress bar redraws one line with carriage returns, which a log file keeps as one endless line, so
it is shown only when stderr is a terminal; the lines Lightning prints as advertisements or device inventories
(``💡 Tip: ... try installing litlogger``, ``GPU available: False``) are dropped. Warnings that mvfm triggers by
design are filtered where they arise (e.g. ``mvfm/rl/lightning.py``), each with a comment saying why.
"""

from __future__ import annotations

import logging
import sys
import warnings
from typing import TextIO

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


class _DropLines(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).lstrip().startswith(DROPPED_PREFIXES)


_FILTER = _DropLines()


def quiet_libraries() -> None:
    """Drop Lightning's tips and device inventory lines, and one deprecation that only Lightning can fix
    (idempotent)."""
    # Lightning's own pytree helper builds ``LeafSpec()``, which torch >= 2.14 deprecates; it fires on every fit,
    # says nothing about the run and a user cannot act on it (Lightning's code, not ours).
    warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated",
                            category=FutureWarning)
    for name in LIGHTNING_LOGGERS:
        logger = logging.getLogger(name)
        if _FILTER not in logger.filters:
            logger.addFilter(_FILTER)


__all__ = ["interactive", "progress_bar", "quiet_libraries"]
