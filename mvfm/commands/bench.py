"""``mvfm bench NAME``: benchmarks (speed targets live here, not in timed tests)."""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import warnings


def add_parser(sub: argparse._SubParsersAction) -> None:
    import mvfm.bench

    p = sub.add_parser("bench", help="run a benchmark and write its JSON")
    s = p.add_subparsers(dest="bench_name", metavar="NAME", required=True)
    for info in sorted(pkgutil.iter_modules(mvfm.bench.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        try:
            module = importlib.import_module(f"mvfm.bench.{info.name}")
        except Exception as exc:  # a broken benchmark must not break the CLI
            warnings.warn(f"benchmark {info.name!r} failed to import: {exc}", stacklevel=1)
            continue
        doc = (module.__doc__ or "").strip().splitlines()
        bp = s.add_parser(info.name, help=doc[0] if doc else info.name)
        bp.add_argument("--out", default=os.path.join("outputs", "bench"), help="folder for <name>.json")
        module.add_arguments(bp)
        bp.set_defaults(handler=_runner(info.name, module))


def _runner(name, module):
    def handler(args: argparse.Namespace) -> int:
        from mvfm.bench._cpu import cpu_identity, cpu_share, describe, describe_cpu, read_cpu_times

        before = read_cpu_times()
        result = module.run(args)
        share = cpu_share(before, read_cpu_times())
        identity = cpu_identity()
        if isinstance(result, dict):
            from datetime import datetime, timezone

            result.setdefault("benchmark", name)
            result["cpu_share"] = share
            result.update(identity)  # cpu_model, cpu_capability, native_bf16, cpu_count
            result["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        print(describe(share))
        print(describe_cpu(identity))
        os.makedirs(args.out, exist_ok=True)
        path = os.path.join(args.out, f"{name}.json")
        from mvfm.files import atomic_write_json

        atomic_write_json(path, result, indent=2, default=float)
        print(f"wrote {path}")
        return 0

    return handler
