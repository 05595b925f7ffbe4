"""The ``mvfm`` command line.

Each command group lives in its own module under ``mvfm/commands/`` and exposes ``add_parser(subparsers)``;
modules are discovered here, so adding a command never touches this file. Command modules import only
argparse-level code at the top: heavy imports (torch, moderngl) happen inside the handlers, so
``mvfm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

import mvfm.commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mvfm", description="Multimodal Vision Fusion Model platform")
    parser.add_argument("--version", action="version", version=f"mvfm {mvfm.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(mvfm.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        try:
            module = importlib.import_module(f"mvfm.commands.{info.name}")
            module.add_parser(sub)
        except Exception as exc:  # one broken command module must not break the CLI
            warnings.warn(f"mvfm command module {info.name!r} failed to load: {exc}", stacklevel=1)
    return parser


def parse(parser, argv: list[str] | None = None):
    """``parse_args``, except that ``key=value`` overrides may also come after flags (argparse gathers a
    positional list only from one contiguous run): the leftover ones join ``args.overrides``."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        if isinstance(getattr(args, "overrides", None), list) and all(
            "=" in e and not e.startswith("-") for e in extra
        ):
            args.overrides.extend(extra)
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse(parser, argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        result = args.handler(args)
    except (ValueError, LookupError, FileNotFoundError, RuntimeError) as exc:
        if getattr(args, "traceback", False):
            raise
        print(f"mvfm: error: {exc}", file=sys.stderr)
        return 1
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
