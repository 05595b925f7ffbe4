"""mvfm/console.py: no progress-bar redraws and no library tips when output goes to a log file."""

from __future__ import annotations

import io
import logging

from mvfm import console


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_only_on_a_terminal(monkeypatch):
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert not console.progress_bar(True) and not console.interactive()
    monkeypatch.setattr("sys.stderr", _Tty())
    assert console.progress_bar(True) and not console.progress_bar(False)


def test_lightning_tips_and_device_lines_are_dropped(caplog):
    console.quiet_libraries()
    console.quiet_libraries()  # idempotent
    log = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    assert log.filters.count(console._FILTER) == 1
    with caplog.at_level(logging.INFO, logger=log.name):
        log.info("💡 Tip: For seamless cloud logging, try installing [litlogger]")
        log.info("GPU available: False, used: False")
        log.info("`Trainer.fit` stopped: `max_steps=2` reached.")
    assert [r.getMessage() for r in caplog.records] == ["`Trainer.fit` stopped: `max_steps=2` reached."]
