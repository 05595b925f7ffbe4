"""``mvfm ablate --tracking-uri http://127.0.0.1:PORT`` against a real ``mlflow server`` on loopback."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from mvfm.experiments import report
from mvfm.experiments.ablate import SweepSpec
from tests.experiments.test_ablate import FakeStages, _fake_report


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server(tmp_path):
    port = _free_port()
    mlflow = Path(sys.executable).with_name("mlflow")
    proc = subprocess.Popen(
        [str(mlflow), "server", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
         "--backend-store-uri", f"sqlite:///{tmp_path}/server.db", "--artifacts-destination", str(tmp_path / "art")],
        stdout=open(tmp_path / "server.log", "w"), stderr=subprocess.STDOUT, start_new_session=True)
    uri = f"http://127.0.0.1:{port}"
    deadline = time.time() + 180
    while time.time() < deadline:
        try:
            with urllib.request.urlopen(f"{uri}/health", timeout=2) as r:
                if r.status == 200:
                    break
        except OSError:
            if proc.poll() is not None:
                raise RuntimeError(f"mlflow server exited: {(tmp_path / 'server.log').read_text()[-2000:]}") from None
            time.sleep(1)
    else:
        os.killpg(proc.pid, signal.SIGKILL)
        raise RuntimeError("mlflow server did not answer /health within 180 s")
    yield uri
    os.killpg(proc.pid, signal.SIGTERM)  # stopped by its PID (its whole process group: the server's workers)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
    assert proc.poll() is not None


def test_a_tiny_sweep_against_a_real_mlflow_server_reads_back(server, tmp_path):
    spec = SweepSpec(name="srv", models=["a3c"], seeds=[0, 1], references=["random"])
    sweep = FakeStages(spec, str(tmp_path / "sweeps"), server, log=lambda *_: None)
    sweep.calls = []
    sweep.run()
    result = report.load_sweep("ablate-srv", server)
    assert sorted((c.model, c.seed) for c in result.children) == [("a3c", 0), ("a3c", 1), ("random", 0), ("random", 1)]
    rows = {r["model"]: r for r in report.table1_rows(result)}
    expected = [100 * _fake_report("a3c", s)["overall"]["success_rate"] for s in (0, 1)]
    assert math.isclose(rows["a3c"]["sr"], sum(expected) / 2)
    for child in result.children:  # the evaluation JSON came back through the server's artifact store
        assert len(child.report["episodes"]) == 12
