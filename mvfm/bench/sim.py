"""Simulator throughput: step+render frames/s in one process, with N worker processes, and offline mode."""

from __future__ import annotations

import functools
import os
import statistics
import tempfile
import time
from typing import Any

import numpy as np

MODALITIES = ["rgb", "depth", "semantic"]
ROOMS = ["kitchen_01", "living_room_01", "bedroom_01", "bathroom_01"]

TARGET_FPS_224 = 1000
"""rgb + depth + semantic frames per second at 224 px in one process that the simulator aims at."""


def add_arguments(parser) -> None:
    from mvfm.commands import deprecated_alias

    parser.add_argument("--frame-sizes-px", default="128,224", help="comma-separated frame heights and widths in pixels")
    deprecated_alias(parser, "--sizes", "--frame-sizes-px")
    parser.add_argument("--steps", type=int, default=1000, help="steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per configuration (median reported)")
    parser.add_argument("--workers", default="1,2,4", help="worker-process counts for the vectorised run")
    parser.add_argument("--quick", action="store_true", help="tiny run for smoke tests")


def _make(size: int, **extra):
    from mvfm.envs.procroom.env import ProcRoomEnv

    return ProcRoomEnv(rooms=ROOMS, frame_size_px=size, modalities=MODALITIES, max_steps=10_000,
                       arrangements_per_room=2, **extra)


def _make_worker(size: int, gl_threads: int):
    # set before this worker creates its GL context: llvmpipe sizes its thread pool from it
    os.environ["LP_NUM_THREADS"] = str(gl_threads)
    return _make(size)


def _single(size: int, steps: int, repeats: int, **extra) -> list[float]:
    env = _make(size, **extra)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(repeats):
        actions = rng.integers(0, 6, steps)  # motion actions only: no episode ends inside the timing
        t = time.perf_counter()
        for a in actions:
            env.step(int(a))
        rates.append(steps / (time.perf_counter() - t))
    env.close()
    return rates


def _vector(size: int, workers: int, steps: int, repeats: int) -> list[float]:
    import gymnasium as gym

    # one rasteriser thread per worker once the workers alone fill the cores (no oversubscription)
    threads = max(1, (os.cpu_count() or 1) // workers)
    vec = gym.vector.AsyncVectorEnv([functools.partial(_make_worker, size, threads)] * workers, context="forkserver")
    vec.reset(seed=list(range(workers)))
    rng = np.random.default_rng(0)
    rates = []
    n_batches = max(1, steps // workers)
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n_batches):
            vec.step(rng.integers(0, 6, workers))
        rates.append(n_batches * workers / (time.perf_counter() - t))
    vec.close()
    return rates


def _resets(size: int, n: int) -> list[float]:
    env = _make(size)
    out = []
    for seed in range(n):
        t = time.perf_counter()
        env.reset(seed=seed)
        out.append(time.perf_counter() - t)
    return out


def run(args) -> dict:
    from mvfm.envs.procroom import gl

    sizes = [int(s) for s in args.frame_sizes_px.split(",")]
    steps, repeats = (100, 1) if args.quick else (args.steps, args.repeats)
    workers = [int(w) for w in args.workers.split(",")] if not args.quick else [2]
    result: dict[str, Any] = {"renderer": gl.renderer_name(), "cpu_count": os.cpu_count(), "modalities": MODALITIES,
              "single_process_fps": {}, "vector_fps": {}, "offline_steps_per_s": {}, "reset_s_median": {}}
    print(f"renderer: {result['renderer']}  cores: {result['cpu_count']}  modalities: {'+'.join(MODALITIES)}")
    for size in sizes:
        r = _single(size, steps, repeats)
        result["single_process_fps"][size] = statistics.median(r)
        print(f"{size:4d}px  one process           {statistics.median(r):8.0f} frames/s (median of {len(r)})")
        for w in workers:
            r = _vector(size, w, steps, repeats)
            result["vector_fps"][f"{size}px_{w}workers"] = statistics.median(r)
            print(f"{size:4d}px  {w} worker processes    {statistics.median(r):8.0f} frames/s")
        with tempfile.TemporaryDirectory() as cache:
            t = time.perf_counter()
            env = _make(size, fixed_arrangement=True, offline_cache_dir=cache)
            env.reset(seed=0)
            build = time.perf_counter() - t
            del env
            r = _single(size, steps, repeats, fixed_arrangement=True, offline_cache_dir=cache)
        result["offline_steps_per_s"][size] = statistics.median(r)
        print(f"{size:4d}px  offline-graph lookup  {statistics.median(r):8.0f} steps/s  (cache built in {build:.1f} s)")
        resets = _resets(size, 4 if args.quick else 12)
        result["reset_s_median"][size] = statistics.median(resets)
        print(f"{size:4d}px  reset (new arrangement: success states + shortest paths) {statistics.median(resets):.2f} s median")
    floor = result["single_process_fps"].get(224)
    if floor is not None:
        result["target_frames_per_s_224"] = TARGET_FPS_224
        print(f"target: >= {TARGET_FPS_224} frames/s at 224px in one process -> "
              f"{'met' if floor >= TARGET_FPS_224 else 'NOT met'} ({floor:.0f})")
        print("reference: AI2-THOR does about 13-22 actions/s per process at 300px on a GPU workstation")
    return result
