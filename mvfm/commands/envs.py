"""``mvfm envs list``: the installed environments."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("envs", help="list the registered environments")
    s = p.add_subparsers(dest="envs_command", metavar="SUBCOMMAND", required=True)
    lst = s.add_parser("list", help="name, source distribution and description of every env")
    lst.set_defaults(handler=_list)


def _list(args: argparse.Namespace) -> int:
    from mvfm.envs import ENVS, describe

    blocked = ENVS.blocked()
    rows = []
    for spec in ENVS.specs():
        dist = f"{spec.distribution} {spec.version}".strip()
        desc = "(blocked)" if spec.name in blocked else describe(spec)
        gym_id = spec.metadata.get("gym_id") or ""
        rows.append((spec.name, dist, gym_id, desc))
    widths = [max(len(r[i]) for r in rows + [("name", "distribution", "gym id", "")]) for i in range(3)]
    header = ("name", "distribution", "gym id", "description")
    for row in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(row[:3], widths)) + "  " + row[3])
    return 0
