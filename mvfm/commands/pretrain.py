"""``mvfm pretrain seg|dep|det|all|<head>``: pretrain perception heads on frames rendered from ProcRoom."""

from __future__ import annotations

import argparse
from pathlib import Path

from mvfm.commands import deprecated_debug_flag
from mvfm.tracking import tracking_uri_in

EPILOG = """\
examples:
  mvfm pretrain all --recipe pretrain/tiny.yaml          # backbone + seg/dep/det jointly
  mvfm pretrain seg --backbone runs/pretrain/all-.../backbone.pt   # one head on a frozen backbone
  mvfm pretrain dep trainer.max_steps=500 data.frame_size_px=64    # key=value overrides
  mvfm pretrain all --recipe pretrain/tiny.yaml --resume trainer.max_steps=400
  mvfm pretrain --keys                                    # every recipe key with its meaning
"""


def _add_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--recipe", help="recipe YAML (default: pretrain/<target>.yaml, else the built-in defaults)")
    p.add_argument("--backbone", metavar="CKPT", help="backbone.pt of an earlier run: train the head(s) on it, frozen")
    p.add_argument("--resume", nargs="?", const="latest", metavar="RUN_DIR",
                   help="continue the newest run of this target (or RUN_DIR) from its checkpoints/last.ckpt")
    p.add_argument("--show", action="store_true", help="write show.png: predictions vs ground truth, held-out frames")
    p.add_argument("--runs-dir", default="runs", help="outputs folder (default: runs)")
    p.add_argument("--run-name", metavar="NAME",
                   help="the run folder's name, <runs-dir>/pretrain/NAME (default <target>-<time>); an existing run "
                   "is continued only with --resume")
    p.add_argument("--tracking-uri", help=f"MLflow tracking URI (default {tracking_uri_in('<runs-dir>')}; 'none': off)")
    p.add_argument("--rebuild", action="store_true", help="render the dataset again (fixes a corrupted one)")
    p.add_argument("--keys", action="store_true", help="list every recipe key with its meaning and exit")
    deprecated_debug_flag(p)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pretrain", help="pretrain perception heads (seg, dep, det, all, or any installed head)",
        description="Pretrain perception heads with Lightning on a dataset rendered once from ProcRoom's train "
        "floor plans. Writes runs/pretrain/<run>/ (checkpoints, backbone.pt, <head>.pt, metrics.json) and "
        f"runs/pretrain/latest.json; logs to MLflow ({tracking_uri_in('<runs-dir>')} by default).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("target", nargs="?", help="seg, dep, det, all (= seg+dep+det jointly) or an installed head name")
    # Options and key=value overrides may follow the target in any order; they are parsed in the handler.
    p.add_argument("rest", nargs=argparse.REMAINDER, metavar="key=value | options",
                   help="recipe overrides, e.g. trainer.max_steps=100, mixed with the options below")
    _add_options(p)
    p.set_defaults(handler=_run, print_help=p.print_help)


def _parse_rest(args: argparse.Namespace) -> argparse.Namespace:
    """Options and overrides after the target (argparse cannot interleave them with one positional list)."""
    rest = args.rest or []
    if any(word in ("-h", "--help") for word in rest):  # `mvfm pretrain seg --help`: the command's own help
        args.print_help()
        raise SystemExit(0)
    parser = argparse.ArgumentParser(prog="mvfm pretrain TARGET", add_help=False)
    parser.add_argument("overrides", nargs="*")
    _add_options(parser)
    defaults = {k: v for k, v in vars(args).items() if k not in ("rest", "print_help")}
    later = parser.parse_intermixed_args(rest)
    merged = dict(defaults)
    for key, value in vars(later).items():
        if key == "overrides" or value != parser.get_default(key):
            merged[key] = value
    return argparse.Namespace(**merged)


def recipe_of(args: argparse.Namespace):
    """The validated recipe of ``mvfm pretrain``'s arguments after :func:`_parse_rest` (nothing is rendered or
    trained); a ``--resume key=value`` override taken for RUN_DIR joins the overrides."""
    from mvfm.perception.recipe import default_recipe_path, heads_of_target, load_recipe

    if not args.target:
        raise ValueError("name what to pretrain: seg, dep, det, all or an installed head (`mvfm heads list`)")
    if "=" in args.target:
        raise ValueError(f"the first argument must be the target (seg, dep, det, all), got override {args.target!r}")
    heads_of_target(args.target)
    recipe_path = args.recipe or default_recipe_path(args.target)
    overrides = list(args.overrides)
    if args.resume and args.resume != "latest" and "=" in args.resume and not Path(args.resume).is_dir():
        overrides.append(args.resume)  # `--resume key=value`: the override was taken for RUN_DIR
        args.resume = "latest"
    if args.backbone:
        overrides.append(f"backbone.checkpoint={args.backbone}")
    return load_recipe(recipe_path, overrides)


def _run(args: argparse.Namespace) -> int:
    from mvfm.config_files import describe_keys
    from mvfm.perception import pretrain
    from mvfm.perception.recipe import Recipe

    args = _parse_rest(args)
    if args.keys:
        print("\n".join(describe_keys(Recipe)))
        return 0
    recipe = recipe_of(args)
    options = pretrain.RunOptions(
        runs_dir=args.runs_dir, tracking_uri=args.tracking_uri, resume=args.resume, show=args.show,
        rebuild=args.rebuild, run_name=args.run_name,
    )
    summary = pretrain.run_pretraining(args.target, recipe, options)
    if not summary.get("preempted"):  # a preempted run has said how to resume it, and has nothing to summarise
        pretrain.print_summary(summary)
    return 0
