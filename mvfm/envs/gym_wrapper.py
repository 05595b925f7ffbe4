"""``gym:<id>``: any gymnasium env that renders ``rgb_array`` frames and takes Discrete actions, served with the
navigation contract, so the same perception heads and policy train on it (highway-env is the tested example).

What the wrapper serves, and how it differs from a navigation env:

- observation: ``rgb`` only, ``env.render()`` resized to ``frame_size_px`` square with ``cv2.INTER_AREA``
  (the aspect ratio is not kept). There is no target class: the ``target`` key is left out of the observation
  (and its space), ``env.has_target`` is False and ``class_names`` is empty, so a policy switches its target
  embedding off (``mvfm rl fit`` does so when the observation space has no ``target``). No depth/semantic.
- actions: the inner env's own ``Discrete(n)`` (not the contract's seven); ``info["last_action"]`` is the
  inner action's label when the env names its actions (highway-env's meta-actions), else its index.
- success: the env's own signal, at the step that ends the episode (``success_signal``):
  ``"is_success"``: ``info["is_success"]`` (parking-v0 and other goal envs); ``"survive"``: the episode hit
  its time limit (truncated) and ``info["crashed"]`` is False (highway-fast-v0: survived without a crash);
  ``"auto"``: ``is_success`` when the inner info has it, else ``survive`` when it has ``crashed``, else
  ``is_success`` (False unless reported).
- path metrics: no shortest path is known, so ``geodesic_distance_m``, ``optimal_path_length_m`` and
  ``optimal_steps`` are 0 and ``info["spl_defined"]`` is False; an evaluator must report SPL as undefined
  (not 0, not 1) for such envs. ``path_length_m`` is the distance the ego vehicle drove when the env exposes
  ``unwrapped.vehicle.position`` (highway-env), else 0. ``pose`` is the vehicle's x, y (as ``z_m``) and
  heading, else zeros. ``state_key`` is ``""`` (the "not cacheable" key of the RL feature cache): frames are
  never cached by key. There is no ``oracle_action`` (it raises NotImplementedError).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from mvfm.envs.contract import observation_space, validate_frame_size, validate_modalities
from mvfm.envs.task import NavigationInfo

SUCCESS_SIGNALS = ("auto", "is_success", "survive")
PRESETS: dict[str, dict[str, Any]] = {
    "parking-v0": {"action": {"type": "DiscreteAction", "actions_per_axis": 3}},
}
"""Inner-env configs applied by default (the user's ``config`` is merged over them): parking-v0 gets a 3x3
grid of (acceleration, steering) actions, its native action space being continuous. Every highway-env env
also gets ``offscreen_rendering=True``."""


def _ensure_headless() -> None:
    # pygame (highway-env's renderer) needs a display unless given a headless SDL video driver; "offscreen"
    # rather than "dummy", because highway-env stops drawing altogether under "dummy".
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def make_inner(env_id: str, config: Mapping[str, Any] | None = None, max_steps: int | None = None) -> gymnasium.Env:
    """``gymnasium.make(env_id, render_mode="rgb_array")``, importing highway-env when the id is one of its."""
    _ensure_headless()
    if ":" not in env_id and env_id not in gymnasium.registry:
        try:
            import highway_env  # noqa: F401  (registers highway-fast-v0, parking-v0, ...)
        except ImportError:
            pass
    if ":" not in env_id and env_id not in gymnasium.registry:
        raise ValueError(
            f"no gymnasium env {env_id!r} is registered; write 'gym:package:{env_id}' so that the package "
            f"registering it is imported first (highway-env ids need `pip install mvfm[highway]`)"
        )
    kwargs: dict[str, Any] = {"render_mode": "rgb_array"}
    if max_steps is not None:
        kwargs["max_episode_steps"] = int(max_steps)
    preset = PRESETS.get(env_id.rpartition(":")[2], {})
    spec = gymnasium.registry.get(env_id.rpartition(":")[2])
    if spec is not None and str(spec.entry_point).startswith("highway_env"):
        # Drawn on an off-screen surface: with SDL's dummy driver the display surface stays black.
        preset = _merge({"offscreen_rendering": True}, preset)
    merged = _merge(preset, config or {})
    if merged:
        kwargs["config"] = merged
    return gymnasium.make(env_id, **kwargs)


class GymNavigationEnv(gymnasium.Env):
    """A gymnasium env with ``rgb_array`` rendering and Discrete actions, served with the navigation contract.

    Args:
        env_id: the gymnasium id (``highway-fast-v0``, ``parking-v0``, or ``package:EnvId``).
        frame_size_px: the square size of the ``rgb`` observation.
        modalities: only ``("rgb",)``: gym envs render no depth or segmentation.
        success_signal: ``auto``, ``is_success`` or ``survive`` (see the module docstring).
        config: the inner env's config (highway-env's ``config=``), merged over ``PRESETS[env_id]``.
        max_steps: an extra step limit (truncation); None keeps the inner env's own.
        render_mode: None or ``rgb_array`` (returns the inner env's full-size frame).
    """

    metadata = {"render_modes": ["rgb_array"]}
    has_target = False
    class_names: tuple[str, ...] = ()

    def __init__(
        self,
        env_id: str,
        frame_size_px: int = 64,
        modalities: tuple[str, ...] | list[str] = ("rgb",),
        success_signal: str = "auto",
        config: Mapping[str, Any] | None = None,
        max_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        mods = validate_modalities(modalities)
        if mods != ("rgb",):
            raise ValueError(f"gym:{env_id} serves only rgb frames; modalities {list(mods[1:])} are not available")
        if success_signal not in SUCCESS_SIGNALS:
            raise ValueError(f"unknown success_signal {success_signal!r}; choose from {', '.join(SUCCESS_SIGNALS)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.env_id = env_id
        self.frame_size_px = validate_frame_size(frame_size_px)
        self.success_signal = success_signal
        self.render_mode = render_mode
        self.modalities = mods
        self.inner = make_inner(env_id, config, max_steps)
        if not isinstance(self.inner.action_space, spaces.Discrete):
            raise ValueError(
                f"gym:{env_id} has action space {self.inner.action_space}, not Discrete: give it a discrete action "
                f"config (highway-env: config={{'action': {{'type': 'DiscreteMetaAction'}}}} or 'DiscreteAction')"
            )
        self.action_space: spaces.Discrete = spaces.Discrete(int(self.inner.action_space.n))
        space = observation_space(self.frame_size_px, self.frame_size_px, mods, 1)
        self.observation_space = spaces.Dict({"rgb": space["rgb"]})
        self._frame: np.ndarray | None = None
        self._steps = 0
        self._path_length_m = 0.0
        self._position: np.ndarray | None = None

    # -- helpers -------------------------------------------------------------------------------------
    def _observe(self) -> dict[str, np.ndarray]:
        import cv2

        frame = self.inner.render()
        viewer = getattr(self.inner.unwrapped, "viewer", None)
        if viewer is not None and getattr(viewer, "enabled", True) is False and getattr(viewer, "offscreen", False):
            # highway-env disables its viewer under SDL_VIDEODRIVER=dummy, but an off-screen surface needs no
            # display: switch it back on, or every frame is black.
            viewer.enabled = True
            frame = self.inner.render()
        if frame is None or np.asarray(frame).ndim != 3:
            raise RuntimeError(f"gym:{self.env_id} returned no rgb_array frame from render()")
        self._frame = np.asarray(frame, np.uint8)[..., :3]
        size = self.frame_size_px
        rgb = cv2.resize(self._frame, (size, size), interpolation=cv2.INTER_AREA)
        return {"rgb": np.ascontiguousarray(rgb)}

    def _vehicle_pose(self) -> tuple[dict[str, float], np.ndarray | None]:
        vehicle = getattr(self.inner.unwrapped, "vehicle", None)
        position = getattr(vehicle, "position", None)
        if position is None:
            return {"x_m": 0.0, "z_m": 0.0, "rotation_deg": 0.0, "horizon_deg": 0.0}, None
        position = np.asarray(position, np.float64)[:2]
        heading = float(getattr(vehicle, "heading", 0.0))
        pose = {"x_m": float(position[0]), "z_m": float(position[1]),
                "rotation_deg": math.degrees(heading) % 360.0, "horizon_deg": 0.0}
        return pose, position.copy()

    def _action_label(self, action: int) -> str:
        labels = getattr(getattr(self.inner.unwrapped, "action_type", None), "actions", None)
        if isinstance(labels, Mapping) and action in labels:
            return str(labels[action])
        return str(action)

    def _success(self, inner_info: Mapping[str, Any], terminated: bool, truncated: bool) -> bool:
        if not (terminated or truncated):
            return False
        signal = self.success_signal
        if signal == "auto":
            signal = "is_success" if "is_success" in inner_info else "survive" if "crashed" in inner_info else "is_success"
        if signal == "is_success":
            return bool(np.all(inner_info.get("is_success", False)))
        return bool(truncated and not terminated and not inner_info.get("crashed", False))

    def _info(self, last_action: str | None, success: bool) -> dict[str, Any]:
        pose, position = self._vehicle_pose()
        if position is not None and self._position is not None:
            self._path_length_m += float(np.linalg.norm(position - self._position))
        self._position = position
        return NavigationInfo(
            success=success, pose=pose, last_action=last_action, last_action_success=True, geodesic_distance_m=0.0,
            optimal_path_length_m=0.0, optimal_steps=0, min_steps=0, path_length_m=self._path_length_m,
            steps=self._steps, spl=0.0, target_name="", scene_id=self.env_id, state_key="", spl_defined=False,
        ).to_dict()

    # -- gymnasium API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        inner_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self.inner.reset(seed=inner_seed, options=options)
        self._steps = 0
        self._path_length_m = 0.0
        self._position = None
        obs = self._observe()
        return obs, self._info(None, False)

    def step(self, action: int):
        action = int(action)
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0..{self.action_space.n - 1} for gym:{self.env_id}, got {action}")
        _, reward, terminated, truncated, inner_info = self.inner.step(action)
        self._steps += 1
        success = self._success(inner_info, terminated, truncated)
        obs = self._observe()
        return obs, float(reward), bool(terminated), bool(truncated), self._info(self._action_label(action), success)

    def render(self):
        if self.render_mode == "rgb_array" and self._frame is not None:
            return self._frame.copy()
        return None

    def close(self) -> None:
        self.inner.close()

    def oracle_action(self) -> int:
        """gym envs have no shortest-path oracle."""
        raise NotImplementedError(f"gym:{self.env_id} has no oracle_action (no known shortest path)")

    def instance_classes(self) -> np.ndarray:
        return np.zeros(1, np.int64)


def make_highway(
    frame_size_px: int = 64,
    modalities: tuple[str, ...] | list[str] = ("rgb",),
    success_signal: str = "auto",
    config: Mapping[str, Any] | None = None,
    max_steps: int | None = None,
    render_mode: str | None = None,
) -> GymNavigationEnv:
    """``highway``: the gym wrapper around highway-env's ``highway-fast-v0`` (success: no crash until the end)."""
    return GymNavigationEnv("highway-fast-v0", frame_size_px, modalities, success_signal, config, max_steps, render_mode)
