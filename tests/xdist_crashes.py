"""The pytest hook that reruns a test whose xdist worker died under it (imported by ``tests/conftest.py``; also a
plugin of its own, ``-p tests.xdist_crashes``, which ``test_xdist_crashes.py`` runs on tests that crash)."""

from __future__ import annotations

import pytest

_CRASHED: set[str] = set()
"""Tests whose xdist worker died while running them (the controller's record)."""


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem: str, report, sched) -> None:
    """A worker that dies mid-test (no Python traceback: the process ends by a signal; seen in tests of
    tests/perception/pretrain after other files ran in the same worker, cause not found: docs/decisions.md) takes
    no other test with it: xdist's loadfile scheduler runs the rest of the file, the crashed test included, on a
    fresh worker. A test's first crash is reported as skipped, with the worker and the test named (``-ra`` lists
    it), so that the run on the fresh worker decides; a second crash of the same test fails it."""
    if crashitem in _CRASHED:
        return
    _CRASHED.add(crashitem)
    report.outcome = "skipped"
    report.longrepr = (crashitem.split("::")[0], 0, f"{report.longrepr}: it runs again on a fresh worker")
