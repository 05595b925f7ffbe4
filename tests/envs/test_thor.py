"""thor: the live AI2-THOR adapter driven through a stand-in Controller replaying ai2thor-5-shaped events."""

from __future__ import annotations

import math
import sys
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mvfm.envs
from mvfm.envs.contract import ACTIONS
from mvfm.envs.thor.env import ThorEnv, ThorUnavailableError
from tests.envs.fake_thor import SCENE, FakeController, event_metadata, frame_for

A = {name: i for i, name in enumerate(ACTIONS)}


def make(**kw):
    kw.setdefault("scenes", [SCENE])
    kw.setdefault("frame_size_px", 24)
    kw.setdefault("targets", ["Fridge"])
    return ThorEnv(controller_factory=FakeController, headless=True, **kw)


def test_missing_ai2thor_names_the_extra_and_local_build(monkeypatch):
    monkeypatch.setitem(sys.modules, "ai2thor", None)
    monkeypatch.setitem(sys.modules, "ai2thor.controller", None)
    with pytest.raises(ThorUnavailableError, match=r"pip install mvfm\[thor\].*local_executable_path"):
        mvfm.envs.make("thor", scenes=[SCENE])
    with pytest.raises(ThorUnavailableError, match=r"local_executable_path /nowhere/thor is not a file"):
        mvfm.envs.make("thor", scenes=[SCENE], local_executable_path="/nowhere/thor")


def test_failing_unity_start_is_wrapped_with_the_hint():
    def broken(**kwargs):
        raise OSError("could not download thor-Linux64")

    with pytest.raises(ThorUnavailableError, match=r"AI2-THOR failed to start.*could not download.*local build"):
        ThorEnv(scenes=[SCENE], controller_factory=broken)


def test_controller_is_configured_as_the_paper_needs():
    env = make(frame_size_px=32, fov_deg=79.0)
    kw = env.controller.init_kwargs
    assert kw["gridSize"] == 0.25 and kw["rotateStepDegrees"] == 45
    assert kw["renderDepthImage"] is True and kw["renderInstanceSegmentation"] is True
    assert kw["width"] == kw["height"] == 32 and kw["fieldOfView"] == 79.0
    assert kw["platform"] in ("CloudRendering",) or kw["platform"].__name__ == "CloudRendering"
    assert "platform" not in ThorEnv(scenes=[SCENE], controller_factory=FakeController, headless=False).controller.init_kwargs


def test_actions_map_one_to_one_and_done_stays_in_python():
    env = make()
    env.reset(options={"state_key": "0.00|0.00|0|0"})
    calls = env.controller.calls
    n = len(calls)
    env.step(A["RotateRight"])
    env.step(A["MoveAhead"])  # diagonal: one grid step along both axes
    env.step(A["LookDown"])
    _, _, _, _, info = env.step(A["LookDown"])  # beyond horizon 30: refused without a call
    assert not info["last_action_success"]
    sent = calls[n:]
    assert [c["action"] for c in sent] == ["RotateRight", "MoveAhead", "LookDown"]
    assert sent[0]["degrees"] == 45 and sent[2]["degrees"] == 30
    assert sent[1]["moveMagnitude"] == pytest.approx(0.25 * math.sqrt(2))
    assert info["savn_state"] == "0.25|0.25|45|30" and info["path_length_m"] == pytest.approx(0.25 * math.sqrt(2))
    env.step(A["Done"])
    assert len(calls) == n + 3


def test_blocked_move_reports_failure_and_keeps_pose():
    env = make()
    env.reset(options={"state_key": "0.50|0.00|0|0"})  # (0.50, 0.25) is the table
    _, _, _, _, info = env.step(A["MoveAhead"])
    assert not info["last_action_success"] and info["savn_state"] == "0.50|0.00|0|0" and info["path_length_m"] == 0


def test_observations_come_from_the_event():
    env = make(modalities=("depth", "semantic", "instance", "boxes"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    obs, info = env.reset(options={"state_key": "0.75|0.50|0|0"})  # fridge ahead-right, 0.78 m
    event = env.controller.last_event
    np.testing.assert_array_equal(obs["rgb"], frame_for(0.75, 0.5, 0, 0, 24))
    np.testing.assert_array_equal(obs["depth"], event.depth_frame)
    fridge = env.class_names.index("Fridge")
    ids = {oid: env._current.instance_ids[oid] for oid in event.instance_masks}
    for oid, mask in event.instance_masks.items():
        assert np.all(obs["instance"][mask] == ids[oid])
    assert obs["semantic"][event.instance_masks["Fridge|+01.10|+00.90|+01.20"]].tolist().count(fridge) > 0
    # boxes equal instance_detections2D, with exclusive upper bounds
    for row in range(int((obs["box_instances"] >= 0).sum())):
        oid = next(o for o, i in ids.items() if i == obs["box_instances"][row])
        x0, y0, x1, y1 = event.instance_detections2D[oid]
        np.testing.assert_array_equal(obs["boxes"][row], [x0, y0, x1 + 1, y1 + 1])
    assert int(obs["target"]) == fridge and info["state_key"] == f"{SCENE}/0.75|0.50|0|0"


def test_success_paper_and_savn_from_metadata_objects():
    far = next(o for o in event_metadata(0.25, 0.5, 45, 0, 24)["objects"] if o["objectType"] == "Fridge")
    near = next(o for o in event_metadata(0.75, 0.5, 0, 0, 24)["objects"] if o["objectType"] == "Fridge")
    assert far["visible"] and 1.0 < far["distance"] < 1.5 and near["visible"] and near["distance"] < 1.0
    for mode, expected_far in (("paper", False), ("savn", True)):
        env = make(success_mode=mode)
        for key, expected in (("0.25|0.50|45|0", expected_far), ("0.75|0.50|0|0", True), ("0.75|0.50|180|0", False)):
            env.reset(options={"state_key": key})
            _, reward, terminated, _, info = env.step(A["Done"])
            assert terminated and info["success"] is expected, (mode, key)
            assert reward == pytest.approx(4.0 if expected else -0.005)


def test_oracle_reaches_the_target_with_spl_as_ai2thor_metrics():
    env = make(success_mode="paper")
    _, info = env.reset(options={"state_key": "0.00|0.00|180|0"})
    optimal = info["optimal_path_length_m"]
    positions = [env.controller.last_event.metadata["agent"]["position"]]
    for _ in range(40):
        _, _, terminated, _, info = env.step(env.oracle_action())
        positions.append(env.controller.last_event.metadata["agent"]["position"])
        if terminated:
            break
    assert info["success"]
    # the reference: ai2thor.util.metrics.compute_single_spl = S * l / max(p, l), p the 3D polyline length
    walked = sum(math.dist([a[k] for k in "xyz"], [b[k] for k in "xyz"]) for a, b in zip(positions, positions[1:]))
    assert info["path_length_m"] == pytest.approx(walked)
    assert info["spl"] == pytest.approx(optimal / max(walked, optimal))
    assert info["spl"] < 1.0 or walked == pytest.approx(optimal)


def test_registry_make_with_stand_in_and_bad_scene():
    env = mvfm.envs.make("thor", scenes=[SCENE], frame_size_px=16, controller_factory=FakeController, targets=["Mug"])
    obs, info = env.reset(seed=3)
    assert info["target_name"] == "Mug" and obs["rgb"].shape == (16, 16, 3)
    with pytest.raises(ValueError, match=r"'Kitchen9' is not an iTHOR floor plan"):
        ThorEnv(scenes=["Kitchen9"], controller_factory=FakeController)


def test_export_thor_reads_back_with_savn_offline(tmp_path):
    import json

    from mvfm.envs.savn.env import SavnOfflineEnv
    from mvfm.envs.thor.export import export_floor_plans

    (folder,) = export_floor_plans([SCENE], tmp_path, frame_size_px=24, controller_factory=FakeController)
    assert folder.name == "FloorPlan1_physics"
    visible = json.loads((folder / "visible_object_map.json").read_text())
    expected = {o["objectId"] for x, z in [(0.75, 0.5)] for o in event_metadata(x, z, 0, 0, 24)["objects"] if o["visible"]}
    assert all("0.75|0.50|0|0" in visible[oid] for oid in expected)
    reader = SavnOfflineEnv(str(tmp_path), modalities=("depth", "instance"), targets=["Fridge"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(reader, skip_render_check=True)
    live = make(modalities=("depth", "instance"))
    for key in ("0.75|0.50|0|0", "0.00|0.00|90|30", "0.25|0.50|45|0"):
        obs, info = reader.reset(options={"state_key": key, "target": "Fridge"})
        live_obs, _ = live.reset(options={"state_key": key})
        np.testing.assert_array_equal(obs["rgb"], live_obs["rgb"])
        np.testing.assert_array_equal(obs["depth"], live_obs["depth"])
        np.testing.assert_array_equal(obs["instance"], live_obs["instance"])
    # Done succeeds offline exactly where AI2-THOR reported the fridge visible and within 1 m
    for key, success in (("0.75|0.50|0|0", True), ("0.25|0.50|45|0", False)):
        reader.reset(options={"state_key": key, "target": "Fridge"})
        assert reader.step(A["Done"])[4]["success"] is success


def test_cli_export_thor_without_ai2thor_fails_clearly(tmp_path, monkeypatch, capsys):
    from mvfm.cli import main

    monkeypatch.setitem(sys.modules, "ai2thor", None)
    monkeypatch.setitem(sys.modules, "ai2thor.controller", None)
    assert main(["data", "export-thor", "FloorPlan1", "--out", str(tmp_path)]) == 1
    assert "pip install mvfm[thor]" in capsys.readouterr().err


def test_splits_and_procroom_vocabulary():
    from mvfm.envs.procroom.catalog import CLASS_ID, CLASS_NAMES
    from mvfm.envs.thor.env import floor_plans

    assert floor_plans("paper_test", ["bedroom"]) == [f"FloorPlan{n}" for n in range(327, 331)]
    assert floor_plans("train", ["kitchen"])[-1] == "FloorPlan20" and len(floor_plans("test", ["bathroom"])) == 10
    env = make(class_vocabulary="procroom", targets=["fridge"], modalities=("semantic",))
    obs, info = env.reset(options={"state_key": "0.75|0.50|0|0"})
    assert env.class_names == CLASS_NAMES and int(obs["target"]) == CLASS_ID["fridge"]
    mask = env.controller.last_event.instance_masks["Fridge|+01.10|+00.90|+01.20"]
    assert np.all(obs["semantic"][mask] == CLASS_ID["fridge"])
    assert np.all(obs["semantic"][~mask & (obs["semantic"] > 0)] == CLASS_ID["floor"])  # "Floor" -> floor
    assert env.step(A["Done"])[4]["success"]
