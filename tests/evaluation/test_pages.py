"""mvfm results: pages generated from the result files, each number from the file named beside it."""

import json

import pytest

from mvfm.cli import main
from mvfm.evaluation.pages import (
    ResultsError,
    add_eval,
    add_pipeline,
    add_pretraining,
    ladder_page,
    perception_page,
    write_readme_table,
)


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


def test_the_target_cell_goal_is_judged_on_the_best_head_that_reports_it(tmp_path):
    data = tmp_path / "data"
    run = _pretraining_run(tmp_path)
    summary = json.loads((run / "metrics.json").read_text())
    summary["metrics"]["seg"]["target_cell_ap"] = 0.35
    summary["metrics"]["cells"] = {"target_cell_ap": 0.62}
    summary["trivial"]["cells"] = {"target_cell_ap": 0.05}
    (run / "metrics.json").write_text(json.dumps(summary))
    add_pretraining(run, data, "nav")
    page = perception_page(data)
    assert "| nav | cells target_cell_ap | >= 0.60 | 0.6200 | yes |" in page
    del summary["metrics"]["cells"], summary["metrics"]["seg"]["target_cell_ap"]
    (run / "metrics.json").write_text(json.dumps(summary))
    add_pretraining(run, data, "nav")
    assert "| nav | any head target_cell_ap | >= 0.60 | n/a | no |" in perception_page(data)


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
                                       "pretrained: null, overrides: [trainer.max_steps=5000]}\n")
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
            "`trainer.max_steps=5000`.") in page
    assert "Recipe: no pretrained heads; rl fit `configs/gt_nav.yaml` with heads `none`." in page


def test_evaluations_outside_a_pipeline_join_the_ladder_of_their_episodes(tmp_path):
    data = tmp_path / "data"
    add_pipeline(_pipeline(tmp_path), data, "nav")
    other = {"split": "test", "episodes_file": "runs/indep_test.json", "max_steps": 200, "num_episodes": 400}
    for name, agent, sr in (("nav", "mvfm[det+seg+dep]@5000", 0.4), ("gt", "a3c@9000", 0.7),
                            ("random-indep", "random", 0.01)):
        report = _report(sr, sr - 0.05, sr + 0.05, 400)
        report["metadata"] = {**other, "agent": agent}
        (tmp_path / f"{name}.json").write_text(json.dumps(report))
        target = add_eval(tmp_path / f"{name}.json", data, name)
        assert target == data / "evals" / f"{name}.json" and "episodes" not in json.loads(target.read_text())
    page = ladder_page(data)
    ladder = page.split("## The ladder: 400 episodes of runs/indep_test.json, 200-step limit")[1].split("\n## ")[0]
    rows = [line.split(" | ")[0] for line in ladder.splitlines() if line.startswith("| ") and "agent" not in line]
    assert rows == ["| gt", "| nav", "| random"]  # a reference agent is named as such, after the trained ones
    assert "| gt | 70.0 [65.0, 75.0] | 35.0 [32.5, 37.5] |" in ladder
    assert "`data/evals/gt.json`" in ladder and "`data/evals/random-indep.json`" in ladder
    assert "## The ladder: 1200 episodes" not in page  # one pipeline alone on the shipped episodes: no ladder
    (tmp_path / "bad.json").write_text(json.dumps({"overall": {}}))
    with pytest.raises(ResultsError, match="has no metadata/overall sections: it is not an mvfm rl eval report"):
        add_eval(tmp_path / "bad.json", data, "bad")
    with pytest.raises(ResultsError, match="is not a file: name the report JSON mvfm rl eval wrote"):
        add_eval(tmp_path / "missing.json", data, "missing")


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


def _demo_out(tmp_path):
    out = tmp_path / "outputs/demo"
    (out / "eval").mkdir(parents=True)
    (out / "eval/seen_episodes.json").write_text(json.dumps({"episodes": []}))  # the episodes, not a report
    for prefix, n in (("seen", 100), ("test", 20)):
        for agent, sr, lo, hi in (("mvfm", 0.92, 0.85, 0.959), ("random", 0.0, 0.0, 0.037), ("oracle", 1.0, 0.963, 1.0)):
            rep = _report(sr, lo, hi, n)
            rep["metadata"]["agent"] = "mvfm[det+seg+dep]@1000" if agent == "mvfm" else agent
            rep["inference_time_ms_per_step"] = 2.5
            (out / f"eval/{prefix}_{agent}.json").write_text(json.dumps(rep))
    (out / "demo.json").write_text(json.dumps({"commit": "abc123", "cpu_model": "Test CPU", "cpu_count": 2,
                                               "date": "2026-12-23", "minutes": 6.25, "updates": 1000,
                                               "seed": 3}))
    return out


def _bench_file(tmp_path):
    path = tmp_path / "outputs/bench/rl.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({
        "benchmark": "rl", "backbone": "resnet18", "vector_env": "sync", "rows": [
            {"heads": "det,seg,dep", "meta": True, "frame_size_px": 64, "env_steps_per_s": 716.4},
            {"heads": "det,seg,dep", "meta": False, "frame_size_px": 64, "env_steps_per_s": 1135.5}],
        "peak_rss_mb": 1637.46, "cpu_share": {"busy_fraction": 0.99, "idle_fraction": 0.0, "steal_fraction": 0.01},
        "cpu_model": "AMD EPYC", "cpu_capability": "AVX2", "native_bf16": False, "cpu_count": 2,
        "date": "2026-12-23 22:00 UTC"}))
    return path


def test_demo_page_shows_each_run_from_its_files(tmp_path):
    from mvfm.evaluation.pages import add_demo, demo_page

    data = tmp_path / "data"
    folder = add_demo(_demo_out(tmp_path), data, "run-1")
    assert sorted(p.name for p in (folder / "eval").iterdir()) == [
        "seen_mvfm.json", "seen_oracle.json", "seen_random.json", "test_mvfm.json", "test_oracle.json",
        "test_random.json"]  # not the episode file
    assert "episodes" not in json.loads((folder / "eval/seen_mvfm.json").read_text())
    page = demo_page(data)
    assert "Source: `data/demos/run-1/` (demo.json, eval/*.json)." in page
    assert ("code abc123; date 2026-12-23; CPU Test CPU; cores 2; rl fit updates 1000; seed 3; the demo's own clock "
            "6.2 min.") in page
    rows = [line for line in page.splitlines() if line.startswith("| mvfm")]
    assert rows == ["| mvfm[det+seg+dep]@1000 | 100 | 200 | 92.0 [85.0, 95.9] | 46.0 [42.5, 47.9] | 2.50 |",
                    "| mvfm[det+seg+dep]@1000 | 20 | 200 | 92.0 [85.0, 95.9] | 46.0 [42.5, 47.9] | 2.50 |"]
    assert page.count("The trained agent beats the random agent") == 2
    # a second run adds a table of all runs with the spread of their seen-room SR; a run without demo.json says so
    second = _demo_out(tmp_path / "b")
    (second / "demo.json").unlink()
    seen = json.loads((second / "eval" / "seen_mvfm.json").read_text())
    seen["overall"]["success_rate"] = 0.61
    (second / "eval" / "seen_mvfm.json").write_text(json.dumps(seen))
    add_demo(second, data, "run-2")
    page = demo_page(data)
    assert "| run-1 | 3 | 92.0 [85.0, 95.9] | 92.0 [85.0, 95.9] |" in page and "| run-2 | n/a | 61.0 " in page
    assert "over these 2 runs: lowest 61.0%, median 76.5%, highest 92.0%." in page
    assert "This run has no demo.json" in page


def test_benchmarks_page_shows_each_result_with_its_cpu(tmp_path):
    from mvfm.evaluation.pages import add_bench, benchmarks_page

    data = tmp_path / "data"
    target = add_bench(_bench_file(tmp_path), data, "rl-meta")
    assert target == data / "bench/rl-meta.json"
    page = benchmarks_page(data)
    assert "## rl-meta: `mvfm bench rl`" in page and "Source: `data/bench/rl-meta.json`." in page
    assert ("CPU: AMD EPYC, 2 cores, torch CPU capability AVX2, native bf16 no; CPU share while it ran: busy 99%, "
            "idle 0%, stolen 1%; date 2026-12-23 22:00 UTC.") in page
    assert "Settings and totals: backbone resnet18; vector_env sync; peak_rss_mb 1637.5." in page
    assert "| heads | meta | frame_size_px | env_steps_per_s |" in page and "|---|---|---:|---:|" in page
    assert "| det,seg,dep | yes | 64 | 716.4 |" in page and "| det,seg,dep | no | 64 | 1135.5 |" in page
    (tmp_path / "nocpu.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(ResultsError, match="records no cpu_model: it is not a result of mvfm bench"):
        add_bench(tmp_path / "nocpu.json", data, "x")
    with pytest.raises(ResultsError, match="holds no seen_"):
        from mvfm.evaluation.pages import add_demo

        add_demo(tmp_path, data, "x")


def test_earlier_measurements_come_under_their_own_heading(tmp_path):
    from mvfm.evaluation.pages import EARLIER_HEADING, benchmarks_page, demo_page

    data = tmp_path / "data"
    (data / "earlier").mkdir(parents=True)
    (data / "earlier/demo.md").write_text("### Nine runs\n\n| run | SR |\n|---|---|\n| 1 | 87.0 |\n")
    page = demo_page(data)
    generated, earlier = page.split(EARLIER_HEADING)
    assert "87.0" not in generated and "| 1 | 87.0 |" in earlier
    assert "`data/earlier/demo.md`" in earlier and "cannot be regenerated" in earlier
    assert EARLIER_HEADING not in benchmarks_page(data)  # only the page whose file exists


def test_the_repositorys_pages_regenerate_byte_identically_from_their_data(tmp_path):
    """docs/results/*.md as committed are what `mvfm results` writes from docs/results/data."""
    from pathlib import Path

    from mvfm.evaluation.pages import PAGES, write_pages

    repo = Path(__file__).resolve().parents[2]
    written = write_pages(repo / "docs/results/data", tmp_path)
    assert sorted(p.name for p in written) == sorted(PAGES)
    for path in written:
        assert path.read_bytes() == (repo / "docs/results" / path.name).read_bytes(), (
            f"docs/results/{path.name} differs from its data: run `mvfm results`")
    from mvfm.evaluation.pages import README_BEGIN, README_END, readme_table

    block = (repo / "README.md").read_text().split(README_BEGIN + "\n", 1)[1].split("\n" + README_END, 1)[0]
    assert block == readme_table(repo / "docs/results/data", repo), (
        "README.md's results table differs from docs/results/data: run `mvfm results --readme README.md`")


def test_the_readme_table_takes_each_row_from_its_file_and_keeps_the_rest(tmp_path):
    from mvfm.evaluation.pages import README_BEGIN, README_END

    data = tmp_path / "docs/results/data"
    add_pipeline(_pipeline(tmp_path), data, "nav")
    gt = tmp_path / "runs/gt"
    (gt / "eval").mkdir(parents=True)
    (gt / "pipeline.json").write_text(json.dumps({"fit": {"done": True, "seconds": 3000}}))
    (gt / "pipeline.yaml").write_text("name: gt\npretrain: null\nfit: {heads: none, config: configs/gt_nav.yaml}\n")
    (gt / "eval/gt.json").write_text(json.dumps(_report(0.7, 0.67, 0.73, 1200)))
    add_pipeline(gt, data, "bound")
    weaker = _pipeline(tmp_path / "w")
    (weaker / "eval/nav.json").write_text(json.dumps(_report(0.3, 0.27, 0.33, 1200)))
    add_pipeline(weaker, data, "old")
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{README_BEGIN}\nstale\n{README_END}\n\n## Install\n")
    assert write_readme_table(readme, data)
    text = readme.read_text()
    assert text.startswith(f"# title\n\n{README_BEGIN}\n| run |") and text.endswith(f"{README_END}\n\n## Install\n")
    assert "stale" not in text
    assert ("| best learned-perception pipeline (nav) | 1200 of test | 55.0 [52.1, 57.9] | 27.5 [26.1, 28.9] | "
            "[nav.json](docs/results/data/pipelines/nav/eval/nav.json) |") in text  # the best of nav and old
    assert "| ground-truth perception (the bound) | 1200 of test | 70.0 [67.0, 73.0] |" in text
    assert "| random agent | 1200 of test | 5.0 [4.0, 6.0] |" in text and "(old)" not in text
    assert "| 43.21 | 18.25 | the paper |" in text
    readme.write_text("# no markers\n")
    assert not write_readme_table(readme, data) and readme.read_text() == "# no markers\n"
    assert main(["results", "--data", str(data), "--out", str(tmp_path / "pages"), "--readme", str(readme)]) == 1


def test_every_number_of_the_demo_page_is_in_the_file_it_names(tmp_path):
    """Each SR of a generated demo table is the success_rate of the eval JSON of that run, prefix and agent."""
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    page = (repo / "docs/results/demo.md").read_text().split("## Earlier measurements")[0]
    runs = sorted((repo / "docs/results/data/demos").iterdir())
    assert runs, "docs/results/data/demos holds a demo run"
    for run in runs:
        for report in sorted((run / "eval").glob("*.json")):
            body = json.loads(report.read_text())
            overall = body["overall"]
            lo, hi = overall["success_rate_ci95"]
            cell = f"{100 * overall['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
            assert f"| {body['metadata']['agent']} | {overall['num_episodes']} | " in page and cell in page, report


def test_the_demo_records_what_ran_where_and_add_demo_copies_it(tmp_path):
    from mvfm.cli import build_parser
    from mvfm.commands.demo import _write_record
    from mvfm.evaluation.pages import add_demo, demo_page
    from mvfm.perception.inference import cpu_model_name

    out = _demo_out(tmp_path)
    (out / "demo.json").unlink()
    args = build_parser().parse_args(["demo", "--seed", "2", "--out", str(out)])
    record = json.loads(open(_write_record(str(out), args, 6.254)).read())
    assert record["minutes"] == 6.25 and record["updates"] == 1000 and record["cpu_model"] == cpu_model_name()
    assert record["seed"] == 2 and record["stages"] == "sim,pretrain,fit,eval"
    assert len(record["date"]) == 10 and record["commit"]
    add_demo(out, tmp_path / "data", "run")
    assert f"CPU {cpu_model_name()}" in demo_page(tmp_path / "data")


def test_the_readme_demo_row_is_the_newest_run_of_make_demos_seed_with_the_spread_over_seeds(tmp_path):
    from mvfm.evaluation.pages import add_demo, readme_table

    data = tmp_path / "data"

    def demo(name: str, seed: int | None, date: str, sr: float) -> None:
        out = _demo_out(tmp_path / name)
        record = json.loads((out / "demo.json").read_text())
        record.update(date=date, seed=seed) if seed is not None else record.pop("seed")
        (out / "demo.json").write_text(json.dumps(record))
        seen = json.loads((out / "eval/seen_mvfm.json").read_text())
        seen["overall"]["success_rate"] = sr
        (out / "eval/seen_mvfm.json").write_text(json.dumps(seen))
        add_demo(out, data, name)

    demo("zz-old", None, "2026-12-01", 0.5)  # no seed recorded: make demo's; older
    demo("b-seed0", 0, "2026-12-24", 0.91)
    demo("c-seed1", 1, "2026-12-24", 0.88)  # newer by name, but not make demo's seed
    demo("d-seed2", 2, "2026-12-24", 0.97)
    table = readme_table(data, tmp_path)
    assert "| `make demo` (b-seed0), seen room; 3 seeds: 88.0 to 97.0 | 100 of " in table
    assert "91.0 [85.0, 95.9]" in table and "(zz-old)" not in table and "(c-seed1)" not in table


def test_perception_page_says_whether_a_run_pretrained_with_style_augmentation(tmp_path):
    data = tmp_path / "data"
    plain = _pretraining_run(tmp_path / "a")
    add_pretraining(plain, data, "plain")
    styled = _pretraining_run(tmp_path / "b")
    (styled / "recipe.yaml").write_text("data:\n  style_augmentation: {method: reinhard, probability: 0.5}\n")
    add_pretraining(styled, data, "styled")
    page = perception_page(data)
    plain_part, styled_part = page.split("## styled")
    assert "; no style augmentation." in plain_part.split("## plain")[1]
    assert "; style augmentation reinhard on a share 0.5 of the frames." in styled_part


def test_benchmarks_page_tabulates_per_size_figures_and_nested_tables(tmp_path):
    from mvfm.evaluation.pages import add_bench, benchmarks_page

    path = _bench_file(tmp_path)
    result = json.loads(path.read_text())
    result.update(single_process_fps={"128": 963.5, "224": 816.9}, reset_s_median={"128": 0.13},
                  profile={"steps": 10, "parts": [{"part": "backward", "ms_per_step": 362.4, "share_of_step": 0.557}]})
    path.write_text(json.dumps(result))
    add_bench(path, tmp_path / "data", "sim")
    page = benchmarks_page(tmp_path / "data")
    assert "| measure | 128 | 224 |\n|---|---:|---:|\n| single_process_fps | 963.5 | 816.9 |\n" in page
    assert "| reset_s_median | 0.130 | n/a |" in page
    assert "`profile.parts` (steps 10):\n\n| part | ms_per_step | share_of_step |\n" in page
    assert "| backward | 362.4 | 0.557 |" in page


def test_the_ladder_says_how_the_episodes_ended_where_the_report_records_it(tmp_path):
    data = tmp_path / "data"
    add_pipeline(_pipeline(tmp_path), data, "nav")
    report = _report(0.5, 0.45, 0.55, 1200)
    report["outcomes"] = {"num_episodes": 1200, "success": 0.5, "done_failed": 0.449, "done_near_miss": 0.116,
                          "step_limit": 0.051, "unrecorded": 0.0, "done_failed_median_min_steps": 6.0}
    (tmp_path / "choice.json").write_text(json.dumps(report))
    add_eval(tmp_path / "choice.json", data, "nav-confident-done")
    ladder = ladder_page(data).split("## The ladder: 1200 episodes of test, 200-step limit")[1].split("\n## ")[0]
    assert "| nav-confident-done | 50.0 [45.0, 55.0] | 25.0 [22.5, 27.5] | 44.9 (11.6) | 5.1 |" in ladder
    assert "| nav | 55.0 [52.1, 57.9] | 27.5 [26.1, 28.9] | - | - |" in ladder  # a report without outcomes
