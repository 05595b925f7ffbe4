"""The shaped reward (habitat-lab ObjectNav): per-step geodesic progress, potential-based, in every simulator
with a state graph (ProcRoom, savn-offline, thor through its stand-in controller)."""

from __future__ import annotations

import numpy as np
import pytest

from mvfm.envs.procroom.env import ProcRoomEnv


def _procroom(tmp_path, **kw):
    return ProcRoomEnv(rooms=["bathroom_01", "kitchen_02"], frame_size_px=16, max_steps=60, **kw)


def _savn(tmp_path, **kw):
    from mvfm.envs.savn.env import SavnOfflineEnv
    from tests.envs.savn_fixture import write_fixture

    if not (tmp_path / "written").exists():
        write_fixture(tmp_path)
        (tmp_path / "written").touch()
    return SavnOfflineEnv(str(tmp_path), targets=["Mug"], max_steps=60, **kw)


def _thor(tmp_path, **kw):
    from mvfm.envs.thor.env import ThorEnv
    from tests.envs.fake_thor import SCENE, FakeController

    return ThorEnv(controller_factory=FakeController, headless=True, scenes=[SCENE], frame_size_px=24,
                   targets=["Fridge"], max_steps=60, **kw)


@pytest.mark.parametrize("make", [_procroom, _savn, _thor], ids=["procroom", "savn-offline", "thor"])
@pytest.mark.parametrize("policy", ["random", "oracle"])
def test_shaped_return_is_sparse_return_plus_potential_difference(tmp_path, make, policy):
    scale = 2.0
    shaped, sparse = make(tmp_path, reward_shaping_scale=scale), make(tmp_path)
    rng = np.random.default_rng(0)
    for seed in range(4):
        _, info = shaped.reset(seed=seed)
        sparse.reset(seed=seed)
        start_m = info["geodesic_distance_m"]
        shaped_return = sparse_return = 0.0
        moved_closer = False
        while True:
            action = shaped.oracle_action() if policy == "oracle" else int(rng.integers(6))  # random: no Done
            _, r_shaped, term, trunc, info = shaped.step(action)
            _, r_sparse, *_ = sparse.step(action)
            moved_closer |= r_shaped > r_sparse
            shaped_return += r_shaped
            sparse_return += r_sparse
            if term or trunc:
                break
        expected = sparse_return + scale * (start_m - info["geodesic_distance_m"])
        assert shaped_return == pytest.approx(expected, abs=1e-9)
        if policy == "oracle" and make is not _thor:  # the stand-in controller's starts need not reach the goal
            assert info["success"] and info["geodesic_distance_m"] == 0.0
            assert shaped_return == pytest.approx(sparse_return + scale * start_m, abs=1e-9)
            assert moved_closer or start_m == 0.0
