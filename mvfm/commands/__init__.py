"""Command groups of the ``mvfm`` CLI, one module each (discovered by ``mvfm.cli``)."""

from __future__ import annotations

import argparse
import sys
from typing import Any


class _Deprecated(argparse.Action):
    """An old spelling of an option: stores its value where the new one does, with a note on stderr."""

    def __init__(self, option_strings, dest, new: str, flag: bool = False, **kwargs: Any) -> None:
        self.new, self.flag = new, flag
        super().__init__(option_strings, dest, nargs=0 if flag else kwargs.pop("nargs", None), **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"mvfm: warning: {option_string} is deprecated: use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, True if self.flag else values)


def deprecated_alias(parser: argparse.ArgumentParser, old: str, new: str) -> None:
    """Accept ``old`` as the spelling it was of the option ``new`` (same value, type and choices) with a one-line
    deprecation note; ``--help`` lists it as such."""
    action = next(a for a in parser._actions if new in a.option_strings)
    flag = action.nargs == 0
    kwargs: dict[str, Any] = {} if flag else {"type": action.type, "choices": action.choices,
                                              "metavar": action.metavar or action.dest.upper(), "nargs": action.nargs}
    parser.add_argument(old, dest=action.dest, action=_Deprecated, new=new, flag=flag, default=argparse.SUPPRESS,
                        help=f"deprecated spelling of {new}", **kwargs)


class _Switch(argparse.Action):
    """``--NAME`` / ``--no-NAME``: a setting on or off. With ``several``, each flag given adds its setting (both
    given: both, in their order) in place of the default. ``--NAME on|off`` (``on,off`` with ``several``), the
    old spelling, still works with a one-line deprecation note."""

    value_hidden = True
    """The help shows ``--NAME, --no-NAME`` without the old value (``mvfm.cli.HelpFormatter``)."""

    def __init__(self, option_strings, dest, name: str, several: bool, **kwargs: Any) -> None:
        self.name, self.several = name, several
        super().__init__(option_strings, dest, nargs="?", **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        on = option_string == f"--{self.name}"
        if values is None:
            settings = [on]
        else:
            parts = [v.strip() for v in str(values).split(",")]
            if not on or any(v not in ("on", "off") for v in parts) or (len(parts) > 1 and not self.several):
                parser.error(f"{option_string} takes no value: give --{self.name} (on)"
                             + (f", --no-{self.name} (off), or both" if self.several else f" or --no-{self.name} (off)"))
            settings = [v == "on" for v in parts]
            new = " ".join(f"--{self.name}" if v else f"--no-{self.name}" for v in settings)
            print(f"mvfm: warning: {option_string} {values} is deprecated: use {new}", file=sys.stderr)
        if not self.several:
            setattr(namespace, self.dest, settings[-1])
            return
        current = getattr(namespace, self.dest, None)
        chosen = [] if current is self.default or current is None else list(current)
        chosen += [v for v in settings if v not in chosen]
        setattr(namespace, self.dest, chosen)


def switch_option(parser: argparse.ArgumentParser, name: str, default: bool | list[bool], help: str) -> None:
    """``--NAME`` (on) and ``--no-NAME`` (off), the CLI's one spelling of a setting that is on or off.

    Args:
        parser: the command's parser.
        name: the option's name (``meta`` gives ``--meta`` / ``--no-meta``, ``args.meta``).
        default: one bool; or a list of bools for a command that runs each setting given (a benchmark): then
            both flags may be given (``--meta --no-meta`` runs both) and ``args.NAME`` is the list.
        help: what the setting is.
    """
    several = isinstance(default, list)
    if isinstance(default, list):
        shown = " and ".join(f"--{name}" if v else f"--no-{name}" for v in default)
        text = f"{help}: --{name} on, --no-{name} off, both to run both (default {shown})"
    else:
        text = f"{help}: --{name} on, --no-{name} off (default {'on' if default else 'off'})"
    dest = name.replace("-", "_")
    parser.add_argument(f"--{name}", f"--no-{name}", dest=dest, action=_Switch, name=name, several=several,
                        default=default, help=text)


def deprecated_debug_flag(parser: argparse.ArgumentParser) -> None:
    """``--traceback``, the old spelling of the global ``--debug`` on this command (``args.traceback``)."""
    parser.add_argument("--traceback", dest="traceback", action=_Deprecated, new="--debug", flag=True, default=False,
                        help="deprecated spelling of --debug")


__all__ = ["deprecated_alias", "deprecated_debug_flag", "switch_option"]
