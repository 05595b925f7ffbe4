"""``mvfm bench pretrain --quick`` runs end to end and reports every variant (no timing assertions)."""

from __future__ import annotations

import json

import pytest

from mvfm.cli import main


def test_bench_pretrain_quick_reports_each_variant_the_data_path_and_memory(tmp_path, capsys):
    assert main(["bench", "pretrain", "--quick", "--threads", "1", "--profile", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    result = json.loads((tmp_path / "pretrain.json").read_text())
    assert [r["variant"] for r in result["rows"]] == ["channels_last", "contiguous"]
    assert (result["backbone"], result["frame_size_px"], result["batch_size"], result["threads"]) == (
        "resnet18", 32, 4, 1)
    assert result["heads"] == ["seg", "dep", "det"] and result["feature_stage"] == "conv4"  # pretrain/nav.yaml's
    for row in result["rows"]:
        assert row["steps"] == 2 and row["median_ms_per_step"] > 0
        assert row["frames_per_s"] == pytest.approx(1000 * 4 / row["median_ms_per_step"])
    assert result["rows"][0]["ratio_to_channels_last"] == 1.0
    assert result["rows"][1]["ratio_to_channels_last"] == pytest.approx(
        result["rows"][1]["frames_per_s"] / result["rows"][0]["frames_per_s"])
    assert result["data_ms_per_batch"] > 0 and result["peak_rss_mb"] > 100
    assert result["cpu_model"] and "frames/s" in out and "peak RSS" in out
    # --profile: a step split into its disjoint parts, and the costliest operators
    profile = result["profile"]
    assert [p["part"] for p in profile["parts"]] == [
        "backbone forward", "seg forward", "dep forward", "det forward", "seg loss", "dep loss", "det loss",
        "backward", "optimizer step"]
    assert all(p["ms_per_step"] > 0 for p in profile["parts"])
    assert sum(p["ms_per_step"] for p in profile["parts"]) <= 1.05 * profile["median_ms_per_step"]
    ops = profile["top_operators"]
    assert ops and [o["self_ms_per_step"] for o in ops] == sorted((o["self_ms_per_step"] for o in ops), reverse=True)
    assert "backward" in out and "costliest operators" in out
