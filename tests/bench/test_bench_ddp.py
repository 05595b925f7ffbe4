"""``mvfm bench ddp``: 1 against 2 rl fit processes on the toy env, counts read from the runs' outputs (no timing
asserts), and the settings and CSV reading it is built on."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import pytest

from mvfm.bench.ddp import _settings, read_run
from mvfm.cli import main
from tests.rl.conftest import TINY, TOY_ENV

REPO = Path(__file__).resolve().parents[2]


def _args(**kw) -> argparse.Namespace:
    base = {"processes": "1,2", "per_rank_envs": "split", "total_envs": 4, "warmup": 1, "updates": 2, "repeats": 1}
    return argparse.Namespace(**{**base, **kw})


def test_settings_keep_the_total_or_the_per_rank_envs():
    assert _settings(_args()) == [(1, "split", 4), (2, "split", 2)]
    assert _settings(_args(processes="4,2", per_rank_envs="split,same")) == [
        (1, "split", 4), (2, "split", 2), (4, "split", 1), (2, "same", 4), (4, "same", 4)]
    with pytest.raises(ValueError, match="--total-envs 3 does not split over 2 processes.*--per-rank-envs same"):
        _settings(_args(total_envs=3))
    assert _settings(_args(total_envs=3, per_rank_envs="same")) == [(1, "split", 3), (2, "same", 3)]
    with pytest.raises(ValueError, match="--per-rank-envs must be split, same"):
        _settings(_args(per_rank_envs="half"))


def test_read_run_times_the_updates_after_the_warmup(tmp_path):
    (tmp_path / "csv").mkdir()
    lines = ["step,train/env_steps,train/update_s,train/loss"]
    lines += [f"{u},{16 * (u + 1)},{'' if u == 0 else 0.5 * u},1.0" for u in range(5)]  # update 1 has no update_s
    (tmp_path / "csv" / "metrics.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "ranks").mkdir()
    for r in (0, 1):
        (tmp_path / "ranks" / f"rank-{r}.json").write_text(json.dumps({"env_steps": 40}))
    run = read_run(tmp_path, warmup=2, updates=3)
    assert run["timed_env_steps"] == 48  # updates 3..5: 80 - 32
    assert run["timed_s"] == pytest.approx(1.0 + 1.5 + 2.0) and run["update_s"] == pytest.approx(1.5)
    assert run["env_steps_per_s"] == pytest.approx(48 / 4.5) and run["rank_env_steps"] == [40, 40]
    with pytest.raises(RuntimeError, match="has 5 update rows, expected 6; the run stopped early"):
        read_run(tmp_path, warmup=2, updates=4)


def test_bench_ddp_rejects_a_total_that_does_not_split(tmp_path, capsys):
    assert main(["bench", "ddp", "--config", "none", "--env", TOY_ENV, "--total-envs", "3", "--out",
                 str(tmp_path)]) == 1
    assert "--total-envs 3 does not split over 2 processes" in capsys.readouterr().err
    assert not (tmp_path / "ddp.json").exists()


@pytest.mark.slow
def test_bench_ddp_one_against_two_processes(tmp_path, monkeypatch):
    # the toy env's ranks import it from tests/: the children get the repository on their path
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]))
    overrides = [o for o in TINY if not o.startswith(("env.name=", "rl.num_envs="))]
    rc = main(["bench", "ddp", "--config", "none", "--env", TOY_ENV, "--processes", "2", "--total-envs", "2",
               "--warmup", "1", "--updates", "2", "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path),
               *overrides, "rl.vector_env=sync"])
    assert rc == 0
    result = json.loads((tmp_path / "ddp.json").read_text())
    assert result["benchmark"] == "ddp" and result["rollout_steps"] == 8 and result["timed_updates"] == 2
    assert result["cpu_model"] and set(result["cpu_share"]) == {"busy_fraction", "idle_fraction", "steal_fraction"}
    rows = result["rows"]
    assert [(r["processes"], r["num_envs_per_rank"], r["total_envs"]) for r in rows] == [(1, 2, 2), (2, 1, 2)]
    for row in rows:
        (one,) = row["repeats"]
        assert one["timed_env_steps"] == 2 * 8 * 2  # timed updates x rollout steps x envs of the run
        assert one["env_steps"] == 3 * 8 * 2 and one["updates"] == 3 and one["world_size"] == row["processes"]
        assert row["env_steps_per_update"] == 8 * 2
        assert row["env_steps_per_s"] == pytest.approx(one["timed_env_steps"] / one["timed_s"])
        assert row["update_s"] > 0
    assert rows[0]["repeats"][0]["rank_env_steps"] == [] and rows[1]["repeats"][0]["rank_env_steps"] == [24, 24]
    assert rows[0]["ratio_vs_1"] == 1.0
    assert rows[1]["ratio_vs_1"] == pytest.approx(rows[1]["env_steps_per_s"] / rows[0]["env_steps_per_s"])
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["p1-split-e2-r0", "p2-split-e1-r0"]
