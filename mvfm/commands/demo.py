"""``mvfm demo``: the whole pipeline at small scale on the CPU (what ``make demo`` runs).

1. simulator: render a room sheet, walk the oracle (frames, mp4, top-down map), measure frames/s;
2. pretraining of the three heads on one backbone (``pretrain/demo.yaml``);
3. ``mvfm rl fit --heads det,seg,dep`` on one room (``configs/demo.yaml``: an imitation stage, then RL);
4. ``mvfm rl eval`` of the trained agent, the random agent and the oracle on the same episodes: new episodes in
   the room it trained in, and the fixed test episodes of unseen rooms.

Each stage runs the real CLI in a subprocess, so what the demo does is exactly what a user types.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from mvfm.perception.latest import LATEST_FILE, read_latest
from mvfm.tracking import tracking_uri_in

FULL_SCALE = """Full scale (hours to days; a GPU helps):
  mvfm pretrain all                                   # pretrain/all.yaml: resnet50, 16k frames of 128^2
  mvfm rl fit --heads det,seg,dep --pretrained latest env.frame_size_px=224 rl.num_envs=10   # 10 workers, as the paper
  mvfm pretrain all --recipe pretrain/cpu_nav.yaml --runs-dir runs/cpu_nav   # or the 2-hour recipe on 2 CPU cores:
  mvfm rl fit --heads det,seg,dep --config configs/cpu_nav.yaml --pretrained runs/cpu_nav/pretrain/latest.json
  mvfm rl eval --checkpoint runs/rl/<run>/checkpoints/<last>.ckpt   # all 1200 test episodes, 200-step limit
  mvfm rl eval --sweep runs/rl/<run>                  # SR/SPL vs training steps (paper Fig. 3)"""


DEMO_ROOMS = ("bathroom_01",)
"""The rooms of configs/demo.yaml (the seen-room evaluation samples new episodes in them)."""
EXPECTED_SEEN_SR_PCT = (88.0, 99.0)
"""The lowest and highest seen-room SR of the trained agent over the demo runs in docs/results/demo.md that
record their seed (a test keeps the two equal)."""


@dataclass(frozen=True)
class FinishedDemo:
    """The trained parts of a finished ``mvfm demo --out`` folder."""

    pretrained: Path
    """Its pretraining run folder (backbone.pt, <head>.pt)."""
    checkpoint: Path
    """Its policy's last checkpoint (``runs/rl/demo/checkpoints/last.ckpt``)."""
    room: str
    """The room the policy trained in."""


def finished_demo(out: str | os.PathLike) -> FinishedDemo | None:
    """The pretraining run and policy checkpoint of the demo folder ``out``, or None when it holds no finished
    pretraining and rl fit (a missing folder, a run stopped early)."""
    runs = Path(out) / "runs"
    checkpoint = runs / "rl" / "demo" / "checkpoints" / "last.ckpt"
    latest = read_latest(runs / "pretrain" / LATEST_FILE, missing_ok=True)
    if not checkpoint.is_file() or latest is None or latest.run is None or not Path(latest.run).is_dir():
        return None
    return FinishedDemo(Path(latest.run), checkpoint, DEMO_ROOMS[0])


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole pipeline at small scale: sim -> pretrain -> rl fit -> rl eval",
                       description="The whole pipeline at small scale on the CPU (what `make demo` runs): the "
                                   "simulator, pretraining of the three heads, rl fit on one room and rl eval of "
                                   "the trained, random and oracle agents, into one folder.",
                       epilog="examples:\n"
                              "  mvfm demo                                # into outputs/demo\n"
                              "  mvfm demo --seed 1 --out outputs/demo-s1   # another seed of the same recipe\n"
                              "  mvfm demo --stages eval                  # evaluate the trained agent again",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.path.join("outputs", "demo"), help="output folder")
    p.add_argument("--episodes", type=int, default=100,
                   help="evaluation episodes in the room the agent trained in (100: a 95%% CI of SR at most about "
                        "+-10 points, narrow enough to tell a trained agent at 15%% from the random agent's 0-2%%)")
    p.add_argument("--unseen-episodes", type=int, default=20,
                   help="fixed test episodes of unseen rooms (balanced over room types)")
    p.add_argument("--updates", type=int, default=1000,
                   help="updates of the rl fit run: the first 80%% imitate the oracle (DAgger), the rest are A3C "
                        "(see configs/demo.yaml)")
    p.add_argument("--stages", default="sim,pretrain,fit,eval", help="comma-separated subset of sim,pretrain,fit,eval")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the pretraining and of the rl fit run (trainer.seed of both; the evaluation "
                        "episodes stay the same); give each seed its own --out")
    p.set_defaults(handler=_demo)


def _run(cmd: list[str], log: list[str]) -> None:
    from mvfm.experiments.pipeline import run_cli

    run_cli(cmd, log, what="demo stage")


def _sim_stage(out: str) -> dict:
    import numpy as np

    from mvfm.envs.procroom.env import ProcRoomEnv
    from mvfm.envs.procroom.viz import render_sheet, walk_oracle

    env = ProcRoomEnv(rooms=["kitchen_07"], frame_size_px=300, modalities=["rgb", "depth", "semantic", "instance"])
    env.reset(seed=1)
    sheet = render_sheet(env, os.path.join(out, "sim", "kitchen_07_sheet.png"))
    walk = walk_oracle(env, os.path.join(out, "sim", "walk_kitchen_07"))
    print(f"room sheet: {sheet}")
    print(f"oracle walk to {env.episode.target}: {walk['frames'] - 1} actions, success={walk['success']}, "
          f"{walk['path_length_m']:.2f} m; frames, {walk['video']} and {walk['topdown']}")
    fps = {}
    for size in (128, 224):
        env = ProcRoomEnv(rooms=["living_room_03"], frame_size_px=size, modalities=["rgb", "depth", "semantic"],
                          max_steps=100_000, arrangements_per_room=1)
        env.reset(seed=0)
        actions = np.random.default_rng(0).integers(0, 6, 400)
        t = time.perf_counter()
        for a in actions:
            env.step(int(a))
        fps[size] = len(actions) / (time.perf_counter() - t)
        print(f"step+render rgb+depth+semantic at {size}^2: {fps[size]:.0f} frames/s (one process)")
    return {"sheet": sheet, "walk": walk, "fps": fps}


def _demo(args) -> int:
    out = args.out
    stages = set(args.stages.split(","))
    os.makedirs(out, exist_ok=True)
    log: list[str] = []
    t0 = time.perf_counter()
    runs = os.path.join(out, "runs")
    uri = tracking_uri_in(os.path.abspath(runs))
    os.makedirs(runs, exist_ok=True)
    if "sim" in stages:
        print("== 1. the embedded simulator (ProcRoom)")
        _sim_stage(out)
    if "pretrain" in stages:
        print("\n== 2. pretraining seg + dep + det on one backbone (pretrain/demo.yaml)")
        _run(["pretrain", "all", "--recipe", "pretrain/demo.yaml", "--runs-dir", runs, "--tracking-uri", uri, "--show",
              f"trainer.seed={args.seed}"], log)
    pretrained = None
    latest = read_latest(os.path.join(runs, "pretrain", LATEST_FILE), missing_ok=True)
    if latest is not None and latest.run is not None:
        pretrained = str(latest.run)
    if "fit" in stages:
        print("\n== 3. mvfm rl fit --heads det,seg,dep (configs/demo.yaml: imitation of the oracle, then RL)")
        # a demo run again into the same --out continues its run (mvfm never starts a new run in an earlier one's folder)
        resume = ["--resume"] if glob.glob(os.path.join(runs, "rl", "demo", "checkpoints", "*.ckpt")) else []
        cmd = ["rl", "fit", *resume, "--heads", "det,seg,dep", "--config", "configs/demo.yaml",
               *(["--pretrained", pretrained] if pretrained else []),
               f"trainer.run_dir={os.path.join(runs, 'rl')}", "trainer.run_name=demo", f"trainer.tracking_uri={uri}",
               f"trainer.max_steps={args.updates}", f"trainer.checkpoint_every_n_steps={max(1, args.updates // 4)}",
               f"trainer.seed={args.seed}",
               f"rl.imitation_updates={args.updates * 4 // 5}",
               f"env.offline_cache_dir={os.path.join(runs, 'offline_cache')}",
               f"rl.feature_table_dir={os.path.join(runs, 'feature_tables')}"]
        _run(cmd, log)
    if "eval" in stages:
        ckpt_dir = os.path.join(runs, "rl", "demo", "checkpoints")
        ckpts = sorted(f for f in os.listdir(ckpt_dir) if f.endswith(".ckpt")) if os.path.isdir(ckpt_dir) else []
        agents = [("oracle", ["--agent", "oracle"]), ("random", ["--agent", "random"])]
        if ckpts:
            last = "last.ckpt" if "last.ckpt" in ckpts else ckpts[-1]
            agents.append(("mvfm det+seg+dep", ["--checkpoint", os.path.join(ckpt_dir, last)]))
        seen_file = os.path.join(out, "eval", "seen_episodes.json")
        print(f"\n== 4a. mvfm rl eval on {args.episodes} episodes in the rooms it trained in ({', '.join(DEMO_ROOMS)}; "
              "new starts and targets)")
        _run(["sim", "episodes", "--rooms", ",".join(DEMO_ROOMS), "--episodes", str(args.episodes), "--seed", "7",
              "--out", seen_file], log)
        # the trained room is an offline graph whose feature tables training filled: the agent looks its frozen
        # features up instead of running the backbone every step (same actions; ms/step is then the policy's)
        seen = _evaluate(agents, ["--episodes-file", seen_file, "--offline-cache-dir",
                                  os.path.join(runs, "offline_cache"), "--feature-table-dir",
                                  os.path.join(runs, "feature_tables")], "seen", out, uri, log)
        print(f"\n== 4b. mvfm rl eval on {args.unseen_episodes} test episodes (unseen rooms of all four types: the "
              "demo trains on one bathroom, so expect little here)")
        unseen = _evaluate(agents, ["--split", "test", "--episodes", str(args.unseen_episodes)], "test", out, uri, log)
        from mvfm.experiments.pipeline import print_eval_table

        print(f"\nseen rooms ({', '.join(DEMO_ROOMS)}), {args.episodes} episodes:")
        print_eval_table(seen)
        print(f"\nunseen test rooms, {args.unseen_episodes} episodes:")
        print_eval_table(unseen, reference=True)
        _verdict(seen, unseen)
        low, high = EXPECTED_SEEN_SR_PCT
        print(f"expected of this recipe: a seen-room SR of {low:.0f}-{high:.0f}% (the range of its recorded seeds, "
              "docs/results/demo.md) and little in unseen rooms")
    minutes = (time.perf_counter() - t0) / 60
    _write_record(out, args, minutes)
    print(f"\ndemo finished in {minutes:.1f} min; outputs in {out}")
    print("\n" + FULL_SCALE)
    return 0


def _write_record(out: str, args, minutes: float) -> str:
    """``<out>/demo.json``: what ran (stages, updates, episode counts), on which code and CPU, when, how long; the
    record ``mvfm results --add-demo`` copies beside the eval reports."""
    from datetime import datetime, timezone

    from mvfm.bench._cpu import cpu_identity
    from mvfm.experiments.ablate import _git_commit
    from mvfm.files import atomic_write_json

    identity = cpu_identity()
    record = {"stages": args.stages, "updates": args.updates, "seed": args.seed, "episodes": args.episodes,
              "unseen_episodes": args.unseen_episodes, "minutes": round(minutes, 2), "commit": _git_commit()[:12],
              "cpu_model": identity["cpu_model"], "cpu_count": identity["cpu_count"],
              "date": datetime.now(timezone.utc).strftime("%Y-%m-%d")}
    path = os.path.join(out, "demo.json")
    atomic_write_json(path, record, indent=1)
    return path


def _evaluate(agents, episode_args, tag: str, out: str, uri: str, log: list[str]) -> dict:
    from mvfm.evaluation.runner import EVAL_MAX_STEPS

    reports = {}
    common = [*episode_args, "--max-steps", str(EVAL_MAX_STEPS), "--tracking-uri", uri, "--quiet", "--workers", "2"]
    for name, agent_args in agents:
        path = os.path.join(out, "eval", f"{tag}_{name.split()[0]}.json")
        _run(["rl", "eval", *agent_args, *common, "--out", path], log)
        with open(path) as f:
            reports[name] = json.load(f)
    return reports


def _verdict(seen: dict, unseen: dict) -> None:
    """Say plainly whether the trained agent beats the random one (non-overlapping 95% CIs of SR)."""
    from mvfm.experiments.pipeline import ci95

    for label, reports in (("seen rooms", seen), ("unseen rooms", unseen)):
        trained = next((r for n, r in reports.items() if n.startswith("mvfm")), None)
        if trained is None or "random" not in reports:
            continue
        lo, _ = ci95(trained["overall"], "success_rate")
        _, hi = ci95(reports["random"]["overall"], "success_rate")
        sr, rnd = trained["overall"]["success_rate"], reports["random"]["overall"]["success_rate"]
        if lo > hi:
            word = "BEATS the random agent (95% CIs of SR do not overlap)"
        elif sr > rnd:
            word = "is above the random agent, but the 95% CIs of SR overlap"
        else:
            word = "does NOT beat the random agent"
        print(f"{label}: the trained agent {word}: SR {100 * sr:.1f}% vs {100 * rnd:.1f}%")
