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


def test_greedy_takes_the_policys_most_probable_action_at_every_step_and_is_named_so(tiny_run, tmp_path,
                                                                                      monkeypatch):
    from mvfm.rl import a3c
    from tests.evaluation.test_eval_cli import run_cli

    run_dir, episodes = tiny_run
    last = str(run_dir / "checkpoints" / "last.ckpt")
    seen: list[int] = []
    real_step, real_reset = a3c.step, a3c.reset_done

    def step(*args, **kwargs):
        out = real_step(*args, **kwargs)
        seen.append(int(out[0].detach().argmax(-1)))
        return out

    def reset_done(model, state, actions, *args, **kwargs):
        seen.append(-1 - int(actions[0]))  # the action taken, after the logits it was taken from
        return real_reset(model, state, actions, *args, **kwargs)

    monkeypatch.setattr(a3c, "step", step)
    monkeypatch.setattr(a3c, "reset_done", reset_done)
    reports = {}
    for mode in ("greedy", "sampled"):
        seen.clear()
        out = tmp_path / f"{mode}.json"
        flag = ["--greedy"] if mode == "greedy" else []
        assert run_cli(["rl", "eval", "--checkpoint", last, "--episodes-file", str(episodes), "--max-steps", "12",
                        "--out", str(out), "--tracking-uri", "none", "--quiet", *flag]) == 0
        pairs = list(zip(seen[::2], (-1 - a for a in seen[1::2])))
        assert len(pairs) == sum(e["steps"] for e in json.loads(out.read_text())["episodes"]) >= 4
        reports[mode] = (json.loads(out.read_text()), pairs)
    greedy, pairs = reports["greedy"]
    assert all(best == taken for best, taken in pairs)
    assert any(best != taken for best, taken in reports["sampled"][1])  # sampling does not always take it
    assert greedy["metadata"]["greedy"] is True and reports["sampled"][0]["metadata"]["greedy"] is False
    assert greedy["metadata"]["agent"].endswith("-greedy")


def test_greedy_is_refused_for_a_reference_agent(capsys):
    from tests.evaluation.test_eval_cli import run_cli

    with pytest.raises(ValueError, match="--greedy applies to a checkpoint's agent .*the random agent has no policy"):
        run_cli(["rl", "eval", "--agent", "random", "--greedy", "--episodes", "2", "--tracking-uri", "none"])
