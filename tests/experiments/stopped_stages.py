"""``mvfm pipeline`` or an ``mvfm ablate`` sweep whose stages are a fake interpreter, run in a process of its own.

``python -m tests.experiments.stopped_stages pipeline|ablate OUT`` writes ``OUT/python``, an interpreter that stands
for ``python -m mvfm.cli <stage>``: it records its command line and every SIGTERM it gets in ``OUT/stages.jsonl``,
touches ``OUT/ready`` and waits; a SIGTERM makes it write the checkpoint a real stage writes and exit 0, as a
preempted ``rl fit`` or ``pretrain`` does. The pipeline (``configs/pipelines/nav.yaml`` into ``OUT/pipeline``) or the
sweep (a3c, seed 0, into ``OUT/sweeps``) then runs on it; the last line printed is the outcome as JSON. The test that
starts it (``test_stage_signals``) signals this process, or its process group, once ``OUT/ready`` exists.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

STAGE = '''#!{python}
import json, os, signal, sys, time
from pathlib import Path

out, cmd = Path({out!r}), sys.argv[3:]  # argv: -m mvfm.cli <cmd>
log = out / "stages.jsonl"


def record(**entry):
    with open(log, "a") as f:
        f.write(json.dumps(entry) + "\\n")


def stop(signum, frame):
    record(signal=signal.Signals(signum).name)
    time.sleep(0.5)  # the same signal may come twice (from the group and sent on): handled once, as mvfm does
    if cmd[0] == "pretrain":
        ckpt = Path(cmd[cmd.index("--runs-dir") + 1]) / "pretrain" / (cmd[1] + "-1") / "checkpoints"
    else:
        keys = dict(a.split("=", 1) for a in cmd if a.startswith("trainer.run_"))
        ckpt = Path(keys["trainer.run_dir"]) / keys["trainer.run_name"] / "checkpoints"
    ckpt.mkdir(parents=True, exist_ok=True)
    (ckpt / "last.ckpt").write_bytes(b"ckpt")
    os._exit(0)


signal.signal(signal.SIGTERM, stop)
record(cmd=cmd)
(out / "ready").touch()
time.sleep(120)
os._exit(3)  # never signalled
'''


def main(kind: str, out: Path) -> None:
    fake = out / "python"
    fake.write_text(STAGE.format(python=sys.executable, out=str(out)))
    fake.chmod(0o755)
    from mvfm.preemption import StageStopped

    outcome: dict = {"stopped": None}
    try:
        if kind == "pipeline":
            from mvfm.experiments import pipeline as pl

            sys.executable = str(fake)  # the pipeline starts its stages as `sys.executable -m mvfm.cli ...`
            pl.run_pipeline(pl.load_pipeline("configs/pipelines/nav.yaml"), out / "pipeline")
        else:
            from mvfm.experiments.ablate import Sweep, SweepSpec

            spec = SweepSpec(name="t", models=["a3c"], seeds=[0], references=[])
            Sweep(spec, str(out / "sweeps"), f"sqlite:///{out}/mlflow.db", python=str(fake)).run()
    except StageStopped as stop:
        outcome = {"stopped": stop.signal_name, "what": stop.what, "returncode": stop.returncode}
    print(json.dumps(outcome), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]))
