"""How episodes end (``ended_by``, ``final_min_steps`` and the report's ``outcomes``): a success, a Done that fails
near the target or far from it, or the step limit, each as the env says."""

from __future__ import annotations

import json
import math

import pytest

from mvfm.envs.contract import DONE
from mvfm.evaluation.agents import OracleAgent
from mvfm.evaluation.metrics import NEAR_MISS_STEPS, EpisodeResult, evaluate_results, outcomes
from tests.evaluation.test_eval_journal import _eval
from tests.evaluation.test_eval_procroom import needs_episode_files


class StopsShort(OracleAgent):
    """The oracle, but it says Done as soon as it is ``k`` or fewer actions from a success state."""

    def __init__(self, env, k: int) -> None:
        super().__init__(env)
        self.k = k
        self.start_min_steps: list[int] = []

    def reset(self, obs, info) -> None:
        self.start_min_steps.append(int(info["min_steps"]))

    def act(self, obs, info) -> int:
        return DONE if info["min_steps"] <= self.k else super().act(obs, info)


@needs_episode_files
@pytest.mark.parametrize("k", [1, NEAR_MISS_STEPS + 1])
def test_a_done_short_of_the_target_is_a_failed_done_at_the_envs_distance_and_a_near_miss_within_the_limit(k):
    from mvfm.evaluation.episodes import evaluation_episodes
    from mvfm.evaluation.runner import make_eval_env, run_evaluation

    episodes = evaluation_episodes("procroom", "test", 8)
    env = make_eval_env("procroom", split="test", max_steps=5000, frame_size_px=64, modalities=None)
    try:
        agent = StopsShort(env, k)
        ev = run_evaluation(env, agent, episodes, max_steps=200)
    finally:
        env.close()
    starts = agent.start_min_steps
    assert len(starts) == 8 and min(starts) >= 1 and max(starts) > k  # no start is a success state
    finals = [min(k, s) for s in starts]  # stopped at once, or where the oracle's path passes k actions from it
    assert [r.final_min_steps for r in ev.episodes] == finals
    assert all(r.ended_by == "done" and not r.success for r in ev.episodes)
    o = ev.outcomes
    assert (o.success, o.done_failed, o.step_limit, o.unrecorded) == (0.0, 1.0, 0.0, 0.0)
    assert o.done_near_miss == sum(f <= NEAR_MISS_STEPS for f in finals) / 8
    assert (o.done_near_miss == 1.0) == (k <= NEAR_MISS_STEPS)
    assert o.done_failed_median_min_steps == k


@needs_episode_files
def test_the_oracle_succeeds_at_zero_actions_and_a_step_limit_is_recorded_with_the_distance_left(tmp_path):
    from tests.evaluation.test_eval_cli import run_cli

    whole, cut = tmp_path / "whole.json", tmp_path / "cut.json"
    for out, limit in ((whole, "200"), (cut, "6")):
        assert run_cli(["rl", "eval", "--agent", "oracle", "--episodes", "8", "--max-steps", limit, "--out",
                        str(out), "--tracking-uri", "none", "--quiet"]) == 0
    full = json.loads(whole.read_text())
    assert all((e["ended_by"], e["final_min_steps"], e["success"]) == ("done", 0, True) for e in full["episodes"])
    assert full["outcomes"]["success"] == 1.0 and full["outcomes"]["done_failed"] == 0.0
    assert full["outcomes"]["done_failed_median_min_steps"] is None  # no failed Done: NaN, written as null

    report = json.loads(cut.read_text())
    short = [e for e in report["episodes"] if e["optimal_steps"] + 1 > 6]
    assert 0 < len(short) < 8  # a mixed record
    for e in report["episodes"]:
        if e in short:  # cut on its way: the actions it still needed (a metres-shortest path, so at least 1)
            assert (e["ended_by"], e["success"], e["steps"]) == ("step_limit", False, 6)
            assert 1 <= e["final_min_steps"] <= e["optimal_steps"] + 1 - 6
        else:
            assert (e["ended_by"], e["final_min_steps"], e["success"]) == ("done", 0, True)
    o = report["outcomes"]
    assert o["step_limit"] == pytest.approx(len(short) / 8) and o["success"] == pytest.approx(1 - len(short) / 8)
    assert o["done_failed"] == 0.0 and o["num_episodes"] == 8


def test_an_env_without_min_steps_gives_an_unknown_distance_and_the_printed_line_adds_up(
        tmp_path, fake_env_name, capsys):
    from tests.evaluation.test_eval_cli import run_cli

    out = tmp_path / "r.json"
    assert run_cli(["rl", "eval", "--agent", "random", "--seed", "3", "--env", fake_env_name, "--max-steps", "5",
                    "--out", str(out), "--tracking-uri", "none"]) == 0
    report = json.loads(out.read_text())
    ends = [e["ended_by"] for e in report["episodes"]]
    assert set(ends) == {"done", "step_limit"}  # the generator stops some early, the limit cuts the others
    assert all(e["final_min_steps"] == -1 for e in report["episodes"])  # the grid env has no min_steps
    o = report["outcomes"]
    assert o["done_near_miss"] == 0.0 and o["done_failed_median_min_steps"] is None
    assert o["step_limit"] == pytest.approx(ends.count("step_limit") / 12)
    assert o["success"] + o["done_failed"] + o["step_limit"] == pytest.approx(1.0)
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("ended:"))
    assert f"step limit {100 * o['step_limit']:.1f}%" in line and "median" not in line


def _result(i: int, success: bool, ended_by: str, min_steps: int) -> EpisodeResult:
    return EpisodeResult(i, "kitchen_27", "kitchen", "fridge", success, 2.0, 3.0, 8, 9, ended_by=ended_by,
                         final_min_steps=min_steps)


def test_outcomes_are_fractions_of_every_episode_and_the_median_is_over_failed_dones_with_a_distance():
    results = [_result(0, True, "done", 0), _result(1, False, "done", 2), _result(2, False, "done", 7),
               _result(3, False, "done", -1), _result(4, False, "step_limit", 5), _result(5, False, "", -1),
               _result(6, False, "done", 1), _result(7, False, "done", 12)]
    o = outcomes(results)
    assert (o.num_episodes, o.success, o.done_failed, o.done_near_miss, o.step_limit, o.unrecorded) == (
        8, 1 / 8, 5 / 8, 2 / 8, 1 / 8, 1 / 8)
    assert o.done_failed_median_min_steps == 4.5  # of 2, 7, 1, 12
    flat = evaluate_results(results).flat_metrics()
    assert flat["outcome_done_near_miss"] == 2 / 8 and flat["outcome_unrecorded"] == 1 / 8
    empty = outcomes([])
    assert empty.num_episodes == 0 and math.isnan(empty.success) and math.isnan(empty.done_failed_median_min_steps)


def test_a_journal_line_of_an_earlier_mvfm_is_read_as_unrecorded_and_a_bad_ending_is_one_error(
        tmp_path, fake_env_name, monkeypatch):
    from mvfm.evaluation.journal import journal_path
    from tests.evaluation.test_eval_journal import Killed, _played_and_killed_after

    out = tmp_path / "r.json"
    _played_and_killed_after(monkeypatch, 4)
    with pytest.raises(Killed):
        _eval(fake_env_name, out)
    monkeypatch.undo()
    path = journal_path(out)
    lines = path.read_text().splitlines()
    record = json.loads(lines[1])
    bad = {**record, "ended_by": "timeout"}
    path.write_text("\n".join([lines[0], json.dumps(bad), *lines[2:]]) + "\n")
    with pytest.raises(ValueError, match="line 2 is not an episode record of this evaluation: its ended_by is "
                                         "'timeout', not one of done, step_limit"):
        _eval(fake_env_name, out)
    old = {k: v for k, v in record.items() if k not in ("ended_by", "final_min_steps")}
    path.write_text("\n".join([lines[0], json.dumps(old), *lines[2:]]) + "\n")
    report = _eval(fake_env_name, out)
    first = next(e for e in report["episodes"] if e["episode_index"] == record["episode_index"])
    assert (first["ended_by"], first["final_min_steps"]) == ("", -1)
    assert sum(e["ended_by"] == "" for e in report["episodes"]) == 1
    assert report["outcomes"]["unrecorded"] == pytest.approx((not record["success"]) / 12)


def test_per_target_splits_sr_spl_and_endings_by_target_class_most_frequent_first():
    def ep(i: int, target: str, success: bool, ended_by: str, min_steps: int) -> EpisodeResult:
        return EpisodeResult(i, "kitchen_27", "kitchen", target, success, 2.0, 4.0 if success else 3.0, 8, 9,
                             ended_by=ended_by, final_min_steps=min_steps)

    results = [ep(0, "mug", True, "done", 0), ep(1, "sink", True, "done", 0), ep(2, "mug", False, "done", 6),
               ep(3, "mug", False, "done", 1), ep(4, "bowl", False, "step_limit", 3), ep(5, "sink", False, "done", 2)]
    ev = evaluate_results(results)
    assert list(ev.per_target) == ["mug", "sink", "bowl"]  # 3, 2 (before bowl's 1) episodes
    mug, sink, bowl = ev.per_target.values()
    assert (mug.summary.num_episodes, mug.summary.success_rate, mug.summary.spl) == (3, 1 / 3, pytest.approx(0.5 / 3))
    assert (mug.outcomes.done_failed, mug.outcomes.done_near_miss, mug.outcomes.done_failed_median_min_steps) == (
        2 / 3, 1 / 3, 3.5)
    assert (sink.summary.success_rate, sink.outcomes.done_near_miss) == (0.5, 0.5)
    assert (bowl.summary.success_rate, bowl.outcomes.step_limit, bowl.outcomes.done_failed) == (0.0, 1.0, 0.0)
    d = ev.to_dict(with_episodes=False)["per_target"]
    assert d["mug"]["num_episodes"] == 3 and d["mug"]["outcomes"]["done_failed"] == pytest.approx(2 / 3)
    assert d["sink"]["success_rate_ci95"] == list(sink.summary.success_rate_ci95)


@needs_episode_files
def test_rl_eval_per_target_prints_each_class_of_the_reports_per_target(tmp_path, capsys):
    from tests.evaluation.test_eval_cli import run_cli

    out = tmp_path / "r.json"
    assert run_cli(["rl", "eval", "--agent", "random", "--seed", "1", "--episodes", "12", "--max-steps", "30",
                    "--out", str(out), "--tracking-uri", "none", "--quiet", "--per-target"]) == 0
    per_target = json.loads(out.read_text())["per_target"]
    assert len(per_target) > 1 and sum(t["num_episodes"] for t in per_target.values()) == 12
    counts = [t["num_episodes"] for t in per_target.values()]
    assert counts == sorted(counts, reverse=True)
    lines = capsys.readouterr().out.splitlines()
    head = next(i for i, x in enumerate(lines) if x.startswith("target "))
    rows = lines[head + 1:head + 1 + len(per_target)]
    for row, (name, t) in zip(rows, per_target.items()):
        assert row.startswith(name) and row[16:22].strip() == str(t["num_episodes"])
        assert f"{100 * t['outcomes']['done_failed']:.1f}" in row
