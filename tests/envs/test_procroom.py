"""ProcRoom behaviour: contract, determinism, geometry, shortest paths, success rule, bad input."""

from __future__ import annotations

import dataclasses
import functools
import heapq
import inspect

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mvfm.envs
from mvfm.envs.contract import ACTIONS, DONE, validate_modalities
from mvfm.envs.procroom.catalog import CLASS_ID, TARGETS, room_ids
from mvfm.envs.procroom.env import ProcRoomConfig, ProcRoomEnv
from mvfm.envs.procroom.episodes import Episode
from mvfm.envs.procroom.floorplan import GRID_M, floor_plan
from mvfm.envs.procroom.graph import HORIZONS_DEG, STEP_EPS, StateGraph, state_index, unpack_state
from mvfm.envs.procroom.scene import Scene
from mvfm.envs.procroom.success import visible_pixels

MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, LOOK_DOWN, LOOK_UP, MOVE_BACK = range(6)


@pytest.fixture(scope="module")
def env(tiny_procroom_kwargs):
    e = ProcRoomEnv(**tiny_procroom_kwargs)
    yield e
    e.close()


def test_check_env(tiny_procroom_kwargs):
    check_env(ProcRoomEnv(**tiny_procroom_kwargs), skip_render_check=True)


def test_check_env_offline(tmp_path):
    check_env(ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=32, fixed_arrangement=True,
                          modalities=["rgb", "depth"], offline_cache_dir=str(tmp_path)), skip_render_check=True)


def test_registered_as_gymnasium_id():
    env = gym.make("mvfm/ProcRoom-v0", rooms=["bathroom_01"], frame_size_px=32)
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (32, 32, 3) and "depth" not in obs
    assert info["scene_id"] == "bathroom_01"


def test_config_dataclass_is_the_constructor_s_schema():
    """ProcRoomEnv's keywords are ProcRoomConfig's fields, with its defaults; an unknown one names the valid ones."""
    sig = inspect.signature(ProcRoomEnv).parameters
    fields = {f.name: f for f in dataclasses.fields(ProcRoomConfig)}
    assert list(fields) == list(sig) and all(p.kind is p.KEYWORD_ONLY for p in sig.values())
    for name, f in fields.items():
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        assert default == sig[name].default, name
    assert mvfm.envs.registry.accepted_options(ProcRoomEnv) == list(fields)
    with pytest.raises(TypeError, match="unknown option 'frame_size'; its options: rooms, split, .*render_mode"):
        ProcRoomEnv(frame_size=64)


def test_an_env_from_its_config_is_the_env_of_its_keywords(tiny_procroom_kwargs):
    keywords = ProcRoomEnv(**tiny_procroom_kwargs)
    configured = ProcRoomEnv.from_config(ProcRoomConfig(**tiny_procroom_kwargs))
    assert keywords.config == configured.config == ProcRoomConfig(**tiny_procroom_kwargs)
    assert ProcRoomEnv().config == ProcRoomConfig()
    for seed in (0, 1):
        (a, info_a), (b, info_b) = keywords.reset(seed=seed), configured.reset(seed=seed)
        for action in (MOVE_AHEAD, ROTATE_LEFT, LOOK_DOWN):
            assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
            assert info_a == info_b
            (a, *_, info_a), (b, *_, info_b) = keywords.step(action), configured.step(action)
    keywords.close()
    configured.close()


def test_splits_are_22_4_4_and_disjoint():
    train, val, test = room_ids("train"), room_ids("val"), room_ids("test")
    assert (len(train), len(val), len(test)) == (88, 16, 16)
    assert not (set(train) & set(val)) and not (set(train) & set(test)) and not (set(val) & set(test))
    assert len(set(train + val + test)) == 120


def test_floor_plans_vary_and_stay_in_bounds():
    sizes = {(floor_plan(r).width_m, floor_plan(r).depth_m, floor_plan(r).cut is not None) for r in room_ids("all")[::3]}
    assert len(sizes) > 15
    assert any(cut for *_, cut in sizes) and any(not cut for *_, cut in sizes)
    for r in room_ids("all")[::7]:
        plan = floor_plan(r)
        assert 2.9 <= plan.width_m <= 8.0 and 2.9 <= plan.depth_m <= 6.0
        for obj in plan.static:
            x0, z0, x1, z1 = obj.footprint()
            assert plan.inside(np.array([x0 + 1e-3, x1 - 1e-3]), np.array([z0 + 1e-3, z1 - 1e-3])).all(), (r, obj.category)


def test_every_room_type_holds_its_targets():
    for room_type, targets in TARGETS.items():
        scene = Scene(room_ids("train", (room_type,))[0], 0)
        assert set(targets) <= set(scene.categories()), (room_type, set(targets) - set(scene.categories()))


def test_determinism_and_rearrangement():
    a, b, c = Scene("kitchen_03", 5), Scene("kitchen_03", 5), Scene("kitchen_03", 6)
    assert np.array_equal(a.dynamic_vertices, b.dynamic_vertices)
    assert not np.array_equal(a.dynamic_vertices, c.dynamic_vertices)
    assert np.array_equal(a.static_vertices, c.static_vertices)  # the floor plan itself does not move
    e1 = ProcRoomEnv(rooms=["kitchen_03", "bedroom_04"], frame_size_px=48)
    e2 = ProcRoomEnv(rooms=["kitchen_03", "bedroom_04"], frame_size_px=48)
    frames = []
    for e in (e1, e2):
        obs, info = e.reset(seed=11)
        seq = [obs["rgb"]]
        for a in [MOVE_AHEAD, ROTATE_LEFT, LOOK_DOWN, MOVE_AHEAD]:
            seq.append(e.step(a)[0]["rgb"])
        frames.append((info["scene_id"], info["arrangement_seed"], info["target_name"], seq))
    assert frames[0][:3] == frames[1][:3]
    assert all(np.array_equal(x, y) for x, y in zip(frames[0][3], frames[1][3]))
    starts = {tuple(e1.reset(seed=s)[1]["pose"].values()) + (e1.episode.arrangement_seed,) for s in range(6)}
    assert len(starts) == 6


def _axis_wall_distance(plan, x, z, rotation_deg):
    """Distance along an axis-aligned heading to the first wall segment crossed."""
    dx, dz = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}[rotation_deg]
    best = np.inf
    for (ax, az), (bx, bz), _ in plan.wall_segments():
        if ax == bx and dx != 0:  # wall of constant x
            t = (ax - x) / dx
            if t > 0 and min(az, bz) <= z <= max(az, bz):
                best = min(best, t)
        if az == bz and dz != 0:
            t = (az - z) / dz
            if t > 0 and min(ax, bx) <= x <= max(ax, bx):
                best = min(best, t)
    return best


def test_depth_facing_a_wall_equals_the_distance():
    env = ProcRoomEnv(rooms=["living_room_05"], frame_size_px=64, modalities=["rgb", "depth", "semantic"])
    env.reset(seed=0)
    scene, graph = env.scene, env.graph
    checked = 0
    for p in range(0, len(scene.positions_m), 3):
        x, z = scene.positions_m[p]
        for h in (0, 2, 4, 6):
            s = state_index(p, h, HORIZONS_DEG.index(0))
            frame = env.render_state(scene, graph, s, ("depth", "semantic"))
            centre = frame["semantic"][31:33, 31:33]
            patch = frame["depth"][31:33, 31:33]
            if not (centre == CLASS_ID["wall"]).all() or np.ptp(patch) > 1e-3:  # one wall plane only, no corner
                continue
            expected = _axis_wall_distance(scene.plan, x, z, h * 45)
            assert abs(float(frame["depth"][31:33, 31:33].mean()) - expected) <= 0.01, (p, h, expected)
            checked += 1
    assert checked >= 10


def _project(point, x, z, rotation_deg, horizon_deg, size, camera_height_m=1.5):
    """Pinhole projection written independently of the renderer (AI2-THOR's conventions)."""
    r, h = np.deg2rad(rotation_deg), np.deg2rad(horizon_deg)
    f = np.array([np.sin(r) * np.cos(h), -np.sin(h), np.cos(r) * np.cos(h)])
    right = np.array([np.cos(r), 0.0, -np.sin(r)])
    up = np.cross(f, right)
    d = np.asarray(point) - np.array([x, camera_height_m, z])
    depth = d @ f
    focal = size / 2 / np.tan(np.deg2rad(45))
    col = size / 2 + focal * (d @ right) / depth
    row = size / 2 - focal * (d @ up) / depth
    return int(np.floor(row)), int(np.floor(col)), float(depth)


def test_object_pixels_carry_their_class_and_project_where_expected():
    env = ProcRoomEnv(rooms=["kitchen_02"], frame_size_px=96, modalities=["rgb", "depth", "semantic", "instance"])
    env.reset(seed=0)
    scene, graph = env.scene, env.graph
    fridge = scene.instances_of("fridge")[0]
    centre = (fridge.lo + fridge.hi) / 2
    hits = 0
    for s in range(0, graph.num_states, 7):
        x, z, rot, hor = graph.pose(s)
        row, col, depth = _project(centre, x, z, rot, hor, 96)
        if not (2 <= row < 94 and 2 <= col < 94 and depth > 0.3):
            continue
        frame = env.render_state(scene, graph, s, ("depth", "semantic", "instance"))
        inst = frame["instance"]
        assert (frame["semantic"][inst == fridge.instance_id] == CLASS_ID["fridge"]).all()
        if frame["instance"][row, col] == fridge.instance_id:
            hits += 1
        else:  # something nearer hides the fridge's centre
            assert frame["depth"][row, col] < depth, (s, frame["depth"][row, col], depth)
    assert hits >= 5


def test_move_into_wall_is_blocked(env):
    env.reset(seed=1)
    graph = env.graph
    level = unpack_state(np.arange(graph.num_states))[2] == HORIZONS_DEG.index(0)
    s = int(np.flatnonzero((graph.next_state[:, MOVE_AHEAD] < 0) & level)[0])
    _, info = env.reset(options={"episode": _episode_at(env, s)})
    before = dict(info["pose"])
    _, reward, _, _, info = env.step(MOVE_AHEAD)
    assert info["last_action_success"] is False and info["pose"] == before and info["path_length_m"] == 0.0
    assert reward == pytest.approx(-0.005)


def test_moves_respect_the_obstacle_map():
    scene = Scene("bedroom_06", 3)
    graph = StateGraph(scene)
    fps = [o.footprint() for o in [*scene.plan.static, *scene.movables] if o.blocks]
    for p, (x, z) in enumerate(scene.positions_m):
        assert scene.plan.inside(x, z)
        for x0, z0, x1, z1 in fps:  # the agent disc stays clear of floor-standing objects
            dx, dz = max(x0 - x, 0, x - x1), max(z0 - z, 0, z - z1)
            assert np.hypot(dx, dz) >= scene.agent_radius_m - 0.03, (p, x, z)
    moves = graph.next_state[:, MOVE_AHEAD]
    s = np.flatnonzero(moves >= 0)
    p0, h, _ = unpack_state(s)
    p1, h1, _ = unpack_state(moves[s])
    step = scene.grid_ij[p1] - scene.grid_ij[p0]
    from mvfm.envs.procroom.scene import HEADING_STEPS

    assert np.array_equal(step, np.asarray(HEADING_STEPS)[h]) and np.array_equal(h, h1)


def _brute_force(graph: StateGraph, goal: np.ndarray):
    """Lexicographic (metres, actions) Dijkstra and plain BFS written with heapq over the transition table."""
    n = graph.num_states
    best = [None] * n
    heap = [((0.0, 0), int(g)) for g in np.flatnonzero(goal)]
    # search backwards: predecessors of each state
    preds = [[] for _ in range(n)]
    for s in range(n):
        for a in range(6):
            t = graph.next_state[s, a]
            if t >= 0:
                preds[t].append((s, graph.move_length_m[s, a]))
    while heap:
        (m, k), s = heapq.heappop(heap)
        if best[s] is not None:
            continue
        best[s] = (m, k)
        for p, length in preds[s]:
            if best[p] is None:
                heapq.heappush(heap, ((round(m + length, 9), k + 1), p))
    return best


def test_shortest_paths_match_brute_force_and_the_oracle_walks_them():
    env = ProcRoomEnv(rooms=["bathroom_03"], frame_size_px=32)
    env.reset(seed=2)
    paths, graph = env.paths, env.graph
    best = _brute_force(graph, paths.goal)
    finite = np.flatnonzero(np.isfinite(paths.cost))
    assert len(finite) > 100
    for s in finite:
        m, k = best[s]
        assert paths.geodesic_m(s) == pytest.approx(m, abs=1e-6)
        assert int(paths.steps(s)) == k
    rng = np.random.default_rng(0)
    for s in rng.choice(finite[~paths.goal[finite]], 25, replace=False):
        x, z, rot, hor = graph.pose(int(s))
        obs, info = env.reset(options={"episode": Episode(env.episode.scene_id, env.episode.arrangement_seed,
                                                          env.episode.target, x, z, rot, hor, 0, 0.0)})
        n = 0
        while True:
            obs, r, term, trunc, info = env.step(env.oracle_action())
            n += 1
            if term or trunc:
                break
        assert info["success"] and n == info["optimal_steps"] + 1
        assert info["path_length_m"] == info["optimal_path_length_m"]  # SPL of the oracle is exactly 1
        assert info["optimal_path_length_m"] == pytest.approx(best[int(s)][0], abs=1e-6)
    assert np.all(paths.min_steps[finite] <= paths.steps(finite))


def _episode_at(env, s):
    x, z, rot, hor = env.graph.pose(int(s))
    return Episode(env.episode.scene_id, env.episode.arrangement_seed, env.episode.target, x, z, rot, 0, 0, 0.0)


def test_success_rule_distance_and_view():
    env = ProcRoomEnv(rooms=["living_room_02"], frame_size_px=32, targets=["tv"])
    env.reset(seed=0)
    scene, graph = env.scene, env.graph
    tv = scene.instances_of("tv")[0]
    pos = scene.positions_m
    dist = tv.floor_distance_m(pos[:, 0], pos[:, 1])
    v0 = HORIZONS_DEG.index(0)

    def visible(s):
        counts = visible_pixels(scene, env.renderer, graph.pose(s), [tv.instance_id], env.visibility_resolution_px)
        return counts[tv.instance_id] >= env.min_visible_pixels

    def done(s):
        env.reset(options={"episode": _episode_at(env, s)})
        return env.step(DONE)[4]["success"]

    cases = {"near": None, "far": None}
    for p in np.argsort(np.abs(dist - 0.9)):
        for h in range(8):
            s = state_index(int(p), h, v0)
            if 0.75 <= dist[p] <= 1.0 and visible(s) and cases["near"] is None:
                cases["near"] = (s, int(p), h)
            if 1.15 <= dist[p] <= 1.4 and visible(s) and cases["far"] is None:
                cases["far"] = (s, int(p), h)
    assert cases["near"] and cases["far"], cases
    s, p, h = cases["near"]
    assert done(s)
    away = state_index(p, (h + 4) % 8, v0)
    assert not visible(away) and not done(away)
    assert not done(cases["far"][0])


def test_rewards_and_episode_end(env):
    env.reset(seed=3)
    total = 0.0
    while True:
        _, r, term, trunc, info = env.step(env.oracle_action())
        total += r
        if term or trunc:
            break
    # the success step pays +4 in place of the step penalty (mvfm.envs.task); the oracle's path is optimal
    assert info["success"] and total == pytest.approx(4.0 - 0.005 * (info["steps"] - 1))
    assert info["spl"] == pytest.approx(1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=4)
    assert not env.paths.goal[env.state]  # starts always need a move
    _, r, term, _, info = env.step(DONE)
    assert term and not info["success"] and r == pytest.approx(-0.005)


def test_max_start_steps_caps_the_sampled_starts():
    """The curriculum's cap (``set_max_start_steps``): sampled starts at most that many oracle actions away; given
    episodes and no cap are unaffected; bad caps are refused."""
    env = ProcRoomEnv(rooms=["bathroom_01", "kitchen_01"], frame_size_px=32, fixed_arrangement=True)

    def starts() -> list[int]:
        out = []
        for seed in range(12):
            env.reset(seed=seed)
            out.append(env.episode.optimal_steps)
        return out

    try:
        free = starts()
        assert max(free) > 3, free
        env.set_max_start_steps(3)
        capped = []
        for s in range(12):
            env.reset(seed=s)
            capped.append(env.episode.optimal_steps)
            assert int(env.paths.steps(env.state)) == env.episode.optimal_steps
        assert max(capped) <= 3 and min(capped) >= 1, capped
        given = Episode(**{**dataclasses.asdict(env.episode)})
        env.reset(seed=0, options={"episode": given})
        assert env.episode == given
        env.set_max_start_steps(None)
        assert starts() == free
        for bad in (0, -2, 2.5, True):
            with pytest.raises(ValueError, match="max_start_steps must be None or an integer >= 1"):
                env.set_max_start_steps(bad)
    finally:
        env.close()
    with pytest.raises(ValueError, match="max_start_steps"):
        ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=32, max_start_steps=0)


def test_truncation_at_max_steps():
    env = ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=32, max_steps=3)
    env.reset(seed=0)
    out = [env.step(ROTATE_LEFT) for _ in range(3)]
    assert [o[3] for o in out] == [False, False, True] and not any(o[2] for o in out)


@pytest.mark.parametrize("action", [7, -1, "MoveAhead", 1.5, True])
def test_invalid_action(env, action):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action"):
        env.step(action)


def test_bad_configuration_errors():
    with pytest.raises(ValueError, match="unknown room 'kitchen_99'"):
        ProcRoomEnv(rooms=["kitchen_99"])
    with pytest.raises(ValueError, match="unknown target class 'sofa_cushion'"):
        ProcRoomEnv(rooms=["kitchen_01"], targets=["sofa_cushion"])
    with pytest.raises(ValueError, match="frame_size_px"):
        ProcRoomEnv(rooms=["kitchen_01"], frame_size_px=0)
    with pytest.raises(ValueError, match="unknown option 'frame_size'.*frame_size_px"):
        mvfm.envs.make("procroom", frame_size=64)
    with pytest.raises(ValueError, match="unknown modality 'normals'"):
        ProcRoomEnv(rooms=["kitchen_01"], modalities=["rgb", "normals"])
    with pytest.raises(LookupError, match="no env named 'procrom'.*procroom"):
        mvfm.envs.make("procrom")


def test_observation_contract(env):
    obs, info = env.reset(seed=5)
    assert obs["rgb"].dtype == np.uint8 and obs["rgb"].shape == (64, 64, 3)
    assert obs["depth"].dtype == np.float32 and (obs["depth"] > 0).all()
    assert env.class_names[int(obs["target"])] == info["target_name"]
    classes = env.instance_classes()
    assert np.array_equal(classes[obs["instance"]], obs["semantic"])
    valid = obs["box_instances"] >= 0
    for (x0, y0, x1, y1), iid in zip(obs["boxes"][valid], obs["box_instances"][valid]):
        ys, xs = np.nonzero(obs["instance"] == iid)
        assert (x0, y0, x1, y1) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    for key in ("success", "pose", "geodesic_distance_m", "optimal_path_length_m", "optimal_steps", "state_key"):
        assert key in info
    assert info["geodesic_distance_m"] == pytest.approx(info["optimal_path_length_m"])
    assert ACTIONS[DONE] == "Done" and len(ACTIONS) == 7


def test_offline_mode_is_bit_identical(tmp_path):
    kwargs = dict(rooms=["bathroom_02"], frame_size_px=32, fixed_arrangement=True,
                  modalities=["rgb", "depth", "semantic", "instance", "boxes"])
    live = ProcRoomEnv(**kwargs)
    offline = ProcRoomEnv(**kwargs, offline_cache_dir=str(tmp_path))
    for seed in range(3):
        o1, i1 = live.reset(seed=seed)
        o2, i2 = offline.reset(seed=seed)
        assert i1["state_key"] == i2["state_key"]
        assert i1["frame_table"] == "" and i1["frame_index"] == -1  # live mode has no frame table
        for a in [0, 1, 0, 3, 2, 0, 5, 4]:
            for k in o1:
                assert np.array_equal(o1[k], o2[k]), k
            # the frame table the learner reads whole: row frame_index is this observation's frame
            assert np.array_equal(np.load(i2["frame_table"], mmap_mode="r")[i2["frame_index"]], o2["rgb"])
            o1, *_ = live.step(a)
            o2, _, _, _, i2 = offline.step(a)
    assert len(list(tmp_path.iterdir())) == 1  # one cache folder, no temp leftovers


def test_rendered_frames_are_gl_s_own_read_back_and_a_cached_camera_changes_nothing():
    """rgb comes from an RGBA read-back with alpha dropped, and camera matrices are cached per pose: both must give
    exactly what GL reads back as RGB for a camera computed afresh, at every size and for both stereo eyes."""
    from mvfm.envs.procroom.renderer import Renderer

    env = ProcRoomEnv(rooms=["kitchen_03"], frame_size_px=48, fixed_arrangement=True)
    env.reset(seed=0)
    scene, graph, _ = env._loaded()
    cached = env.renderer
    rng = np.random.default_rng(5)
    for size in (37, 48):
        for s in rng.integers(0, graph.num_states, 12):
            pose = graph.pose(int(s))
            for offset in (0.0, 0.065):
                fresh = Renderer(cached.fov_deg, cached.camera_height_m)  # an empty camera cache
                want = fresh.render(scene, *pose, (size, size), ("depth", "semantic", "instance"), eye_offset_m=offset)
                buf = bytearray(size * size * 3)
                fresh._fbo(size, size).read_into(buf, components=3, attachment=0, dtype="f1", alignment=1)
                want["rgb"] = np.frombuffer(buf, np.uint8).reshape(size, size, 3)
                for _ in range(2):  # the second time from the cache
                    got = cached.render(scene, *pose, (size, size), ("rgb", "depth", "semantic", "instance"),
                                        eye_offset_m=offset)
                    for k in want:
                        assert got[k].shape == want[k].shape and got[k].dtype == want[k].dtype, k
                        assert got[k].tobytes() == want[k].tobytes(), (k, size, offset)
                    assert got["rgb"].flags.c_contiguous and got["rgb"].shape == (size, size, 3)
    assert any(frame.any() for frame in (got["rgb"], got["semantic"]))  # frames with content, not blank
    env.close()


def test_worker_processes_each_make_their_own_context(tiny_procroom_kwargs):
    parent = ProcRoomEnv(**tiny_procroom_kwargs)
    parent_obs, _ = parent.reset(seed=0)  # the parent holds a GL context before the workers start
    make = functools.partial(ProcRoomEnv, **tiny_procroom_kwargs)
    vec = gym.vector.AsyncVectorEnv([make] * 2, context="forkserver")
    try:
        obs, infos = vec.reset(seed=[0, 1])
        assert np.array_equal(obs["rgb"][0], parent_obs["rgb"])
        obs, *_ = vec.step(np.array([0, 1]))
        assert obs["rgb"].shape == (2, 64, 64, 3)
    finally:
        vec.close()


def test_forked_child_of_a_rendering_parent_gets_a_clear_error(tiny_procroom_kwargs):
    import multiprocessing as mp

    ProcRoomEnv(**tiny_procroom_kwargs).reset(seed=0)
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_render_in_child, args=(tiny_procroom_kwargs, queue))
    proc.start()
    message = queue.get(timeout=60)
    proc.join(timeout=60)
    assert "forkserver" in message and "fork" in message


def _render_in_child(kwargs, queue):
    try:
        ProcRoomEnv(**kwargs).reset(seed=0)
        queue.put("rendered")
    except Exception as exc:  # the error must arrive instead of a deadlock
        queue.put(str(exc))


def test_missing_gl_libraries_message(monkeypatch):
    import ctypes.util

    from mvfm.envs.procroom import gl

    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    monkeypatch.setattr(gl.os.path, "exists", lambda p: False)
    with pytest.raises(gl.GLUnavailableError, match="apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri"):
        gl.require_gl()


def test_step_epsilon_below_grid_resolution():
    # the action-count tie-break must never outweigh a real difference in path length
    a, b = np.meshgrid(np.arange(60), np.arange(60))
    lengths = np.unique(np.round(GRID_M * (a + b * np.sqrt(2)), 9))
    assert np.diff(lengths).min() > 1000 * STEP_EPS


def test_torch_triton_import_after_rendering_does_not_crash():
    # Mesa's llvmpipe and triton each load an LLVM; loading them in the wrong order segfaults the process
    import subprocess
    import sys

    pytest.importorskip("triton")
    code = ("from mvfm.envs.procroom.env import ProcRoomEnv\n"
            "ProcRoomEnv(rooms=['bathroom_01'], frame_size_px=32).reset(seed=0)\n"
            "import triton.runtime\nprint('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_an_env_made_in_one_thread_renders_in_another(tiny_procroom_kwargs):
    """EGL contexts are per thread: the RL collector thread steps in-process envs that the main thread made."""
    import threading

    env = ProcRoomEnv(**tiny_procroom_kwargs)
    main_obs, _ = env.reset(seed=3)  # renders in this thread first
    out = {}

    def other():
        try:
            out["obs"], _ = env.reset(seed=3)
            out["next"], *_ = env.step(1)
        except Exception as exc:  # surfaced below
            out["error"] = exc

    t = threading.Thread(target=other)
    t.start()
    t.join()
    assert "error" not in out, out.get("error")
    assert np.array_equal(out["obs"]["rgb"], main_obs["rgb"])
    env.step(1)  # and back in this thread
    env.reset(seed=3)
    assert np.array_equal(env.step(1)[0]["rgb"], out["next"]["rgb"])


def test_target_image_offline_is_its_frame_table_row(tmp_path):
    """The optional target image (TDRL) in offline-graph mode: ``target_frame_index`` is the target-view state's row
    of ``frame_table``, and the ``target_rgb`` observation is that row, the same all episode."""
    env = ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=16, fixed_arrangement=True,
                      modalities=["rgb", "target_rgb"], offline_cache_dir=str(tmp_path))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=1)
    table = np.load(info["frame_table"], mmap_mode="r")
    row = info["target_frame_index"]
    assert info["target_state_key"] == f"{env.scene.key}:{row}" and env.paths.goal[row]
    assert np.array_equal(obs["target_rgb"], table[row])
    obs2, _, _, _, info2 = env.step(ROTATE_LEFT)
    assert info2["target_frame_index"] == row and np.array_equal(obs2["target_rgb"], obs["target_rgb"])
    with pytest.raises(ValueError, match="unknown modality 'target_rgb'"):
        validate_modalities(["rgb", "target_rgb"])  # only envs that render it accept it
