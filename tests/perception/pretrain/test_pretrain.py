"""The pretraining run end to end: exports, latest pointer, resume, frozen backbone, MLflow, the CLI, --show."""

import json
import os
from pathlib import Path

import pytest
import torch

from mvfm.perception.backbone import backbone_fingerprint, load_backbone_checkpoint
from mvfm.perception.latest import read_latest
from mvfm.perception.pretrain import RunOptions, run_pretraining
from mvfm.perception.recipe import RECIPE_DIR, load_recipe
from tests.perception.pretrain import fakes

# A recipe small enough for a few steps in seconds (the heads only need to run, not to learn, here).
QUICK = [
    "data.rooms_per_type=1", "data.holdout_rooms_per_type=1", "data.room_types=[kitchen,bedroom]",
    "data.train_views_per_room=6", "data.holdout_views_per_room=4", "data.frame_size_px=32", "data.batch_size=4",
    "backbone.name=lcnet_050", "backbone.out_channels=64", "trainer.max_steps=3", "trainer.val_every_n_steps=3",
    "trainer.checkpoint_every_n_steps=3", "trainer.warmup_steps=0", "trainer.progress_bar=false",
    "trainer.log_every_n_steps=1",
]


def quick_run(tmp_path, target="tinyseg", extra=(), **options):
    recipe = load_recipe(RECIPE_DIR / "tiny.yaml", [*QUICK, *extra])
    opts = RunOptions(runs_dir=str(tmp_path / "runs"), tracking_uri=options.pop("tracking_uri", "none"), **options)
    return run_pretraining(target, recipe, opts, render=fakes.fake_render_views)


def test_run_exports_backbone_heads_latest_and_metrics(tmp_path):
    summary = quick_run(tmp_path, run_name="first")
    run = Path(summary["run_dir"])
    assert run == tmp_path / "runs/pretrain/first" and summary["global_step"] == 3
    for name in ("backbone.pt", "tinyseg.pt", "metrics.json", "recipe.yaml", "checkpoints/last.ckpt"):
        assert (run / name).is_file(), name
    backbone, fingerprint = load_backbone_checkpoint(run / "backbone.pt")
    assert fingerprint == summary["exported"]["backbone_fingerprint"] == backbone_fingerprint(backbone)
    head_ckpt = torch.load(run / "tinyseg.pt", weights_only=False)
    extra = head_ckpt.get("extra", head_ckpt)
    assert extra["backbone_fingerprint"] == fingerprint and extra["backbone_name"] == "lcnet_050"
    raw = json.loads((tmp_path / "runs/pretrain/latest.json").read_text())
    assert raw["backbone"] == "first/backbone.pt" and raw["heads"] == {"tinyseg": "first/tinyseg.pt"}
    latest = read_latest(tmp_path / "runs/pretrain/latest.json")
    assert latest.backbone == run / "backbone.pt" and latest.heads == {"tinyseg": run / "tinyseg.pt"}
    metrics = json.loads((run / "metrics.json").read_text())
    assert 0.0 <= metrics["metrics"]["tinyseg"]["miou"] <= 1.0 and "miou" in metrics["trivial"]["tinyseg"]
    speed = metrics["throughput"]  # this invocation's fit: 3 steps of 4 frames
    assert speed["steps"] == 3 and speed["batch_size"] == 4
    assert speed["frames_per_s"] == pytest.approx(12 / speed["fit_seconds"], rel=0.05)
    assert speed["peak_rss_mb"] > 50 and speed["cpu_model"] and speed["cpu_count"] >= 1
    assert not list(run.rglob(".*.tmp*"))  # atomic writes leave no temp files


def test_latest_json_is_read_from_any_folder_and_an_older_one_from_where_it_was_written(tmp_path, monkeypatch):
    from mvfm.commands.rl import resolve_pretrained
    from mvfm.rl.build import pretrained_files

    monkeypatch.chdir(tmp_path)
    recipe = load_recipe(RECIPE_DIR / "tiny.yaml", QUICK)
    run_pretraining("tinyseg", recipe, RunOptions(runs_dir="runs", tracking_uri="none", run_name="here"),
                    render=fakes.fake_render_views)  # --runs-dir runs, relative to this folder
    latest = tmp_path / "runs/pretrain/latest.json"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    files = pretrained_files(str(latest))
    assert files.backbone.resolve() == (tmp_path / "runs/pretrain/here/backbone.pt").resolve()
    assert files.heads["tinyseg"].is_file() and files.backbone.is_file()
    monkeypatch.chdir(tmp_path)
    latest.write_text(json.dumps({"run": "runs/pretrain/here", "backbone": "runs/pretrain/here/backbone.pt",
                                  "heads": {"tinyseg": "runs/pretrain/here/tinyseg.pt"}}))  # paths from the cwd
    old = pretrained_files("runs/pretrain/latest.json")
    assert old.backbone == Path("runs/pretrain/here/backbone.pt") and old.heads["tinyseg"].is_file()
    latest.write_text(json.dumps({"run": "here"}))  # an older latest.json with only its run
    monkeypatch.chdir(elsewhere)
    assert Path(resolve_pretrained(str(latest))).resolve() == (tmp_path / "runs/pretrain/here").resolve()


def test_resume_continues_the_global_step(tmp_path, capfd):
    first = quick_run(tmp_path, run_name="tinyseg-a")
    assert first["global_step"] == 3
    ckpt = Path(first["run_dir"]) / "checkpoints/last.ckpt"
    assert torch.load(ckpt, weights_only=False)["global_step"] == 3
    stale = ckpt.parent / ".last.ckpt.q8w2e1.tmp.ckpt"  # as a kill -9 in the middle of writing last.ckpt leaves it
    stale.write_bytes(b"half")
    capfd.readouterr()
    resumed = quick_run(tmp_path, extra=["trainer.max_steps=6"], resume="latest")
    # no bar (trainer.progress_bar=false): a status line per step (log_every_n_steps=1), over the run's steps
    status = [line.split("  ")[0] for line in capfd.readouterr().err.splitlines() if line.startswith("pretrain: ")]
    assert status == ["pretrain: step 4/6 (67%)", "pretrain: step 5/6 (83%)", "pretrain: step 6/6 (100%)"]
    assert not stale.exists()
    assert resumed["run_dir"] == first["run_dir"]
    assert resumed["resumed_from_step"] == 3 and resumed["global_step"] == 6
    assert resumed["throughput"]["steps"] == 3  # the steps of this invocation, not the run's
    assert torch.load(ckpt, weights_only=False)["global_step"] == 6
    with pytest.raises(FileExistsError, match=r"^--run-name tinyseg-a: .* holds an earlier run .*; continue it with "
                       r"`mvfm pretrain tinyseg --resume .*tinyseg-a`, or .* e\.g\. --run-name tinyseg-a-2$"):
        quick_run(tmp_path, run_name="tinyseg-a")
    # `--resume --run-name NAME` continues that run, not the newest of the target
    quick_run(tmp_path, run_name="tinyseg-b")
    again = quick_run(tmp_path, extra=["trainer.max_steps=7"], resume="latest", run_name="tinyseg-a")
    assert again["run_dir"] == first["run_dir"] and again["resumed_from_step"] == 6


def test_resume_keeps_its_mlflow_run_with_one_value_per_step_and_a_changed_param(tmp_path):
    """A kill after step 4 whose last checkpoint holds step 3: the resume redoes step 4 and changes max_steps. MLflow
    refuses to change a logged param ("Changing param values is not allowed"): the resume warns and goes on."""
    import shutil

    import mlflow

    first = quick_run(tmp_path, run_name="tracked", tracking_uri=None,
                      extra=["trainer.max_steps=4", "trainer.val_every_n_steps=4"])
    run = Path(first["run_dir"])
    shutil.copy(run / "checkpoints" / "step000003.ckpt", run / "checkpoints" / "last.ckpt")
    run_id = (run / "mlflow_run_id").read_text().strip()
    with pytest.warns(UserWarning, match=r"resumed with changed params \(.*max_steps"):
        resumed = quick_run(tmp_path, tracking_uri=None, resume=str(run),
                            extra=["trainer.max_steps=6", "trainer.val_every_n_steps=4"])
    assert resumed["resumed_from_step"] == 3 and resumed["global_step"] == 6
    assert (run / "mlflow_run_id").read_text().strip() == run_id
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'runs/mlflow.db'}")
    experiment = client.get_experiment_by_name(load_recipe(RECIPE_DIR / "tiny.yaml").experiment)
    assert [r.info.run_id for r in client.search_runs([experiment.experiment_id])] == [run_id]
    steps = sorted(m.step for m in client.get_metric_history(run_id, "train/loss"))
    assert steps == sorted(set(steps)) and max(steps) >= 5, steps
    assert client.get_run(run_id).info.status == "FINISHED"


def test_resume_falls_back_past_a_truncated_last_ckpt(tmp_path):
    from tests.crafted import write_truncated

    first = quick_run(tmp_path, run_name="tinyseg-a", extra=["trainer.max_steps=4"])
    run = Path(first["run_dir"])
    write_truncated(run / "checkpoints" / "last.ckpt")
    with pytest.warns(UserWarning, match=r"last\.ckpt is truncated .* Using .*step000003\.ckpt instead"):
        resumed = quick_run(tmp_path, extra=["trainer.max_steps=5"], resume=str(run))
    assert resumed["resumed_from_step"] == 3 and resumed["global_step"] == 5
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 5


def test_sigusr1_stops_pretraining_with_a_checkpoint_and_resume_continues(tmp_path):
    """A real SIGUSR1 to the run's process group at step 2 (``signalled.py``, in a process and session of its own,
    so that no earlier test's threads or handlers in this worker take part): it stops after step 3 with a
    checkpoint, exits 0 without exporting, puts the handler before it back, and the resume continues from step 3."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[3]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run([sys.executable, "-m", "tests.perception.pretrain.signalled", str(tmp_path)], cwd=root,
                          env=env, capture_output=True, text=True, timeout=600, start_new_session=True)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-3000:]}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    summary, run = out["summary"], tmp_path / "runs/pretrain/tinyseg-p"
    assert out["problems"] == [] and out["stray"] == [], out  # every SIGUSR1 reached mvfm's handler
    assert out["handler_restored"]  # mvfm's handler is gone again: the one before it is back
    assert summary["preempted"] == "SIGUSR1" and summary["global_step"] == 3
    assert Path(summary["run_dir"]) == run
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 3
    assert not (run / "tinyseg.pt").exists()  # no export of a half-trained head
    assert f"mvfm: preempted by SIGUSR1 at step 3: wrote {run / 'checkpoints' / 'last.ckpt'}; continue with " \
           f"`mvfm pretrain tinyseg --resume {run}`" in proc.stderr
    extra = ["trainer.max_steps=8", "trainer.val_every_n_steps=8", "trainer.checkpoint_every_n_steps=8"]
    resumed = quick_run(tmp_path, extra=extra, resume=str(run))
    assert resumed["resumed_from_step"] == 3 and resumed["global_step"] == 8 and "preempted" not in resumed
    assert (run / "tinyseg.pt").is_file()


def test_runs_started_in_the_same_second_get_folders_of_their_own(tmp_path, monkeypatch):
    import time

    from mvfm.perception.lightning import claim_run_dir

    # Two concurrent runs once shared seg-<second>/ and the second crashed in Lightning's CSV logger.
    monkeypatch.setattr(time, "strftime", lambda fmt, *a: "20261214-200821")
    first, second = quick_run(tmp_path), quick_run(tmp_path)
    assert Path(first["run_dir"]).name == "tinyseg-20261214-200821"
    assert Path(second["run_dir"]).name == "tinyseg-20261214-200821-2"
    assert json.loads((Path(second["run_dir"]) / "metrics.json").read_text())["metrics"]["tinyseg"]
    assert claim_run_dir(tmp_path / "runs/pretrain", "tinyseg-20261214-200821").name == "tinyseg-20261214-200821-3"


def test_head_on_a_frozen_backbone_keeps_it_and_joins_latest(tmp_path):
    base = quick_run(tmp_path, run_name="base")
    backbone_file = base["exported"]["backbone"]
    before = torch.load(backbone_file, weights_only=False)["state_dict"]
    second = quick_run(tmp_path, extra=[f"backbone.checkpoint={backbone_file}", "trainer.learning_rate=0.05"],
                       run_name="on-frozen")
    after = torch.load(second["exported"]["backbone"], weights_only=False)["state_dict"]
    assert all(torch.equal(before[k], after[k]) for k in before)  # frozen, BatchNorm statistics included
    assert second["exported"]["backbone_fingerprint"] == base["exported"]["backbone_fingerprint"]
    latest = read_latest(tmp_path / "runs/pretrain/latest.json")
    assert latest.backbone == Path(backbone_file)  # still the original backbone
    assert latest.heads["tinyseg"] == Path(second["exported"]["heads"]["tinyseg"])


def test_mlflow_sqlite_store_gets_params_metrics_and_artifacts(tmp_path):
    import mlflow

    summary = quick_run(tmp_path, run_name="tracked", tracking_uri=None)
    db = tmp_path / "runs/mlflow.db"
    assert db.is_file()
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")
    run_id = (Path(summary["run_dir"]) / "mlflow_run_id").read_text().strip()
    run = client.get_run(run_id)
    assert "heldout/tinyseg/miou" in run.data.metrics and "train/loss" in run.data.metrics
    assert run.data.metrics["throughput/frames_per_s"] == pytest.approx(summary["throughput"]["frames_per_s"])
    assert run.data.params["backbone_name"] == "lcnet_050"
    artifacts = {a.path for a in client.list_artifacts(run_id)}
    assert {"backbone.pt", "tinyseg.pt", "metrics.json", "recipe.yaml"} <= artifacts


def test_cli_pretrain_all_with_show_on_the_simulator(tmp_path, monkeypatch, capsys):
    """The real command, the real renderer and the three real heads for two steps, plus the --show figure."""
    from mvfm.cli import main

    monkeypatch.chdir(tmp_path)
    argv = ["pretrain", "all", "--recipe", str(RECIPE_DIR / "tiny.yaml"), *QUICK, "trainer.max_steps=2",
            "--show", "--tracking-uri", "none", "--runs-dir", str(tmp_path / "runs")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    latest = read_latest(tmp_path / "runs/pretrain/latest.json")
    assert set(latest.heads) == {"seg", "dep", "det"}
    run = latest.run
    assert (run / "show.png").stat().st_size > 10_000 and "show.png" in out
    from mvfm.perception.heads import load_head_checkpoint

    for name in ("seg", "dep", "det"):
        head, extra = load_head_checkpoint(run / f"{name}.pt")
        assert head.name == name and extra["backbone_fingerprint"] == latest.backbone_fingerprint


def test_cli_errors_name_the_problem(tmp_path, capsys):
    from mvfm.cli import main

    assert main(["pretrain", "sonar", "--runs-dir", str(tmp_path)]) == 1
    assert "no head named 'sonar'" in capsys.readouterr().err
    assert main(["pretrain", "seg", "data.frame_sizepx=3", "--runs-dir", str(tmp_path)]) == 1
    assert "unknown key 'data.frame_sizepx'" in capsys.readouterr().err
    assert main(["pretrain", "seg", "--resume", "--runs-dir", str(tmp_path)]) == 1
    assert "no earlier `mvfm pretrain seg` run" in capsys.readouterr().err
    assert main(["pretrain", "--keys"]) == 0
    assert "trainer.max_steps:" in capsys.readouterr().out


def test_a_conv4_recipe_exports_a_conv4_backbone(tmp_path):
    summary = quick_run(tmp_path, extra=["backbone.feature_stage=conv4"])
    backbone, _ = load_backbone_checkpoint(summary["exported"]["backbone"])
    assert backbone.feature_stage == "conv4"
    assert backbone(torch.randn(1, 3, 32, 32)).shape == (1, 64, 2, 2)
