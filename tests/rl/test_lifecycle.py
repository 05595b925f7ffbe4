"""A run's life across resumes, corrupt checkpoints, concurrent starts and preemption.

Tiny fits on the toy env (tests/rl/toy_env.py): a few seconds each.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from mvfm.cli import main
from tests.crafted import write_truncated
from tests.rl.conftest import TINY, TOY_ENV, pretrained_runs

REPO = Path(__file__).resolve().parents[2]


def _fit(tmp_path, *extra: str) -> list[str]:
    return ["rl", "fit", "--env", TOY_ENV, "--heads", "none", "--no-meta", *TINY, "rl.vector_env=sync",
            f"trainer.run_dir={tmp_path}", "trainer.run_name=run", "trainer.checkpoint_every_n_steps=2", *extra]


def _metric_steps(client, run_id: str) -> dict[str, list[int]]:
    return {key: sorted(m.step for m in client.get_metric_history(run_id, key))
            for key in client.get_run(run_id).data.metrics}


def test_resume_falls_back_past_a_truncated_last_ckpt_and_continues_the_mlflow_run(tmp_path):
    import mlflow

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    assert main(_fit(tmp_path, "trainer.max_steps=4", "trainer.log_every_n_steps=1", f"trainer.tracking_uri={uri}")) == 0
    run_dir = tmp_path / "run"
    run_id = (run_dir / "mlflow_run_id").read_text().strip()
    client = mlflow.MlflowClient(tracking_uri=uri)
    before = _metric_steps(client, run_id)
    assert before and client.get_run(run_id).info.status == "FINISHED"
    # as if killed while a copy of the run was made: last.ckpt cut short, update 4's checkpoint lost
    ckpts = run_dir / "checkpoints"
    (ckpts / "env_steps=64-update=4.ckpt").unlink()
    write_truncated(ckpts / "last.ckpt")
    with pytest.warns(UserWarning, match=r"last\.ckpt is truncated .* Using .*env_steps=32-update=2\.ckpt instead"):
        assert main(_fit(tmp_path, "--resume", "trainer.max_steps=6", "trainer.log_every_n_steps=1",
                         f"trainer.tracking_uri={uri}")) == 0
    resumed = torch.load(ckpts / "last.ckpt", weights_only=True)
    assert resumed["global_step"] == 6 and resumed["mvfm"]["env_steps"] == 6 * 16
    # one MLflow run, continued and finished; every metric once per step (the redone updates 3-4 are not logged again)
    experiment = client.get_experiment_by_name("mvfm-rl")
    runs = client.search_runs([experiment.experiment_id])
    assert [r.info.run_id for r in runs] == [run_id]
    assert client.get_run(run_id).info.status == "FINISHED"
    after = _metric_steps(client, run_id)
    for key, steps in after.items():
        assert len(steps) == len(set(steps)), (key, steps)
    loss = next(k for k in after if "loss" in k)
    assert max(after[loss]) > max(before[loss])
    # the changed param (max_steps 4 -> 6) keeps its first value instead of crashing the resume
    assert client.get_run(run_id).data.params["trainer.max_steps"] == "4"
    # artifacts of the experiment live beside the store, not in the current directory
    assert experiment.artifact_location == (tmp_path / "mlartifacts").resolve().as_uri()


def test_resume_names_a_checkpoint(tmp_path):
    assert main(_fit(tmp_path, "trainer.max_steps=4")) == 0
    ckpts = tmp_path / "run" / "checkpoints"
    assert main(_fit(tmp_path, "--resume", str(ckpts / "env_steps=32-update=2.ckpt"), "trainer.max_steps=3")) == 0
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == 3


def _open_store(uri: str, run_dir: str) -> str:
    from mvfm.tracking import mlflow_logger

    return mlflow_logger(uri, "mvfm-rl", run_dir).run_id


def test_runs_started_at_once_on_a_fresh_mlflow_store_both_start(tmp_path):
    """Without the lock, three processes creating one sqlite store fail with `table experiments already exists`,
    `duplicate column name` or a second experiment (reproduced 2 of 3 processes per try)."""
    import mlflow  # noqa: F401 - imported before the fork, as rl fit has it by then

    from tests.concurrent import at_once

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    outcomes = at_once(_open_store, [(uri, str(tmp_path / f"run-{i}")) for i in range(3)])
    assert all(kind == "ok" for kind, _ in outcomes), outcomes
    assert len({run_id for _, run_id in outcomes}) == 3
    assert {(tmp_path / f"run-{i}" / "mlflow_run_id").read_text() for i in range(3)} == {r for _, r in outcomes}


def _fit_quietly(argv: list[str]) -> tuple[int, str]:
    """``main(argv)``: its exit code and its last stderr line."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    return rc, (err.getvalue().strip().splitlines() or [""])[-1]


def test_two_runs_started_at_once_with_one_name_write_one_run(tmp_path):
    """Both used to train in one folder: interleaved checkpoints of two seeds, one CSV, an orphaned MLflow run."""
    import lightning  # noqa: F401 - imported before the fork, as rl fit has it by then

    from tests.concurrent import at_once

    outcomes = at_once(_fit_quietly, [(_fit(tmp_path, "trainer.max_steps=4", f"trainer.seed={seed}"),)
                                      for seed in (0, 1)])
    assert all(kind == "ok" for kind, _ in outcomes), outcomes
    (_,), (loser,) = [v for _, v in outcomes if v[0] == 0], [v for _, v in outcomes if v[0] != 0]
    run = tmp_path / "run"
    # the second one fails once the first holds the folder, or, if the first ended before, meets its checkpoints
    assert loser[1].startswith((f"mvfm: error: run folder {run} is in use by another process (process ",
                                f"mvfm: error: trainer.run_name=run: {run} holds an earlier run")), loser
    assert sorted(p.name for p in run.iterdir() if p.name.startswith("csv")) == ["csv"]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 4


def test_a_full_disk_stops_the_run_with_one_line_and_keeps_the_last_good_checkpoint(tmp_path, capsys, monkeypatch):
    import errno

    real_save, calls = torch.save, []

    def fills_the_disk_at_update_2(obj, f, *args, **kwargs):
        calls.append(obj.get("global_step") if isinstance(obj, dict) else None)
        if calls[-1] != 2:
            return real_save(obj, f, *args, **kwargs)
        f.write(b"\0" * 4096)
        try:  # what torch.save raises when the disk fills (its RuntimeError, raised while handling the OSError)
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598") from None

    monkeypatch.setattr(torch, "save", fills_the_disk_at_update_2)
    assert main(_fit(tmp_path, "trainer.max_steps=3", "trainer.checkpoint_every_n_steps=1")) == 1
    ckpts = tmp_path / "run" / "checkpoints"
    line = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("mvfm: error:")]
    assert len(line) == 1, line
    assert line[0].startswith(f"mvfm: error: no space left on the device of {ckpts} to write "
                              f"{ckpts / 'env_steps=32-update=2.ckpt'}: the disk filled after 0.0 MB of it, and ")
    assert line[0].endswith("Free space there, or write to another disk") and "inline_container" not in line[0]
    monkeypatch.undo()
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == 1
    assert sorted(p.name for p in ckpts.iterdir()) == ["env_steps=16-update=1.ckpt", "last.ckpt"]


def test_resume_removes_the_temporaries_a_kill_left_in_its_checkpoints(tmp_path):
    assert main(_fit(tmp_path, "trainer.max_steps=2")) == 0
    ckpts = tmp_path / "run" / "checkpoints"
    stale = ckpts / ".last.ckpt.q8w2e1.tmp.ckpt"  # as a kill -9 in the middle of writing last.ckpt leaves it
    stale.write_bytes(b"\0" * 1_000_000)
    assert main(_fit(tmp_path, "--resume", "trainer.max_steps=3")) == 0
    assert not stale.exists()
    assert sorted(p.name for p in ckpts.iterdir()) == ["env_steps=32-update=2.ckpt", "env_steps=48-update=3.ckpt",
                                                        "last.ckpt"]


# -- preemption -----------------------------------------------------------------------------------------------------
SLOW_ENV = "tests.rl.toy_env:SlowToyRoomEnv"


def _start(tmp_path, *extra: str) -> subprocess.Popen:
    """A real `mvfm rl fit` process in its own process group (a cluster signals the whole group)."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    args = [a for a in _fit(tmp_path, "trainer.max_steps=100000", *extra)]
    args[args.index(TOY_ENV)] = SLOW_ENV
    return subprocess.Popen([sys.executable, "-m", "mvfm.cli", *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_for(proc: subprocess.Popen, ready, what: str, timeout_s: float = 240) -> None:
    """Poll ``ready()`` until it holds; the deadline only guards against a run that never gets there."""
    deadline = time.monotonic() + timeout_s
    try:
        while not ready():
            if proc.poll() is not None:
                raise AssertionError(f"the run ended before {what}: {proc.communicate()[1][-3000:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no {what} after {timeout_s} s")
            time.sleep(0.1)
    except BaseException:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
        raise


def _stop(proc: subprocess.Popen, signum: int, timeout_s: float = 180) -> str:
    """Signal the run's process group and return its stderr once it exited; it must exit 0. A run that ignores the
    signal trains on (100000 updates): the deadline only guards against that, it is no measure of how soon."""
    os.killpg(proc.pid, signum)
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        raise AssertionError(f"still running {timeout_s} s after {signal.Signals(signum).name}: {err[-3000:]}") from None
    assert proc.returncode == 0, err[-3000:]
    return err


def _sidecars(tables: Path) -> list[Path]:
    """The stored feature tables' JSON sidecars (the frame tables' digests/ are no tables)."""
    return [p for p in tables.rglob("*.json") if p.parent.name != "digests"]


def _filling(tables: Path) -> bool:
    """Whether the run is inside a table fill: it holds a table's lock (flock) from before the fill until the table
    is stored. Raises once a table is stored: the fill ended before the test could stop it."""
    import fcntl

    if _sidecars(tables):
        raise AssertionError(f"the fill ended before the signal: {_sidecars(tables)}")
    for lock in tables.rglob("*.lock"):
        with open(lock, "a+b") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
    return False


@pytest.mark.slow
def test_sigterm_during_a_rollout_checkpoints_exits_0_and_resume_continues(tmp_path):
    log = tmp_path / "steps.log"
    # async workers (the default vector env) stepping at 0.3 s: a rollout of 8 steps takes 2.4 s
    proc = _start(tmp_path, "rl.vector_env=async", "rl.overlap=true",
                  f"env.options={{step_delay_s: 0.3, step_log: {log}}}")
    ckpts = tmp_path / "run" / "checkpoints"
    # two rollouts done (16 steps per env), the third in progress
    _wait_for(proc, lambda: log.is_file() and log.read_text().count("\n") >= 2 * (2 * 8) + 6, "third rollout")
    err = _stop(proc, signal.SIGTERM)
    assert "mvfm: SIGTERM received: stopping the collector, writing a checkpoint" in err
    line = next(x for x in err.splitlines() if x.startswith("mvfm: preempted by SIGTERM at update "))
    step = int(line.split("at update ")[1].split(":")[0])
    assert step >= 1
    state = torch.load(ckpts / "last.ckpt", weights_only=True)
    assert state["global_step"] == step and state["mvfm"]["env_steps"] == step * 16
    assert (ckpts / f"env_steps={step * 16}-update={step}.ckpt").is_file()
    assert f"continue with `mvfm rl fit --resume {tmp_path / 'run'}`" in line
    assert main(_fit(tmp_path, "--resume", "trainer.max_steps=" + str(step + 1))) == 0
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == step + 1


@pytest.mark.slow
def test_sigusr1_during_a_feature_table_fill_checkpoints_and_exits_0(tmp_path):
    # a 12 x 12 room: 576 states through the frozen resnet18, many batches; the run is signalled inside the fill
    tables = tmp_path / "tables"
    proc = _start(tmp_path, "rl.feature_table=true", f"rl.feature_table_dir={tables}",
                  f"env.options={{width: 12, length: 12, frame_table_dir: {tmp_path}}}")
    _wait_for(proc, lambda: _filling(tables), "table fill")
    err = _stop(proc, signal.SIGUSR1)
    assert f"feature table {tmp_path.name}: fill abandoned at " in err, err[-2000:]  # stopped inside the fill
    assert "states filled" not in err
    assert "mvfm: preempted by SIGUSR1 at update 0: wrote " in err
    assert torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 0
    assert not _sidecars(tables), "an abandoned fill must not be stored"


def _ddp_records(run_dir: Path, proc: subprocess.Popen, timeout_s: float = 900) -> tuple[list[dict], str]:
    """The two ranks' records (``ranks/rank-R.json``, written after the last checkpoint) and rank 0's stderr, once
    rank 0 exited 0. Rank 1 is a process that rank 0 started (Lightning's launcher): its record shows that it got
    past the checkpoint too. The deadlines only guard against a deadlock."""
    import json

    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        raise AssertionError(f"rank 0 still running {timeout_s} s after the signal: {err[-3000:]}") from None
    assert proc.returncode == 0, err[-3000:]
    files = [run_dir / "ranks" / f"rank-{r}.json" for r in (0, 1)]
    deadline = time.monotonic() + timeout_s
    while not files[1].is_file():  # rank 1 writes its record as rank 0 writes its own
        assert time.monotonic() < deadline, f"rank 1 wrote no record: {err[-3000:]}"
        time.sleep(0.1)
    return [json.loads(f.read_text()) for f in files], err


@pytest.mark.slow
@pytest.mark.parametrize("who", ["launcher", "every rank"])
def test_sigterm_under_ddp_stops_every_rank_at_one_update_checkpoints_and_resume_continues(tmp_path, who):
    """Two ranks (gloo): SIGTERM to the launching process alone (rank 0, which started rank 1) or to every rank (as
    SLURM and a process group signal do) stops both after the same update; rank 0 writes the checkpoint, neither
    deadlocks, and a DDP --resume continues from it."""
    log = tmp_path / "steps.log"
    ddp = ("trainer.devices=2", "trainer.strategy=ddp", "rl.num_envs=1")
    proc = _start(tmp_path, *ddp, f"env.options={{step_delay_s: 0.05, step_log: {log}}}")
    # 8 steps per rank and rollout: two rollouts done, the third under way (with rl.overlap, the collector runs one
    # rollout ahead of the learner)
    _wait_for(proc, lambda: log.is_file() and log.read_text().count("\n") >= 2 * (2 * 8) + 4, "third rollout", 900)
    if who == "launcher":
        os.kill(proc.pid, signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGTERM)
    run_dir = tmp_path / "run"
    ranks, err = _ddp_records(run_dir, proc)
    step = ranks[0]["updates"]
    assert step >= 1 and [r["updates"] for r in ranks] == [step, step]
    assert [r["preempted"] for r in ranks] == ["SIGTERM", "SIGTERM"]
    assert ranks[0]["parameters_sha256"] == ranks[1]["parameters_sha256"]
    received = [line for line in err.splitlines() if line.startswith("mvfm: SIGTERM received by rank ")]
    assert len(received) == (1 if who == "launcher" else 2), err[-3000:]
    preempted = [line for line in err.splitlines() if line.startswith("mvfm: preempted by SIGTERM at update ")]
    assert len(preempted) == 1 and preempted[0].startswith(f"mvfm: preempted by SIGTERM at update {step}: wrote ")
    ckpts = run_dir / "checkpoints"
    state = torch.load(ckpts / "last.ckpt", weights_only=True)
    assert state["global_step"] == step and state["mvfm"]["env_steps"] == step * 16  # 8 steps x 1 env x 2 ranks
    assert (ckpts / f"env_steps={step * 16}-update={step}.ckpt").is_file()
    if who != "launcher":
        return  # one resume under DDP is enough
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    resumed = subprocess.run([sys.executable, "-m", "mvfm.cli", *_fit(tmp_path, "--resume", *ddp,
                                                                       f"trainer.max_steps={step + 2}")],
                             cwd=REPO, env=env, capture_output=True, text=True, timeout=1200)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    state = torch.load(ckpts / "last.ckpt", weights_only=True)
    assert state["global_step"] == step + 2 and state["mvfm"]["env_steps"] == (step + 2) * 16
    assert all(int(s["step"]) == step + 2 for s in state["optimizer_states"][0]["state"].values())


_SMALL = [s for s in TINY if not s.startswith(("env.name=", "model.backbone="))]


@pytest.mark.parametrize("stack", ["pretrained", "ground_truth"])
def test_resume_with_the_runs_own_flags_continues_where_the_build_sets_the_backbone_keys(tmp_path, capsys, stack):
    """mvfm ablate resumes a child with its flags. The stored config has the backbone keys the build set (from the
    pretrained stack: lcnet_050, 64 channels; or the ground-truth width), not the flags' defaults: no refusal."""
    if stack == "pretrained":
        root = pretrained_runs(tmp_path)[0]
        flags = _fit(tmp_path, "--heads", "det", "--pretrained", str(root / "latest.json"))
    else:
        flags = ["rl", "fit", "--env", "procroom", "--heads", "none", "--no-meta", *_SMALL, "rl.vector_env=sync",
                 "env.rooms=[bathroom_01]", "env.options={ground_truth_frames: true}", "env.offline_cache_dir=null",
                 "model.backbone=ground_truth", f"trainer.run_dir={tmp_path}", "trainer.run_name=run",
                 "trainer.checkpoint_every_n_steps=2"]
    assert main([*flags, "trainer.max_steps=2"]) == 0
    run = tmp_path / "run"
    stored = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["mvfm"]["config"]["model"]
    assert (stored["backbone"], stored["backbone_channels"]) == (
        ("lcnet_050", 64) if stack == "pretrained" else ("ground_truth", stored["backbone_channels"]))
    assert stored["backbone_channels"] != 1024  # the flags' default, which the check must not compare
    capsys.readouterr()
    assert main([*flags, "--resume", str(run), "trainer.max_steps=4"]) == 0, capsys.readouterr().err
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 4
    assert main([*flags, "--resume", str(run), "trainer.max_steps=6", "model.hidden_size=24"]) == 1
    assert "builds another model than the run's: model.hidden_size=32 in the run, 24 here" in capsys.readouterr().err


def test_resume_with_the_run_folder_alone_rebuilds_the_runs_own_model_and_other_flags_are_refused(tmp_path, capsys):
    """`mvfm rl fit --resume RUN_DIR`, as the preemption line and `mvfm pipeline` say it, continues the run with its
    stored settings; flags that build another model are one line naming the keys."""
    assert main(_fit(tmp_path, "trainer.max_steps=2")) == 0
    run = tmp_path / "run"
    assert main(["rl", "fit", "--resume", str(run), "trainer.max_steps=4"]) == 0
    resumed = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert resumed["global_step"] == 4 and resumed["mvfm"]["config"]["env"]["name"] == TOY_ENV
    capsys.readouterr()
    args = _fit(tmp_path, "--resume", str(run), "trainer.max_steps=6", "model.hidden_size=24")
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "this command builds another model than the run's: model.hidden_size=" in err[0]
    assert f"resume with --resume {run} alone" in err[0]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 4  # nothing ran
