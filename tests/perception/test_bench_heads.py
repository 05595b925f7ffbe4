"""``mvfm bench heads --quick`` runs end to end and reports every component (no timing assertions)."""

from __future__ import annotations

import json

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
    for row in result["rows"]:
        assert (row["backbone"], row["size_px"], row["batch"], row["repeats"]) == ("resnet18", 64, 1, 2)
        assert row["median_ms"] > 0 and row["per_frame_ms"] == row["median_ms"]
    assert result["paper_table_I_s_per_step"]["MVFM (paper)"] == 0.49
    assert result["target"]["met"] is None  # the target configuration was not run
    assert "SAVN 0.81 s" in out and "< 150 ms/frame" in out and "stack" in out


def test_bench_heads_bf16_folds_batchnorm_and_reports_the_error_against_fp32(tmp_path):
    assert main(["bench", "heads", "--quick", "--threads", "1", "--precision", "bf16", "--no-forward",
                 "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "heads.json").read_text())
    assert result["precision"] == "bf16" and result["batchnorm_folded"]
    rows = {r["component"]: r for r in result["rows"]}
    assert rows["stack"]["batchnorms_folded"] > 20
    for name in ("backbone", "seg/embed", "dep/embed", "det/embed", "stack"):
        assert 0 < rows[name]["rel_error_vs_fp32"] < 0.05, (name, rows[name]["rel_error_vs_fp32"])
