"""`mvfm rl fit` checkpoints through `mvfm rl eval --checkpoint` and `--sweep` (real load_agent, ProcRoom)."""

from __future__ import annotations

import csv
import json

import pytest


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """Two stored checkpoints of a 2-update run in one small room (64 px, resnet18, no heads)."""
    from mvfm.cli import main
    from mvfm.envs.procroom.episodes import generate_episodes, write_episodes

    root = tmp_path_factory.mktemp("rl")
    assert main(["rl", "fit", "--env", "procroom", "--heads", "none", "--no-meta", "env.rooms=[kitchen_01]",
                 "env.frame_size_px=64", "model.backbone=resnet18", "rl.num_envs=1", "rl.vector_env=sync",
                 "rl.rollout_steps=4", "trainer.max_steps=2", "trainer.checkpoint_every_n_steps=1",
                 f"trainer.run_dir={root}", "trainer.run_name=tiny", "trainer.tracking_uri=null",
                 "trainer.progress_bar=false", "env.offline_cache_dir=null"]) == 0
    episodes = root / "episodes.json"
    write_episodes(generate_episodes("test", 4, seed=1), episodes, "test", 1)
    return root / "tiny", episodes


@pytest.mark.slow
def test_checkpoint_and_sweep(tiny_run, tmp_path):
    from tests.evaluation.test_eval_cli import run_cli

    run_dir, episodes = tiny_run
    ckpts = sorted((run_dir / "checkpoints").glob("env_steps=*.ckpt"))
    assert len(ckpts) == 2
    out = tmp_path / "ckpt.json"
    assert run_cli(["rl", "eval", "--checkpoint", str(ckpts[-1]), "--episodes-file", str(episodes),
                    "--max-steps", "6", "--out", str(out), "--tracking-uri", "none", "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert report["overall"]["num_episodes"] == 4 and report["metadata"]["frame_size_px"] == 64
    assert all(1 <= e["steps"] <= 6 for e in report["episodes"])
    assert report["inference_time_ms_per_step"] > 0

    sweep_out = tmp_path / "sweep"
    assert run_cli(["rl", "eval", "--sweep", str(run_dir), "--episodes-file", str(episodes), "--max-steps", "6",
                    "--out", str(sweep_out), "--tracking-uri", "none", "--quiet"]) == 0
    with open(sweep_out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [4, 8]  # env steps: 1 env x 4 rollout steps per update
    assert (sweep_out / "sweep.png").stat().st_size > 0


def test_checkpoint_may_be_the_run_folder(tiny_run, tmp_path, capsys):
    from tests.evaluation.test_eval_cli import run_cli

    run_dir, episodes = tiny_run
    out = tmp_path / "run.json"
    assert run_cli(["rl", "eval", "--checkpoint", str(run_dir), "--episodes-file", str(episodes), "--max-steps", "3",
                    "--out", str(out), "--tracking-uri", "none", "--quiet"]) == 0
    last = run_dir / "checkpoints" / "last.ckpt"
    assert f"--checkpoint {run_dir} is a run folder: evaluating its newest checkpoint {last}" in capsys.readouterr().err
    assert json.loads(out.read_text())["metadata"]["checkpoint"] == str(last)


@pytest.mark.parametrize("choice", ["greedy", "confident-done"])
def test_the_action_choice_takes_the_policys_most_probable_action_where_it_says_and_is_named_so(
        tiny_run, tmp_path, monkeypatch, choice):
    import torch

    from mvfm.envs.contract import DONE
    from mvfm.rl import a3c
    from tests.evaluation.test_eval_cli import run_cli

    run_dir, episodes = tiny_run
    last = str(run_dir / "checkpoints" / "last.ckpt")
    taken: list[int] = []
    real_step, real_reset = a3c.step, a3c.reset_done

    def step(*args, **kwargs):  # the policy's logits, made nearly uniform: each step's most probable action is
        logits, *rest = real_step(*args, **kwargs)  # MoveAhead..MoveBack in turn, Done at the 7th of each 7
        favoured = torch.zeros_like(logits)
        favoured[0, len(taken) % 7] = 0.5
        return (favoured, *rest)

    def reset_done(model, state, actions, *args, **kwargs):
        taken.append(int(actions[0]))
        return real_reset(model, state, actions, *args, **kwargs)

    monkeypatch.setattr(a3c, "step", step)
    monkeypatch.setattr(a3c, "reset_done", reset_done)
    reports = {}
    for mode in (choice, "sample"):
        taken.clear()
        out = tmp_path / f"{mode}.json"
        assert run_cli(["rl", "eval", "--checkpoint", last, "--episodes-file", str(episodes), "--max-steps", "40",
                        "--out", str(out), "--tracking-uri", "none", "--quiet", "--action-choice", mode]) == 0
        report = json.loads(out.read_text())
        assert len(taken) == sum(e["steps"] for e in report["episodes"])
        reports[mode] = (report, list(taken))
    report, actions = reports[choice]
    assert [e["steps"] for e in report["episodes"]] == [7] * 4  # Done when, and only when, it is the most probable
    if choice == "greedy":
        assert actions == [i % 7 for i in range(28)]
    else:  # the other actions are drawn: not always the most probable one, never Done
        assert [a == DONE for a in actions] == [i % 7 == DONE for i in range(28)]
        assert sum(a != i % 7 for i, a in enumerate(actions)) >= 6
    sampled = reports["sample"]
    assert [e["steps"] for e in sampled[0]["episodes"]] != [7] * 4  # sampling draws Done at other steps
    assert report["metadata"]["action_choice"] == choice and sampled[0]["metadata"]["action_choice"] == "sample"
    assert report["metadata"]["agent"].endswith(f"-{choice}") and "-sample" not in sampled[0]["metadata"]["agent"]


def test_an_action_choice_is_refused_for_a_reference_agent_and_an_unknown_one_is_named(capsys):
    from mvfm.rl.action_choice import check_action_choice
    from tests.evaluation.test_eval_cli import run_cli

    with pytest.raises(ValueError, match="--action-choice applies to a checkpoint's agent .*the random agent has no"):
        run_cli(["rl", "eval", "--agent", "random", "--action-choice", "greedy", "--episodes", "2", "--tracking-uri",
                 "none"])
    with pytest.raises(ValueError, match="unknown action choice 'argmax': choose one of sample, greedy, confident-done"):
        check_action_choice("argmax")
