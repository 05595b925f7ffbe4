"""``mvfm rl curves``: runs' learning curves read back from MLflow (and from `rl eval --sweep`'s CSV), drawn."""

from __future__ import annotations

import csv

import pytest

from mvfm.cli import main


def _logged_run(tmp_path, name: str, uri: str, rates: list[float]):
    """A run folder as `mvfm rl fit` leaves it: an MLflow run with the training metrics, its id in mlflow_run_id."""
    import mlflow

    client = mlflow.MlflowClient(uri)
    experiment = client.get_experiment_by_name("curves") or client.get_experiment(client.create_experiment("curves"))
    run = client.create_run(experiment.experiment_id)
    for i, rate in enumerate(rates):
        client.log_metric(run.info.run_id, "train/env_steps", 320.0 * (i + 1), step=i)
        client.log_metric(run.info.run_id, "train/rolling_policy_success_rate", rate, step=i)
        client.log_metric(run.info.run_id, "train/rolling_spl", rate / 2, step=i)
    client.set_terminated(run.info.run_id)
    run_dir = tmp_path / name
    run_dir.mkdir()
    (run_dir / "mlflow_run_id").write_text(run.info.run_id + "\n")
    return run_dir


def test_curves_are_the_logged_points_and_the_sweep_rows(tmp_path, capsys):
    from mvfm.experiments.report import read_run_curves

    uri_a, uri_b = f"sqlite:///{tmp_path}/a.db", f"sqlite:///{tmp_path}/b.db"
    a = _logged_run(tmp_path, "a", uri_a, [0.0, 0.25, 0.5])
    b = _logged_run(tmp_path, "b", uri_b, [0.1, 0.05])
    (a / "eval").mkdir()
    with open(a / "eval" / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["step", "checkpoint", "success_rate", "spl"])
        w.writeheader()
        w.writerow({"step": 960, "checkpoint": "x", "success_rate": 0.4, "spl": 0.2})
        w.writerow({"step": 320, "checkpoint": "y", "success_rate": 0.1, "spl": 0.05})

    curves = read_run_curves(a, uri_a, "nav")
    assert curves.label == "nav"
    assert curves.train["train/rolling_policy_success_rate"] == [(320.0, 0.0), (640.0, 0.25), (960.0, 0.5)]
    assert curves.train["train/rolling_spl"] == [(320.0, 0.0), (640.0, 0.125), (960.0, 0.25)]
    assert [r["step"] for r in curves.evaluation] == [320.0, 960.0] and curves.evaluation[1]["success_rate"] == 0.4

    out = tmp_path / "curves.png"
    assert main(["rl", "curves", f"nav={a}", str(b), "--tracking-uri", uri_a, "--tracking-uri", uri_b,
                 "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and str(out) in capsys.readouterr().out


@pytest.mark.parametrize("problem", ["no_id", "other_store", "uri_count", "bad_sweep"])
def test_curves_fail_with_one_line_naming_the_fix(tmp_path, capsys, problem):
    uri = f"sqlite:///{tmp_path}/a.db"
    run = _logged_run(tmp_path, "a", uri, [0.1])
    if problem == "no_id":
        args, expected = [str(tmp_path)], "has no mlflow_run_id"
    elif problem == "other_store":
        args, expected = [str(run), "--tracking-uri", f"sqlite:///{tmp_path}/other.db"], "pass the --tracking-uri"
    elif problem == "bad_sweep":
        (run / "eval").mkdir()
        (run / "eval" / "sweep.csv").write_text("step,checkpoint\n100,x\n")
        args, expected = [str(run), "--tracking-uri", uri], "is not a sweep.csv of `mvfm rl eval --sweep`"
    else:
        args, expected = [str(run), str(run), "--tracking-uri", uri, "--tracking-uri", uri, "--tracking-uri", uri], \
            "one for all runs or one per run"
    assert main(["rl", "curves", *args, "--out", str(tmp_path / "c.png")]) == 1
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err and not (tmp_path / "c.png").exists()


def _figure_of(draw, monkeypatch):
    """The figure ``draw()`` saves, with its text laid out."""
    import matplotlib.figure

    saved = []
    save = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: saved.append(self) or save(self, *a, **k))
    draw()
    (fig,) = saved
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig).draw()  # pyplot closed it: lay it out again on a canvas of its own
    return fig


def test_fig_3_labels_its_axes_and_band_with_readable_ticks_and_nothing_clipped(tmp_path, monkeypatch):
    from mvfm.experiments import report

    curve = {"train/rolling_success_rate": [(0.0, 0.1), (1_280_000.0, 0.4), (2_560_000.0, 0.6)],
             "train/rolling_spl": [(0.0, 0.05), (1_280_000.0, 0.2), (2_560_000.0, 0.3)]}
    children = [report.ChildRun(f"r{s}", "A", s, {}, curve={k: [(x, y + s / 10) for x, y in v] for k, v in curve.items()})
                for s in (0, 1)]
    result = report.SweepResult("e", "p", "t", ["A"], children)
    fig = _figure_of(lambda: report.learning_curves_png(result, str(tmp_path / "fig3.png")), monkeypatch)
    sr, spl = fig.axes[:2]
    assert (sr.get_ylabel(), spl.get_ylabel()) == ("training SR (%)", "training SPL (%)")
    assert [t.get_text() for t in sr.get_legend().get_texts()] == ["A: mean of 2 seeds", "A: min-max over seeds"]
    ticks = [t.get_text() for t in sr.get_xticklabels() if t.get_text()]
    assert "2M" in ticks and all(len(t) <= 5 for t in ticks), ticks
    assert any("band: min to max over seeds" in t.get_text() for t in fig.texts)
    renderer = fig.canvas.get_renderer()
    inside = fig.bbox
    for text in [sr.yaxis.label, spl.yaxis.label, sr.xaxis.label, *fig.texts]:
        box = text.get_window_extent(renderer)
        assert box.x0 >= inside.x0 - 1 and box.x1 <= inside.x1 + 1 and box.y0 >= inside.y0 - 1, text.get_text()


def test_run_curves_label_their_y_axes(tmp_path, monkeypatch):
    from mvfm.experiments import report

    run = report.RunCurves("nav", {"train/rolling_success_rate": [(0.0, 0.1), (100_000.0, 0.5)],
                                   "train/rolling_spl": [(0.0, 0.0), (100_000.0, 0.2)]})
    fig = _figure_of(lambda: report.run_curves_png([run], str(tmp_path / "c.png")), monkeypatch)
    assert (fig.axes[0].get_ylabel(), fig.axes[1].get_ylabel()) == ("SR (%)", "SPL (%)")
    assert "100k" in [t.get_text() for t in fig.axes[0].get_xticklabels()]


def test_curves_name_a_missing_run_folder_and_leave_no_store_behind(tmp_path, capsys):
    from tests.crafted import one_line_error

    uri = f"sqlite:///{tmp_path}/a.db"
    run = _logged_run(tmp_path, "a", uri, [0.1])
    assert main(["rl", "curves", str(tmp_path / "nowhere"), "--tracking-uri", uri, "--out", str(tmp_path / "c.png")]) == 1
    assert one_line_error(capsys.readouterr().err) == (
        f"mvfm: error: run folder {tmp_path / 'nowhere'} does not exist: give the folder of an `mvfm rl fit` run "
        "(e.g. runs/rl/<run name>)")
    other = f"sqlite:///{tmp_path}/other.db"
    assert main(["rl", "curves", str(run), "--tracking-uri", other, "--out", str(tmp_path / "c.png")]) == 1
    assert one_line_error(capsys.readouterr().err) == (
        f"mvfm: error: --tracking-uri {other}: there is no MLflow store there ({tmp_path / 'other.db'} does not "
        "exist); pass the --tracking-uri the runs logged to (`mvfm ablate --tracking-uri`, trainer.tracking_uri of "
        "`mvfm rl fit`)")
    assert not (tmp_path / "other.db").exists()


def test_points_of_a_handful_of_episodes_are_left_out_and_imitation_end_is_read_from_the_config(tmp_path):
    import mlflow

    from mvfm.experiments.report import MIN_CURVE_EPISODES, read_run_curves

    uri = f"sqlite:///{tmp_path}/a.db"
    run_dir = _logged_run(tmp_path, "a", uri, [1.0, 0.25, 0.5, 0.4])
    client = mlflow.MlflowClient(uri)
    run_id = (run_dir / "mlflow_run_id").read_text().strip()
    for i, n in enumerate([3, MIN_CURVE_EPISODES - 1, MIN_CURVE_EPISODES, 100]):
        client.log_metric(run_id, "train/rolling_policy_episodes", n, step=i)
    client.log_metric(run_id, "train/episodes", 2, step=0)  # the all-episode rate: min(total, window) as its count
    client.log_metric(run_id, "train/episodes", 500, step=1)
    client.log_param(run_id, "rl.imitation_updates", "2")
    curves = read_run_curves(run_dir, uri)
    assert curves.train["train/rolling_policy_success_rate"] == [(960.0, 0.5), (1280.0, 0.4)]
    assert curves.train["train/rolling_spl"] == [(640.0, 0.125), (960.0, 0.25), (1280.0, 0.2)]  # step 0: 2 episodes
    assert curves.imitation_end_env_steps == 960.0  # env steps logged at update 2

    other = _logged_run(tmp_path, "b", uri, [0.1])
    assert read_run_curves(other, uri).imitation_end_env_steps is None  # no imitation stage


def test_run_curves_mark_imitation_end_and_give_checkpoints_wilson_intervals(tmp_path, monkeypatch):
    from mvfm.evaluation.metrics import wilson_interval
    from mvfm.experiments import report

    rows = [{"step": "100000", "checkpoint": "x", "num_episodes": "40", "success_rate": "0.25", "spl": "0.1"}]
    evaluation = [report._sweep_row(r) for r in rows]
    low, high = wilson_interval(10, 40)
    assert (evaluation[0]["success_rate_ci95_low"], evaluation[0]["success_rate_ci95_high"]) == (low, high)
    run = report.RunCurves("nav", {"train/rolling_success_rate": [(0.0, 0.1), (200_000.0, 0.5)],
                                   "train/rolling_spl": [(0.0, 0.0), (200_000.0, 0.2)]}, evaluation, 50_000.0)
    fig = _figure_of(lambda: report.run_curves_png([run], str(tmp_path / "c.png")), monkeypatch)
    sr = fig.axes[0]
    labels = [t.get_text() for t in sr.get_legend().get_texts()]
    assert sorted(labels) == ["nav: checkpoints (rl eval --sweep), 95% CI", "nav: imitation ends", "nav: training"]
    assert [tuple(line.get_xdata()) for line in sr.get_lines() if line.get_linestyle() == ":"] == [(50_000.0, 50_000.0)]
    (bars,) = [c for c in sr.collections if c.get_segments()]  # the error bar of the one checkpoint
    (segment,) = bars.get_segments()
    assert segment[:, 1].tolist() == pytest.approx([100 * low, 100 * high])
    assert any(f"fewer than {report.MIN_CURVE_EPISODES} episodes" in t.get_text() for t in fig.texts)


def test_fig_3_marks_where_imitation_ends(tmp_path, monkeypatch):
    from mvfm.experiments import report

    curve = {"train/rolling_success_rate": [(0.0, 0.1), (2_000_000.0, 0.6)],
             "train/rolling_spl": [(0.0, 0.05), (2_000_000.0, 0.3)]}
    children = [report.ChildRun(f"r{s}", "D", s, {}, curve=curve, imitation_end_env_steps=500_000.0) for s in (0, 1)]
    fig = _figure_of(lambda: report.learning_curves_png(report.SweepResult("e", "p", "t", ["D"], children),
                                                        str(tmp_path / "fig3.png")), monkeypatch)
    for ax in fig.axes[:2]:
        assert [tuple(line.get_xdata()) for line in ax.get_lines() if line.get_linestyle() == ":"] == [
            (500_000.0, 500_000.0)]
    assert "D: imitation ends" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("dotted: end of the imitation stage" in t.get_text() for t in fig.texts)
