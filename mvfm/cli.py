"""The ``mvfm`` command line.

Each command group lives in its own module under ``mvfm/commands/`` and exposes ``add_parser(subparsers)``;
modules are discovered here, so adding a command never touches this file. Command modules import only
argparse-level code at the top: heavy imports (torch, moderngl) happen inside the handlers, so
``mvfm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import pickle
import pkgutil
import sys
import warnings

import mvfm.commands
from mvfm.console import one_line_warnings, quiet_libraries


class HelpFormatter(argparse.HelpFormatter):
    """Every command's help: each option's default shown (unless its help already names it), and text that
    has its own line breaks (examples, lists) kept as written, where argparse would re-wrap it, flags included;
    one-paragraph descriptions are wrapped to the terminal."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text.strip():
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)

    def _format_action_invocation(self, action: argparse.Action) -> str:
        if getattr(action, "value_hidden", False):  # --meta / --no-meta: its old value spelling stays out of help
            return ", ".join(action.option_strings)
        return super()._format_action_invocation(action)

    def _format_args(self, action: argparse.Action, default_metavar: str) -> str:
        if getattr(action, "value_hidden", False):
            return ""
        return super()._format_args(action, default_metavar)

    def _format_usage(self, usage, actions, groups, prefix) -> str:
        text = super()._format_usage(usage, actions, groups, prefix)
        for action in actions:
            if getattr(action, "value_hidden", False):
                text = text.replace(f"{action.option_strings[0]} ]", f"{action.option_strings[0]}]")
        return text

    def _get_help_string(self, action: argparse.Action) -> str | None:
        help_ = action.help or ""
        default = action.default
        if (default is None or default is False or default is argparse.SUPPRESS or default == []
                or "default" in help_.lower()
                or not (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))):
            return help_
        # a list default is shown as it is typed: one comma-separated value, or one value per word with nargs
        sep = "," if action.nargs is None else " "
        shown = sep.join(map(str, default)) if isinstance(default, (list, tuple)) else str(default)
        return f"{help_} (default: {shown.replace('%', '%%')})"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mvfm", description="Multimodal Vision Fusion Model platform")
    parser.add_argument("--version", action="version", version=f"mvfm {mvfm.__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors (also accepted after "
                        "the command)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(mvfm.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        try:
            module = importlib.import_module(f"mvfm.commands.{info.name}")
            module.add_parser(sub)
        except Exception as exc:  # one broken command module must not break the CLI
            warnings.warn(f"mvfm command module {info.name!r} failed to load: {exc}", stacklevel=1)
    for _, command in commands(parser):
        command.formatter_class = HelpFormatter
    return parser


def commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """``(path, parser)`` of ``parser`` and of every subcommand below it, depth first (``("rl", "fit")``)."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from commands(sub, (*path, name))


def selected_command(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of the deepest subcommand ``args`` names (``mvfm rl fit``'s for ``rl fit ...``)."""
    while True:
        action = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        name = getattr(args, action.dest, None) if action is not None else None
        if action is None or name not in action.choices:
            return parser
        parser = action.choices[name]


def parse(parser, argv: list[str] | None = None):
    """``parse_args``, except that ``key=value`` overrides may also come after flags (argparse gathers a
    positional list only from one contiguous run): the leftover ones join ``args.overrides``. Anything else left
    over is an error with the usage of the subcommand it was given to."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        if isinstance(getattr(args, "overrides", None), list) and all(
            "=" in e and not e.startswith("-") for e in extra
        ):
            args.overrides.extend(extra)
        else:
            selected_command(parser, args).error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run one command. Every failure a user can cause is one ``mvfm: error: ...`` line on stderr and exit code 1
    (argparse's usage errors keep its code 2); ``--debug`` (anywhere on the line) shows the traceback instead.
    Warnings are one ``mvfm: warning: ...`` line each (``--debug``: Python's own form)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or "--traceback" in argv  # --traceback: its old spelling (rl fit, pretrain)
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    args = parse(parser, argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    debug = debug or bool(getattr(args, "traceback", False))

    one_line_warnings(not debug)
    quiet_libraries()
    try:
        result = args.handler(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print("mvfm: error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the one error boundary: a user sees one line, --debug the traceback
        if debug:
            raise
        print(f"mvfm: error: {error_line(exc)}", file=sys.stderr)
        return 1
    return int(result or 0)


USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, LookupError, OSError, RuntimeError, TypeError)
"""Exceptions whose message is meant for the user (mvfm raises these with the problem and the fix); anything else
is reported as an internal error with its type, and ``--debug`` shows where it came from."""


def error_line(exc: BaseException) -> str:
    """``exc`` as the one line the CLI prints (multi-line messages are joined; the fix stays in it)."""
    message = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, pickle.UnpicklingError):
        return (f"a file could not be unpickled ({message}): it is truncated, corrupted or not written by mvfm; "
                "copy it again or pass another file (--debug shows which load failed)")
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in message:
        message = f"{exc.filename}: {message}"
    if isinstance(exc, USER_ERRORS):
        return message
    return f"{type(exc).__name__}: {message} (an unexpected error; rerun with --debug for the traceback)"


if __name__ == "__main__":
    sys.exit(main())
