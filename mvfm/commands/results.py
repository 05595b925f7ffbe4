"""``mvfm results``: write the generated pages of ``docs/results`` from the result files they come from."""

from __future__ import annotations

import argparse

EPILOG = """\
examples:
  mvfm results --readme README.md                               # the generated docs/results pages, README's table
  mvfm results --add-pretrain runs/nav/pretrain/all-20261223-182035 --name nav    # copy a run's metrics in
  mvfm results --add-pipeline runs/nav --name nav               # copy a pipeline's stage times and eval reports
  mvfm results --add-eval runs/indep/gt.json --name gt          # copy one rl eval report (outside a pipeline)
  mvfm results --add-demo outputs/demo --name demo-1            # copy a demo run's eval reports and demo.json
  mvfm results --add-bench outputs/bench/sim.json --name sim    # copy a benchmark's JSON (it records its CPU)
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "results", help="regenerate docs/results pages from the result files under docs/results/data",
        description="Write docs/results/perception.md (held-out metrics of pretraining runs beside their trivial "
        "predictors, and the head goals), docs/results/ladder.md (pipelines' agents with 95% CIs and stage "
        "times), docs/results/demo.md (demo runs' agents in the seen room and unseen rooms) and "
        "docs/results/benchmarks.md (bench results with their CPU) from the result files under --data, and with "
        "--readme the results table between a README's markers; "
        "figures without a result file (--data/earlier/<page>) follow under their own heading. --add-pretrain / "
        "--add-pipeline / --add-eval / --add-demo / --add-bench first copy a run's result files there (metrics.json "
        "and recipe.yaml; pipeline.json and eval/*.json without per-episode lists; one rl eval report, which joins "
        "the ladder of its episodes; a demo's eval/seen_*.json, eval/test_*.json and demo.json; a bench JSON).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--data", default="docs/results/data", help="the result files' folder (default: "
                   "docs/results/data)")
    p.add_argument("--out", default="docs/results", help="where the pages go (default: docs/results)")
    p.add_argument("--readme", metavar="FILE", help="also rewrite the results table between the markers of this "
                   "file (in a checkout: README.md)")
    p.add_argument("--add-pretrain", metavar="RUN_DIR", help="copy this pretraining run's result files in first")
    p.add_argument("--add-pipeline", metavar="OUT", help="copy this mvfm pipeline folder's result files in first")
    p.add_argument("--add-eval", metavar="REPORT", help="copy this mvfm rl eval report JSON in first")
    p.add_argument("--add-demo", metavar="OUT", help="copy this mvfm demo --out folder's result files in first")
    p.add_argument("--add-bench", metavar="FILE", help="copy this mvfm bench result JSON in first")
    p.add_argument("--name", help="the name the added run gets under --data (required with --add-*)")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from mvfm.evaluation.pages import (
        README_BEGIN,
        README_END,
        ResultsError,
        add_bench,
        add_demo,
        add_eval,
        add_pipeline,
        add_pretraining,
        write_pages,
        write_readme_table,
    )

    options = (("--add-pretrain", args.add_pretrain, add_pretraining),
               ("--add-pipeline", args.add_pipeline, add_pipeline), ("--add-eval", args.add_eval, add_eval),
               ("--add-demo", args.add_demo, add_demo), ("--add-bench", args.add_bench, add_bench))
    adds = [(flag, value, add) for flag, value, add in options if value]
    if len(adds) > 1:
        raise ResultsError(f"give one of {', '.join(f for f, _, _ in adds)} at a time (each takes its own --name)")
    if adds and not args.name:
        raise ResultsError(f"{adds[0][0]}: the --add-* options need --name NAME (what the added run is called "
                           "under --data)")
    for _, value, add in adds:
        print(f"copied {add(value, args.data, args.name)}")
    for path in write_pages(args.data, args.out):
        print(f"wrote {path}")
    if args.readme and write_readme_table(args.readme, args.data):
        print(f"wrote the results table of {args.readme}")
    elif args.readme:
        raise ResultsError(f"{args.readme} has no results table markers: put the lines {README_BEGIN!r} and "
                           f"{README_END!r} where the table goes")
    return 0
