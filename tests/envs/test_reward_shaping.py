"""The shaped reward (habitat-lab ObjectNav): per-step geodesic progress, potential-based."""

from __future__ import annotations

import numpy as np
import pytest

from mvfm.envs.procroom.env import ProcRoomEnv


@pytest.mark.parametrize("policy", ["random", "oracle"])
def test_shaped_return_is_sparse_return_plus_potential_difference(policy):
    scale = 2.0
    kwargs = {"rooms": ["bathroom_01", "kitchen_02"], "frame_size_px": 16, "max_steps": 60}
    shaped, sparse = ProcRoomEnv(reward_shaping_scale=scale, **kwargs), ProcRoomEnv(**kwargs)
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
        if policy == "oracle":
            assert info["success"] and info["geodesic_distance_m"] == 0.0
            assert shaped_return == pytest.approx(sparse_return + scale * start_m, abs=1e-9) and moved_closer
