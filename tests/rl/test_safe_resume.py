"""`mvfm rl fit --resume` and load_agent refuse crafted and broken checkpoints with one line."""

from __future__ import annotations

import pytest

from mvfm.cli import main
from mvfm.safe_load import CheckpointLoadError
from tests.crafted import one_line_error, write_crafted, write_payload, write_truncated
from tests.rl.conftest import TINY, TOY_ENV


def _resume(tmp_path, capsys) -> str:
    rc = main(["rl", "fit", "--env", TOY_ENV, "--heads", "none", "--resume", str(tmp_path / "run"), *TINY,
               f"trainer.run_dir={tmp_path}", "trainer.max_steps=2"])
    assert rc == 1
    return one_line_error(capsys.readouterr().err)


def test_resume_from_a_crafted_last_ckpt_is_refused_and_never_runs(tmp_path, capsys):
    marker = tmp_path / "pwned"
    ckpt = write_crafted(tmp_path / "run" / "checkpoints" / "last.ckpt", marker)
    line = _resume(tmp_path, capsys)
    assert f"checkpoint to resume from {ckpt} holds code: its pickle data names builtins.getattr, pathlib.Path, pathlib.PosixPath, which unpickling would call" in line
    assert not marker.exists()
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["checkpoints"]  # refused before any set-up


def test_resume_from_a_truncated_last_ckpt_says_so(tmp_path, capsys):
    ckpt = write_truncated(tmp_path / "run" / "checkpoints" / "last.ckpt")
    assert f"{ckpt} is truncated or is not a checkpoint to resume from: " in _resume(tmp_path, capsys)


def test_load_agent_refuses_a_crafted_checkpoint(tmp_path):
    from mvfm.rl.agent import load_agent

    marker = tmp_path / "pwned"
    ckpt = write_crafted(tmp_path / "env_steps=24-update=3.ckpt", marker)
    with pytest.raises(CheckpointLoadError, match="holds code: its pickle data names builtins.getattr"):
        load_agent(str(ckpt))
    assert not marker.exists()


def test_a_crafted_last_ckpt_of_a_trained_run_stops_resume_and_eval_and_is_kept(tmp_path, capsys):
    # a real run with intact earlier checkpoints; last.ckpt replaced by an os.system payload (pickled as posix.system,
    # the module torch words as "blocked"): neither command falls back to update 2, nothing overwrites the file
    args = ["rl", "fit", "--env", TOY_ENV, "--heads", "none", *TINY, f"trainer.run_dir={tmp_path}",
            "trainer.run_name=run", "trainer.checkpoint_every_n_steps=1", "rl.vector_env=sync"]
    assert main([*args, "trainer.max_steps=2"]) == 0
    capsys.readouterr()
    ckpts = tmp_path / "run" / "checkpoints"
    marker = tmp_path / "pwned"
    crafted = write_payload(ckpts / "last.ckpt", marker).read_bytes()
    before = sorted(p.name for p in (tmp_path / "run").rglob("*"))
    assert main([*args, "--resume", str(tmp_path / "run"), "trainer.max_steps=4"]) == 1
    line = one_line_error(capsys.readouterr().err)
    assert line.startswith(f"mvfm: error: checkpoint to resume from {ckpts / 'last.ckpt'} holds code: its pickle data "
                           "names posix.system, ")
    assert "--resume stops here rather than use an older checkpoint" in line and "truncated" not in line
    assert main(["rl", "eval", "--checkpoint", str(tmp_path / "run"), "--episodes", "1", "--tracking-uri", "none"]) == 1
    line = one_line_error(capsys.readouterr().err)
    assert line.startswith(f"mvfm: error: checkpoint {ckpts / 'last.ckpt'} holds code: its pickle data names "
                           "posix.system, ")
    assert "--checkpoint stops here rather than use an older checkpoint" in line
    assert (ckpts / "last.ckpt").read_bytes() == crafted and not marker.exists()
    assert sorted(p.name for p in (tmp_path / "run").rglob("*")) == before


def test_a_checkpoint_written_before_the_trainer_keys_were_renamed_resumes_and_evaluates(tmp_path, capsys):
    """A run's checkpoints store its config (``mvfm.config``): one stored under the old key names (``max_updates``,
    ``rl.seed``, ...) resumes and loads as an agent."""
    import torch

    from mvfm.rl.agent import load_agent
    from tests.test_run_engine import to_old_names

    args = ["rl", "fit", "--env", TOY_ENV, "--heads", "none", *TINY, f"trainer.run_dir={tmp_path}",
            "trainer.run_name=run", "trainer.checkpoint_every_n_steps=1", "rl.vector_env=sync", "trainer.seed=3"]
    assert main([*args, "trainer.max_steps=2"]) == 0
    ckpts = tmp_path / "run" / "checkpoints"
    for path in ckpts.glob("*.ckpt"):
        state = torch.load(path, weights_only=True)
        state["mvfm"]["config"] = to_old_names(state["mvfm"]["config"])
        for key in ("hyper_parameters",):
            if isinstance(state.get(key), dict) and isinstance(state[key].get("config"), dict):
                state[key]["config"] = to_old_names(state[key]["config"])
        torch.save(state, path)
    assert "max_updates" in torch.load(ckpts / "last.ckpt", weights_only=True)["mvfm"]["config"]["trainer"]
    agent = load_agent(str(ckpts / "last.ckpt"))
    assert (agent.config.trainer.max_steps, agent.config.trainer.seed, agent.global_step) == (2, 3, 2)
    capsys.readouterr()
    assert main([*args, "--resume", str(tmp_path / "run"), "trainer.max_steps=4"]) == 0
    assert "update=4.ckpt" in " ".join(p.name for p in ckpts.glob("*.ckpt"))
    resumed = torch.load(ckpts / "last.ckpt", weights_only=True)
    assert resumed["global_step"] == 4 and resumed["mvfm"]["config"]["trainer"]["max_steps"] == 4
