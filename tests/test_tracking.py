"""The one default MLflow store, :data:`mvfm.tracking.DEFAULT_TRACKING_URI`, used by every command."""

from __future__ import annotations

from pathlib import Path

import pytest

from mvfm import tracking
from mvfm.cli import build_parser, parse
from mvfm.tracking import DEFAULT_TRACKING_URI, tracking_uri_in


def test_the_default_store_is_runs_mlflow_db():
    assert DEFAULT_TRACKING_URI == "sqlite:///runs/mlflow.db" == tracking_uri_in("runs")
    assert tracking_uri_in("out/x") == "sqlite:///out/x/mlflow.db"
    assert tracking_uri_in(Path("/abs/runs")) == "sqlite:////abs/runs/mlflow.db"


@pytest.mark.parametrize("argv", [
    ["rl", "eval", "--agent", "oracle"],
    ["ablate", "--models", "A", "--name", "x"],
    ["report", "x"],
])
def test_commands_that_log_or_read_default_to_it(argv):
    args = parse(build_parser(), argv)
    if argv[0] == "ablate":  # resolved with --runs-dir (its store is <runs-dir>/mlflow.db when that is given)
        from mvfm.commands.ablate import sweeps_folder

        assert args.tracking_uri is None and sweeps_folder(args)[1] == DEFAULT_TRACKING_URI
        return
    assert args.tracking_uri == DEFAULT_TRACKING_URI


def test_rl_fit_and_its_config_default_to_it():
    from mvfm.commands.rl import fit_config
    from mvfm.evaluation.report import DEFAULT_TRACKING_URI as report_default
    from mvfm.rl.config import TrainerConfig

    assert TrainerConfig().tracking_uri == DEFAULT_TRACKING_URI == report_default
    assert fit_config(parse(build_parser(), ["rl", "fit"])).trainer.tracking_uri == DEFAULT_TRACKING_URI
    assert fit_config(parse(build_parser(), ["rl", "fit", "--runs-dir", "r"])).trainer.tracking_uri \
        == tracking_uri_in("r")


def test_pretrain_defaults_to_the_store_of_its_runs_dir(monkeypatch, tmp_path):
    from mvfm.perception import pretrain
    from mvfm.perception.recipe import Recipe

    opened = []
    monkeypatch.setattr(pretrain, "mlflow_logger", lambda uri, experiment, run_dir: opened.append(uri))
    monkeypatch.chdir(tmp_path)
    uri = pretrain.resolved_tracking_uri(Recipe(), pretrain.RunOptions(runs_dir="runs"), Path("runs"))
    pretrain._make_logger(Recipe().experiment, uri, tmp_path / "runs" / "r")
    # the same store as rl fit's default from this folder, named by its absolute path
    assert tracking.sqlite_path(opened[0]) == (tmp_path / "runs" / "mlflow.db").resolve()
    assert tracking.sqlite_path(DEFAULT_TRACKING_URI).resolve() == (tmp_path / "runs" / "mlflow.db").resolve()


def test_pretrain_takes_the_recipe_s_tracking_uri_and_the_flag_wins(tmp_path):
    from mvfm.perception.pretrain import RunOptions, resolved_tracking_uri
    from mvfm.perception.recipe import load_recipe

    runs = tmp_path / "runs"
    other = load_recipe(None, ["trainer.tracking_uri=sqlite:///elsewhere.db"])
    assert resolved_tracking_uri(other, RunOptions(runs_dir=str(runs)), runs) == "sqlite:///elsewhere.db"
    assert resolved_tracking_uri(other, RunOptions(tracking_uri="sqlite:///flag.db"), runs) == "sqlite:///flag.db"
    assert resolved_tracking_uri(other, RunOptions(tracking_uri="none"), runs) is None
    assert resolved_tracking_uri(load_recipe(None, ["trainer.tracking_uri=none"]), RunOptions(), runs) is None
    assert resolved_tracking_uri(load_recipe(None), RunOptions(), runs) == tracking_uri_in(runs.resolve())
