"""SR (Eq. 3), SPL (Eq. 4), confidence intervals and grouping on hand-made episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mvfm.evaluation.metrics import (
    EpisodeResult,
    evaluate_results,
    mean_interval,
    spl_term,
    summarize,
    wilson_interval,
)


def ep(success, l_m, p_m, optimal_steps=6, steps=10, scene="kitchen_27", room="kitchen", ms=0.0, i=0):
    return EpisodeResult(i, scene, room, "fridge", success, l_m, p_m, optimal_steps, steps, inference_time_ms=ms)


def test_spl_equals_the_formula_on_hand_made_episodes():
    eps = [ep(True, 2.0, 4.0), ep(True, 1.5, 1.5), ep(False, 3.0, 1.0), ep(True, 1.0, 2.5)]
    expected = (2.0 / 4.0 + 1.0 + 0.0 + 1.0 / 2.5) / 4
    s = summarize(eps)
    assert s.spl == pytest.approx(expected)
    assert s.success_rate == pytest.approx(3 / 4)
    assert s.mean_episode_length_steps == pytest.approx(10)


def test_optimal_paths_score_one_and_failures_zero():
    assert spl_term(True, 2.25, 2.25) == 1.0
    assert summarize([ep(True, x, x) for x in (0.5, 1.0, 3.75)]).spl == 1.0
    assert spl_term(False, 1.0, 1.0) == 0.0
    assert spl_term(False, 1.0, 0.0) == 0.0
    s = summarize([ep(False, 1.0, 0.25), ep(False, 2.0, 9.0)])
    assert s.spl == 0.0 and s.success_rate == 0.0


def test_path_shorter_than_optimal_is_capped_by_max():
    # p < l cannot happen in a correct env; SPL must not exceed 1 if one reports it.
    assert spl_term(True, 2.0, 1.0) == 1.0
    # Starting on a success state: l = p = 0, success counts fully.
    assert spl_term(True, 0.0, 0.0) == 1.0


@pytest.mark.parametrize("l_m, p_m", [(-1.0, 1.0), (1.0, -0.5), (math.nan, 1.0), (1.0, math.inf)])
def test_bad_lengths_raise_naming_the_field(l_m, p_m):
    with pytest.raises(ValueError, match="path_length_m"):
        spl_term(True, l_m, p_m)


def test_wilson_interval_contains_the_rate_and_shrinks_with_n():
    widths = []
    for n in (10, 100, 1000):
        k = int(0.3 * n)
        lo, hi = wilson_interval(k, n)
        assert lo <= k / n <= hi
        widths.append(hi - lo)
    assert widths[0] > widths[1] > widths[2]
    assert widths[1] / widths[2] == pytest.approx(math.sqrt(10), rel=0.1)
    lo, hi = wilson_interval(50, 50)
    assert hi == 1.0 and 0.9 < lo < 1.0  # not degenerate at SR = 1
    # Known value: 30/100 -> [0.2189, 0.3958] (Wilson 1927).
    assert wilson_interval(30, 100) == pytest.approx((0.2189, 0.3958), abs=1e-4)


def test_mean_interval_matches_student_t_and_shrinks():
    rng = np.random.default_rng(0)
    values = list(rng.uniform(0, 1, 20))
    lo, hi = mean_interval(values, 0.0, 1.0)
    m, s = np.mean(values), np.std(values, ddof=1)
    assert lo == pytest.approx(m - 2.093024 * s / math.sqrt(20), rel=1e-5)
    assert hi == pytest.approx(m + 2.093024 * s / math.sqrt(20), rel=1e-5)
    big = list(rng.uniform(0, 1, 2000))
    lo2, hi2 = mean_interval(big, 0.0, 1.0)
    assert lo2 <= np.mean(big) <= hi2 and (hi2 - lo2) < (hi - lo) / 5


def test_spl_interval_contains_spl_and_shrinks():
    rng = np.random.default_rng(1)

    def random_eps(n):
        return [ep(bool(rng.random() < 0.4), 1.0, float(rng.uniform(1.0, 4.0))) for _ in range(n)]

    small, large = summarize(random_eps(30)), summarize(random_eps(3000))
    for s in (small, large):
        assert s.spl_ci95[0] <= s.spl <= s.spl_ci95[1]
        assert s.success_rate_ci95[0] <= s.success_rate <= s.success_rate_ci95[1]
    assert large.spl_ci95[1] - large.spl_ci95[0] < small.spl_ci95[1] - small.spl_ci95[0]


def test_per_room_type_grouping_and_min_steps_filter():
    eps = [
        ep(True, 1.0, 1.0, optimal_steps=3, scene="kitchen_27", room="kitchen"),
        ep(False, 2.0, 3.0, optimal_steps=7, scene="kitchen_28", room="kitchen"),
        ep(True, 2.0, 4.0, optimal_steps=5, scene="bedroom_27", room="bedroom"),
        ep(True, 1.0, 1.0, optimal_steps=4, scene="bedroom_29", room="bedroom"),
        ep(False, 1.0, 1.0, optimal_steps=12, scene="bathroom_30", room="bathroom"),
    ]
    ev = evaluate_results(eps)
    assert list(ev.per_room_type) == ["kitchen", "bedroom", "bathroom"]
    assert ev.per_room_type["kitchen"].success_rate == 0.5
    assert ev.per_room_type["bedroom"].spl == pytest.approx((0.5 + 1.0) / 2)
    assert ev.per_room_type["bathroom"].num_episodes == 1
    # L >= 5: episodes 2, 3 and 5 only.
    assert ev.at_least_min_steps.num_episodes == 3
    assert ev.at_least_min_steps.success_rate == pytest.approx(1 / 3)
    assert ev.at_least_min_steps.spl == pytest.approx(0.5 / 3)
    assert ev.per_room_type_at_least_min_steps["bedroom"].num_episodes == 1
    assert evaluate_results(eps, min_optimal_steps=10).at_least_min_steps.num_episodes == 1


def test_inference_time_is_per_step_and_flat_metrics_are_named():
    eps = [ep(True, 1.0, 1.0, steps=10, ms=30.0), ep(False, 1.0, 1.0, steps=30, ms=10.0)]
    ev = evaluate_results(eps)
    assert ev.inference_time_ms_per_step == pytest.approx(40.0 / 40)
    flat = ev.flat_metrics()
    assert flat["success_rate"] == 0.5 and flat["ge5_success_rate"] == 0.5
    assert flat["kitchen_spl"] == 0.5 and flat["mean_episode_length_steps"] == 20.0
    assert flat["inference_time_ms_per_step"] == pytest.approx(1.0)


def test_empty_set_gives_nan_not_an_error():
    s = summarize([])
    assert s.num_episodes == 0 and math.isnan(s.success_rate) and math.isnan(s.spl)


def test_an_episode_result_is_a_view_of_the_task_s_episode_record():
    """The evaluation produces the task layer's EpisodeStats and reports it with the episode's identity, in the eval
    JSON's fields: success needs an accepted Done, SPL is the task's term (SAVN's in actions), NaN where undefined."""
    from mvfm.envs.task import EpisodeStats

    info = {"success": True, "spl": 0.25, "spl_defined": True, "path_length_m": 4.0, "optimal_path_length_m": 2.0,
            "optimal_steps": 6, "scene_id": "kitchen_27"}
    stats = EpisodeStats.from_final_info(info, length=12, episode_return=3.9, terminated=True, inner_steps=4)
    assert stats == EpisodeStats(True, 12, 3.9, 0.25, 4.0)
    cut = EpisodeStats.from_final_info(info, length=40, episode_return=-0.2, terminated=False)
    assert not cut.success and cut.spl == 0.0 and math.isnan(cut.inner_steps)
    undefined = EpisodeStats.from_final_info({**info, "spl_defined": False}, length=3, episode_return=0.0,
                                             terminated=True)
    assert math.isnan(undefined.spl)
    result = EpisodeResult.from_stats(stats, episode_index=7, scene_id="kitchen_27", room_type="kitchen",
                                      target_name="fridge", optimal_path_length_m=2.0, path_length_m=4.0,
                                      optimal_steps=6, inference_time_ms=1.5, ended_by="done", final_min_steps=0)
    assert result.stats() == stats
    assert result.spl == 0.25  # the task's (step-based) term, not l/p = 0.5 from the lengths
    assert result.to_dict() == {
        "episode_index": 7, "scene_id": "kitchen_27", "room_type": "kitchen", "target_name": "fridge",
        "success": True, "optimal_path_length_m": 2.0, "path_length_m": 4.0, "optimal_steps": 6, "steps": 12,
        "reward": 3.9, "inference_time_ms": 1.5, "spl_defined": True, "inner_steps": 4, "ended_by": "done",
        "final_min_steps": 0, "spl": 0.25}
