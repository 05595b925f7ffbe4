"""`mvfm rl eval` end to end: reference agents, JSON, MLflow, the sweep, and bad input."""

from __future__ import annotations

import argparse
import importlib.util
import json

import pytest

from mvfm.evaluation import cli as eval_cli
from mvfm.evaluation.cli import add_eval_parser


def rl_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mvfm")
    rl = parser.add_subparsers(dest="command").add_parser("rl")
    add_eval_parser(rl.add_subparsers(dest="rl_command"))
    return parser


def run_cli(argv: list[str]) -> int:
    args = rl_parser().parse_args(argv)
    return args.handler(args)


def test_oracle_eval_writes_json_and_mlflow(tmp_path, fake_env_name, capsys):
    out = tmp_path / "oracle.json"
    db = tmp_path / "mlflow" / "mlflow.db"
    rc = run_cli(["rl", "eval", "--agent", "oracle", "--episodes", "8", "--env", fake_env_name, "--out", str(out),
                  "--tracking-uri", f"sqlite:///{db}", "--quiet"])
    assert rc == 0
    report = json.loads(out.read_text())
    assert report["metadata"]["agent"] == "oracle" and report["metadata"]["num_episodes"] == 8
    assert report["overall"]["success_rate"] == 1.0 and report["overall"]["spl"] == pytest.approx(1.0)
    assert report["overall"]["num_episodes"] == 8 and len(report["episodes"]) == 8
    assert set(report["per_room_type"]) == {"kitchen", "bedroom"}
    assert report["per_room_type"]["kitchen"]["num_episodes"] == 4
    assert report["at_least_min_steps"]["success_rate"] == 1.0
    assert report["inference_time_ms_per_step"] >= 0
    printed = capsys.readouterr().out
    assert "SAVN" in printed and "18.25" in printed and "L>=5" in printed

    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{db}")
    runs = mlflow.search_runs(experiment_names=["mvfm-eval"])
    assert len(runs) == 1
    assert runs["metrics.success_rate"].iloc[0] == 1.0 and runs["params.agent"].iloc[0] == "oracle"
    assert runs["metrics.kitchen_spl"].iloc[0] == pytest.approx(1.0)


def test_random_eval_scores_below_oracle(tmp_path, fake_env_name):
    out = tmp_path / "random.json"
    assert run_cli(["rl", "eval", "--agent", "random", "--env", fake_env_name, "--out", str(out),
                    "--tracking-uri", "none", "--quiet", "--seed", "1"]) == 0
    report = json.loads(out.read_text())
    assert report["overall"]["num_episodes"] == 12
    assert report["overall"]["success_rate"] < 0.5
    out2 = tmp_path / "random2.json"
    assert run_cli(["rl", "eval", "--agent", "random", "--env", fake_env_name, "--out", str(out2),
                    "--tracking-uri", "none", "--quiet", "--seed", "1", "--workers", "2"]) == 0
    report2 = json.loads(out2.read_text())
    assert [e["steps"] for e in report2["episodes"]] == [e["steps"] for e in report["episodes"]]
    assert report2["overall"]["spl"] == report["overall"]["spl"]


def test_num_threads_sets_the_threads_the_evaluation_runs_with(tmp_path, fake_env_name):
    import torch

    before = torch.get_num_threads()
    try:
        for n in (1, 2):
            out = tmp_path / f"random{n}.json"
            assert run_cli(["rl", "eval", "--agent", "random", "--episodes", "4", "--env", fake_env_name, "--out",
                            str(out), "--tracking-uri", "none", "--quiet", "--num-threads", str(n)]) == 0
            assert json.loads(out.read_text())["metadata"]["num_threads"] == n == torch.get_num_threads()
        out = tmp_path / "random-workers.json"  # each worker process evaluates on one thread
        assert run_cli(["rl", "eval", "--agent", "random", "--episodes", "4", "--env", fake_env_name, "--out", str(out),
                        "--tracking-uri", "none", "--quiet", "--num-threads", "2", "--workers", "2"]) == 0
        assert json.loads(out.read_text())["metadata"]["num_threads"] == 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="--num-threads must be >= 1, got 0"):
        run_cli(["rl", "eval", "--agent", "random", "--env", fake_env_name, "--num-threads", "0"])


def test_sweep_from_the_cli(tmp_path, fake_env_name, monkeypatch):
    from tests.evaluation.fake_env import GridNavEnv
    from tests.evaluation.test_eval_sweep import NoisyOracle, make_run

    run = make_run(tmp_path, steps=(10, 20))
    made = {}

    def fake_loader(device):
        def load(path):
            return NoisyOracle(made.setdefault("env", GridNavEnv()), 0.0)

        return load

    # NoisyOracle's oracle must read the env the evaluator steps, so both come from `made`.
    from mvfm.evaluation import runner

    monkeypatch.setattr(eval_cli, "_agent_loader", fake_loader)
    monkeypatch.setattr(runner, "eval_env_factory", lambda name, **kw: lambda: made.setdefault("env", GridNavEnv(**{
        k: v for k, v in kw.items() if k in ("split", "max_steps", "frame_size_px") and v is not None})))
    out = tmp_path / "sweep-out"
    assert run_cli(["rl", "eval", "--sweep", str(run), "--env", fake_env_name, "--out", str(out),
                    "--tracking-uri", "none", "--quiet"]) == 0
    lines = (out / "sweep.csv").read_text().strip().splitlines()
    assert len(lines) == 3 and lines[1].startswith("10,") and lines[2].startswith("20,")
    assert (out / "sweep.png").stat().st_size > 0
    assert json.loads((out / "epoch=0-step=20.json").read_text())["overall"]["success_rate"] == 1.0


def test_bad_input_names_the_problem(tmp_path, fake_env_name):
    with pytest.raises(SystemExit):
        rl_parser().parse_args(["rl", "eval", "--env", fake_env_name])  # neither --agent nor --checkpoint
    with pytest.raises(FileNotFoundError, match="does not exist"):
        run_cli(["rl", "eval", "--checkpoint", str(tmp_path / "missing.ckpt"), "--env", fake_env_name,
                 "--tracking-uri", "none"])
    with pytest.raises(ValueError, match="--max-steps"):
        run_cli(["rl", "eval", "--agent", "oracle", "--env", fake_env_name, "--max-steps", "0"])
    with pytest.raises(IsADirectoryError, match=f"--out {tmp_path} is a folder: give the path of a file, e.g. "
                                                 f"{tmp_path}/oracle.json"):
        run_cli(["rl", "eval", "--agent", "oracle", "--env", fake_env_name, "--out", str(tmp_path),
                 "--tracking-uri", "none"])
    assert not any(p.name.endswith(".partial.jsonl") for p in tmp_path.iterdir())  # refused before any episode
    with pytest.raises(LookupError, match="no env named 'nowhere'"):
        run_cli(["rl", "eval", "--agent", "oracle", "--env", "nowhere", "--tracking-uri", "none",
                 "--out", str(tmp_path / "x.json")])
    assert list(tmp_path.iterdir()) == []  # no report, and no journal of an evaluation that played nothing


@pytest.mark.skipif(importlib.util.find_spec("mvfm.commands.rl") is None, reason="mvfm rl group not there yet")
def test_through_the_mvfm_cli(tmp_path, fake_env_name):
    from mvfm.cli import main

    out = tmp_path / "o.json"
    assert main(["rl", "eval", "--agent", "oracle", "--episodes", "8", "--env", fake_env_name, "--out", str(out),
                 "--tracking-uri", "none", "--quiet"]) == 0
    assert json.loads(out.read_text())["overall"]["spl"] == pytest.approx(1.0)


def test_episodes_file_replaces_the_shipped_set(tmp_path, fake_env_name):
    from tests.evaluation.fake_env import load_grid_episodes

    chosen = [vars(e) for e in load_grid_episodes("val")[:3]]
    path = tmp_path / "episodes.json"
    path.write_text(json.dumps(chosen))
    out = tmp_path / "o.json"
    assert run_cli(["rl", "eval", "--agent", "oracle", "--env", fake_env_name, "--episodes-file", str(path),
                    "--out", str(out), "--tracking-uri", "none", "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert report["overall"]["num_episodes"] == 3
    assert [e["scene_id"] for e in report["episodes"]] == [e["scene_id"] for e in chosen]
    with pytest.raises(ValueError, match="no episode-file loader"):
        run_cli(["rl", "eval", "--agent", "oracle", "--env", "test-gridnav-seeded", "--episodes-file", str(path),
                 "--tracking-uri", "none"])
