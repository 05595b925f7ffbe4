"""The baselines' own parts: the detector's score maps (RPLS, SP), the scene-prior graph (SP), TDRL's target image."""

from __future__ import annotations

import pytest
import torch

from mvfm.perception.heads import create_head
from mvfm.rl.baselines.detection import det_score_maps


def test_det_score_maps_are_the_rfcn_scores_of_a_box_at_every_cell():
    torch.manual_seed(0)
    head = create_head("det", in_channels=32, hidden_channels=16, rpn_channels=8).eval()
    f_im = torch.randn(2, 32, 3, 4)
    with torch.no_grad():
        maps = det_score_maps(head, f_im, box_px=48.0)
        assert maps.shape == (2, head.num_classes + 1, 3, 4)
        assert torch.allclose(maps.sum(1), torch.ones(2, 3, 4), atol=1e-5)
        hidden = head.conv_new(f_im)
        ps_cls, ps_box = head.cls_maps(hidden), head.box_maps(hidden)
        i, j, b = 2, 1, 1  # the cell's centre is ((j + 0.5) * 16, (i + 0.5) * 16) pixels
        cx, cy = (j + 0.5) * 16, (i + 0.5) * 16
        box = torch.tensor([[cx - 24, cy - 24, cx + 24, cy + 24]])
        logits, _ = head.score_rois(ps_cls[b:b + 1], ps_box[b:b + 1], [box])
    assert torch.allclose(maps[b, :, i, j], torch.softmax(logits[0], -1), atol=1e-5)


# --- SP: the scene-prior graph --------------------------------------------------------------------------


def test_gcn_adjacency_is_renormalised_by_hand():
    """A path graph 0-1-2: A + I has degrees 2, 3, 2, so A_hat = D^-1/2 (A + I) D^-1/2 is, by hand, below."""
    from mvfm.rl.baselines.scene_graph import normalized_adjacency

    a = torch.tensor([[0.0, 1, 0], [1, 0, 1], [0, 1, 0]])
    r6 = 1 / 6 ** 0.5
    expected = torch.tensor([[1 / 2, r6, 0], [r6, 1 / 3, r6], [0, r6, 1 / 2]])
    assert torch.allclose(normalized_adjacency(a), expected, atol=1e-6)
    a_diag = a + 5 * torch.eye(3)  # a stored diagonal is ignored: the GCN's self loops have weight 1
    assert torch.allclose(normalized_adjacency(a_diag), expected, atol=1e-6)


def test_cooccurrence_graph_uses_the_train_rooms_only():
    """fridge and toilet share a room only in a (patched) test room: no edge; a train room's pair: an edge."""
    from mvfm.envs.procroom.catalog import split_of
    from mvfm.rl.baselines import scene_graph

    def objects(room_id: str) -> set[str]:
        seen = {"kitchen": {"fridge", "bowl"}, "bathroom": {"toilet", "sink"}}.get(room_id.rsplit("_", 1)[0], set())
        if split_of(room_id) == "test" and room_id.startswith("kitchen"):
            seen = seen | {"toilet"}
        return seen

    graph = scene_graph.procroom_graph(objects)
    i = {c: k for k, c in enumerate(graph.classes)}
    assert graph.adjacency[i["fridge"], i["bowl"]] == 1 and graph.adjacency[i["toilet"], i["sink"]] == 1
    assert graph.adjacency[i["fridge"], i["toilet"]] == 0 and graph.adjacency[i["bowl"], i["toilet"]] == 0
    assert (graph.adjacency == graph.adjacency.T).all() and (graph.adjacency.diagonal() == 0).all()
    assert "train rooms" in graph.source
    everywhere = scene_graph.cooccurrence_graph(
        (objects(r) for r in ("kitchen_28", "kitchen_01")), graph.classes)  # the test room counted: an edge
    assert everywhere.adjacency[i["fridge"], i["toilet"]] == 1


@pytest.mark.slow
def test_real_train_rooms_make_a_connected_block_per_room_type():
    from mvfm.envs.procroom.catalog import TARGETS
    from mvfm.rl.baselines.scene_graph import procroom_graph

    graph = procroom_graph()
    i = {c: k for k, c in enumerate(graph.classes)}
    assert graph.adjacency[i["fridge"], i["microwave"]] == 1 and graph.adjacency[i["toilet"], i["towel"]] == 1
    assert graph.adjacency[i["fridge"], i["toilet"]] == 0  # never in one room
    assert all(t in i for ts in TARGETS.values() for t in ts)


@pytest.mark.parametrize("content, message", [
    ('{"classes": ["mug", "spoon"], "adjacency": [[0, 1], [1, 0]]}', "class 'spoon' is not a class of the env"),
    ('{"classes": ["mug", "bowl"], "adjacency": [[0, 1]]}', "'adjacency' is 1x2, expected 2 x 2"),
    ('{"classes": ["mug", "bowl"], "adjacency": [[0, 1], [0, 0]]}', "symmetric"),
    ('{"classes": "mug"}', "expected a JSON object with 'classes'"),
    ('{"classes": [', "not JSON"),
])
def test_a_bad_graph_file_gives_a_one_line_error(tmp_path, content, message):
    from mvfm.rl.build import build_model, probe_env
    from mvfm.rl.config import load_config
    from tests.rl.conftest import TINY

    path = tmp_path / "graph.json"
    path.write_text(content)
    cfg = load_config(None, [*TINY, "model.arch=sp", "heads.names=[det]", "rl.meta=false",
                             f"model.graph_path={path}"])
    with pytest.raises(ValueError, match=message) as info:
        build_model(cfg, probe_env(cfg.env), warn_random=False)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_sp_without_a_graph_on_another_env_names_the_key():
    from mvfm.rl.build import build_model, probe_env
    from mvfm.rl.config import load_config
    from tests.rl.conftest import TINY

    cfg = load_config(None, [*TINY, "model.arch=sp", "heads.names=[det]", "rl.meta=false"])
    with pytest.raises(ValueError, match="needs its object-relation graph: set model.graph_path"):
        build_model(cfg, probe_env(cfg.env), warn_random=False)


# --- TDRL: the target image ----------------------------------------------------------------------------


def test_tdrl_target_image_is_the_frame_of_a_success_state_facing_the_target():
    """ProcRoom's target image is the render of a state where Done succeeds, the one facing the target best."""
    import numpy as np

    from mvfm.envs.contract import DONE
    from mvfm.envs.procroom.env import ProcRoomEnv, target_view_state
    from mvfm.envs.procroom.graph import unpack_state

    env = ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=32, fixed_arrangement=True,
                      modalities=["rgb", "target_rgb"])
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    scene_key, _, state = info["target_state_key"].rpartition(":")
    state = int(state)
    assert scene_key == env.scene.key and info["target_frame_index"] == -1  # online: no frame table
    assert env.paths.goal[state]
    assert np.array_equal(obs["target_rgb"], env.render_state(env.scene, env.graph, state)["rgb"])
    nxt, _, _, _, info2 = env.step(0)
    assert np.array_equal(nxt["target_rgb"], obs["target_rgb"]) and info2["target_state_key"] == info["target_state_key"]
    # the chosen success state faces the target at least as well as every other one, by the same measure
    goal = np.flatnonzero(env.paths.goal)
    assert target_view_state(env.scene, env.graph, env.paths.goal, env.episode.target, 1.5) == state
    assert len({unpack_state(s)[1] for s in goal}) > 1  # a real choice among headings
    env._state = state  # Done at the target view succeeds
    _, _, terminated, _, info3 = env.step(DONE)
    assert terminated and info3["success"]


def test_tdrl_target_features_come_from_the_feature_table(tmp_path):
    """With a frame table the target image is never rendered into the observation: its features are the table's
    row ``target_frame_index`` (the same table the frames use), and the scene picks the shared block."""
    from mvfm.rl.build import probe_env
    from mvfm.rl.config import load_config, to_dict
    from mvfm.rl.lightning import MVFMLightning
    from mvfm.rl.presets import get_preset
    from tests.rl.conftest import TINY, train
    from tests.rl.toy_env import ToyRoomEnv

    torch.manual_seed(0)
    cfg = load_config(None, [*TINY, *get_preset("tdrl").config_overrides(), "rl.vector_env=sync",
                             f"env.options.frame_table_dir={tmp_path}", "env.options.length=4"])
    module = MVFMLightning(to_dict(cfg), probe_env(cfg.env).to_dict())
    collector = module._collector()
    try:
        assert collector.table is not None
        rollout = collector.collect()
        assert collector.table.lookups == 2 * (8 + 1) * 2  # frames and targets, every step and the bootstrap
        env = ToyRoomEnv(frame_size_px=64, length=4)
        target_frame = torch.as_tensor(env._frame(*env.target_cell, 0))[None]
        with torch.no_grad():
            expected = module.model.frozen_features(target_frame)[0][0]
        frame_f, target_f, scene = rollout.parts
        assert target_f.shape == frame_f.shape
        assert torch.allclose(target_f[3, 1], expected, atol=2e-2 * expected.abs().max())  # float16 table
        core = module.model.core
        assert (scene == core.scene_index("toy")).all() and core.scene_index("toy") == len(core.types)
        assert core.scene_index("living_room_29") == core.types.index("living_room")
        out = train(module, collector, 1)[0]
        assert all(torch.isfinite(torch.tensor(v)) for v in out.values())
    finally:
        collector.venv.close()


def test_rpls_and_sp_on_one_frozen_stack_share_their_feature_tables():
    """Both read (f_im, det score maps) of the same frozen weights: the same table fingerprint (SP's graph buffers
    are not frozen features); TDRL reads f_im alone, as A3C, and shares A3C's."""
    from mvfm.rl.rollout import frozen_fingerprint
    from tests.rl.test_presets import _module

    prints = {n: frozen_fingerprint(_module(n).model) for n in ("rpls", "sp", "tdrl", "a3c")}
    assert prints["rpls"] == prints["sp"] and prints["tdrl"] == prints["a3c"] and prints["rpls"] != prints["a3c"]


def test_a_tdrl_agent_finds_the_target_image_in_the_feature_table(tmp_path):
    """``rl eval --offline-cache-dir``: the agent takes the target image's features from the table row
    ``target_frame_index`` (no ``target_rgb`` observed) and acts as with the image computed from the frame."""
    from mvfm.rl.agent import MVFMAgent
    from tests.rl.conftest import play
    from tests.rl.test_presets import _module
    from tests.rl.toy_env import ToyRoomEnv

    module = _module("tdrl")
    env = ToyRoomEnv(frame_size_px=64, length=4, frame_table_dir=str(tmp_path))
    observed = ToyRoomEnv(frame_size_px=64, length=4, modalities=("rgb", "target_rgb"))

    looked_up = MVFMAgent(module.model, module.cfg, module.env_info, greedy=True)
    looked_up.use_feature_tables(None)
    computed = MVFMAgent(module.model, module.cfg, module.env_info, greedy=True)
    assert play(looked_up, env, 2, 5) == play(computed, observed, 2, 5)
    assert looked_up.table_steps > 0
