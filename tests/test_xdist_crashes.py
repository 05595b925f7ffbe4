"""A test whose xdist worker dies under it runs again on a fresh worker: skipped the first time, failed the second."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CRASHING = '''
import os, signal
from pathlib import Path

def test_before():
    pass

def test_crashes(tmp_path_factory):
    mark = Path({mark!r})
    if {always} or not mark.exists():
        mark.touch()
        os.kill(os.getpid(), signal.SIGKILL)  # the worker dies without a traceback

def test_after():
    pass
'''


@pytest.mark.parametrize("always", [False, True])
def test_a_crashed_workers_test_runs_again_and_a_second_crash_fails_it(tmp_path, always):
    (tmp_path / "test_crashing.py").write_text(CRASHING.format(mark=str(tmp_path / "crashed"), always=always))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "tests.xdist_crashes", "-p", "no:cacheprovider",
                           "-n", "1", "--max-worker-restart", "2", "--dist", "loadfile", "-ra", "-q", "--rootdir", str(tmp_path), str(tmp_path)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert "test_crashing.py::test_crashes" in out and "it runs again on a fresh worker" in out, out
    if always:
        assert proc.returncode == 1 and "1 skipped" in out and "FAILED test_crashing.py::test_crashes" in out, out
    else:
        assert proc.returncode == 0 and "3 passed" in out and "1 skipped" in out, out
