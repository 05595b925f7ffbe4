"""A SIGTERM to ``mvfm pipeline`` or ``mvfm ablate`` reaches the running stage, which checkpoints; the stage it
stopped is not taken as finished, and running the command again resumes it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _stop(kind: str, out: Path, to: str) -> tuple[dict, str, list[dict]]:
    """Run ``stopped_stages.py`` in a session of its own and SIGTERM it (``to``: the process alone, or its group)
    once its fake stage runs; returns its outcome line, its stderr and the stages' records."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.Popen([sys.executable, "-m", "tests.experiments.stopped_stages", kind, str(out)], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not (out / "ready").exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            stdout, stderr = proc.communicate()
            pytest.fail(f"the fake stage never started (exit {proc.returncode}): {stderr[-3000:]}")
        time.sleep(0.05)
    if to == "process":
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, f"exit {proc.returncode}: {stderr[-3000:]}"
    records = [json.loads(line) for line in (out / "stages.jsonl").read_text().splitlines()]
    return json.loads(stdout.strip().splitlines()[-1]), stderr, records


@pytest.mark.parametrize("to", ["process", "group"])
def test_a_sigterm_to_the_pipeline_stops_its_stage_which_resumes_next_time(tmp_path, monkeypatch, to):
    outcome, stderr, records = _stop("pipeline", tmp_path, to)
    assert [r["cmd"][:2] for r in records if "cmd" in r] == [["pretrain", "all"]]  # no stage started after it
    assert {r["signal"] for r in records if "signal" in r} == {"SIGTERM"}
    assert outcome == {"stopped": "SIGTERM", "what": "pretraining", "returncode": 0}
    assert "mvfm: SIGTERM received: sent on to the running stage" in stderr
    out = tmp_path / "pipeline"
    state = json.loads((out / "pipeline.json").read_text()) if (out / "pipeline.json").exists() else {}
    assert "pretrain" not in state  # its exit 0 after the checkpoint is not a finished stage
    from mvfm.experiments import pipeline as pl
    from tests.experiments.test_pipeline import FakeCli

    fake = FakeCli(out)
    monkeypatch.setattr(pl, "run_cli", fake)
    pl.run_pipeline(pl.load_pipeline("configs/pipelines/nav.yaml"), out)
    assert fake.commands[0][:2] == ["pretrain", "all"] and "--resume" in fake.commands[0]
    assert [c[:2] for c in fake.commands[1:3]] == [["rl", "fit"], ["rl", "eval"]]


def test_a_sigterm_to_a_sweep_stops_its_fit_which_is_not_evaluated_and_resumes(tmp_path):
    outcome, stderr, records = _stop("ablate", tmp_path, "process")
    assert [r["cmd"][:2] for r in records if "cmd" in r] == [["rl", "fit"]]  # no evaluation of a stopped fit
    assert [r["signal"] for r in records if "signal" in r] == ["SIGTERM"]
    assert outcome == {"stopped": "SIGTERM", "what": "[a3c-s0] fit", "returncode": 0}
    status = json.loads((tmp_path / "sweeps" / "t" / "a3c-s0" / "status.json").read_text())
    assert status["stage"] == "fit"  # the sweep started again resumes the fit
    assert (tmp_path / "sweeps" / "t" / "a3c-s0" / "checkpoints" / "last.ckpt").is_file()


def test_a_stage_runner_returns_the_exit_code_and_starts_no_stage_after_a_signal():
    from mvfm.preemption import StageSignals, StageStopped

    signals = StageSignals()
    assert signals.run([sys.executable, "-c", "raise SystemExit(4)"]) == 4
    signals.received = "SIGUSR1"
    with pytest.raises(StageStopped, match="stage stopped by SIGUSR1 \\(exit 0\\)") as stop:
        signals.run([sys.executable, "-c", "raise SystemExit(5)"])
    assert stop.value.returncode == 0  # it never ran
