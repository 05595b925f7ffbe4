"""Pretraining throughput: training frames/s (forward + backward + optimizer step) of a recipe's stack.

One batch of the recipe's frames (``--recipe``, default ``pretrain/nav.yaml``: its backbone, heads, frame size and
batch size) is rendered from one train floor plan with every ground truth the heads train on, and the module takes
``--steps`` training steps on it after ``--warmup`` steps, exactly as ``mvfm pretrain`` runs them (AdamW, the
heads' losses), once per memory-format variant:

- ``channels_last``: the backbone as pretraining builds it (channels-last weights and inputs);
- ``contiguous``: the same module with NCHW weights and inputs;
- ``compiled`` (``--compile``): the backbone through ``torch.compile`` (its compile time is reported apart).

``--profile`` then runs the first variant's steps under ``torch.profiler`` and splits a step into its parts (the
backbone's forward, each head's forward and loss, the backward pass, the optimizer step) and the operators that
take the most time, so that what limits the throughput is on record beside it.

It also times what the data path costs a batch: reading it from a shard file and collating it. Each row gives
the median ms per step over the timed steps and frames/s (batch / median step), with the ratio to the first
variant; the JSON keeps the process's peak RSS and the CPU (model, capability, share left by the hypervisor).
"""

from __future__ import annotations

import argparse
import copy
import resource
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``mvfm bench pretrain``."""
    parser.add_argument("--recipe", default="pretrain/nav.yaml", help="the recipe whose stack is timed (default: "
                        "pretrain/nav.yaml)")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="recipe overrides, e.g. data.batch_size=16")
    parser.add_argument("--steps", type=int, default=10, help="timed training steps per variant (default: 10)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first (default: 2)")
    parser.add_argument("--threads", type=int, default=None, help="intra-op threads (default: the recipe's "
                        "trainer.num_threads)")
    parser.add_argument("--compile", action="store_true", help="also time the backbone through torch.compile")
    parser.add_argument("--profile", action="store_true", help="split the first variant's step into its parts "
                        "(backbone, each head's forward and loss, backward, optimizer) and its costliest operators "
                        "with torch.profiler")
    parser.add_argument("--quick", action="store_true", help="a seconds-long smoke run: 2 steps, 1 warm-up, 32px "
                        "frames of batch 4, resnet18 at 64 channels")


def _batch(recipe, ground_truth: tuple[str, ...]) -> tuple[dict[str, Any], float]:
    """One collated batch of the recipe's frames and the ms to read and collate it from a shard file."""
    from mvfm.perception.datamodule import collate_frames
    from mvfm.perception.shards import (
        GROUND_TRUTH_MODALITY,
        RenderSpec,
        build_dataset,
        load_part,
        load_shard,
        part_shards,
    )

    d = recipe.data
    modalities = tuple(dict.fromkeys(GROUND_TRUTH_MODALITY.get(g, g) for g in ground_truth if g != "rgb"))
    spec = RenderSpec(train_rooms=("bedroom_01",), holdout_rooms=("bedroom_02",),
                      train_views_per_room=d.batch_size, holdout_views_per_room=1, frame_size_px=d.frame_size_px,
                      seed=0, modalities=modalities, shard_size=d.batch_size)
    with tempfile.TemporaryDirectory() as cache:
        folder = build_dataset(spec, Path(cache), log=False)
        train = load_part(folder, "train")
        shard = part_shards(folder, "train")[0]
        times = []
        for _ in range(5):
            t = time.perf_counter()
            arrays = load_shard(folder, shard)
            collate_frames([{k: v[i] for k, v in arrays.items()} for i in range(len(arrays["rgb"]))])
            times.append(1000 * (time.perf_counter() - t))
    items = [{k: v[i] for k, v in train.items() if k != "room_index"} for i in range(len(train["rgb"]))]
    return collate_frames(items), statistics.median(times)


PARTS = ("backbone forward", "{head} forward", "{head} loss", "backward", "optimizer step")
"""The parts of a training step that ``--profile`` times (``{head}``: once per head)."""


def _time_steps(module, batch: dict[str, Any], steps: int, warmup: int, channels_last: bool,
                profiler: Any = None) -> list[float]:
    """ms of each of ``steps`` training steps after ``warmup``; with ``profiler`` (a ``torch.profiler.profile``),
    the timed steps run inside it, each part labelled as in :data:`PARTS`."""
    import contextlib

    import torch
    from torch.profiler import record_function

    def part(name: str):
        return record_function(name) if profiler is not None else contextlib.nullcontext()

    optimizer = torch.optim.AdamW([p for p in module.parameters() if p.requires_grad], lr=1e-4)
    module.train()
    times = []
    for i in range(warmup + steps):
        if profiler is not None and i == warmup:
            profiler.start()
        fresh = {k: (v.clone() if isinstance(v, torch.Tensor) else list(v)) for k, v in batch.items()}
        t = time.perf_counter()
        fresh = module.prepare_batch(fresh)
        fresh["rgb"] = fresh["rgb"].contiguous(
            memory_format=torch.channels_last if channels_last else torch.contiguous_format)
        with part("backbone forward"):
            feats = module.features(fresh["rgb"])
        total = feats.new_zeros(())
        for name, head in module.heads.items():
            with part(f"{name} forward"):
                _, preds = head(feats)
            with part(f"{name} loss"):
                total = total + module.loss_weights[name] * head.loss(preds, fresh)["loss"]
        optimizer.zero_grad(set_to_none=True)
        with part("backward"):
            total.backward()
        with part("optimizer step"):
            optimizer.step()
        if i >= warmup:
            times.append(1000 * (time.perf_counter() - t))
    if profiler is not None:
        profiler.stop()
    return times


def _profile(module, batch: dict[str, Any], steps: int, heads: list[str], top: int = 12) -> dict[str, Any]:
    """Each part's ms per step (:data:`PARTS`) and the ``top`` operators by their own ms per step, from
    ``steps`` profiled training steps of ``module``."""
    from torch.profiler import ProfilerActivity, profile

    profiler = profile(activities=[ProfilerActivity.CPU])
    times = _time_steps(module, batch, steps, 1, True, profiler=profiler)
    from mvfm.bench._profile import profile_summary

    names = [p.format(head=h) for p in PARTS for h in (heads if "{head}" in p else [""])]
    return {"steps": steps, **profile_summary(profiler, names, steps, statistics.median(times), "step", top)}


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from mvfm.perception.pretrain import build_module, ground_truth_needed
    from mvfm.perception.recipe import heads_of_target, load_recipe

    overrides = list(args.overrides)
    steps, warmup = args.steps, args.warmup
    if args.quick:
        overrides += ["data.frame_size_px=32", "data.batch_size=4", "backbone.name=resnet18",
                      "backbone.out_channels=64"]
        steps, warmup = 2, 1
    recipe = load_recipe(args.recipe, overrides)
    torch.manual_seed(0)
    threads = args.threads or recipe.trainer.num_threads
    if threads:
        torch.set_num_threads(threads)
    module = build_module(recipe, heads_of_target("all"))
    batch, data_ms = _batch(recipe, ground_truth_needed(module))
    size, batch_size = recipe.data.frame_size_px, recipe.data.batch_size
    print(f"recipe {args.recipe}: {recipe.backbone.name} ({recipe.backbone.feature_stage}, "
          f"{recipe.backbone.out_channels} ch) + {', '.join(module.heads)} at {size}px, batch {batch_size}, "
          f"{torch.get_num_threads()} threads; {steps} timed steps after {warmup}")
    rows: list[dict[str, Any]] = []
    variants: list[tuple[str, Any, bool]] = [("channels_last", module, True)]
    contiguous = copy.deepcopy(module).to(memory_format=torch.contiguous_format)
    variants.append(("contiguous", contiguous, False))
    compile_s = None
    if args.compile:
        compiled = copy.deepcopy(module)
        compiled.backbone = torch.compile(compiled.backbone)
        t = time.perf_counter()
        _time_steps(compiled, batch, 1, 0, True)  # the first call compiles
        compile_s = time.perf_counter() - t
        variants.append(("compiled", compiled, True))
    for name, variant, channels_last in variants:
        times = _time_steps(variant, batch, steps, warmup, channels_last)
        median = statistics.median(times)
        rows.append({"variant": name, "median_ms_per_step": median, "frames_per_s": 1000 * batch_size / median,
                     "steps": len(times)})
    base = rows[0]["frames_per_s"]
    for row in rows:
        row["ratio_to_channels_last"] = row["frames_per_s"] / base
        print(f"  {row['variant']:<14} {row['median_ms_per_step']:9.1f} ms/step  {row['frames_per_s']:8.1f} frames/s"
              f"  x{row['ratio_to_channels_last']:.2f}")
    if compile_s is not None:
        print(f"  (torch.compile took {compile_s:.0f} s before its first step)")
    print(f"  data: reading and collating a batch from its shard {data_ms:.1f} ms "
          f"({data_ms / rows[0]['median_ms_per_step']:.1%} of a step, in the training process without workers)")
    profiled = None
    if args.profile:
        profiled = _profile(variants[0][1], batch, steps, list(module.heads))
        print(f"  profile of {rows[0]['variant']} ({profiled['steps']} steps, {profiled['median_ms_per_step']:.1f} "
              "ms/step under the profiler):")
        for part in profiled["parts"]:
            print(f"    {part['part']:<22} {part['ms_per_step']:9.1f} ms  {part['share_of_step']:6.1%}")
        print("    costliest operators (own time):")
        for op in profiled["top_operators"]:
            print(f"    {op['operator'][:48]:<48} {op['self_ms_per_step']:9.1f} ms  {op['share_of_step']:6.1%}"
                  f"  {op['calls_per_step']:6.0f} calls")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"  peak RSS {peak:.0f} MB")
    return {"profile": profiled, "recipe": args.recipe, "overrides": overrides, "backbone": recipe.backbone.name,
            "feature_stage": recipe.backbone.feature_stage, "out_channels": recipe.backbone.out_channels,
            "heads": list(module.heads), "frame_size_px": size, "batch_size": batch_size,
            "threads": torch.get_num_threads(), "rows": rows, "data_ms_per_batch": data_ms,
            "compile_seconds": compile_s, "peak_rss_mb": peak}
