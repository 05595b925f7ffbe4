"""``mvfm heads list``: the installed perception heads, where they come from and what they need."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("heads", help="list the installed perception heads (entry-point group mvfm.heads)")
    s = p.add_subparsers(dest="heads_command", metavar="SUBCOMMAND", required=True)
    lst = s.add_parser(
        "list",
        help="name, distribution, version, ground truth and embedding channels of every head",
        description="List the perception heads. Heads blocked with --block or MVFM_BLOCK=name,other are "
        "shown as blocked; a head whose plugin fails to import is shown with its error and the others "
        "still load.",
    )
    lst.add_argument(
        "--block",
        action="append",
        default=[],
        metavar="NAME",
        help="block a head by name (repeatable or comma-separated; added to MVFM_BLOCK)",
    )
    lst.set_defaults(handler=_list)
    show = s.add_parser(
        "show",
        help="one head's source, ground truth and constructor options (for recipes and heads.options)",
    )
    show.add_argument("name", help="head name (see `mvfm heads list`)")
    show.set_defaults(handler=_show)


def _list(args: argparse.Namespace) -> int:
    import warnings

    from mvfm.perception import heads

    names = [n.strip() for arg in args.block for n in arg.split(",") if n.strip()]
    heads.HEADS.block(*names)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # failures are shown in the table instead
        rows = heads.describe_heads()
    header = ("name", "distribution", "version", "ground truth", "embedding ch", "status")
    table = [
        (
            r.name,
            r.distribution,
            r.version or "-",
            ",".join(r.ground_truth) or "-",
            "-" if r.embedding_channels is None else str(r.embedding_channels),
            r.status,
        )
        for r in rows
    ]
    widths = [max(len(row[i]) for row in [header, *table]) for i in range(len(header) - 1)]
    for row in [header, *table]:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)) + "  " + row[-1])
    if not table:
        print(
            "no heads installed: `make install` (or `pip install -e plugins/mvfm-head-seg` ...) "
            "installs the built-ins"
        )
    return 0


def _show(args: argparse.Namespace) -> int:
    import inspect

    from mvfm.perception import heads

    spec = heads.HEADS.spec(args.name)
    cls = heads.head_class(args.name)
    print(f"{spec.name}: {(cls.__doc__ or '').strip().splitlines()[0] if cls.__doc__ else cls.__qualname__}")
    print(f"  distribution  {spec.distribution} {spec.version}".rstrip())
    print(f"  entry point   {spec.entry_point}")
    print(f"  ground truth  {', '.join(cls.ground_truth)}")
    docs = _argument_docs(inspect.getdoc(cls.__init__) or "")
    print("  constructor options (recipe: heads.<name>.<option>; rl: heads.options.<name>.<option>):")
    for name, param in inspect.signature(cls.__init__).parameters.items():
        if name == "self" or param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        default = "required" if param.default is param.empty else repr(param.default)
        print(f"    {name} = {default}")
        if name in docs:
            print(f"        {docs[name]}")
    return 0


def _argument_docs(doc: str) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Args:`` section (continuation lines joined)."""
    out: dict[str, str] = {}
    in_args, current = False, None
    for line in doc.splitlines():
        stripped = line.strip()
        if stripped == "Args:":
            in_args = True
            continue
        if not in_args:
            continue
        if stripped and not line.startswith(" "):
            break  # the next section
        name, sep, text = stripped.partition(":")
        if sep and name.isidentifier() and line.startswith("    ") and not line.startswith("        "):
            current = name
            out[name] = text.strip()
        elif current and stripped:
            out[current] += " " + stripped
    return out
