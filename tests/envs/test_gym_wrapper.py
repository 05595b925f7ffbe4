"""gym:<id>: highway-env (highway-fast-v0, parking-v0) and a toy env served with the navigation contract."""

from __future__ import annotations

import importlib.util
import os
import warnings

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import cv2  # noqa: E402
import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium import spaces  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import mvfm.envs  # noqa: E402
from mvfm.envs.contract import INFO_KEYS  # noqa: E402
from mvfm.envs.gym_wrapper import GymNavigationEnv  # noqa: E402


class ToyEnv(gymnasium.Env):
    """Counts steps; ends at step 3 with the outcome chosen by ``outcome``; renders a 20x40 frame of the count."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, outcome: str = "crash", render_mode: str | None = None) -> None:
        self.outcome = outcome
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(3)
        self.observation_space = spaces.Box(0, 10, (1,), np.float32)
        self.count = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.count = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.count += 1
        end = self.count >= 3
        info = {"crashed": end and self.outcome == "crash"} if self.outcome in ("crash", "survive") else {
            "is_success": end and self.outcome == "goal"}
        terminated = end and self.outcome in ("crash", "goal", "miss")
        truncated = end and self.outcome == "survive"
        return np.full(1, self.count, np.float32), 1.0, terminated, truncated, info

    def render(self):
        frame = np.zeros((20, 40, 3), np.uint8)
        frame[:, : 10 * self.count] = 200
        return frame


gymnasium.register("mvfm_test/Toy-v0", entry_point=ToyEnv)


def episode(env, action=0):
    obs, info = env.reset(seed=0)
    while True:
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return obs, info, terminated, truncated


@pytest.mark.parametrize(("outcome", "success"), [("crash", False), ("survive", True), ("goal", True), ("miss", False)])
def test_success_is_the_envs_own_signal(outcome, success):
    env = GymNavigationEnv("mvfm_test/Toy-v0", frame_size_px=16, config=None)
    env.inner.unwrapped.outcome = outcome
    obs, info, terminated, truncated = episode(env)
    assert info["success"] is success and info["steps"] == 3
    assert set(INFO_KEYS) <= set(info) and info["spl_defined"] is False
    assert info["optimal_path_length_m"] == 0.0 and info["state_key"] == ""


def test_rgb_is_the_render_resized_with_inter_area():
    env = GymNavigationEnv("mvfm_test/Toy-v0", frame_size_px=16)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(1)
    frame = env.inner.render()
    np.testing.assert_array_equal(obs["rgb"], cv2.resize(frame, (16, 16), interpolation=cv2.INTER_AREA))
    assert obs["rgb"][:, :4].min() == 200 and obs["rgb"][:, 4:].max() == 0  # 10 of 40 columns lit -> 4 of 16
    assert set(obs) == {"rgb"} and set(env.observation_space.spaces) == {"rgb"}
    assert env.has_target is False and env.class_names == ()
    with pytest.raises(NotImplementedError, match="no oracle_action"):
        env.oracle_action()


def test_highway_fast_through_the_registry():
    env = mvfm.envs.make("gym:highway-fast-v0", frame_size_px=32,
                         config={"duration": 3, "vehicles_count": 0, "lanes_count": 2})
    assert env.action_space == spaces.Discrete(5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    obs, info, terminated, truncated = episode(env, action=1)  # IDLE on an empty road: no crash until the end
    assert truncated and not terminated and info["success"]
    assert obs["rgb"].shape == (32, 32, 3) and obs["rgb"].std() > 0
    assert info["last_action"] == "IDLE" and info["path_length_m"] > 10.0  # it drove forward


def test_parking_gets_discrete_actions_and_reports_is_success():
    env = mvfm.envs.make("gym:parking-v0", frame_size_px=32, config={"duration": 4})
    assert env.action_space == spaces.Discrete(9)  # 3 accelerations x 3 steering angles
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    _, info, terminated, truncated = episode(env, action=4)  # zero acceleration, straight: never parks
    assert truncated and not info["success"]


def test_highway_preset_and_bad_input():
    env = mvfm.envs.make("highway", frame_size_px=16, config={"duration": 2, "vehicles_count": 0})
    assert env.env_id == "highway-fast-v0" and env.observation_space["rgb"].shape == (16, 16, 3)
    with pytest.raises(ValueError, match=r"no gymnasium env 'NoSuchEnv-v0' is registered"):
        GymNavigationEnv("NoSuchEnv-v0")
    with pytest.raises(ValueError, match=r"not Discrete"):
        GymNavigationEnv("parking-v0", config={"action": {"type": "ContinuousAction"}})
    with pytest.raises(ValueError, match=r"serves only rgb"):
        GymNavigationEnv("mvfm_test/Toy-v0", modalities=("rgb", "depth"))


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("mvfm.rl.fit") is None, reason="mvfm rl fit is not there yet")
def test_rl_fit_trains_on_highway(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    cmd = [str(Path(sys.executable).with_name("mvfm")), "rl", "fit", "--env", "gym:highway-fast-v0", "--heads", "none",
           "--no-meta", "env.frame_size_px=32", "env.max_steps=10", "model.backbone=resnet18", "rl.num_envs=1",
           "rl.vector_env=sync", "rl.rollout_steps=5", "trainer.max_steps=2", f"trainer.run_dir={tmp_path}",
           "trainer.tracking_uri=null", "trainer.progress_bar=false", "env.offline_cache_dir=null"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "SDL_VIDEODRIVER": "dummy", "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads(out.stdout[out.stdout.index("{"):])
    assert summary["updates"] == 2 and summary["env_steps"] == 10
