"""``mvfm ablate``: the MLflow layout of a sweep, skipping and resuming, refusing changed settings; and
``mvfm report``'s tables against the runs' evaluation JSON. The stages (rl fit / rl eval subprocesses) are replaced
by fakes that write what the real ones write, so these tests check the orchestration in seconds;
tests/experiments/test_ablate_cli.py runs the real commands end to end."""

from __future__ import annotations

import json
import math
import os
import threading
import zlib
from pathlib import Path

import numpy as np
import pytest

from mvfm.experiments import ablate, report
from mvfm.experiments.ablate import Sweep, SweepSpec


def _fake_report(model: str, seed: int, n: int = 12) -> dict:
    """An evaluation JSON whose episodes depend on the model and seed (deterministically)."""
    rng = np.random.default_rng(zlib.crc32(f"{model}/{seed}".encode()))  # not hash(): salted per process
    p = {"random": 0.1, "oracle": 1.0, "a3c": 0.3, "A": 0.5}.get(model, 0.6)
    episodes = []
    for i in range(n):
        success = bool(rng.random() < p)
        opt = 1.0 + i % 4
        walked = opt * (1 + rng.random())
        episodes.append({"episode_index": i, "scene_id": "kitchen_27", "room_type": "kitchen", "target_name": "mug",
                         "success": success, "optimal_path_length_m": opt, "path_length_m": walked,
                         "optimal_steps": 3 + i % 4, "steps": 10, "spl": opt / walked if success else 0.0})
    from mvfm.evaluation.metrics import EpisodeResult, evaluate_results
    from mvfm.evaluation.report import report_dict

    results = [EpisodeResult(**{k: v for k, v in e.items() if k != "spl"}) for e in episodes]
    return report_dict(evaluate_results(results), {"agent": model, "max_steps": 10})


def write_stage_outputs(log_path, name: str, what: str) -> None:
    """What a child's stage leaves in its folder: a checkpoint after ``fit``, a report after ``eval``."""
    folder = Path(log_path).parent
    if what == "fit":
        (folder / "checkpoints").mkdir(exist_ok=True)
        (folder / "checkpoints" / "last.ckpt").write_bytes(b"ckpt")
    else:
        model, seed = name.rsplit("-s", 1)
        (folder / "eval.json").write_text(json.dumps(_fake_report(model, int(seed))))


class FakeStages(Sweep):
    """The sweep with its subprocess stages faked (and optionally failing once at one child)."""

    fail_at: str | None = None
    calls: list[tuple[str, list[str]]]

    def _command(self, args, log_path, name, what):
        self.calls.append((name, list(args)))
        if self.fail_at == f"{name}:{what}":
            type(self).fail_at = None
            raise RuntimeError(f"[{name}] {what} failed (simulated)")
        write_stage_outputs(log_path, name, what)

    def _inference_ms(self, folder):
        return 12.5


@pytest.fixture
def spec():
    return SweepSpec(name="t", models=["a3c", "A"], seeds=[0, 1], references=["random", "oracle"])


def _sweep(spec, tmp_path, uri=None):
    s = FakeStages(spec, str(tmp_path / "sweeps"), uri or f"sqlite:///{tmp_path}/mlflow.db", log=lambda *_: None)
    s.calls = []
    return s


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One finished fake sweep (an MLflow store is slow to create: the tests below share it)."""
    tmp_path = tmp_path_factory.mktemp("sweep")
    spec = SweepSpec(name="t", models=["a3c", "A"], seeds=[0, 1], references=["random", "oracle"])
    sweep = _sweep(spec, tmp_path)
    return spec, tmp_path, sweep, sweep.run()


def test_a_sweep_logs_a_parent_and_one_child_per_model_and_seed(finished):
    from mlflow.tracking import MlflowClient

    spec, tmp_path, sweep, statuses = finished
    assert list(statuses) == ["a3c-s0", "A-s0", "random-s0", "oracle-s0", "a3c-s1", "A-s1", "random-s1"]
    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    exp = client.get_experiment_by_name("ablate-t")
    assert exp.artifact_location.startswith((tmp_path / "sweeps" / "t").as_uri())  # inside the sweep folder
    parent = client.search_runs([exp.experiment_id], "tags.`mvfm.role` = 'parent'")
    assert len(parent) == 1 and parent[0].info.status == "FINISHED"
    children = client.search_runs([exp.experiment_id], f"tags.`mlflow.parentRunId` = '{parent[0].info.run_id}'")
    assert sorted(c.info.run_name for c in children) == sorted(statuses)
    for c in children:
        assert c.info.status == "FINISHED" and c.data.tags["mvfm.status"] == "finished"
        evaluated = json.loads((tmp_path / "sweeps" / "t" / c.info.run_name / "eval.json").read_text())
        assert math.isclose(c.data.metrics["eval/all/success_rate"], evaluated["overall"]["success_rate"])
        assert [a.path for a in client.list_artifacts(c.info.run_id, "eval")] == ["eval/eval.json"]
    # every training run got the same recipe, its own seed and its own MLflow run id
    fits = [args for _, args in sweep.calls if args[:2] == ["rl", "fit"]]
    assert len(fits) == 4 and all("trainer.mlflow_run_id=" in " ".join(a) for a in fits)
    assert sorted(a[a.index("--model") + 1] + [x for x in a if x.startswith("trainer.seed=")][0] for a in fits) == [
        "Atrainer.seed=0", "Atrainer.seed=1", "a3ctrainer.seed=0", "a3ctrainer.seed=1"]


def test_children_evaluate_with_the_threads_they_trained_with(finished, tmp_path):
    evals = [args for _, args in finished[2].calls if args[:2] == ["rl", "eval"]]
    assert len(evals) == 7 and not any("--num-threads" in a for a in evals)  # no trainer.num_threads: torch's default
    spec = SweepSpec(name="t", models=["A"], seeds=[0], references=["random"], overrides=["trainer.num_threads=1"])
    sweep = _sweep(spec, tmp_path)
    sweep.run()
    evals = [args for _, args in sweep.calls if args[:2] == ["rl", "eval"]]
    assert len(evals) == 2 and all(a[a.index("--num-threads") + 1] == "1" for a in evals)


def test_an_interrupted_sweep_continues_only_the_unfinished_runs(spec, tmp_path):
    sweep = _sweep(spec, tmp_path)
    FakeStages.fail_at = "A-s0:eval"
    with pytest.raises(RuntimeError, match="simulated"):
        sweep.run()
    again = _sweep(spec, tmp_path)
    again.run()
    names = [name for name, _ in again.calls]
    assert "a3c-s0" not in names  # finished before: skipped
    assert [args[:2] for name, args in again.calls if name == "A-s0"] == [["rl", "eval"]]  # trained: only re-evaluated
    # a child killed while training resumes from its checkpoints
    status = tmp_path / "sweeps" / "t" / "A-s1" / "status.json"
    data = json.loads(status.read_text())
    data["stage"] = "fit"
    status.write_text(json.dumps(data))
    third = _sweep(spec, tmp_path)
    third.run()
    fit = [args for name, args in third.calls if name == "A-s1" and args[:2] == ["rl", "fit"]]
    assert fit and fit[0][fit[0].index("--resume") + 1].endswith("A-s1")


class OverlappingStages(FakeStages):
    """The fake stages, recording how many ran at once. Until two have run at once, a stage waits for another to
    start beside it, so two jobs overlap however slow the machine is; a sweep that runs one stage at a time waits
    once, up to ``wait_s`` (a guard, not a duration the test relies on), and then records most == 1."""

    running = 0
    most = 0
    overlapped = threading.Event()
    wait_s = 60.0

    def _command(self, args, log_path, name, what):
        cls = type(self)
        with self._lock:
            cls.running += 1
            cls.most = max(cls.most, cls.running)
            if cls.running >= 2:
                cls.overlapped.set()
        try:
            if not cls.overlapped.wait(cls.wait_s):
                cls.overlapped.set()  # no second stage came: the rest need not wait too
            super()._command(args, log_path, name, what)
        finally:
            with self._lock:
                cls.running -= 1


def test_jobs_run_children_at_once_with_the_same_results(tmp_path):
    from mlflow.tracking import MlflowClient

    spec = SweepSpec(name="j", models=["a3c", "A"], seeds=[0, 1], references=["random", "oracle"])
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    OverlappingStages.running, OverlappingStages.most = 0, 0
    OverlappingStages.overlapped.clear()
    sweep = OverlappingStages(spec, str(tmp_path / "sweeps"), uri, log=lambda *_: None, jobs=2)
    sweep.calls = []
    statuses = sweep.run()
    assert OverlappingStages.most == 2 and OverlappingStages.running == 0
    assert list(statuses) == ["a3c-s0", "A-s0", "random-s0", "oracle-s0", "a3c-s1", "A-s1", "random-s1"]
    assert all(st["stage"] == "finished" for st in statuses.values())
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("ablate-j")
    children = client.search_runs([exp.experiment_id], "tags.`mvfm.role` = 'child'")
    assert sorted(c.info.run_name for c in children) == sorted(statuses)  # one run each, none twice
    for c in children:
        model, seed = c.info.run_name.rsplit("-s", 1)
        want = _fake_report(model, int(seed))["overall"]["success_rate"]
        assert c.info.status == "FINISHED" and math.isclose(c.data.metrics["eval/all/success_rate"], want)
    with pytest.raises(ValueError, match="--jobs must be >= 1"):
        Sweep(spec, str(tmp_path / "x"), uri, jobs=0)


def test_with_jobs_a_failed_child_stops_new_starts_and_the_sweep_continues_later(spec, tmp_path):
    sweep = _sweep(spec, tmp_path)
    sweep.jobs = 2
    FakeStages.fail_at = "a3c-s0:fit"
    with pytest.raises(RuntimeError, match="simulated"):
        sweep.run()
    started = {name for name, _ in sweep.calls}
    assert started <= {"a3c-s0", "A-s0", "random-s0"}  # the children running when it failed, nothing later
    again = _sweep(spec, tmp_path)
    again.jobs = 2
    statuses = again.run()
    assert all(st["stage"] == "finished" for st in statuses.values()) and len(statuses) == 7
    assert [args[:2] for name, args in again.calls if name == "a3c-s0"][0] == ["rl", "fit"]


class _Clock:
    now = 0.0

    def __call__(self) -> float:
        return self.now


class TimedStages(FakeStages):
    """The fake stages on a fake clock: a fit takes 100 s, an evaluation 10 s."""

    def _command(self, args, log_path, name, what):
        self.clock.now += {"fit": 100.0, "eval": 10.0}[what]
        super()._command(args, log_path, name, what)


def test_a_sweep_says_which_child_of_how_many_runs_and_its_eta(spec, tmp_path):
    lines: list[str] = []
    sweep = TimedStages(spec, str(tmp_path / "sweeps"), f"sqlite:///{tmp_path}/mlflow.db", log=lines.append,
                        clock=_Clock())
    sweep.calls = []
    TimedStages.fail_at = "A-s0:eval"
    with pytest.raises(RuntimeError, match="simulated"):
        sweep.run()
    said = [line for line in lines if "] child " in line]
    assert said == ["[a3c-s0] child 1/7: fit and eval",
                    # left: A-s0, a3c-s1, A-s1 (fit and eval: 110 s each), random-s0, oracle-s0, random-s1 (10 s each)
                    "[a3c-s0] child 1/7 finished; sweep t: 1/7 children done, ETA 6m00s",
                    "[A-s0] child 2/7: fit and eval"]
    lines.clear()
    again = TimedStages(spec, str(tmp_path / "sweeps"), f"sqlite:///{tmp_path}/mlflow.db", log=lines.append,
                        clock=_Clock())
    again.calls = []
    again.run()
    said = [line for line in lines if "] child " in line]
    assert said[:4] == ["[a3c-s0] child 1/7 finished before: skipped",
                        "[A-s0] child 2/7: eval",  # trained before the failure: its fit time is known from status.json
                        "[A-s0] child 2/7 finished; sweep t: 2/7 children done, ETA 4m10s",
                        "[random-s0] child 3/7: eval"]
    assert said[-1] == "[random-s1] child 7/7 finished; sweep t: 7/7 children done, ETA 0s"
    status = json.loads((tmp_path / "sweeps" / "t" / "A-s1" / "status.json").read_text())
    assert status["fit_s"] == 100.0 and status["eval_s"] == 10.0


def test_the_sweep_eta_schedules_what_is_left_on_its_jobs():
    clock = _Clock()
    progress = ablate.SweepProgress([("x", ["fit", "eval"]), ("y", ["fit", "eval"]), ("z", ["eval"]), ("w", [])],
                                    jobs=2, clock=clock)
    assert progress.done == 1 and progress.child("z") == "child 3/4"
    progress.stage_started("x")
    assert progress.eta_s() is None and progress.summary() == "1/4 children done, ETA -"  # no stage has run yet
    clock.now = 100.0
    assert progress.stage_done("x", "fit") == 100.0
    progress.stage_started("x")
    assert progress.eta_s() is None  # no evaluation has run yet
    clock.now = 104.0
    progress.stage_done("x", "eval", timed=False)  # not counted: no mean for eval
    assert progress.eta_s() is None
    progress.stage_s["eval"].append(10.0)
    progress.child_done("x")
    progress.stage_started("y")
    clock.now = 134.0
    # y: 70 s of its fit and its 10 s eval on one slot; z's eval on the other
    assert progress.eta_s() == 80.0 and progress.summary() == "2/4 children done, ETA 1m20s"
    one = ablate.SweepProgress([("y", ["fit", "eval"]), ("z", ["eval"])], jobs=1, clock=clock,
                               stage_s={"fit": [100.0, 60.0], "eval": [10.0]})
    assert one.eta_s() == 80.0 + 10.0 + 10.0  # a mean fit of 80 s, one after the other


def test_retime_replaces_the_inference_time_in_mlflow_and_table_i(spec, tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    with pytest.raises(FileNotFoundError, match="no sweep 't' .* first"):
        _sweep(spec, tmp_path).retime()  # nothing to time, and no sweep created by asking
    assert not (tmp_path / "sweeps" / "t").exists()
    _sweep(spec, tmp_path).run()

    class Faster(FakeStages):
        def _inference_ms(self, folder):
            return 7.0 if "A-" in str(folder) else 3.0

    timed = Faster(spec, str(tmp_path / "sweeps"), uri, log=lambda *_: None).retime()
    assert timed == {"a3c-s0": 3.0, "A-s0": 7.0, "a3c-s1": 3.0, "A-s1": 7.0}  # trained children only
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("ablate-t")
    for run in client.search_runs([exp.experiment_id], "tags.`mvfm.role` = 'child'"):
        if run.data.tags["mvfm.model"] in ("A", "a3c"):
            assert run.data.metrics["eval/inference_ms_per_step"] == timed[run.info.run_name]
    rows = {r["model"]: r for r in report.table1_rows(report.load_sweep("ablate-t", uri))}
    assert rows["A"]["inference_ms"] == 7.0 and rows["a3c"]["inference_ms"] == 3.0  # read from eval.json artifacts


def test_a_sweep_name_with_other_settings_is_refused(finished):
    tmp_path = finished[1]
    other = SweepSpec(name="t", models=["a3c", "A"], seeds=[0, 1, 2])
    with pytest.raises(ValueError, match="was started with other settings .*seeds"):
        _sweep(other, tmp_path).run()


def _parent_status(tmp_path) -> str:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    exp = client.get_experiment_by_name("ablate-t")
    (parent,) = client.search_runs([exp.experiment_id], "tags.`mvfm.role` = 'parent'")
    return parent.info.status


def test_a_sweep_record_copied_from_another_sweep_is_refused(finished):
    # it used to take the other sweep's parent run and set that FINISHED run back to RUNNING
    spec, tmp_path, _, _ = finished
    record = tmp_path / "sweeps" / "u" / "sweep.json"
    record.parent.mkdir()
    record.write_text((tmp_path / "sweeps" / "t" / "sweep.json").read_text())
    copy = SweepSpec(**{**spec.comparable(), "name": "u"})
    with pytest.raises(ValueError) as info:
        _sweep(copy, tmp_path).run()
    assert str(info.value) == (f"{record} is the record of sweep 't' (MLflow experiment 'ablate-t'), not of sweep 'u': "
                               "a sweep folder keeps its own sweep's record (was this one copied from another?); "
                               "remove it to start sweep 'u' afresh, or continue 't' with --name t in its own folder")
    assert _parent_status(tmp_path) == "FINISHED"


def test_a_sweep_record_of_another_experiment_or_store_is_refused(finished, tmp_path_factory):
    spec, tmp_path, _, _ = finished
    record = tmp_path / "sweeps" / "t" / "sweep.json"
    other = FakeStages(spec, str(tmp_path / "sweeps"), f"sqlite:///{tmp_path}/mlflow.db", experiment="elsewhere",
                       log=lambda *_: None)
    with pytest.raises(ValueError, match=f"^sweep 't' in {tmp_path / 'sweeps' / 't'} logs to MLflow experiment "
                                         f"'ablate-t', not 'elsewhere' \\(its record {record}\\): pass --experiment "
                                         "ablate-t to continue it"):
        other.run()
    # the same name and experiment in another sweeps folder of the store, with a parent run the store does not have
    state = json.loads(record.read_text())
    moved = tmp_path_factory.mktemp("other") / "t" / "sweep.json"
    moved.parent.mkdir()
    moved.write_text(json.dumps({**state, "parent_run_id": "0" * 32}))
    stray = FakeStages(spec, str(moved.parent.parent), f"sqlite:///{tmp_path}/mlflow.db", log=lambda *_: None)
    with pytest.raises(ValueError, match=f"^{moved} names parent run 0{{32}} .* which is not the parent run of sweep "
                                         "'t' in experiment 'ablate-t'"):
        stray.run()
    assert _parent_status(tmp_path) == "FINISHED"


@pytest.mark.parametrize("text,problem", [
    ("{not json", "is not valid JSON (Expecting property name enclosed in double quotes at line 1, column 2), so no "
                  "sweep record"),
    ("[1, 2]", "holds a JSON list, not the object of a sweep record"),
    ('{"name": "t"}', "is not a sweep record (its spec, experiment, experiment_id, parent_run_id missing or of the "
                      "wrong type)"),
], ids=["not-json", "a-list", "fields-missing"])
def test_a_malformed_sweep_record_is_one_line_naming_it(tmp_path, capsys, text, problem):
    from mvfm.cli import main
    from tests.crafted import one_line_error

    record = tmp_path / "ablate" / "t" / "sweep.json"
    record.parent.mkdir(parents=True)
    record.write_text(text)
    assert main(["ablate", "--models", "a3c", "--seeds", "0", "--name", "t", "--runs-dir", str(tmp_path),
                 "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]) == 1
    assert one_line_error(capsys.readouterr().err) == (
        f"mvfm: error: {record} {problem}: it is the record this sweep folder keeps; restore it, or start the sweep "
        f"under a new --name (a fresh folder under {tmp_path / 'ablate'})")
    assert not (tmp_path / "mlflow.db").exists()


@pytest.mark.parametrize("text,problem", [
    ("\x00garbage", "is not valid JSON (Expecting value at line 1, column 1), so no child status"),
    ('["finished"]', "holds a JSON list, not the object of a child status"),
    ('{"stage": "done", "run_id": 7}', "is not a child status (its stage must be fit, eval or finished and its run_id "
                                      "an MLflow run id; got 'done', 7)"),
], ids=["garbage", "a-list", "bad-stage"])
@pytest.mark.parametrize("retime", [False, True], ids=["run", "retime"])
def test_a_garbage_child_status_is_one_error_naming_it(tmp_path, text, problem, retime):
    spec = SweepSpec(name="t", models=["a3c"], seeds=[0], references=[])
    _sweep(spec, tmp_path).run()
    status = tmp_path / "sweeps" / "t" / "a3c-s0" / "status.json"
    status.write_text(text)
    again = _sweep(spec, tmp_path)
    with pytest.raises(ValueError) as info:
        again.retime() if retime else again.run()
    assert str(info.value) == (f"{status} {problem}: delete it to run child a3c-s0 again (it resumes from its "
                               "checkpoints, under a new MLflow run)")


def test_bad_sweeps_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(LookupError, match="no model named 'E'"):
        ablate.validate_spec(SweepSpec(name="t", models=["A", "E"], seeds=[0]))
    with pytest.raises(ValueError, match="must not repeat"):
        ablate.validate_spec(SweepSpec(name="t", models=["A", "A"], seeds=[0]))
    with pytest.raises(ValueError, match="unknown agent 'human'"):
        ablate.validate_spec(SweepSpec(name="t", models=["A"], seeds=[0], references=["human"]))


def _report_of(finished, folder: str) -> tuple[dict[str, str], report.SweepResult]:
    """The report files of the finished fake sweep (no figures) in ``folder``, and the sweep as read back."""
    uri = f"sqlite:///{finished[1]}/mlflow.db"
    files = report.write_report("ablate-t", uri, str(finished[1] / folder), figures=False, log=lambda *_: None)
    return files, report.load_sweep("ablate-t", uri)


def test_report_tables_equal_the_runs_evaluation_json(finished):
    tmp_path = finished[1]
    files, result = _report_of(finished, "report")
    rows = {r["model"]: r for r in report.table1_rows(result)}
    for model, seeds in (("a3c", [0, 1]), ("A", [0, 1]), ("random", [0, 1]), ("oracle", [0])):
        evals = [_fake_report(model, s) for s in seeds]
        sr = [100 * e["overall"]["success_rate"] for e in evals]
        spl_l5 = [100 * e["at_least_min_steps"]["spl"] for e in evals]
        assert math.isclose(rows[model]["sr"], np.mean(sr)) and math.isclose(rows[model]["spl_l5"], np.mean(spl_l5))
        assert math.isclose(rows[model]["sr_std"], np.std(sr, ddof=1) if len(sr) > 1 else 0.0)
    assert rows["A"]["inference_ms"] == 12.5 and rows["A"]["seeds"] == 2
    table = Path(files["table1.md"]).read_text()
    assert f"| A | {rows['A']['spl']:.2f} ± {rows['A']['spl_std']:.2f} |" in table
    assert Path(files["table1.csv"]).read_text().splitlines()[0].startswith("model,seeds,episodes,spl,spl_std")
    assert Path(files["fig3"]).stat().st_size > 1000 and Path(files["index.html"]).is_file()
    ablation = Path(files["ablation.md"]).read_text()
    assert "| A | " not in ablation and "| a3c | " in ablation  # every model against A, not A against itself
    assert [r["model"] for r in report.ablation_rows(report.load_sweep("ablate-t", f"sqlite:///{tmp_path}/mlflow.db"))
            ] == ["a3c", "random", "oracle"]


def test_the_outcomes_table_is_each_models_endings_from_its_episode_records(finished):
    files, result = _report_of(finished, "ends")
    rows = {r["model"]: r for r in report.outcome_rows(result)}
    for model, seeds in (("a3c", [0, 1]), ("A", [0, 1]), ("oracle", [0])):
        evals = [_fake_report(model, s) for s in seeds]
        sr = [100 * e["overall"]["success_rate"] for e in evals]
        assert math.isclose(rows[model]["success"], np.mean(sr))
        # the fake's failures took all 10 of its max_steps: step limits, told from records without ended_by
        assert math.isclose(rows[model]["step_limit"], 100 - np.mean(sr)) and rows[model]["done_failed"] == 0.0
    assert f"| A | {rows['A']['success']:.2f} ± {rows['A']['success_std']:.2f} | 0.00 ± 0.00 |" in \
        Path(files["outcomes.md"]).read_text()
    assert "How the episodes ended" in Path(files["index.html"]).read_text()


def test_run_outcomes_reads_each_records_ending_and_infers_an_older_ones_from_the_step_limit():
    new = {"success": False, "steps": 7, "ended_by": "done", "final_min_steps": 2}
    episodes = [{"success": True, "steps": 9, "ended_by": "done", "final_min_steps": 0}, new,
                {**new, "final_min_steps": 9}, {**new, "ended_by": "step_limit", "steps": 50, "final_min_steps": 4}]
    ends = report.run_outcomes({"episodes": episodes, "metadata": {"max_steps": 50}})
    assert ends == {"success": 0.25, "done_failed": 0.5, "done_near_miss": 0.25, "step_limit": 0.25}
    old = [{"success": True, "steps": 50}, {"success": False, "steps": 50}, {"success": False, "steps": 12}]
    ends = report.run_outcomes({"episodes": old, "metadata": {"max_steps": 50}})
    assert (ends["success"], ends["done_failed"], ends["step_limit"]) == (1 / 3, 1 / 3, 1 / 3)
    assert math.isnan(ends["done_near_miss"])  # an older record does not say how far from the target it stopped
    assert report.episode_ending({"success": False, "steps": 12}, None) == ""  # no step limit to tell it by


def test_report_page_says_what_was_run_and_what_it_found(finished):
    import re

    from mvfm.paper import TABLE_I

    tmp_path = finished[1]
    out = tmp_path / "page"
    files = report.write_report("ablate-t", f"sqlite:///{tmp_path}/mlflow.db", str(out), figures=False,
                                log=lambda *_: None)
    result = report.load_sweep("ablate-t", f"sqlite:///{tmp_path}/mlflow.db")
    assert result.info["seeds"] == "0,1" and result.info["config"] == "the built-in defaults"
    assert result.info["episodes"] == "12 episodes (split test), at most 200 steps each"
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", result.info["date"])
    from mvfm.perception.inference import cpu_model_name

    assert result.info["cpu"] == cpu_model_name() and result.info["commit"] != ""
    page = Path(files["index.html"]).read_text()
    for label in ("config", "budget", "episodes", "commit", "cpu", "date"):
        assert f"<dt>{label}</dt>" in page
    rows = {r["model"]: r for r in report.table1_rows(result)}
    best = max(("a3c", "A"), key=lambda m: rows[m]["sr"])
    assert f"Of the trained models, {best} succeeds most often: SR {rows[best]['sr']:.1f}%" in page
    assert "a3c is " in page and " A: ΔSR " in page  # each model's difference to A, in words
    assert '<td class="num">' in page and "<th class=\"num\">SR (%)</th>" in page  # numbers right-aligned
    assert f"<td>{TABLE_I[-1].method}</td><td class=\"num\">{TABLE_I[-1].spl_pct:.2f}</td>" in page
    assert "AI2-THOR" in page and page.count('<p class="caption">') >= 3
    assert "<figcaption>Rolling SR and SPL of the training episodes" in page


def test_paired_bootstrap_interval():
    a = np.zeros(200)
    b = (np.arange(200) % 4 == 0).astype(float)  # +25 points on the same episodes
    d, lo, hi = report.paired_bootstrap(a, b)
    assert d == pytest.approx(0.25) and lo < 0.25 < hi and hi - lo < 0.15 and lo > 0.15
    same = report.paired_bootstrap(b, b)
    assert same == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="same non-empty episodes"):
        report.paired_bootstrap(a, b[:10])


def test_report_writes_every_file_with_real_checkpoints(tiny_checkpoints, tmp_path):
    """Fig. 4 and 5 re-run the children's checkpoints (tags read back from MLflow) on an evaluated episode."""
    import shutil

    source = {"A": tiny_checkpoints["det,seg,dep"], "a3c": tiny_checkpoints["none"]}
    episodes_path = tmp_path / "episodes.json"
    from mvfm.envs.procroom.episodes import room_episodes as make_episodes
    from mvfm.envs.procroom.episodes import write_episodes

    write_episodes(make_episodes(["bathroom_01"], 3, seed=0, arrangements=1), episodes_path, "rooms", 0)

    class RealCheckpoints(FakeStages):
        def _command(self, args, log_path, name, what):
            self.calls.append((name, list(args)))
            folder = Path(log_path).parent
            model, seed = name.rsplit("-s", 1)
            if what == "fit":
                (folder / "checkpoints").mkdir(exist_ok=True)
                shutil.copy(source[model], folder / "checkpoints" / "last.ckpt")
                return
            rep = _fake_report(model, int(seed), n=3)
            rep["metadata"].update({"env": "procroom", "episodes_file": str(episodes_path), "max_steps": 5})
            (folder / "eval.json").write_text(json.dumps(rep))

    spec = SweepSpec(name="figs", models=["a3c", "A"], seeds=[0], references=["random"])
    sweep = RealCheckpoints(spec, str(tmp_path / "sweeps"), f"sqlite:///{tmp_path}/mlflow.db", log=lambda *_: None)
    sweep.calls = []
    sweep.run()
    files = report.write_report("ablate-figs", f"sqlite:///{tmp_path}/mlflow.db", str(tmp_path / "report"),
                                log=lambda *_: None)
    for key in ("table1.md", "table1.csv", "ablation.md", "ablation.csv", "fig3", "fig4", "fig5", "index.html"):
        assert Path(files[key]).is_file() and Path(files[key]).stat().st_size > 200, key
    page = Path(files["index.html"]).read_text()
    assert all(os.path.basename(files[k]) in page for k in ("fig3", "fig4", "fig5")) and "<table" in page


def _open_sweep_store(spec_dir: str, uri: str) -> str:
    sweep = Sweep(SweepSpec(name="race", models=["a3c"], seeds=[0], config=None), spec_dir, uri, log=lambda *_: None)
    return sweep._experiment_id()


def test_sweeps_started_at_once_on_a_fresh_store_share_one_experiment(tmp_path):
    """The sweep's own MLflow client opens the store under the same lock as rl fit: three sweeps started at once
    on a fresh sqlite store all start, in one experiment (unlocked: `table experiments already exists` or a second
    experiment of the same name)."""
    import mlflow  # noqa: F401 - imported before the fork

    from tests.concurrent import at_once

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    outcomes = at_once(_open_sweep_store, [(str(tmp_path / f"sweep-{i}"), uri) for i in range(3)])
    assert all(kind == "ok" for kind, _ in outcomes), outcomes
    assert len({exp_id for _, exp_id in outcomes}) == 1


def _closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("uri,problem", [
    ("bogus://x", "MLflow has no store for the scheme 'bogus' (it has sqlite, http, https, postgresql, mysql, mssql, "
                  "databricks, databricks-uc, uc); pass a database such as sqlite:///runs/mlflow.db, or a server such "
                  "as http://127.0.0.1:5000"),
    ("{tmp}/store", "names a folder, MLflow's file store, which this MLflow refuses to open; pass a database such as "
                    "sqlite:///runs/mlflow.db, or a server such as http://127.0.0.1:5000 (or set "
                    "MLFLOW_ALLOW_FILE_STORE=true to use the folder)"),
    ("sqlite:///{tmp}/a-file/mlflow.db", ": the folder of its database, {tmp}/a-file, cannot be made (File exists); "
                                         "pass a database such as sqlite:///runs/mlflow.db"),
    ("http://127.0.0.1:{port}", ": no server answers there ([Errno 111] Connection refused); start it (`mlflow "
                                "server --backend-store-uri sqlite:///runs/mlflow.db --port PORT`), or pass a "
                                "database"),
], ids=["scheme", "folder", "sqlite-folder", "no-server"])
def test_a_bad_tracking_uri_is_one_line_before_the_sweep_starts(tmp_path, capsys, monkeypatch, uri, problem):
    import time

    from mvfm.cli import main
    from tests.crafted import one_line_error

    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    (tmp_path / "a-file").write_text("not a folder")
    port = _closed_port()
    uri = uri.format(tmp=tmp_path, port=port)
    started = time.monotonic()
    assert main(["ablate", "--models", "a3c", "--seeds", "0", "--name", "t", "--runs-dir", str(tmp_path),
                 "--tracking-uri", uri]) == 1
    line = one_line_error(capsys.readouterr().err)
    assert line.startswith(f"mvfm: error: --tracking-uri {uri}"), line
    assert problem.format(tmp=tmp_path) in line, line
    assert time.monotonic() - started < 30  # MLflow's own client retries an unreachable server for minutes
    assert not (tmp_path / "ablate").exists() and not (tmp_path / "store").exists()


@pytest.mark.parametrize("text,problem", [
    ("{not json", "is not valid JSON (Expecting property name enclosed in double quotes: line 1 column 2 (char 1))"),
    ("[1]", "holds a JSON list, not the object `mvfm rl eval` writes"),
    ('{"overall": {"num_episodes": 2, "spl": 0.1, "success_rate": 0.5}, "at_least_min_steps": {"spl": 0, '
     '"success_rate": 0}, "episodes": [{"episode_index": 0}]}',
     "has an entry 0 in episodes without numeric episode_index, success and spl"),
], ids=["not-json", "list", "episode"])
def test_report_names_a_malformed_eval_artifact_and_how_to_log_it_again(tmp_path, capsys, text, problem):
    from mlflow.tracking import MlflowClient

    from mvfm.cli import main
    from tests.crafted import one_line_error

    spec = SweepSpec(name="m", models=["a3c"], seeds=[0], references=[])
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    _sweep(spec, tmp_path).run()
    client = MlflowClient(uri)
    run = client.search_runs([client.get_experiment_by_name("ablate-m").experiment_id],
                             "tags.`mvfm.role` = 'child'")[0]
    bad = tmp_path / "bad" / "eval.json"
    bad.parent.mkdir()
    bad.write_text(text)
    client.log_artifact(run.info.run_id, str(bad), "eval")  # replaces the good one
    assert main(["report", "ablate-m", "--tracking-uri", uri, "--out", str(tmp_path / "report"), "--no-figures"]) == 1
    run_id = run.info.run_id
    assert one_line_error(capsys.readouterr().err) == (
        f"mvfm: error: eval/eval.json of MLflow run {run_id} (a3c-s0 of experiment 'ablate-m') {problem}; it is the "
        f"evaluation `mvfm ablate` logged: log the child's own copy again with `mlflow artifacts log-artifact "
        f"--run-id {run_id} --artifact-path eval --local-file {(tmp_path / 'sweeps' / 'm' / 'a3c-s0').resolve()}"
        f"/eval.json`, or delete the run to leave it out of the report")


def test_report_on_a_store_that_does_not_exist_makes_none(tmp_path, capsys):
    from mvfm.cli import main
    from tests.crafted import one_line_error

    uri = f"sqlite:///{tmp_path}/typo.db"
    assert main(["report", "ablate-t", "--tracking-uri", uri, "--out", str(tmp_path / "report")]) == 1
    assert one_line_error(capsys.readouterr().err) == (
        f"mvfm: error: --tracking-uri {uri}: there is no MLflow store there ({tmp_path / 'typo.db'} does not exist); "
        "pass the --tracking-uri the runs logged to (`mvfm ablate --tracking-uri`, trainer.tracking_uri of `mvfm rl fit`)")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_sweep_compares_the_config_it_loads_not_the_file_s_bytes(tmp_path):
    """configs/compare.yaml composed on cpu_nav.yaml loads to the config its hand copy did: a sweep recorded with
    the copy's file hash (before sweeps recorded the resolved one) continues, with a note; any other file hash, or
    another resolved config, is refused."""
    import warnings

    from mvfm.checksums import sha256_file
    from mvfm.config_files import shipped_file
    from mvfm.experiments.ablate import REWRITTEN_CONFIGS, resolved_config_sha256

    compare = shipped_file("configs/compare.yaml")
    before = Path(__file__).parents[1] / "fixtures" / "configs_before_composition" / "compare.yaml"
    assert sha256_file(before) in REWRITTEN_CONFIGS
    assert resolved_config_sha256("configs/compare.yaml") == resolved_config_sha256(str(before))
    assert resolved_config_sha256("configs/compare.yaml") != resolved_config_sha256("configs/cpu_nav.yaml")
    spec = SweepSpec(name="s", models=["A"], seeds=[0], config=compare, config_sha256=sha256_file(compare),
                     config_resolved_sha256=resolved_config_sha256(compare))
    sweep = Sweep(spec, str(tmp_path), "sqlite:///unused.db")
    old_record = {k: v for k, v in spec.comparable().items() if k != "config_resolved_sha256"}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        upgraded = sweep._with_resolved_config({**old_record, "config_sha256": sha256_file(before)})
    assert {k: upgraded[k] for k in spec.compared()} == spec.compared()
    assert f"loads to the same config as {compare} now; continuing" in str(caught[0].message)
    assert sweep._with_resolved_config(old_record)["config_resolved_sha256"] == spec.config_resolved_sha256
    other = sweep._with_resolved_config({**old_record, "config_sha256": "0" * 64})
    assert other["config_resolved_sha256"] == f"unknown (file sha256 {'0' * 64})"
