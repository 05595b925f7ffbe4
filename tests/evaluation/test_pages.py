"""mvfm results: pages generated from the result files, each number from the file named beside it."""

import json

import pytest

from mvfm.cli import main
from mvfm.evaluation.pages import ResultsError, add_pipeline, add_pretraining, ladder_page, perception_page


def _pretraining_run(tmp_path):
    run = tmp_path / "runs/pretrain/all-1"
    run.mkdir(parents=True)
    summary = {
        "target": "all", "heads": ["seg", "dep"], "run_dir": str(run), "global_step": 40, "latest": "x",
        "metrics": {"seg": {"miou_present": 0.45, "cell_fraction_l1": 0.30},
                    "dep": {"abs_rel": 0.25, "delta_1_25": 0.50}},
        "trivial": {"seg": {"miou_present": 0.02, "cell_fraction_l1": 0.35},
                    "dep": {"abs_rel": 0.20, "delta_1_25": 0.50}},
        "cell_oracle": {"seg": {"stride_px": 16.0, "miou_present": 0.22}},
        "holdout": {"frames": 2048, "plans": ["bedroom_01", "kitchen_02"]},
        "throughput": {"steps": 40, "batch_size": 8, "fit_seconds": 16.0, "frames_per_s": 20.0,
                       "peak_rss_mb": 900.0, "cpu_model": "Test CPU", "cpu_count": 2},
    }
    (run / "metrics.json").write_text(json.dumps(summary))
    (run / "recipe.yaml").write_text("experiment: pretrain-test\n")
    return run


def _report(sr, lo, hi, n, split="test"):
    return {"metadata": {"split": split, "max_steps": 200, "num_episodes": n},
            "overall": {"success_rate": sr, "success_rate_ci95": [lo, hi], "spl": sr / 2,
                        "spl_ci95": [lo / 2, hi / 2], "num_episodes": n},
            "episodes": [{"success": True}] * n}


def _pipeline(tmp_path):
    out = tmp_path / "runs/nav"
    (out / "eval").mkdir(parents=True)
    (out / "pipeline.json").write_text(json.dumps({
        "pretrain": {"done": True, "seconds": 1800, "latest": "/abs/latest.json"},
        "fit": {"done": True, "seconds": 3600, "run": "/abs/run", "resumed": True}}))
    (out / "eval/random.json").write_text(json.dumps(_report(0.05, 0.04, 0.06, 1200)))
    (out / "eval/oracle.json").write_text(json.dumps(_report(1.0, 1.0, 1.0, 1200)))
    (out / "eval/nav.json").write_text(json.dumps(_report(0.55, 0.521, 0.579, 1200)))
    return out


def test_perception_page_sets_each_figure_beside_its_trivial_predictor(tmp_path):
    data = tmp_path / "data"
    folder = add_pretraining(_pretraining_run(tmp_path), data, "nav")
    kept = json.loads((folder / "metrics.json").read_text())
    assert "run_dir" not in kept and kept["metrics"]["seg"]["miou_present"] == 0.45  # no machine paths kept
    assert (folder / "recipe.yaml").read_text() == "experiment: pretrain-test\n"
    page = perception_page(data)
    assert "| seg | miou_present | 0.4500 | 0.0200 | yes | 0.2200 (stride 16) |" in page
    assert "| seg | cell_fraction_l1 | 0.3000 | 0.3500 | yes |  |" in page  # an error: lower wins
    assert "| dep | abs_rel | 0.2500 | 0.2000 | **no** |  |" in page
    assert "| dep | delta_1_25 | 0.5000 | 0.5000 | **no** |  |" in page  # a tie is no win
    assert "Better than the trivial predictor on 2 of 4 figures." in page
    assert "held-out: 2048 frames of 2 plans" in page and "20.0 frames/s" in page and "Test CPU" in page
    assert "| nav | seg miou_present | >= 0.40 | 0.4500 | yes |" in page
    assert "| nav | dep abs_rel | <= 0.10 | 0.2500 | no |" in page
    assert "| nav | det map50_targets | >= 0.30 | n/a | no |" in page
    assert "`data/perception/nav/metrics.json`" in page


def test_ladder_page_lists_the_agents_with_cis_and_stage_times(tmp_path):
    data = tmp_path / "data"
    folder = add_pipeline(_pipeline(tmp_path), data, "nav")
    assert "episodes" not in json.loads((folder / "eval/nav.json").read_text())
    assert json.loads((folder / "pipeline.json").read_text()) == {
        "pretrain": {"done": True, "seconds": 1800}, "fit": {"done": True, "seconds": 3600, "resumed": True}}
    page = ladder_page(data)
    rows = [line for line in page.splitlines() if line.startswith("| ") and "episodes" not in line]
    assert [r.split(" | ")[0] for r in rows] == ["| nav", "| oracle", "| random"]
    assert rows[0] == "| nav | 1200 | test | 200 | 55.0 [52.1, 57.9] | 27.5 [26.1, 28.9] |"
    assert "Wall time: pretrain 30 min, fit 60 min (its last invocation only: resumed after a stop)." in page


def test_pipelines_on_the_same_episodes_make_one_ladder_with_their_recipes(tmp_path):
    data = tmp_path / "data"
    old = _pipeline(tmp_path)
    (old / "pipeline.yaml").write_text("name: nav\npretrain: {target: all, recipe: pretrain/nav.yaml, overrides: []}\n"
                                       "fit: {heads: 'det,seg,dep', config: configs/cpu_nav.yaml, model: null, "
                                       "pretrained: null, overrides: [trainer.max_updates=5000]}\n")
    add_pipeline(old, data, "old-heads")
    gt = tmp_path / "runs/gt"
    (gt / "eval").mkdir(parents=True)
    (gt / "pipeline.json").write_text(json.dumps({"fit": {"done": True, "seconds": 3000}}))
    (gt / "pipeline.yaml").write_text("name: gt\npretrain: null\nfit: {heads: none, config: configs/gt_nav.yaml, "
                                      "model: null, pretrained: null, overrides: []}\n")
    (gt / "eval/gt.json").write_text(json.dumps(_report(0.7, 0.67, 0.73, 1200)))
    (gt / "eval/random.json").write_text(json.dumps(_report(0.04, 0.03, 0.05, 1200)))
    add_pipeline(gt, data, "gt-bound")
    (gt / "eval/gt.json").write_text(json.dumps(_report(0.6, 0.5, 0.7, 100)))  # other episodes: not this ladder
    add_pipeline(gt, data, "gt-100")
    page = ladder_page(data)
    ladder = page.split("## The ladder: 1200 episodes of test, 200-step limit")[1].split("\n## ")[0]
    rows = [line.split(" | ")[0] for line in ladder.splitlines() if line.startswith("| ") and "agent" not in line]
    assert rows == ["| gt-bound", "| old-heads", "| oracle", "| random"]  # by SR, then the references
    assert "| gt-bound | 70.0 [67.0, 73.0] | 35.0 [33.5, 36.5] |" in ladder
    assert "| random | 4.0 [3.0, 5.0] |" in ladder  # the reference agent of the first folder by name (gt-100)
    assert ("Recipe: pretraining `pretrain/nav.yaml`; rl fit `configs/cpu_nav.yaml` with heads `det,seg,dep` "
            "`trainer.max_updates=5000`.") in page
    assert "Recipe: no pretrained heads; rl fit `configs/gt_nav.yaml` with heads `none`." in page


def test_bad_inputs_name_the_file_and_the_fix(tmp_path):
    with pytest.raises(ResultsError, match="has no metrics.json: name a finished pretraining run"):
        add_pretraining(tmp_path, tmp_path / "data", "x")
    with pytest.raises(ResultsError, match="must be one folder name"):
        add_pretraining(_pretraining_run(tmp_path), tmp_path / "data", "../x")
    out = _pipeline(tmp_path)
    (out / "eval/nav.json").write_text("[1, 2")
    with pytest.raises(ResultsError, match=r"nav.json is unreadable .*copy it in again"):
        add_pipeline(out, tmp_path / "data", "nav")
    with pytest.raises(ResultsError, match="has no pipeline.json"):
        add_pipeline(tmp_path, tmp_path / "data", "nav")


def test_cli_regenerates_both_pages(tmp_path, capsys):
    data, out = tmp_path / "data", tmp_path / "pages"
    argv = ["results", "--data", str(data), "--out", str(out)]
    assert main([*argv, "--add-pretrain", str(_pretraining_run(tmp_path)), "--name", "nav"]) == 0
    assert main([*argv, "--add-pipeline", str(_pipeline(tmp_path)), "--name", "nav"]) == 0
    assert (out / "perception.md").read_text() == perception_page(data) + "\n"
    assert (out / "ladder.md").read_text() == ladder_page(data) + "\n"
    assert "wrote" in capsys.readouterr().out
    assert main([*argv, "--add-pipeline", str(tmp_path)]) == 1  # --name missing: one error line
    assert "need --name" in capsys.readouterr().err
