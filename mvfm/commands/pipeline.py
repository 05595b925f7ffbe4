"""``mvfm pipeline FILE``: pretraining, rl fit and evaluation of one recipe, resumable, ending with the table."""

from __future__ import annotations

import argparse
import sys

EPILOG = """\
examples:
  mvfm pipeline configs/pipelines/nav.yaml --out runs/nav       # the CPU navigation recipe, 1200 test episodes
  mvfm pipeline configs/pipelines/nav.yaml --out runs/nav       # again after a kill: resumes where it stopped
  mvfm pipeline configs/pipelines/tiny.yaml --out runs/tiny eval.episodes=8   # minutes, with an override
  mvfm pipeline configs/pipelines/nav.yaml --out runs/nav --stages eval       # evaluate again (reports kept)
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pipeline", help="a whole recipe: pretrain -> rl fit -> rl eval, resumable, ending with the table",
        description="Run a pipeline file (configs/pipelines/*.yaml): pretraining, rl fit and the evaluation of the "
        "trained, random and oracle agents on the same episodes, into one folder. Rerun after a kill, it resumes: "
        "finished stages are skipped, the running one continues from its newest checkpoint.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", help="the pipeline file (a path or a packaged name such as configs/pipelines/nav.yaml)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="pipeline overrides, e.g. eval.episodes=100")
    p.add_argument("--out", default="runs/pipeline", help="the run folder of every stage (default: runs/pipeline)")
    p.add_argument("--stages", default="pretrain,fit,eval", help="comma-separated subset of pretrain,fit,eval "
                   "(default: all three)")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from mvfm.experiments.pipeline import STAGES, PipelineError, load_pipeline, run_pipeline

    stages = tuple(s for s in args.stages.split(",") if s)
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise PipelineError(f"--stages names {', '.join(unknown)}; stages are {', '.join(STAGES)}")
    from mvfm.preemption import StageStopped

    pipeline = load_pipeline(args.file, args.overrides)
    try:
        run_pipeline(pipeline, args.out, stages)
    except StageStopped as stop:
        print(f"mvfm: pipeline stopped by {stop.signal_name} during its {stop.what}, which is not marked finished: "
              f"run the same `mvfm pipeline` command again to continue", file=sys.stderr)
    return 0
