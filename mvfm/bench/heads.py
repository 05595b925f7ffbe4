"""Perception forward latency: backbone, each head and the whole policy-time stack, on this CPU.

For every backbone x frame size x batch size it times (median over ``--repeats`` after ``--warmup`` runs,
``torch.inference_mode``, channels-last, ``--threads`` intra-op threads):

- ``backbone``: M_ext, frames -> f_im;
- ``<head>/embed``: the head's policy path on f_im (what the navigation policy runs every step);
- ``<head>/forward``: the head's full forward with its task predictions (what pretraining/eval runs);
- ``stack``: backbone + every ``--heads`` embed path, i.e. the perception cost of one policy step.

The frozen stack is prepared for inference first (``mvfm.perception.inference.prepare_frozen``): BatchNorm
folded into the convolutions (``--no-fold`` keeps it), channels-last, and with ``--precision bf16`` the weights
stored in bfloat16 (AMX / AVX-512-BF16 convolutions; on a CPU without them bf16 is emulated and slower than fp32,
so the run falls back to fp32 with a warning and the JSON keeps both ``precision`` and ``requested_precision``).
With bf16 the table also gives each output's relative L2 error against the fp32 stack on the same frames.

Each row also gives the GFLOP of one call (torch's FLOP counter: convolutions and matmuls; RoI pooling and
NMS are not counted), a noise-free measure of the work next to the noisy wall-clock time.

``--engines`` runs the fp32 ``stack`` on other inference engines as well, on the same frames, one row each with
its median time, its speed against eager PyTorch (timed interleaved with eager calls of the same stack, one call
of each in turn, so that a shared machine's load falls on both) and its output's relative L2 error against
eager's:

- ``eager``: PyTorch as above (always measured: the reference);
- ``compile``: ``torch.compile`` of the prepared stack (inductor; its compile time is ``engine_build_s``);
- ``onnxruntime``: the prepared stack exported to ONNX (``torch.onnx.export``, TorchScript exporter, opset 17) at
  the measured batch and frame size, and run by ONNX Runtime's CPU provider with ``--threads`` intra-op threads
  (``pip install 'mvfm[onnx]'``);
- ``openvino``: the same ONNX export compiled by OpenVINO for its CPU plugin, fp32 inference precision,
  ``--threads`` threads (``pip install 'mvfm[openvino]'``).

The engines are those of :mod:`mvfm.perception.engines`, which the table fill and ``rl eval`` run the frozen stack
on (``model.frozen_engine``). An engine that is not installed, or fails to build, is named in
``engines_unavailable`` with the reason, and the run goes on. An engine is within tolerance where its error is at
most ``ENGINE_TOLERANCE``; the JSON names the fastest engine within tolerance per configuration (the largest
interleaved speed-up; eager's is 1), and, as ``fill_engine``, the one the fill's ``model.frozen_engine=auto``
picks by the same rule among the measured engines it calibrates (``AUTO_ENGINES``: ONNX Runtime and OpenVINO;
the fill calibrates on its own stack and batch, so pass those engines and the fill's batch to compare).

The paper's Table I inference times (seconds per step, GTX 1080 Ti, whole model incl. the LSTM policy) are
printed beside for reference, with the target of this platform: the full resnet50 stack with all three heads
under 150 ms per frame at 224x224, batch 1, on 2 CPU threads. ``--quick`` is a seconds-long smoke run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from typing import Any, cast

from mvfm.paper import TABLE_I
from mvfm.perception.engines import AUTO_ENGINES, ENGINE_TOLERANCE, ENGINES

PAPER_TABLE_I_S_PER_STEP: dict[str, float] = {row.method: row.seconds_per_step for row in TABLE_I}
"""Table I of the paper (:data:`mvfm.paper.TABLE_I`): inference time per step in seconds on a GTX 1080 Ti."""
TARGET = {"backbone": "resnet50", "size_px": 224, "batch": 1, "threads": 2, "stack_ms_per_frame": 150.0}
PAPER_HEADS = ("seg", "dep", "det")


def _csv(kind):
    def parse(text: str) -> list:
        try:
            return [kind(v) for v in text.split(",") if v.strip()]
        except ValueError as exc:
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated list of {kind.__name__}: {text!r}"
            ) from exc

    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``mvfm bench heads``."""
    parser.add_argument(
        "--backbones", type=_csv(str), default=["resnet18", "resnet50"], help="timm backbones"
    )
    parser.add_argument("--stages", type=_csv(str), default=["conv5"],
                        help="where f_im is taken: conv5 (the paper's dilated last stage), conv4 (cheaper)")
    from mvfm.commands import deprecated_alias

    parser.add_argument("--frame-sizes-px", type=_csv(int), default=[128, 224],
                        help="comma-separated frame heights and widths in pixels")
    deprecated_alias(parser, "--sizes", "--frame-sizes-px")
    parser.add_argument("--batches", type=_csv(int), default=[1, 16], help="batch sizes")
    parser.add_argument("--heads", type=_csv(str), default=list(PAPER_HEADS), help="heads of the stack")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per measurement (median reported)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed runs before each measurement")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--no-forward", action="store_true", help="skip the heads' full forward (embed only)")
    parser.add_argument(
        "--precision",
        choices=("fp32", "bf16"),
        default="fp32",
        help="bf16: frozen weights stored in bfloat16 (fast where the CPU has AMX / AVX-512 BF16)",
    )
    parser.add_argument("--no-fold", action="store_true", help="keep BatchNorm layers (no folding)")
    parser.add_argument("--engines", type=_csv(str), default=["eager"],
                        help=f"engines of the fp32 stack, compared with eager: {', '.join(ENGINES)}")
    parser.add_argument(
        "--quick", action="store_true", help="smoke run: resnet18, 64 px, batch 1, 2 repeats, 1 warmup"
    )


def _time_ms(fn, repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def _gflops(fn) -> float:
    """Floating-point operations of one call in GFLOP (torch's FLOP counter: convolutions and matmuls)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


GEMM_SIZE = 2048
"""The side of the square fp32 matrix product that gives the bench its reference FLOP rate (17.2 GFLOP a call)."""


def gemm_reference(repeats: int, warmup: int, size: int = GEMM_SIZE) -> dict[str, Any]:
    """This CPU's fp32 matrix-product rate at the bench's threads: the median time of ``size``^3 products, as
    GFLOP/s. A component's ``share_of_gemm`` is its rate over this one: near 1, a component is bound by the
    arithmetic the CPU can do, and no engine makes it much faster at the same precision (a convolution that oneDNN
    runs with fewer operations than the counter's direct ones can exceed 1)."""
    import torch

    a, b = torch.randn(size, size), torch.randn(size, size)
    median = statistics.median(_time_ms(lambda: torch.mm(a, b), max(repeats, 3), max(warmup, 1)))
    return {"size": size, "median_ms": median, "gflop_per_s": 2 * size**3 / 1e9 / (median / 1e3)}


def _rate(row: dict[str, Any], gemm: dict[str, Any]) -> dict[str, Any]:
    """A row's effective rate (the counter's GFLOP over its median time) and its share of the GEMM rate."""
    rate = row["gflops"] / (row["median_ms"] / 1e3) if row["median_ms"] > 0 else None
    return {**row, "gflop_per_s": rate, "share_of_gemm": None if rate is None else rate / gemm["gflop_per_s"]}


def _components(backbone, heads: dict, images, forward: bool) -> list[tuple[str, Callable[[], Any]]]:
    """(name, call) for the backbone, each head's embed (and full forward) and the stack (backbone + embeds)."""
    import torch

    with torch.inference_mode():
        features = backbone(images)

    def stack():
        f = backbone(images)
        return torch.cat([h.embed(f) for h in heads.values()], 1)

    components: list[tuple[str, Callable[[], Any]]] = [("backbone", lambda: backbone(images))]
    def embed_of(h) -> Callable[[], Any]:
        return lambda: h.embed(features)

    def forward_of(h) -> Callable[[], Any]:
        return lambda: h(features)

    for name, head in heads.items():
        components.append((f"{name}/embed", embed_of(head)))
        if forward:
            components.append((f"{name}/forward", forward_of(head)))
    components.append(("stack", stack))
    return components


def _measure(components, args: argparse.Namespace, reference: dict | None = None
             ) -> list[tuple[str, list[float], float, float | None]]:
    """(component, times in ms, GFLOP, relative L2 error of its output vs ``reference[component]``)."""
    import torch

    rows = []
    with torch.inference_mode():
        for name, fn in components:
            out, err = fn(), None
            if reference is not None and isinstance(out, torch.Tensor):
                ref = reference[name].float()
                err = float((out.float() - ref).norm() / ref.norm().clamp_min(1e-12))
            rows.append((name, _time_ms(fn, args.repeats, args.warmup), _gflops(fn), err))
    return rows


def _reference(components) -> dict:
    """Every component's output (the fp32 stack's, for the error column)."""
    import torch

    with torch.inference_mode():
        return {name: fn() for name, fn in components}


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the benchmark, print a table and return the results (``mvfm bench`` writes them to JSON)."""
    import torch

    from mvfm.perception.backbone import Backbone
    from mvfm.perception.engines import installed
    from mvfm.perception.heads import create_head
    from mvfm.perception.inference import input_dtype, resolve_precision

    requested = args.precision
    args.precision = resolve_precision(args.precision, "cpu")  # bf16 only where the CPU computes it natively
    if args.quick:
        args.backbones, args.frame_sizes_px, args.batches, args.repeats, args.warmup = ["resnet18"], [64], [1], 2, 1
    if args.repeats < 1 or args.warmup < 0 or args.threads < 1:
        raise ValueError("--repeats and --threads must be >= 1 and --warmup >= 0")
    engines = list(dict.fromkeys(["eager", *getattr(args, "engines", ["eager"])]))
    unknown = [e for e in engines if e not in ENGINES]
    if unknown:
        raise ValueError(f"unknown --engines {', '.join(unknown)}; valid: {', '.join(ENGINES)}")
    if len(engines) > 1 and args.precision != "fp32":
        raise ValueError("--engines compares fp32 stacks: use it with --precision fp32")
    unavailable: dict[str, str] = {}
    fill_candidates = tuple(e for e in AUTO_ENGINES if e in engines and installed(e))
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    rows: list[dict[str, Any]] = []
    try:
        torch.manual_seed(0)
        gemm = gemm_reference(args.repeats, args.warmup)
        for backbone_name, stage in [(b, st) for b in args.backbones for st in args.stages]:
            raw_backbone = Backbone(backbone_name, feature_stage=stage).eval().requires_grad_(False)
            raw_heads = {n: create_head(n, in_channels=raw_backbone.out_channels).eval().requires_grad_(False)
                         for n in args.heads}
            for size in args.frame_sizes_px:
                probe_images = torch.randn(1, 3, size, size).contiguous(memory_format=torch.channels_last)
                backbone, heads, folds = _prepare(raw_backbone, raw_heads, probe_images, args)
                dtype = input_dtype(backbone)
                for batch in args.batches:
                    images = torch.randn(batch, 3, size, size).contiguous(memory_format=torch.channels_last)
                    reference = None
                    if args.precision != "fp32":
                        reference = _reference(_components(raw_backbone, raw_heads, images, not args.no_forward))
                    components = _components(backbone, heads, images.to(dtype), not args.no_forward)
                    measured: list[tuple[str, list[float], float, float | None, dict[str, Any] | None]] = [
                        (name, times, gflops, err, None) for name, times, gflops, err in
                        _measure(components, args, reference)]
                    if len(engines) > 1:
                        measured += _measure_engines(engines[1:], backbone, heads, images, args, unavailable)
                    for component, times, gflops, err, engine in measured:
                        median = statistics.median(times)
                        rows.append(
                            {
                                "backbone": backbone_name,
                                "stage": stage,
                                "size_px": size,
                                "batch": batch,
                                "component": component,
                                "median_ms": median,
                                "per_frame_ms": median / batch,
                                "min_ms": min(times),
                                "repeats": len(times),
                                "gflops": gflops,
                                "rel_error_vs_fp32": None if engine else err,  # bf16 vs fp32
                                "batchnorms_folded": folds,
                                **(engine or {"engine": "eager"}),
                            }
                        )
                        print(  # progress: the full table comes at the end
                            f"  {backbone_name} {stage} {size}px batch {batch} {component}: {median:.1f} ms",
                            file=sys.stderr,
                            flush=True,
                        )
    finally:
        torch.set_num_threads(previous_threads)

    rows = [_rate(r, gemm) for r in _versus_eager(rows)]
    fill_engine = _fastest(rows, fill_candidates)
    target = _target_check(rows, args, fill_engine)
    result = {
        "threads": args.threads,
        "precision": args.precision,
        "requested_precision": requested,
        "batchnorm_folded": not args.no_fold,
        "torch": torch.__version__,
        "heads": list(args.heads),
        "repeats": args.repeats,
        "warmup": args.warmup,
        "gemm_reference": gemm,
        "rows": rows,
        "engines": engines,
        "engines_unavailable": unavailable,
        "engine_tolerance": ENGINE_TOLERANCE,
        "fastest_engine_within_tolerance": _fastest(rows),
        "fill_engine_candidates": fill_candidates,
        "fill_engine": fill_engine,
        "paper_table_I_s_per_step": PAPER_TABLE_I_S_PER_STEP,
        "target": target,
        "note": "CPU timings; the machine may be shared, so numbers are noisy (medians reported)",
    }
    _print(result)
    return result


def _stack_module(backbone, heads: dict):
    """The stack (backbone, then every head's embed, concatenated) as one module, for the other engines."""
    import torch

    class Stack(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone, self.heads = backbone, torch.nn.ModuleDict(heads)

        def forward(self, images: torch.Tensor) -> torch.Tensor:
            f = self.backbone(images)
            return torch.cat([cast(Any, h).embed(f) for h in self.heads.values()], 1)

    return Stack().eval()


def _measure_engines(engines: list[str], backbone, heads: dict, images, args: argparse.Namespace,
                     unavailable: dict[str, str]) -> list[tuple]:
    """Rows of the fp32 stack on each engine: (component, times, GFLOP, None, {engine, build time, error vs
    eager}); an engine that cannot be built is recorded in ``unavailable`` and skipped."""
    import torch

    from mvfm.perception.engines import EngineUnavailable, build, interleaved_ms, relative_error

    stack = _stack_module(backbone, heads)
    with torch.inference_mode():
        reference = stack(images).float()
        gflops = _gflops(lambda: stack(images))
    rows = []
    for name in engines:
        if name in unavailable:
            continue
        start = time.perf_counter()
        try:
            call = build(name, stack, images, args.threads)
        except EngineUnavailable as exc:
            unavailable[name] = str(exc)
            continue
        except Exception as exc:  # an engine that cannot take this stack must not stop the benchmark
            unavailable[name] = f"{type(exc).__name__}: {exc}"
            continue
        build_s = time.perf_counter() - start
        with torch.inference_mode():
            err = relative_error(call(images), (reference,))
            eager_ms, times = interleaved_ms(partial(stack, images), partial(call, images), args.repeats,
                                             args.warmup)
        rows.append(("stack", times, gflops, None, {
            "engine": name, "engine_build_s": build_s, "rel_error_vs_eager": err,
            "eager_median_ms_interleaved": statistics.median(eager_ms),
            "speedup_vs_eager": statistics.median(eager_ms) / statistics.median(times)}))
    return rows


def _versus_eager(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each stack row gets its speed-up over eager: an engine's is measured interleaved with eager calls
    (:func:`_interleaved`), eager's own is 1."""
    eager = {(r["backbone"], r["stage"], r["size_px"], r["batch"]): r["median_ms"]
             for r in rows if r["component"] == "stack" and r["engine"] == "eager"}
    for r in rows:
        if r["component"] == "stack":
            base = eager.get((r["backbone"], r["stage"], r["size_px"], r["batch"]))
            if "speedup_vs_eager" not in r:
                r["speedup_vs_eager"] = None if not base else base / r["median_ms"]
            r.setdefault("rel_error_vs_eager", 0.0)
            r["within_tolerance"] = r["rel_error_vs_eager"] <= ENGINE_TOLERANCE
    return rows


def _fastest(rows: list[dict[str, Any]], candidates: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """Per configuration, the engine with the largest speed-up over eager (each measured interleaved with eager, so
    ratios, not the times of separate windows, are compared) among those within tolerance and in ``candidates``
    (default: every engine measured), by the rule the fill's ``auto`` applies (:func:`mvfm.perception.engines.pick`)."""
    from mvfm.perception.engines import pick

    stacks: dict[tuple, dict[str, dict[str, Any]]] = {}
    for r in rows:
        if r["component"] == "stack" and r["speedup_vs_eager"] is not None:
            stacks.setdefault((r["backbone"], r["stage"], r["size_px"], r["batch"]), {})[r["engine"]] = r
    out = []
    for k, measured in stacks.items():
        best = measured.get(pick(measured, candidates))
        if best is not None:
            out.append({"backbone": k[0], "stage": k[1], "size_px": k[2], "batch": k[3], "engine": best["engine"],
                        "median_ms": best["median_ms"], "speedup_vs_eager": best["speedup_vs_eager"]})
    return out


def _prepare(backbone, heads: dict, probe_images, args: argparse.Namespace):
    """The benchmarked stack: BatchNorm folded (unless --no-fold, each part checked on a probe frame),
    channels-last, weights in --precision. Returns (backbone, heads, number of folded BatchNorms)."""
    import torch

    from mvfm.perception.inference import prepare_frozen

    with torch.inference_mode():
        f_probe = backbone(probe_images)
    fold = not args.no_fold
    prepared_backbone, folds = prepare_frozen(backbone, args.precision, fold, probe=lambda m: m(probe_images))
    prepared = {}
    for name, head in heads.items():
        prepared[name], n = prepare_frozen(head, args.precision, fold, probe=lambda m: m.embed(f_probe))
        folds += n
    return prepared_backbone, prepared, folds


def _target_check(rows: list[dict[str, Any]], args: argparse.Namespace,
                  fill_engine: list[dict[str, Any]]) -> dict[str, Any]:
    """The target judged on the engine the fill and ``rl eval`` run (``auto``'s pick at the target's configuration,
    eager where no other engine was measured): ``engine``, ``measured_ms_per_frame`` and ``met`` are that engine's;
    ``eager_ms_per_frame`` and ``met_by_eager`` are eager's, in the same run."""
    target = dict(TARGET, heads=list(PAPER_HEADS))

    def at_target(r: dict[str, Any]) -> bool:
        return (r["backbone"] == TARGET["backbone"] and r["stage"] == "conv5" and r["size_px"] == TARGET["size_px"]
                and r["batch"] == TARGET["batch"])

    stacks = {r["engine"]: r for r in rows if r["component"] == "stack" and at_target(r)}
    applicable = "eager" in stacks and args.threads == TARGET["threads"] and set(PAPER_HEADS) <= set(args.heads)
    auto = next((f["engine"] for f in fill_engine if at_target(f)), "eager")
    engine = auto if auto in stacks else "eager"
    target["precision"] = args.precision
    target["engine"] = engine
    target["measured_ms_per_frame"] = stacks[engine]["per_frame_ms"] if applicable else None
    target["met"] = None if not applicable else stacks[engine]["per_frame_ms"] < TARGET["stack_ms_per_frame"]
    target["eager_ms_per_frame"] = stacks["eager"]["per_frame_ms"] if applicable else None
    target["met_by_eager"] = None if not applicable else stacks["eager"]["per_frame_ms"] < TARGET["stack_ms_per_frame"]
    return target


def _print(result: dict[str, Any]) -> None:
    header = (
        f"{'backbone':<10} {'stage':<6} {'size':>5} {'batch':>5}  {'component':<15} {'median ms':>10} {'ms/frame':>9} "
        f"{'GFLOP':>8} {'GFLOP/s':>8} {'of GEMM':>7} {'err vs fp32':>11} {'engine':>11} {'vs eager':>8} {'eager ms':>9} {'err vs eager':>12}"
    )
    print(
        f"perception latency, {result['threads']} threads, {result['precision']}, "
        f"BatchNorm {'folded' if result['batchnorm_folded'] else 'kept'}, "
        f"median of {result['repeats']} "
        f"(torch {result['torch']})"
    )
    print(header)
    print("-" * len(header))
    for r in result["rows"]:
        print(
            f"{r['backbone']:<10} {r['stage']:<6} {r['size_px']:>5} {r['batch']:>5}  {r['component']:<15} "
            f"{r['median_ms']:>10.1f} {r['per_frame_ms']:>9.1f} {r['gflops']:>8.2f} "
            f"{'-' if r['gflop_per_s'] is None else format(r['gflop_per_s'], '.1f'):>8} "
            f"{'-' if r['share_of_gemm'] is None else format(r['share_of_gemm'], '.0%'):>7} "
            f"{'-' if r['rel_error_vs_fp32'] is None else format(r['rel_error_vs_fp32'], '.2%'):>11} "
            f"{r['engine']:>11} {'-' if r.get('speedup_vs_eager') is None else format(r['speedup_vs_eager'], '.2f') + 'x':>8} "
            f"{'-' if r.get('eager_median_ms_interleaved') is None else format(r['eager_median_ms_interleaved'], '.1f'):>9} "
            f"{'-' if r.get('rel_error_vs_eager') is None else format(r['rel_error_vs_eager'], '.1e'):>12}"
        )
    g = result["gemm_reference"]
    print(f"of GEMM: the component's GFLOP/s over this CPU's fp32 matrix product ({g['size']}^3, "
          f"{result['threads']} threads: {g['gflop_per_s']:.1f} GFLOP/s); near 100% the component is bound by "
          "arithmetic, and another engine cannot make it much faster in fp32")
    if any(r.get("eager_median_ms_interleaved") is not None for r in result["rows"]):
        print("vs eager: the median of eager's runs interleaved with that engine's (eager ms), over the engine's median; "
              "eager's own row is a window of its own")
    for name, reason in result["engines_unavailable"].items():
        print(f"engine {name} not measured: {reason}")
    for f in result["fastest_engine_within_tolerance"]:
        if len(result["engines"]) > 1:
            print(f"fastest within {result['engine_tolerance']:.0e} of eager, {f['backbone']} {f['stage']} "
                  f"{f['size_px']}px batch {f['batch']}: {f['engine']} ({f['speedup_vs_eager']:.2f}x eager)")
    candidates = ", ".join(result["fill_engine_candidates"]) or "none measured"
    for f in result["fill_engine"]:
        print(f"the fill's auto engine (model.frozen_engine=auto, among {candidates}), {f['backbone']} "
              f"{f['stage']} {f['size_px']}px batch {f['batch']}: {f['engine']} ({f['speedup_vs_eager']:.2f}x eager)")
    print("\npaper Table I, inference time per step (GTX 1080 Ti, whole model):")
    print("  " + ", ".join(f"{k} {v:.2f} s" for k, v in result["paper_table_I_s_per_step"].items()))
    t = result["target"]
    goal = (
        f"target: {t['backbone']} stack ({'+'.join(t['heads'])}) < {t['stack_ms_per_frame']:.0f} ms/frame at "
        f"{t['size_px']}px, batch {t['batch']}, {t['threads']} threads"
    )
    if t["met"] is None:
        print(goal + ": not measured in this configuration")
    else:
        engine = t.get("engine", "eager")
        line = goal + f": {engine} (the fill's engine) measured {t['measured_ms_per_frame']:.1f} ms -> " + (
            "MET" if t["met"] else "NOT MET")
        if engine != "eager" and t.get("eager_ms_per_frame") is not None:
            line += f"; eager {t['eager_ms_per_frame']:.1f} ms -> {'MET' if t['met_by_eager'] else 'NOT MET'}"
        print(line)
    print(result["note"])
