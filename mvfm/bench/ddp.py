"""The same rl fit on 1 and on N processes (Lightning DDP, gloo on a CPU): env steps/s and the N-vs-1 ratio.

Every run is a child ``python -m mvfm.cli rl fit`` of the same config (``--tracking-uri none``, a temporary run
folder), one per process count and repeat, one after the other on the same machine. Each trains ``--warmup`` +
``--updates`` updates with one status line and one CSV row per update. Timing and counts are read from the run's
outputs, not from around the child: ``<run>/csv/metrics.csv`` (``train/env_steps``, every rank's, and
``train/update_s``, rank 0's wall time from the end of one update to the end of the next, collection + learning),
the JSON ``rl fit`` prints, and ``<run>/ranks/rank-R.json`` (each rank's own env steps). The warm-up updates (the
first fills the feature tables in offline-graph mode, or maps them from ``rl.feature_table_dir``) are left out.

``--per-rank-envs split`` keeps the run's envs at ``--total-envs`` (``rl.num_envs`` = total / processes on each
rank), so N processes do the work of one with the same envs; ``same`` gives every rank ``--total-envs`` envs (N
times the envs, N times the env steps per update). A row's ``ratio_vs_1`` is its median env steps/s over that of
the 1-process run.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

EXAMPLES = """\
examples:
  mvfm bench ddp                     # 1 against 2 processes on configs/tiny.yaml, 2 envs in all, no heads
  mvfm bench ddp --processes 1,2 --total-envs 4 --per-rank-envs split,same --updates 20 --repeats 3
  mvfm bench ddp --heads det,seg,dep --meta --pretrained latest --total-envs 4
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mvfm.commands import switch_option

    p.epilog = EXAMPLES
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides of every run, as rl fit's")
    p.add_argument("--config", default="configs/tiny.yaml", help="rl fit --config; 'none': the config's "
                   "defaults and the overrides alone (default configs/tiny.yaml)")
    p.add_argument("--env", default=None, help="rl fit --env (default: the config's)")
    p.add_argument("--heads", default="none", help="rl fit --heads: comma-separated heads or 'none' (default none)")
    p.add_argument("--pretrained", default=None, help="rl fit --pretrained: the folder of backbone.pt and the heads' "
                   "checkpoints, or 'latest' (default: none, freshly initialised weights)")
    switch_option(p, "meta", False, "meta-SGD")
    p.add_argument("--processes", default="1,2", help="comma-separated process counts; 1 is always run (default 1,2)")
    p.add_argument("--total-envs", type=int, default=2, help="envs of the whole run (default 2)")
    p.add_argument("--per-rank-envs", default="split", help="split (rl.num_envs = total / processes), same "
                   "(rl.num_envs = total on every rank) or split,same (default split)")
    p.add_argument("--warmup", type=int, default=3, help="updates before timing (default 3)")
    p.add_argument("--updates", type=int, default=10, help="timed updates of every run (default 10)")
    p.add_argument("--repeats", type=int, default=1, help="runs of every setting; the rows give medians (default 1)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads of every process (trainer.num_threads and OMP_NUM_THREADS; default 1)")
    p.add_argument("--runs-dir", default=None,
                   help="folder for the runs, kept (default: a temporary folder, removed at the end)")
    p.add_argument("--timeout-s", type=float, default=900, help="limit of one rl fit run in seconds (default 900)")


def fit_command(args: argparse.Namespace, processes: int, num_envs: int, run_dir: str, name: str) -> list[str]:
    """The ``rl fit`` argument list of one run (after ``python -m mvfm.cli``)."""
    cmd = ["rl", "fit", "--heads", args.heads, "--meta" if args.meta else "--no-meta", "--tracking-uri", "none"]
    if args.config != "none":
        cmd += ["--config", args.config]
    if args.env:
        cmd += ["--env", args.env]
    if args.pretrained:
        cmd += ["--pretrained", args.pretrained]
    total = args.warmup + args.updates
    cmd += [*args.overrides, f"rl.num_envs={num_envs}", f"trainer.num_threads={args.threads}",
            f"trainer.max_steps={total}", "trainer.max_env_steps=null", "trainer.max_time=null",
            f"trainer.checkpoint_every_n_steps={total}", "trainer.log_every_n_steps=1", "trainer.progress_bar=false",
            f"trainer.run_dir={run_dir}", f"trainer.run_name={name}", "trainer.accelerator=cpu",
            f"trainer.devices={processes}", f"trainer.strategy={'ddp' if processes > 1 else 'auto'}"]
    return cmd


def _rollout_steps(cmd: list[str]) -> int:
    """rl.rollout_steps of the config ``rl fit`` would train (validates the config before any run starts)."""
    from mvfm.cli import build_parser, parse
    from mvfm.commands.rl import fit_config

    return int(fit_config(parse(build_parser(), cmd)).rl.rollout_steps)


def _settings(args: argparse.Namespace) -> list[tuple[int, str, int]]:
    """(processes, per-rank mode, rl.num_envs) of every setting, the 1-process run first and once."""
    counts = sorted({1, *(int(n) for n in str(args.processes).split(","))})
    if counts[0] < 1:
        raise ValueError(f"--processes must be positive counts, got {args.processes!r}")
    modes = [m.strip() for m in str(args.per_rank_envs).split(",")]
    if not modes or any(m not in ("split", "same") for m in modes):
        raise ValueError(f"--per-rank-envs must be split, same or split,same; got {args.per_rank_envs!r}")
    if args.warmup < 1 or args.updates < 1 or args.repeats < 1 or args.total_envs < 1:
        raise ValueError("--warmup, --updates, --repeats and --total-envs must be at least 1 (the first update of a "
                         "run has no update_s)")
    out = [(1, "split", args.total_envs)]
    for mode in modes:
        for n in counts[1:]:
            if mode == "split" and args.total_envs % n:
                raise ValueError(f"--total-envs {args.total_envs} does not split over {n} processes; give a multiple "
                                 f"of {n} or --per-rank-envs same")
            out.append((n, mode, args.total_envs // n if mode == "split" else args.total_envs))
    return out


def read_run(run_dir: Path, warmup: int, updates: int) -> dict:
    """The timed window of one finished run, from its CSV metrics and rank records."""
    rows = [r for r in csv.DictReader(open(run_dir / "csv" / "metrics.csv")) if r.get("train/env_steps")]
    rows.sort(key=lambda r: float(r["train/env_steps"]))
    if len(rows) != warmup + updates:
        raise RuntimeError(f"{run_dir}/csv/metrics.csv has {len(rows)} update rows, expected {warmup + updates}; the "
                           "run stopped early (see its status lines)")
    timed = rows[warmup:]
    update_s = [float(r["train/update_s"]) for r in timed]
    timed_steps = round(float(timed[-1]["train/env_steps"]) - float(rows[warmup - 1]["train/env_steps"]))
    ranks = sorted((run_dir / "ranks").glob("rank-*.json"))
    return {"timed_env_steps": timed_steps, "timed_s": sum(update_s),
            "env_steps_per_s": timed_steps / sum(update_s), "update_s": statistics.median(update_s),
            "rank_env_steps": [json.loads(p.read_text())["env_steps"] for p in ranks]}


def _one(args, processes: int, num_envs: int, root: str, name: str, env: dict) -> dict:
    cmd = fit_command(args, processes, num_envs, root, name)
    out = subprocess.run([sys.executable, "-m", "mvfm.cli", *cmd], env=env, capture_output=True, text=True,
                         timeout=args.timeout_s)
    if out.returncode != 0:
        raise RuntimeError(f"rl fit on {processes} process(es) failed (exit {out.returncode}): "
                           f"{out.stderr.strip().splitlines()[-1:] or ['no output']}; command: mvfm {' '.join(cmd)}")
    result = json.loads(out.stdout[out.stdout.index("{"):])
    run = read_run(Path(result["run_dir"]), args.warmup, args.updates)
    return {**run, "env_steps": result["env_steps"], "updates": result["updates"],
            "world_size": result.get("world_size", 1)}


def run(args: argparse.Namespace) -> dict:
    settings = _settings(args)
    probe = fit_command(args, 1, args.total_envs, "runs/rl", "probe")
    rollout_steps = _rollout_steps(probe)
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    rows = []
    with tempfile.TemporaryDirectory(prefix="mvfm-bench-ddp-") as tmp:
        root = args.runs_dir or tmp
        print(f"{'procs':>5} {'mode':5} {'envs/rank':>9} {'envs':>4} {'repeat':>6} {'steps/s':>9} {'s/update':>9}",
              flush=True)
        for processes, mode, num_envs in settings:
            repeats = []
            for r in range(args.repeats):
                one = _one(args, processes, num_envs, root, f"p{processes}-{mode}-e{num_envs}-r{r}", env)
                repeats.append(one)
                print(f"{processes:>5} {mode:5} {num_envs:>9} {processes * num_envs:>4} {r:>6} "
                      f"{one['env_steps_per_s']:>9.1f} {one['update_s']:>9.3f}", flush=True)
            rows.append({"processes": processes, "per_rank_envs": mode if processes > 1 else "-",
                         "num_envs_per_rank": num_envs, "total_envs": processes * num_envs,
                         "env_steps_per_update": rollout_steps * processes * num_envs,
                         "env_steps_per_s": statistics.median(r["env_steps_per_s"] for r in repeats),
                         "update_s": statistics.median(r["update_s"] for r in repeats), "repeats": repeats})
    base = rows[0]["env_steps_per_s"]
    for row in rows:
        row["ratio_vs_1"] = row["env_steps_per_s"] / base
    for row in rows[1:]:
        print(f"{row['processes']} processes ({row['per_rank_envs']}, {row['num_envs_per_rank']} envs each): "
              f"{row['ratio_vs_1']:.2f}x the env steps/s of 1 process with {rows[0]['total_envs']} envs", flush=True)
    return {"benchmark": "ddp", "config": args.config, "env": args.env, "heads": args.heads, "meta": bool(args.meta),
            "pretrained": args.pretrained,
            "overrides": list(args.overrides), "rollout_steps": rollout_steps, "total_envs": args.total_envs,
            "warmup_updates": args.warmup, "timed_updates": args.updates, "repeats": args.repeats,
            "torch_threads": args.threads, "rows": rows}
