"""Export -> read round trip: a ProcRoom room written in SAVN's format reads back with the same states,
transitions, frames, success states and optimal path lengths."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mvfm.envs.savn.graph import format_state_key

ROOM = "bathroom_23"  # the smallest floor plan: 76 positions, 2432 states
MODALITIES = ("depth", "semantic", "instance")
SIZE = 32


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from mvfm.cli import main
    from mvfm.envs.procroom.env import ProcRoomEnv

    out = tmp_path_factory.mktemp("savn_export")
    assert main(["data", "export", "--format", "savn", ROOM, "--out", str(out), "--frame-size-px", str(SIZE),
                 "--modalities", ",".join(MODALITIES)]) == 0
    folder = out / "FloorPlan423"
    procroom = ProcRoomEnv(rooms=[ROOM], frame_size_px=SIZE, modalities=("rgb", *MODALITIES), fixed_arrangement=True)
    scene, graph = procroom.scene_graph(ROOM, 0)
    return out, folder, procroom, scene, graph


@pytest.fixture(scope="module")
def reader(exported):
    from mvfm.envs.savn.env import SavnOfflineEnv

    return SavnOfflineEnv(str(exported[0]), modalities=MODALITIES)


def test_cli_refuses_to_overwrite_and_names_bad_rooms(exported, capsys):
    from mvfm.cli import main

    out = exported[0]
    assert main(["data", "export", ROOM, "--out", str(out)]) == 1
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert main(["data", "export", "kitchen_99", "--out", str(out)]) == 1
    assert "unknown room 'kitchen_99'" in capsys.readouterr().err


def test_folder_is_named_and_laid_out_as_savn_expects(exported):
    from networkx.readwrite import json_graph

    out, folder, _, _, graph = exported
    assert folder.name == "FloorPlan423"  # SAVN's get_scenes names bathrooms FloorPlan4NN, without _physics
    names = {p.name for p in folder.iterdir()}
    assert {"graph.json", "grid.json", "visible_object_map.json", "images.hdf5", "mvfm_metadata.json",
            "depth.hdf5", "semantic.hdf5", "instance.hdf5"} <= names
    data = json.loads((folder / "graph.json").read_text())
    g = json_graph.node_link_graph(data, edges="links").to_directed()  # how SAVN's controller loads it
    assert g.number_of_nodes() == graph.num_states
    visible = json.loads((folder / "visible_object_map.json").read_text())
    assert all("|" in oid for oid in visible) and any(oid.startswith("Toilet|") for oid in visible)


def test_same_states_and_transitions(exported, reader):
    _, _, _, _, graph = exported
    ours = reader.scenes[0].graph
    keys = [format_state_key(*graph.pose(s)) for s in range(graph.num_states)]
    assert sorted(ours.keys) == sorted(keys)
    index = np.array([ours.index_of(k) for k in keys])
    expected = np.where(graph.next_state >= 0, index[np.maximum(graph.next_state, 0)], -1)
    np.testing.assert_array_equal(ours.transitions[index], expected)  # MoveBack included, derived by the reader
    np.testing.assert_allclose(ours.step_lengths_m[index], graph.move_length_m)


def test_same_frames(exported, reader):
    _, _, procroom, scene, graph = exported
    rng = np.random.default_rng(0)
    for s in rng.choice(graph.num_states, 25, replace=False):
        key = format_state_key(*graph.pose(int(s)))
        obs, info = reader.reset(options={"state_key": key})
        frame = procroom.render_state(scene, graph, int(s), ("rgb", *MODALITIES))
        for name in ("rgb", *MODALITIES):
            np.testing.assert_array_equal(obs[name], frame[name], err_msg=f"{name} of state {key}")
        assert info["savn_state"] == key


def test_same_success_states_and_optimal_path_lengths(exported, reader):
    _, _, procroom, scene, graph = exported
    ours = reader.scenes[0].graph
    keys = [format_state_key(*graph.pose(s)) for s in range(graph.num_states)]
    index = np.array([ours.index_of(k) for k in keys])
    rng = np.random.default_rng(1)
    checked = 0
    for target in ("sink", "soap bottle", "toilet", "toilet paper", "towel"):
        paths = procroom.shortest_paths(scene, graph, target)
        if not paths.goal.any():
            continue
        cls = reader.class_names.index(target)
        goal = np.zeros(len(ours), bool)
        goal[reader.goal_states(0, cls)] = True
        np.testing.assert_array_equal(goal[index], paths.goal, err_msg=target)
        starts = np.flatnonzero(np.isfinite(paths.cost) & ~paths.goal)
        for s in rng.choice(starts, min(10, len(starts)), replace=False):
            _, info = reader.reset(options={"state_key": keys[s], "target": target})
            actions, metres = paths.walk(int(s))
            assert info["optimal_path_length_m"] == pytest.approx(metres, abs=1e-9)
            assert info["optimal_steps"] == len(actions) == int(paths.steps(int(s)))
            assert info["min_steps"] == int(paths.min_steps[s])
            checked += 1
    assert checked >= 30


def test_oracle_on_exported_room_walks_the_optimal_path(reader):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(reader, skip_render_check=True)
    for seed in range(3):
        _, info = reader.reset(seed=seed)
        optimal = info["optimal_path_length_m"]
        for _ in range(500):
            _, reward, terminated, _, info = reader.step(reader.oracle_action())
            if terminated:
                break
        assert info["success"] and info["spl"] == pytest.approx(1.0)
        assert info["path_length_m"] == pytest.approx(optimal)
