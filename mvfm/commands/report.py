"""``mvfm report EXPERIMENT``: Table I, the ablation table and Fig. 3-5 of an `mvfm ablate` sweep, from MLflow."""

from __future__ import annotations

import argparse

from mvfm.tracking import DEFAULT_TRACKING_URI


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="Table I, the ablation table and Fig. 3-5 of an `mvfm ablate` sweep (read from MLflow)",
        description="Read a sweep of `mvfm ablate` back from MLflow and write table1.md/.csv (SPL, SR, L>=5, "
        "inference ms: mean ± std over seeds), ablation.md/.csv (differences to model A with paired-bootstrap 95% "
        "CIs over episodes), outcomes.md/.csv (how the episodes ended: success, failed Done, near miss, step limit), "
        "fig3_learning_curves.png, fig4_trajectories.png, fig5_frames.png and index.html.",
    )
    p.add_argument("experiment", help="MLflow experiment of the sweep (mvfm ablate: ablate-<name>)")
    p.add_argument("--tracking-uri", default=DEFAULT_TRACKING_URI, help="MLflow tracking URI")
    p.add_argument("--sweep", default=None, help="sweep name, when the experiment holds several (default: newest)")
    p.add_argument("--out", default=None, help="output folder (default outputs/report/<experiment>)")
    p.add_argument("--no-figures", action="store_true", help="tables and Fig. 3 only (no episode re-runs)")
    p.set_defaults(handler=_report)


def _report(args: argparse.Namespace) -> int:
    import os

    from mvfm.experiments.report import write_report
    from mvfm.tracking import check_tracking_uri

    if args.out is None:
        from mvfm.files import folder_name

        folder_name(args.experiment, "experiment", "pass --out PATH")  # it names the default output folder
    check_tracking_uri(args.tracking_uri, create=False)  # a report reads a store, never makes an empty one
    out = args.out or os.path.join("outputs", "report", args.experiment)
    files = write_report(args.experiment, args.tracking_uri, out, args.sweep, figures=not args.no_figures)
    print("wrote " + ", ".join(files.values()))
    return 0
