"""RL training throughput (env steps/s) and per-step inference time of the MVFM policy.

For every combination of heads (none vs det,seg,dep), meta-SGD on/off, frame size, num_envs and overlap this
trains for ``--warmup`` updates (the first fills the whole-scene feature table in offline-graph mode; configs
with the same frozen weights share it), then times ``--updates`` updates and reports medians over them: env
steps/s of the whole update (collection + learning), of the learner alone, where the features came from (table,
per-state cache with its hit rate in the timed window), and the median per-step inference time of the
evaluation agent (frozen backbone and heads included, no cache: the paper's Table I column). Denormals are
flushed to zero, as in ``mvfm rl fit``.

Memory and disk go into the JSON too: the peak resident memory of the process after each config (``getrusage``:
it only rises, so the first config that fills or maps the tables sets it), the peak of its largest ended child
process (env workers, renderers; a forked child counts the pages it shares with this process),
the resident memory at the end split into anonymous and file pages (feature tables are memory-mapped: their pages
in use are file pages), and the disk of ``--feature-table-dir`` and of ``--cache-dir``. Run it with more scenes
(``--rooms``) to see how each grows with them.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import statistics
import time
import warnings

from mvfm.bench._memory import folder_mb, peak_rss_mb, rss_mb


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mvfm.commands import deprecated_alias, switch_option

    p.add_argument("--env", default="procroom", help="env name (default procroom in offline-graph mode)")
    p.add_argument("--rooms", default="bathroom_01", help="comma-separated room ids")
    p.add_argument("--heads", default="none;det,seg,dep", help="';'-separated head sets ('none' = baseline)")
    switch_option(p, "meta", [False, True], "meta-SGD")
    p.add_argument("--frame-sizes-px", default="128,224", help="comma-separated frame heights and widths in pixels")
    p.add_argument("--num-envs", default="1,2,10", help="env worker counts")
    p.add_argument("--backbone", default="resnet18", help="timm backbone of the frozen feature extractor")
    p.add_argument("--warmup", type=int, default=30, help="updates before timing (fill the feature cache)")
    p.add_argument("--updates", type=int, default=10, help="timed updates")
    p.add_argument("--inference-steps", type=int, default=20, help="timed agent steps per config")
    p.add_argument("--vector-env", default="async", choices=("async", "sync"), help="env workers: processes "
                   "(async) or in the learner process (sync), as rl.vector_env")
    p.add_argument("--precision", default="fp32", choices=("fp32", "bf16"),
                   help="model.frozen_precision: storage of the frozen backbone and head trunks")
    switch_option(p, "overlap", [True], "the collector thread overlapping the learner")
    switch_option(p, "feature-table", True, "whole-scene feature tables in offline-graph mode (off: per-state LRU "
                  "cache only)")
    p.add_argument("--offline-cache-dir", default="runs/offline_cache",
                   help="offline-graph frame cache of ProcRoom (env.offline_cache_dir)")
    p.add_argument("--feature-table-dir", default=None,
                   help="rl.feature_table_dir: load/persist the feature tables there, memory-mapped (default: none, "
                        "every run fills them and holds them in memory, so table_fill_s is the fill time)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the learner")
    p.add_argument("--profile", action="store_true", help="split the first configuration's timed updates into "
                   "their parts (waiting for the rollout, the loss with meta-SGD's inner steps, backward, optimizer "
                   "step, publishing the weights) and list the costliest operators of every thread (the overlapped "
                   "collector's too), with torch.profiler")
    switch_option(p, "imitation", [False], "the imitation stage (DAgger, beta 0.5, cross-entropy to the oracle)")
    deprecated_alias(p, "--sizes", "--frame-sizes-px")
    deprecated_alias(p, "--cache-dir", "--offline-cache-dir")
    p.add_argument("--quick", action="store_true",
                   help="smoke test: 64 px, num_envs 2, 2 warm-up and 2 timed updates")


def _config(args, heads: str, meta: bool, size: int, num_envs: int, overlap: bool = True, imitation: bool = False):
    from mvfm.rl.config import load_config

    names = [] if heads == "none" else heads.split(",")
    overrides = [
        f"env.name={args.env}", f"env.frame_size_px={size}", "env.max_steps=50", "env.fixed_arrangement=true",
        f"env.offline_cache_dir={args.offline_cache_dir}", f"model.backbone={args.backbone}",
        f"heads.names=[{','.join(names)}]", f"rl.meta={str(meta).lower()}", f"rl.num_envs={num_envs}",
        f"rl.vector_env={args.vector_env}", "trainer.tracking_uri=null", f"rl.overlap={str(overlap).lower()}",
        f"rl.feature_table={str(_settings(getattr(args, 'feature_table', True))[-1]).lower()}",
        f"model.frozen_precision={getattr(args, 'precision', 'fp32')}",
        f"rl.feature_table_dir={getattr(args, 'feature_table_dir', None) or 'null'}",
    ]
    if args.env == "procroom" and args.rooms:
        overrides.append(f"env.rooms=[{args.rooms}]")
    if imitation:  # a stage longer than the benchmark: every timed update imitates
        overrides.append("rl.imitation_updates=1000000000")
    return load_config(None, overrides)


def _memory(args) -> dict:
    """Peak and final resident memory of the benchmark and the disk of its table and frame folders (MiB)."""
    now = rss_mb() or {}
    return {"peak_rss_mb": peak_rss_mb(), "peak_rss_children_mb": peak_rss_mb(children=True),
            "rss_mb": now.get("rss"), "rss_anon_mb": now.get("anon"), "rss_file_mb": now.get("file"),
            "table_dir_mb": folder_mb(getattr(args, "feature_table_dir", None)),
            "offline_cache_mb": folder_mb(args.offline_cache_dir)}


PARTS = ("wait for rollout", "loss", "backward", "optimizer step", "publish")
"""The parts of a learner update that ``--profile`` times."""


def _one(args, heads: str, meta: bool, size: int, num_envs: int, overlap: bool, tables: dict,
         imitation: bool = False, profile: bool = False) -> dict:
    import numpy as np
    import torch

    from mvfm.rl.agent import MVFMAgent
    from mvfm.rl.build import probe_env
    from mvfm.rl.config import to_dict
    from mvfm.rl.features import frozen_fingerprint
    from mvfm.rl.lightning import MVFMLightning
    from mvfm.rl.rollout import RolloutDataset

    cfg = _config(args, heads, meta, size, num_envs, overlap, imitation)
    env_info = probe_env(cfg.env)
    torch.manual_seed(0)  # the same frozen weights for every config of one heads set and size: tables are shared
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = MVFMLightning(to_dict(cfg), env_info.to_dict())
    collector = module._collector()
    collector.expert_prob = 0.5 if imitation else 0.0
    if collector.table is not None:
        key = frozen_fingerprint(module.model)
        if key in tables:
            collector.table.share(tables[key])
        else:
            tables[key] = collector.table
    dataset = RolloutDataset(lambda: collector, overlap=overlap)
    rollouts = iter(dataset)
    opt = module.configure_optimizers()

    from torch.profiler import ProfilerActivity, record_function

    profiler = torch.profiler.profile(activities=[ProfilerActivity.CPU]) if profile else None

    def part(name: str):
        return record_function(name) if profiler is not None else contextlib.nullcontext()

    def update():
        t0 = time.perf_counter()
        with part("wait for rollout"):
            rollout = next(rollouts)
        t1 = time.perf_counter()
        with part("loss"):
            out = module.rollout_loss(rollout)
        opt.zero_grad()
        with part("backward"):
            out["loss"].backward()
        with part("optimizer step"):
            torch.nn.utils.clip_grad_norm_(module.model.parameters(), cfg.rl.max_grad_norm)
            opt.step()
        with part("publish"):
            dataset.publish(module.model)
        return rollout.env_steps, t1 - t0, time.perf_counter() - t1

    try:
        t_fill = time.perf_counter()
        for _ in range(args.warmup):
            update()
        warmup_s = time.perf_counter() - t_fill
        cache, table = collector.cache, collector.table
        hits0, misses0 = (cache.hits, cache.misses) if cache else (0, 0)
        lookups0 = table.lookups if table else 0
        total, learn, update_ms = [], [], []
        if profiler is not None:
            profiler.start()
        for _ in range(args.updates):
            steps, t_wait, t_learn = update()
            total.append(steps / (t_wait + t_learn))
            learn.append(steps / t_learn)
            update_ms.append(1000 * (t_wait + t_learn))
        if profiler is not None:
            profiler.stop()
        hit_rate = None
        table_lookups = (table.lookups - lookups0) if table else 0
        if cache is not None:
            n = (cache.hits - hits0) + (cache.misses - misses0)
            hit_rate = (cache.hits - hits0) / max(1, n) if n else None
        # per-step inference of the evaluation agent on real frames (no feature cache)
        agent = MVFMAgent(module.model, cfg, env_info)
        obs = collector.obs
        one = {k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0]
        agent.reset(one, {})
        times = []
        for _ in range(args.inference_steps):
            t0 = time.perf_counter()
            agent.act(one, {})
            times.append((time.perf_counter() - t0) * 1e3)
    finally:
        dataset.close()
    source = "table" if table_lookups else ("cache" if cache is not None else "none")
    return {
        "heads": heads, "meta": meta, "imitation": imitation, "frame_size_px": size, "num_envs": num_envs, "overlap": overlap,
        "env_steps_per_s": statistics.median(total), "learner_env_steps_per_s": statistics.median(learn),
        "features": source, "cache_hit_rate": hit_rate,
        "table_states": len(table) if table else 0, "table_fill_s": table.fill_s if table else 0.0,
        "warmup_s": warmup_s, "cache_states": len(cache) if cache else 0,
        "inference_ms_per_step": float(np.median(times)), "fusion_in_channels": module.model.fusion_in_channels,
        "frozen_precision": module.model.frozen_precision, "peak_rss_mb": peak_rss_mb(),
        **({"profile": _profile_summary(profiler, args.updates, statistics.median(update_ms))} if profiler else {}),
    }


def _profile_summary(profiler, updates: int, update_ms: float) -> dict:
    """Each part's ms per update (:data:`PARTS`) and the costliest operators by their own ms per update."""
    from mvfm.bench._profile import profile_summary

    return {"updates": updates, **profile_summary(profiler, list(PARTS), updates, update_ms, "update")}


def _settings(value: bool | list[bool] | str) -> list[bool]:
    """The on/off settings to run: the switch's list (``--meta --no-meta``), one bool, or ``"on,off"`` text."""
    if isinstance(value, str):
        parts = [v.strip() for v in value.split(",")]
        if any(v not in ("on", "off") for v in parts):
            raise ValueError(f"on/off settings must be on, off or on,off; got {value!r}")
        return [v == "on" for v in parts]
    return list(value) if isinstance(value, (list, tuple)) else [bool(value)]


def run(args: argparse.Namespace) -> dict:
    import torch

    torch.set_num_threads(args.threads)
    if args.quick:
        args.frame_sizes_px, args.num_envs, args.warmup, args.updates, args.inference_steps = "64", "2", 2, 2, 5
    heads_sets = [h.strip() for h in args.heads.split(";") if h.strip()]
    metas = _settings(args.meta)
    sizes = [int(s) for s in args.frame_sizes_px.split(",")]
    envs = [int(n) for n in args.num_envs.split(",")]
    overlaps = _settings(args.overlap)
    imitations = _settings(getattr(args, "imitation", [False]))
    torch.set_flush_denormal(True)
    tables: dict = {}  # feature tables by frozen-weight fingerprint (``table_fill_s`` is the first config's)
    rows: list[dict] = []
    print(f"{'heads':12} {'meta':4} {'imit':4} {'px':>4} {'envs':>4} {'ovl':>3} {'steps/s':>9} {'learner/s':>9} "
          f"{'features':>8} {'fill s':>6} {'ms/step':>8}")
    for heads, meta, size, n, ovl, imit in itertools.product(heads_sets, metas, sizes, envs, overlaps, imitations):
        row = _one(args, heads, meta, size, n, ovl, tables, imit, profile=bool(getattr(args, "profile", False))
                   and not rows)
        rows.append(row)
        feat = row["features"]
        if feat == "cache" and row["cache_hit_rate"] is not None:
            feat = f"hit {row['cache_hit_rate']:.2f}"
        print(f"{heads:12} {'on' if meta else 'off':4} {'on' if imit else 'off':4} {size:>4} {n:>4} {'on' if ovl else 'off':>3} "
              f"{row['env_steps_per_s']:>9.0f} {row['learner_env_steps_per_s']:>9.0f} {feat:>8} "
              f"{row['table_fill_s']:>6.1f} {row['inference_ms_per_step']:>8.1f}", flush=True)
    profiled = rows[0].get("profile") if rows else None
    if profiled:
        print(f"  profile of the first configuration ({profiled['updates']} updates, "
              f"{profiled['median_ms_per_update']:.1f} ms/update under the profiler):")
        for row in profiled["parts"]:
            print(f"    {row['part']:<18} {row['ms_per_update']:>8.1f} ms  {row['share_of_update']:>6.1%}")
        for op in profiled["top_operators"]:
            print(f"    {op['operator']:<40} {op['self_ms_per_update']:>8.1f} ms  {op['share_of_update']:>6.1%}  "
                  f"{op['calls_per_update']:>7.0f} calls")
    memory = _memory(args)
    disk = memory["table_dir_mb"]
    print(f"peak RSS {memory['peak_rss_mb']:.0f} MiB (largest ended child process {memory['peak_rss_children_mb']:.0f}); "
          f"feature tables on disk: {'none (in memory)' if disk is None else f'{disk:.0f} MiB'}", flush=True)
    return {"benchmark": "rl", "backbone": args.backbone, "env": args.env, "rooms": args.rooms,
            "warmup_updates": args.warmup, "timed_updates": args.updates, "vector_env": args.vector_env,
            "precision": args.precision, "torch_threads": torch.get_num_threads(), "rows": rows, **memory}
