"""``mvfm bench heads --quick`` runs end to end and reports every component (no timing assertions)."""

from __future__ import annotations

import json

import pytest

from mvfm.cli import main


def test_bench_heads_quick_reports_every_component_and_the_paper_reference(tmp_path, capsys):
    assert main(["bench", "heads", "--quick", "--threads", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    result = json.loads((tmp_path / "heads.json").read_text())
    components = [r["component"] for r in result["rows"]]
    assert components == [
        "backbone",
        "seg/embed",
        "seg/forward",
        "dep/embed",
        "dep/forward",
        "det/embed",
        "det/forward",
        "stack",
    ]
    gemm = result["gemm_reference"]  # the CPU's own fp32 matrix-product rate, measured in the same run
    assert gemm["size"] == 2048 and gemm["gflop_per_s"] == pytest.approx(2 * 2048**3 / 1e9 / (gemm["median_ms"] / 1e3))
    for row in result["rows"]:
        assert (row["backbone"], row["size_px"], row["batch"], row["repeats"]) == ("resnet18", 64, 1, 2)
        assert row["median_ms"] > 0 and row["per_frame_ms"] == row["median_ms"]
        assert row["gflop_per_s"] == pytest.approx(row["gflops"] / (row["median_ms"] / 1e3))
        assert row["share_of_gemm"] == pytest.approx(row["gflop_per_s"] / gemm["gflop_per_s"])
    assert "of GEMM: the component's GFLOP/s over this CPU's fp32 matrix product (2048^3, 1 threads" in out
    assert result["paper_table_I_s_per_step"]["MVFM (paper)"] == 0.49
    assert result["target"]["met"] is None  # the target configuration was not run
    assert "SAVN 0.81 s" in out and "< 150 ms/frame" in out and "stack" in out
    share = result["cpu_share"]  # what the hypervisor left us during the run, beside the timings
    assert share is not None and "stolen by the hypervisor" in out
    assert sum(share.values()) == pytest.approx(1.0) and 0 <= share["steal_fraction"] <= 1
    from mvfm.perception.inference import cpu_capability, cpu_model_name

    # which processor the timings are from, beside the CPU share
    assert result["cpu_model"] == cpu_model_name() and result["cpu_model"]
    assert result["cpu_capability"] == cpu_capability() and isinstance(result["native_bf16"], bool)
    assert f"CPU: {result['cpu_model']}" in out and f"torch CPU capability {result['cpu_capability']}" in out


def test_cpu_share_from_two_proc_stat_readings(tmp_path):
    from mvfm.bench._cpu import cpu_share, describe, read_cpu_times

    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 20 500 10 0 5 40 0 0\ncpu0 50 0 10 250 5 0 2 20 0 0\n")
    before = read_cpu_times(stat)
    assert before == {"user": 100, "nice": 0, "system": 20, "idle": 500, "iowait": 10, "irq": 0, "softirq": 5,
                      "steal": 40}
    stat.write_text("cpu  150 0 30 520 10 0 5 60 0 0\n")  # +50 user, +10 system, +20 idle, +20 steal
    share = cpu_share(before, read_cpu_times(stat))
    assert share == pytest.approx({"busy_fraction": 0.6, "idle_fraction": 0.2, "steal_fraction": 0.2})
    assert "stolen by the hypervisor 20%" in describe(share) and "inflated" in describe(share)
    assert read_cpu_times(tmp_path / "missing") is None and cpu_share(None, before) is None
    assert "unknown" in describe(None)


def test_bench_heads_bf16_folds_batchnorm_and_reports_the_error_against_fp32(tmp_path, monkeypatch):
    import mvfm.perception.inference as inference

    monkeypatch.setattr(inference, "native_bf16", lambda *a: True)  # the bf16 path, on any CPU
    assert main(["bench", "heads", "--quick", "--threads", "1", "--precision", "bf16", "--no-forward",
                 "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "heads.json").read_text())
    assert result["precision"] == "bf16" and result["batchnorm_folded"]
    rows = {r["component"]: r for r in result["rows"]}
    assert rows["stack"]["batchnorms_folded"] > 20
    for name in ("backbone", "seg/embed", "dep/embed", "det/embed", "stack"):
        assert 0 < rows[name]["rel_error_vs_fp32"] < 0.05, (name, rows[name]["rel_error_vs_fp32"])


def test_bench_heads_bf16_without_native_support_runs_fp32_and_says_so(tmp_path, monkeypatch):
    import mvfm.perception.inference as inference

    monkeypatch.setattr(inference, "native_bf16", lambda *a: False)
    monkeypatch.setattr(inference, "_warned_fallback", False)
    with pytest.warns(UserWarning, match="no native bf16.*using fp32"):
        assert main(["bench", "heads", "--quick", "--threads", "1", "--precision", "bf16", "--no-forward",
                     "--heads", "seg", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "heads.json").read_text())
    assert (result["precision"], result["requested_precision"]) == ("fp32", "bf16")
    assert all(r["rel_error_vs_fp32"] is None for r in result["rows"])  # nothing ran in bf16
    assert result["native_bf16"] is False and result["cpu_model"] and result["cpu_capability"]


def test_every_bench_json_names_the_cpu(tmp_path, monkeypatch):
    """The CLI runner adds the CPU fields to any benchmark's JSON (here a stand-in benchmark)."""
    import argparse
    import types

    from mvfm.commands.bench import _runner

    fake = types.SimpleNamespace(run=lambda args: {"rows": []})
    assert _runner("fake", fake)(argparse.Namespace(out=str(tmp_path))) == 0
    result = json.loads((tmp_path / "fake.json").read_text())
    assert {"cpu_share", "cpu_model", "cpu_capability", "native_bf16", "cpu_count"} <= set(result)


def test_bench_heads_compares_onnxruntime_with_eager_on_the_same_frames(tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    assert main(["bench", "heads", "--quick", "--threads", "1", "--no-forward", "--engines", "onnxruntime",
                 "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "heads.json").read_text())
    stacks = {r["engine"]: r for r in result["rows"] if r["component"] == "stack"}
    assert set(stacks) == {"eager", "onnxruntime"} and result["engines_unavailable"] == {}
    onnx = stacks["onnxruntime"]
    assert onnx["rel_error_vs_eager"] < 1e-5 and onnx["within_tolerance"]  # fp32 both: the same function
    assert onnx["speedup_vs_eager"] > 0 and onnx["eager_median_ms_interleaved"] > 0 and onnx["engine_build_s"] > 0
    assert stacks["eager"]["speedup_vs_eager"] == 1.0 and stacks["eager"]["rel_error_vs_eager"] == 0.0
    (fastest,) = result["fastest_engine_within_tolerance"]
    assert fastest["engine"] in stacks and result["cpu_model"]
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if " stack " in line and "onnxruntime" in line)
    assert f"{onnx['speedup_vs_eager']:.2f}x {onnx['eager_median_ms_interleaved']:>9.1f}" in row  # the ratio's eager
    assert "vs eager: the median of eager's runs interleaved with that engine's" in out


def test_bench_heads_names_an_engine_it_cannot_build_and_goes_on(tmp_path, monkeypatch, capsys):
    from mvfm.bench import heads
    from mvfm.perception import engines

    monkeypatch.setattr(engines, "installed", lambda name: name not in ("onnxruntime", "openvino"))
    assert main(["bench", "heads", "--quick", "--threads", "1", "--no-forward", "--engines", "onnxruntime,openvino",
                 "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "heads.json").read_text())
    assert [r["engine"] for r in result["rows"]] == ["eager"] * 5
    assert "mvfm[onnx]" in result["engines_unavailable"]["onnxruntime"]
    assert "mvfm[openvino]" in result["engines_unavailable"]["openvino"]
    out = capsys.readouterr().out
    assert "engine onnxruntime not measured" in out and "engine openvino not measured" in out
    assert result["fill_engine_candidates"] == [] and result["fill_engine"][0]["engine"] == "eager"
    with pytest.raises(ValueError, match="unknown --engines tensorrt; valid: eager, compile, onnxruntime, openvino"):
        heads.run(heads_args(tmp_path, engines=["tensorrt"]))


def test_bench_heads_compares_openvino_and_names_the_fills_engine(tmp_path, capsys):
    pytest.importorskip("openvino")
    pytest.importorskip("onnx")
    from mvfm.perception.engines import pick

    assert main(["bench", "heads", "--quick", "--threads", "1", "--no-forward", "--heads", "seg",
                 "--engines", "openvino", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "heads.json").read_text())
    stacks = {r["engine"]: r for r in result["rows"] if r["component"] == "stack"}
    assert set(stacks) == {"eager", "openvino"} and result["engines_unavailable"] == {}
    assert stacks["openvino"]["rel_error_vs_eager"] < 1e-5 and stacks["openvino"]["within_tolerance"]
    assert stacks["openvino"]["engine_build_s"] > 0 and stacks["openvino"]["speedup_vs_eager"] > 0
    # the fill's choice follows the calibration's rule on these measurements
    assert result["fill_engine_candidates"] == ["openvino"]
    (fill,) = result["fill_engine"]
    assert fill["engine"] == pick(stacks, ["openvino"])
    assert f"the fill's auto engine (model.frozen_engine=auto, among openvino), resnet18 conv5 64px batch 1: " \
           f"{fill['engine']}" in capsys.readouterr().out


def heads_args(tmp_path, **overrides):
    import argparse

    from mvfm.bench import heads

    parser = argparse.ArgumentParser()
    heads.add_arguments(parser)
    args = parser.parse_args(["--quick"])
    for k, v in overrides.items():
        setattr(args, k, v)
    return args


def test_the_target_is_judged_on_the_fills_engine_with_eager_beside_it():
    import argparse

    from mvfm.bench.heads import TARGET, _target_check

    def stack(engine, ms, size=TARGET["size_px"]):
        return {"component": "stack", "backbone": "resnet50", "stage": "conv5", "size_px": size, "batch": 1,
                "engine": engine, "per_frame_ms": ms}

    args = argparse.Namespace(threads=TARGET["threads"], heads=["seg", "dep", "det"], precision="fp32")
    rows = [stack("eager", 204.9), stack("onnxruntime", 152.9), stack("openvino", 145.7), stack("eager", 9.0, 64)]
    fill = [{"backbone": "resnet50", "stage": "conv5", "size_px": 224, "batch": 1, "engine": "openvino"},
            {"backbone": "resnet50", "stage": "conv5", "size_px": 64, "batch": 1, "engine": "eager"}]
    target = _target_check(rows, args, fill)
    assert (target["engine"], target["measured_ms_per_frame"], target["met"]) == ("openvino", 145.7, True)
    assert (target["eager_ms_per_frame"], target["met_by_eager"]) == (204.9, False)
    fill[0]["engine"] = "onnxruntime"  # the fill's pick, not the fastest median, is what is judged
    assert (_target_check(rows, args, fill)["engine"], _target_check(rows, args, fill)["met"]) == ("onnxruntime", False)
    eager_only = _target_check(rows[:1], args, [])
    assert (eager_only["engine"], eager_only["measured_ms_per_frame"], eager_only["met"]) == ("eager", 204.9, False)
    assert _target_check(rows, argparse.Namespace(threads=1, heads=["seg", "dep", "det"], precision="fp32"),
                         fill)["met"] is None  # another thread count: not the target's configuration
