"""The navigation task layer (mvfm/envs/task.py): reward, Done, truncation, SPL and the info record, by hand."""

from __future__ import annotations

import dataclasses

import pytest

from mvfm.envs.contract import INFO_KEYS as CONTRACT_INFO_KEYS
from mvfm.envs.task import (
    EVALUATED_INFO_KEYS,
    INFO_KEYS,
    STEP_PENALTY,
    SUCCESS_REWARD,
    NavigationInfo,
    NavigationTask,
    spl_term,
)
from mvfm.evaluation import metrics

POSE = {"x_m": 0.0, "z_m": 0.0, "rotation_deg": 0, "horizon_deg": 0}


def _info(measures, **kw):
    args = dict(pose=POSE, last_action="MoveAhead", last_action_success=True, geodesic_distance_m=0.5,
                min_steps=2, target_name="mug", scene_id="kitchen_01", state_key="k:1")
    args.update(kw)
    return measures.info(**args)


def test_defaults_are_the_papers():
    task = NavigationTask()
    assert (STEP_PENALTY, SUCCESS_REWARD, task.max_steps) == (-0.005, 4.0, 5000)
    assert task.reward(False) == -0.005 and task.reward(True) == 4.0  # +4 on success, not 3.995


def test_successful_episode_rewards_and_spl_in_metres():
    m = NavigationTask().start(optimal_path_length_m=0.5, optimal_steps=2)
    rewards = [m.step(done=False, moved_m=0.25)[0], m.step(done=False, moved_m=0.0)[0],
               m.step(done=False, moved_m=0.5)[0]]
    assert rewards == [-0.005] * 3 and not m.over and m.spl == 0.0
    reward, terminated, truncated = m.step(done=True, success=True)
    assert (reward, terminated, truncated) == (4.0, True, False)
    assert m.steps == 4 and m.path_length_m == 0.75
    assert m.spl == pytest.approx(0.5 / 0.75)  # l / max(p, l) = 2/3
    assert sum(rewards) + reward == pytest.approx(3.985)
    with pytest.raises(RuntimeError, match="reset"):
        m.step(done=False)


def test_failed_done_and_truncation():
    m = NavigationTask().start(1.0, 4)
    assert m.step(done=True, success=False) == (-0.005, True, False) and not m.success and m.spl == 0.0
    m = NavigationTask(max_steps=2).start(1.0, 4)
    assert m.step(done=False, success=True) == (-0.005, False, False)  # success counts only at Done
    assert m.step(done=False) == (-0.005, False, True) and m.over and m.spl == 0.0


def test_spl_in_steps_is_savns_compute_spl():
    # SAVN: len(shortest path in nodes) / actions taken (Done included); optimal 3 moves -> 4 nodes
    m = NavigationTask(spl_unit="steps").start(0.75, 3)
    for _ in range(5):
        m.step(done=False, moved_m=0.25)
    m.step(done=True, success=True)
    assert m.steps == 6 and m.spl == pytest.approx(4 / 6)


def test_shaping_adds_scaled_geodesic_decrease_and_not_on_success():
    task = NavigationTask(reward_shaping_scale=2.0)
    assert task.reward(False, geodesic_decrease_m=0.25) == pytest.approx(-0.005 + 0.5)
    assert task.reward(False, geodesic_decrease_m=-0.25) == pytest.approx(-0.005 - 0.5)
    assert task.reward(True, geodesic_decrease_m=0.25) == 4.0


def test_invalid_task_options_raise():
    with pytest.raises(ValueError, match="max_steps"):
        NavigationTask(max_steps=0)
    with pytest.raises(ValueError, match="spl_unit"):
        NavigationTask(spl_unit="feet")


def test_one_spl_implementation():
    assert metrics.spl_term is spl_term
    assert spl_term(True, 2.0, 4.0) == 0.5 and spl_term(False, 2.0, 2.0) == 0.0 and spl_term(True, 0.0, 0.0) == 1.0
    with pytest.raises(ValueError, match="path_length_m"):
        spl_term(True, 1.0, float("inf"))


def test_info_record_has_every_key_and_extras():
    m = NavigationTask().start(0.5, 2)
    m.step(done=False, moved_m=0.5)
    m.step(done=True, success=True)
    record = _info(m, frame_table="/t.npy", frame_index=7)
    info = record.to_dict(arrangement_seed=3)
    assert tuple(k for k in info if k != "arrangement_seed") == INFO_KEYS
    assert INFO_KEYS == CONTRACT_INFO_KEYS and set(EVALUATED_INFO_KEYS) <= set(INFO_KEYS)
    assert {"state_key", "frame_table", "frame_index", "spl", "min_steps"} <= set(INFO_KEYS)
    assert info["success"] and info["spl"] == 1.0 and info["steps"] == 2 and info["path_length_m"] == 0.5
    assert info["frame_table"] == "/t.npy" and info["frame_index"] == 7 and info["arrangement_seed"] == 3
    assert info["pose"] is not record.pose
    with pytest.raises(ValueError, match="overwrite"):
        record.to_dict(spl=0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        record.success = False  # type: ignore[misc]
    assert NavigationInfo.__dataclass_fields__["spl_defined"].default is True
