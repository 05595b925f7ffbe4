"""``mvfm pipeline``: stages in order, resumed after a kill, finished stages skipped, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mvfm.experiments import pipeline as pl


def _report(sr: float) -> dict:
    return {"overall": {"success_rate": sr, "success_rate_ci95": [sr - 0.1, sr + 0.1], "spl": sr / 2,
                        "spl_ci95": [0.0, sr]}, "at_least_min_steps": {"success_rate": sr, "spl": sr / 2}}


class FakeCli:
    """Records the commands; writes what each real stage would leave behind; can fail a stage once."""

    def __init__(self, out: Path, fail: str | None = None) -> None:
        self.out, self.fail, self.commands = out, fail, []

    def __call__(self, cmd, log=None, what="stage", signals=None):
        self.commands.append(cmd)
        if self.fail and cmd[:2] == self.fail.split():
            self.fail = None
            if cmd[0] == "pretrain":
                (self.out / "pretrain" / "all-1" / "checkpoints").mkdir(parents=True)
                (self.out / "pretrain" / "all-1" / "checkpoints" / "last.ckpt").write_bytes(b"x")
            else:
                (self.out / "rl" / "nav" / "checkpoints").mkdir(parents=True)
                (self.out / "rl" / "nav" / "checkpoints" / "last.ckpt").write_bytes(b"x")
            raise RuntimeError(f"{what} failed (exit -9)")
        if cmd[:2] == ["rl", "eval"]:
            path = Path(cmd[cmd.index("--out") + 1])
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(_report(0.5 if "--checkpoint" in cmd else 0.01)))


def test_stages_run_in_order_into_one_folder_and_end_with_the_table(tmp_path, monkeypatch, capsys):
    fake = FakeCli(tmp_path)
    monkeypatch.setattr(pl, "run_cli", fake)
    reports = pl.run_pipeline(pl.load_pipeline("configs/pipelines/nav.yaml"), tmp_path)
    kinds = [c[:2] for c in fake.commands]
    assert kinds == [["pretrain", "all"], ["rl", "fit"], ["rl", "eval"], ["rl", "eval"], ["rl", "eval"]]
    fit = fake.commands[1]
    assert fit[fit.index("--pretrained") + 1] == str(tmp_path / "pretrain" / "latest.json")
    assert f"trainer.run_dir={tmp_path / 'rl'}" in fit and "trainer.run_name=nav" in fit
    assert fake.commands[2][fake.commands[2].index("--checkpoint") + 1] == str(tmp_path / "rl" / "nav")
    assert all(c[c.index("--split") + 1] == "test" and c[c.index("--max-steps") + 1] == "200"
               for c in fake.commands[2:])
    assert set(reports) == {"nav", "random", "oracle"}
    state = json.loads((tmp_path / "pipeline.json").read_text())
    assert all(state[s]["done"] for s in pl.STAGES)
    out = capsys.readouterr().out
    assert " nav " in out and "50.00" in out and "AI2-THOR, not ProcRoom" in out


@pytest.mark.parametrize("name, fit_head", [("gt", ["--heads", "none", "--config", "configs/gt_nav.yaml"]),
                                            ("a3c", ["--model", "a3c", "--config", "configs/cpu_nav.yaml",
                                                     "--pretrained", "runs/nav/pretrain/latest.json"])])
def test_the_ladders_pipelines_train_without_pretraining_and_evaluate_on_the_nav_episodes(tmp_path, monkeypatch,
                                                                                         name, fit_head):
    fake = FakeCli(tmp_path)
    monkeypatch.setattr(pl, "run_cli", fake)
    pl.run_pipeline(pl.load_pipeline(f"configs/pipelines/{name}.yaml"), tmp_path)
    nav = pl.load_pipeline("configs/pipelines/nav.yaml")
    assert [c[:2] for c in fake.commands] == [["rl", "fit"], ["rl", "eval"], ["rl", "eval"], ["rl", "eval"]]
    assert fake.commands[0][2:2 + len(fit_head)] == fit_head
    assert pl.load_pipeline(f"configs/pipelines/{name}.yaml").eval == nav.eval  # the same episodes as the nav rung


def test_a_pipeline_without_pretraining_trains_a_named_model_on_a_given_stack(tmp_path, monkeypatch):
    fake = FakeCli(tmp_path)
    monkeypatch.setattr(pl, "run_cli", fake)
    pipeline = pl.load_pipeline("configs/pipelines/nav.yaml", ["pretrain=null", "fit.model=a3c",
                                                                "fit.pretrained=runs/nav/pretrain/latest.json"])
    pl.run_pipeline(pipeline, tmp_path)
    fit = fake.commands[0]
    assert fit[:4] == ["rl", "fit", "--model", "a3c"] and "--heads" not in fit
    assert fit[fit.index("--pretrained") + 1] == "runs/nav/pretrain/latest.json"
    assert "fit:\n  heads: det,seg,dep\n  config: configs/cpu_nav.yaml\n  model: a3c" in (tmp_path / "pipeline.yaml").read_text()
    with pytest.raises(pl.PipelineError, match="holds a pipeline run with other settings"):
        pl.run_pipeline(pl.load_pipeline("configs/pipelines/nav.yaml"), tmp_path)
    with pytest.raises(pl.PipelineError, match="both name the policy's heads"):
        pl.load_pipeline("configs/pipelines/nav.yaml", ["fit.pretrained=x/latest.json"])


@pytest.mark.parametrize("killed", ["pretrain all", "rl fit"])
def test_a_killed_stage_resumes_and_finished_stages_are_skipped(tmp_path, monkeypatch, killed):
    fake = FakeCli(tmp_path, fail=killed)
    monkeypatch.setattr(pl, "run_cli", fake)
    pipeline = pl.load_pipeline("configs/pipelines/nav.yaml")
    with pytest.raises(RuntimeError, match="failed"):
        pl.run_pipeline(pipeline, tmp_path)
    before = len(fake.commands)
    pl.run_pipeline(pipeline, tmp_path)
    again = fake.commands[before:]
    if killed == "pretrain all":
        assert again[0][:2] == ["pretrain", "all"] and "--resume" in again[0]
    else:
        assert again[0] == ["rl", "fit", "--resume", str(tmp_path / "rl" / "nav")]  # pretraining not repeated
    state = json.loads((tmp_path / "pipeline.json").read_text())
    stage = "pretrain" if killed == "pretrain all" else "fit"
    assert state[stage]["resumed"] is True  # its seconds are those of the resumed invocation only
    assert all(not state[s]["resumed"] for s in ("pretrain", "fit") if s != stage)
    # a third run repeats nothing: every stage is done and every report exists, and the record stays as it was
    third = len(fake.commands)
    recorded = (tmp_path / "pipeline.json").read_text()
    pl.run_pipeline(pipeline, tmp_path)
    assert fake.commands[third:] == [] and (tmp_path / "pipeline.json").read_text() == recorded


def test_evaluation_reports_are_kept_and_a_broken_one_is_named(tmp_path, monkeypatch):
    fake = FakeCli(tmp_path)
    monkeypatch.setattr(pl, "run_cli", fake)
    pipeline = pl.load_pipeline("configs/pipelines/tiny.yaml", ["eval.episodes=3"])
    pl.run_pipeline(pipeline, tmp_path)
    assert fake.commands[2][fake.commands[2].index("--episodes") + 1] == "3"
    (tmp_path / "eval" / "random.json").write_text("{not json")
    with pytest.raises(pl.PipelineError, match=r"random\.json is unreadable .*delete it to evaluate random again"):
        pl.run_pipeline(pipeline, tmp_path, ("eval",))


def test_bad_pipeline_files_get_one_line(tmp_path):
    with pytest.raises(pl.PipelineError, match="unknown key 'fit.heds'"):
        pl.load_pipeline("configs/pipelines/nav.yaml", ["fit.heds=det"])
    with pytest.raises(pl.PipelineError, match="one path component"):
        pl.load_pipeline("configs/pipelines/nav.yaml", ["name=../x"])
    with pytest.raises(pl.PipelineError, match="reference agents are random, oracle"):
        pl.load_pipeline("configs/pipelines/nav.yaml", ["eval.agents=[human]"])
    with pytest.raises(pl.PipelineError, match="does not exist"):
        pl.load_pipeline(tmp_path / "missing.yaml")
    (tmp_path / "p.json").write_text("[1]")
    (tmp_path / "pipeline.json").write_text("[1]")
    with pytest.raises(pl.PipelineError, match="pipeline.json is not a JSON object; delete it"):
        pl.run_pipeline(pl.load_pipeline("configs/pipelines/tiny.yaml"), tmp_path)


def test_a_folder_recorded_under_a_renamed_key_resumes_and_a_changed_value_is_still_refused(tmp_path, monkeypatch):
    fake = FakeCli(tmp_path, fail="rl fit")
    monkeypatch.setattr(pl, "run_cli", fake)
    recorded = pl.load_pipeline("configs/pipelines/nav.yaml", ["fit.overrides=[trainer.max_updates=10000,"
                                                               "rl.imitation_updates=3750]"])
    with pytest.raises(RuntimeError, match="failed"):
        pl.run_pipeline(recorded, tmp_path)
    assert "trainer.max_updates=10000" in (tmp_path / "pipeline.yaml").read_text()
    shipped = pl.load_pipeline("configs/pipelines/nav.yaml")
    assert "trainer.max_steps=10000" in shipped.fit.overrides
    before = len(fake.commands)
    pl.run_pipeline(shipped, tmp_path)  # the same settings under the key's new name: the run resumes
    resumed = fake.commands[before]
    assert resumed[:4] == ["rl", "fit", "--resume", str(tmp_path / "rl" / "nav")]
    changed = pl.load_pipeline("configs/pipelines/nav.yaml", ["fit.overrides=[trainer.max_steps=6000,"
                                                              "rl.imitation_updates=3750]"])
    with pytest.raises(pl.PipelineError, match="holds a pipeline run with other settings"):
        pl.run_pipeline(changed, tmp_path)


@pytest.mark.parametrize("file", sorted(p.name for p in (Path(pl.__file__).parents[1] / "configs" / "pipelines").glob("*.yaml")))
def test_shipped_pipelines_write_their_overrides_under_the_current_key_names(file):
    from mvfm.config_files import renamed_keys
    from mvfm.perception.recipe import Recipe
    from mvfm.rl.config import FitConfig

    pipeline = pl.load_pipeline(f"configs/pipelines/{file}")
    keys = [item.partition("=")[0] for item in pipeline.fit.overrides]
    assert not set(keys) & set(renamed_keys(FitConfig)), file
    if pipeline.pretrain is not None:
        keys = [item.partition("=")[0] for item in pipeline.pretrain.overrides]
        assert not set(keys) & set(renamed_keys(Recipe)), file


def test_the_cells_pipeline_fits_the_bounds_policy_on_the_cells_head_it_pretrained(tmp_path, monkeypatch):
    fake = FakeCli(tmp_path)
    monkeypatch.setattr(pl, "run_cli", fake)
    pl.run_pipeline(pl.load_pipeline("configs/pipelines/cells.yaml"), tmp_path)
    assert [c[:2] for c in fake.commands] == [["pretrain", "cells"], ["rl", "fit"], ["rl", "eval"], ["rl", "eval"],
                                             ["rl", "eval"]]
    pretrain, fit = fake.commands[:2]
    assert pretrain[pretrain.index("--recipe") + 1] == "pretrain/cells.yaml"
    assert fit[2:6] == ["--heads", "cells", "--config", "configs/cells_nav.yaml"]
    assert fit[fit.index("--pretrained") + 1] == str(tmp_path / "pretrain" / "latest.json")
    gt = pl.load_pipeline("configs/pipelines/gt.yaml")
    cells = pl.load_pipeline("configs/pipelines/cells.yaml")
    assert cells.eval == gt.eval and cells.fit.overrides == gt.fit.overrides  # the bound's updates and episodes


def test_the_trained_agent_is_evaluated_with_the_pipelines_action_choice_and_an_older_folder_resumes(
        tmp_path, monkeypatch):
    fake = FakeCli(tmp_path / "new", fail="rl fit")
    monkeypatch.setattr(pl, "run_cli", fake)
    chosen = pl.load_pipeline("configs/pipelines/nav.yaml", ["eval.action_choice=confident-done"])
    with pytest.raises(RuntimeError, match="failed"):
        pl.run_pipeline(chosen, tmp_path / "new")
    pl.run_pipeline(chosen, tmp_path / "new")
    evals = [c for c in fake.commands if c[:2] == ["rl", "eval"]]
    trained = [c for c in evals if "--checkpoint" in c]
    assert len(trained) == 1 and trained[0][trained[0].index("--action-choice") + 1] == "confident-done"
    assert all("--action-choice" not in c for c in evals if "--agent" in c)  # the reference agents have no policy
    with pytest.raises(pl.PipelineError, match="'eval.action_choice' is 'argmax'; choose one of sample, greedy, "
                                               "confident-done"):
        pl.load_pipeline("configs/pipelines/nav.yaml", ["eval.action_choice=argmax"])

    old = tmp_path / "old"  # a folder recorded before the key existed resumes with the default
    fake = FakeCli(old, fail="rl fit")
    monkeypatch.setattr(pl, "run_cli", fake)
    with pytest.raises(RuntimeError, match="failed"):
        pl.run_pipeline(pl.load_pipeline("configs/pipelines/nav.yaml"), old)
    recorded = (old / "pipeline.yaml").read_text()
    assert "action_choice: sample" in recorded
    (old / "pipeline.yaml").write_text(recorded.replace("  action_choice: sample\n", ""))
    pl.run_pipeline(pl.load_pipeline("configs/pipelines/nav.yaml"), old)
    assert all("--action-choice" not in c for c in fake.commands)
    with pytest.raises(pl.PipelineError, match="holds a pipeline run with other settings"):
        pl.run_pipeline(chosen, old)
