"""``mvfm bench rl`` end to end on one small room: feature tables are filled once and shared (no timing asserts)."""

from __future__ import annotations

import json

import pytest

from mvfm.cli import main


@pytest.mark.slow
def test_bench_rl_fills_one_table_and_shares_it(tmp_path):
    # the smallest train room (2528 states, bathroom_02 has 3648) and timm's small lcnet_050 trunk: the table fill
    # is most of this test, and both keep it short (docs/decisions.md)
    rc = main(["bench", "rl", "--quick", "--heads", "det,seg,dep", "--meta", "off", "--overlap", "on,off",
               "--imitation", "off,on", "--rooms", "bathroom_16", "--backbone", "lcnet_050", "--vector-env", "sync",
               "--offline-cache-dir", str(tmp_path / "cache"), "--out", str(tmp_path), "--profile"])
    assert rc == 0
    result = json.loads((tmp_path / "rl.json").read_text())
    profiled = result["rows"][0]["profile"]  # --profile: the first configuration only
    assert [p["part"] for p in profiled["parts"]] == ["wait for rollout", "loss", "backward", "optimizer step",
                                                      "publish"]
    parts = {p["part"]: p["ms_per_update"] for p in profiled["parts"]}
    assert parts["loss"] > 0 and parts["backward"] > 0 and profiled["updates"] == 2
    assert sum(parts.values()) <= 1.5 * profiled["median_ms_per_update"]  # disjoint parts of one update
    assert profiled["top_operators"] and all(op["self_ms_per_update"] >= 0 for op in profiled["top_operators"])
    assert all("profile" not in r for r in result["rows"][1:])
    assert result["backbone"] == "lcnet_050"
    rows = result["rows"]
    assert [(r["overlap"], r["imitation"]) for r in rows] == [(True, False), (True, True), (False, False),
                                                             (False, True)]
    first, second = rows[0], rows[2]
    for row in rows:
        assert row["features"] == "table" and row["table_states"] == 2528  # every state of bathroom_16
        assert row["env_steps_per_s"] > 0 and row["learner_env_steps_per_s"] > 0
        assert row["fusion_in_channels"] == 192
    assert first["table_fill_s"] > 0 and second["table_fill_s"] == 0.0  # same frozen weights: shared table
    assert all(r["table_fill_s"] == 0.0 for r in rows[1:])
    assert result["peak_rss_mb"] >= result["rss_mb"] > 0 and all(r["peak_rss_mb"] > 0 for r in rows)
    assert result["table_dir_mb"] is None and result["offline_cache_mb"] > 0  # no --feature-table-dir: in memory
