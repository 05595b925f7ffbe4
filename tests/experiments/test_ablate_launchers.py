"""``mvfm ablate --launcher ray|slurm``: the same children as ``local`` (status.json, the MLflow parent and child
runs, skip and resume when started again), placed by Ray (a local Ray instance of 2 CPUs, one per module) and by
submitit (its LocalExecutor: each child a job process). The stages are the fakes of test_ablate.py, recording each
call in a file, since they run in the workers' processes."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mvfm.experiments.ablate import SweepSpec
from mvfm.experiments.launchers import RayLauncher, RayOptions, SlurmLauncher, SlurmOptions
from tests.experiments.test_ablate import FakeStages, _fake_report, write_stage_outputs


class RecordedStages(FakeStages):
    """The fake stages, recording (child, stage, process id) in ``<sweep>/calls.jsonl`` wherever they run, and
    failing at ``fail_at`` (``child:stage``, an attribute of the sweep, so that it travels to the workers)."""

    fail_at: str | None = None

    def _command(self, args, log_path, name, what):
        with open(self.dir / "calls.jsonl", "a") as f:
            f.write(json.dumps({"child": name, "stage": what, "pid": os.getpid(),
                                "resume": "--resume" in args}) + "\n")
        if self.fail_at == f"{name}:{what}":
            raise RuntimeError(f"[{name}] {what} failed (simulated)")
        write_stage_outputs(log_path, name, what)


def _calls(sweep_dir: Path) -> list[dict]:
    path = sweep_dir / "calls.jsonl"
    calls = [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []
    path.unlink(missing_ok=True)
    return calls


def _sweep_three_times(tmp_path: Path, launcher) -> None:
    """A sweep that fails at one child's evaluation, is started again (the failed child only evaluates, nothing
    else runs twice), then a third time (everything skipped); its children ran outside this process."""
    from mlflow.tracking import MlflowClient

    spec = SweepSpec(name="t", models=["A"], seeds=[0], references=["random"])
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    sweep_dir = tmp_path / "sweeps" / "t"
    children = ["A-s0", "random-s0"]

    def sweep(lines: list[str], fail_at: str | None = None) -> RecordedStages:
        s = RecordedStages(spec, str(tmp_path / "sweeps"), uri, log=lines.append, launcher=launcher)
        s.calls, s.fail_at = [], fail_at
        return s

    first: list[str] = []
    with pytest.raises(RuntimeError, match=r"^\[A-s0\] eval failed \(simulated\)$"):
        sweep(first, fail_at="A-s0:eval").run()
    ran = _calls(sweep_dir)
    assert {c["pid"] for c in ran}.isdisjoint({os.getpid()})  # the engine's processes ran them
    assert ("A-s0", "fit") in {(c["child"], c["stage"]) for c in ran}
    status = json.loads((sweep_dir / "A-s0" / "status.json").read_text())
    assert status["stage"] == "eval" and (sweep_dir / "A-s0" / "checkpoints" / "last.ckpt").is_file()
    finished_first = {c for c in children if json.loads((sweep_dir / c / "status.json").read_text()
                                                        if (sweep_dir / c / "status.json").is_file() else "{}"
                                                        ).get("stage") == "finished"}

    second: list[str] = []
    statuses = sweep(second).run()
    assert list(statuses) == children and all(st["stage"] == "finished" for st in statuses.values())
    again = _calls(sweep_dir)
    assert [c["stage"] for c in again if c["child"] == "A-s0"] == ["eval"]  # trained before the failure
    assert not {c["child"] for c in again} & finished_first  # finished before: not run again
    assert {f"[{c}] child {i}/2 finished before: skipped" for i, c in enumerate(children, 1)
            if c in finished_first} <= set(second)
    assert second[-1].startswith("sweep t: 2 runs finished under MLflow experiment 'ablate-t'")
    for name in children:
        assert (sweep_dir / name / "eval.json").is_file()
        assert json.loads((sweep_dir / name / "status.json").read_text())["stage"] == "finished"
    assert not (sweep_dir / "failed").exists()

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("ablate-t")
    (parent,) = client.search_runs([exp.experiment_id], "tags.`mvfm.role` = 'parent'")
    assert parent.info.status == "FINISHED"
    runs = client.search_runs([exp.experiment_id], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'")
    assert sorted(r.info.run_name for r in runs) == sorted(children)  # one child run each, A-s0's kept on resume
    for r in runs:
        model, seed = r.info.run_name.rsplit("-s", 1)
        assert r.info.status == "FINISHED" and r.data.tags["mvfm.status"] == "finished"
        assert r.info.run_id == statuses[r.info.run_name]["run_id"]
        assert math.isclose(r.data.metrics["eval/all/success_rate"],
                            _fake_report(model, int(seed))["overall"]["success_rate"])

    third: list[str] = []
    assert sweep(third).run() == statuses
    assert _calls(sweep_dir) == []
    assert [line for line in third if "skipped" in line] == [
        f"[{c}] child {i}/2 finished before: skipped" for i, c in enumerate(children, 1)]


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for the module (starting one takes most of a minute on 2 loaded cores)."""
    import logging
    import signal

    ray = pytest.importorskip("ray", reason="--launcher ray needs ray: pip install 'mvfm[cluster]'")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1)}
    for attempt in (1, 2):  # Ray gives its raylet a fixed 30 s to register, which a loaded machine can miss
        try:
            ray.init(address="local", num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
                     logging_level=logging.WARNING, log_to_driver=False)
            break
        except Exception as exc:
            ray.shutdown()
            if "timed out during startup" not in str(exc):
                raise
            if attempt == 2:
                pytest.skip(f"Ray could not start a node on this machine within its fixed 30 s, twice ({exc}); the "
                            "machine is too loaded for Ray")
    yield ray
    ray.shutdown()
    for signum, handler in handlers.items():  # ray.init installs its own; later tests in this process expect ours
        signal.signal(signum, handler)


def test_a_sweep_through_ray_runs_skips_and_resumes_as_local(ray_instance, tmp_path):
    _sweep_three_times(tmp_path, RayLauncher(RayOptions(cpus_per_child=1)))
    assert ray_instance.is_initialized()  # a Ray instance the sweep did not start is left running


def test_a_sweep_through_submitit_runs_skips_and_resumes_as_local(tmp_path):
    pytest.importorskip("submitit", reason="--launcher slurm needs submitit: pip install 'mvfm[cluster]'")
    _sweep_three_times(tmp_path, SlurmLauncher(SlurmOptions(executor="local", time_min=10, poll_s=0.2)))
    assert list((tmp_path / "sweeps" / "t" / "slurm").glob("*/*_submitted.pkl"))  # submitit's job files


def _fail(capsys, *argv: str) -> str:
    from mvfm.cli import main
    from tests.crafted import one_line_error

    assert main(["ablate", "--models", "a3c", "--seeds", "0", "--name", "t", *argv]) == 1
    return one_line_error(capsys.readouterr().err)


@pytest.mark.parametrize("launcher,module", [("ray", "ray"), ("slurm", "submitit")])
def test_a_launcher_without_its_package_is_one_line_naming_the_extra(tmp_path, capsys, monkeypatch, launcher,
                                                                     module):
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if it were not installed
    assert _fail(capsys, "--launcher", launcher, "--out", str(tmp_path / "sweeps"), "--tracking-uri",
                 f"sqlite:///{tmp_path}/mlflow.db") == (
        f"mvfm: error: --launcher {launcher} needs the {module} package, which is not installed: "
        "pip install 'mvfm[cluster]'")
    assert list(tmp_path.iterdir()) == []


def test_slurm_without_sbatch_and_flags_of_another_launcher_are_refused(tmp_path, capsys, monkeypatch):
    pytest.importorskip("submitit", reason="--launcher slurm needs submitit: pip install 'mvfm[cluster]'")
    monkeypatch.setenv("PATH", str(tmp_path / "no-bin"))
    out = ["--out", str(tmp_path / "sweeps"), "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]
    assert _fail(capsys, "--launcher", "slurm", *out).startswith(
        "mvfm: error: --launcher slurm: sbatch is not on PATH (no SLURM client here); ")
    assert _fail(capsys, "--ray-address", "auto", "--cpus-per-child", "2", *out) == (
        "mvfm: error: --ray-address, --cpus-per-child are not an option of --launcher local: drop them, or pick the "
        "launcher they are for (--launcher ray|slurm)")
    assert _fail(capsys, "--launcher", "slurm", "--slurm-executor", "local", "--slurm-option", "account", *out) == (
        "mvfm: error: --slurm-option 'account': give NAME=VALUE, e.g. --slurm-option account=nav")
    assert not (tmp_path / "sweeps").exists()


def test_help_does_not_import_ray_or_submitit():
    code = ("import contextlib, io, sys\nfrom mvfm.cli import main\n"
            "for argv in (['--help'], ['ablate', '--help']):\n"
            "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
            "        main(argv)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('ray', 'submitit')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"
