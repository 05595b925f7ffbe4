"""``mvfm ablate``: train and evaluate models x seeds with one recipe and budget, tracked in MLflow."""

from __future__ import annotations

import argparse
import os

from mvfm.evaluation.report import DEFAULT_TRACKING_URI
from mvfm.evaluation.runner import EVAL_MAX_STEPS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ablate",
        help="compare models (ablations A-D, baselines) over seeds under one MLflow experiment",
        description="Train every model of --models with every seed of --seeds, with the same --config, overrides "
        "and env-step budget, evaluate each (and the random and oracle agents) on the same episodes, and track it "
        "all in one MLflow experiment: a parent run with one child run per (model, seed). Started again with the "
        "same arguments, a sweep continues: finished runs are skipped, an interrupted run resumes from its last "
        "checkpoint. `mvfm report EXPERIMENT` then writes Table I and the figures.",
        epilog="examples:\n"
        "  mvfm ablate --models A,D,a3c,savn --seeds 0,1,2 --config configs/compare.yaml --jobs 2 \\\n"
        "      --pretrained runs/cpu_nav/pretrain/latest.json --episodes-file configs/compare_episodes.json \\\n"
        "      --eval-max-steps 200 --offline-cache-dir runs/offline_cache --name cpu88",
    )
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides applied to every model")
    p.add_argument("--models", required=True, help="comma-separated model names (`mvfm models list`)")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (rl.seed of each run; default 0,1,2)")
    p.add_argument("--name", required=True, help="sweep name: its folder <runs-dir>/ablate/<name> and its MLflow "
                   "parent run")
    p.add_argument("--config", default=None, help="the rl fit config YAML every model trains with")
    p.add_argument("--pretrained", default=None, help="pretrained heads (as `mvfm rl fit --pretrained`)")
    p.add_argument("--runs-dir", default=None, metavar="DIR",
                   help="outputs folder, as pretrain's and rl fit's: sweeps in DIR/ablate/<name>, MLflow in "
                        "sqlite:///DIR/mlflow.db unless --tracking-uri says otherwise (default: runs)")
    p.add_argument("--out", dest="sweeps_dir", default=None, metavar="SWEEPS_DIR", action=_DeprecatedOut,
                   help="deprecated: the parent folder of sweeps itself (use --runs-dir: its ablate/ folder)")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow tracking URI (default sqlite:///<runs-dir>/mlflow.db, {DEFAULT_TRACKING_URI} without "
                        "--runs-dir; or http://127.0.0.1:PORT)")
    p.add_argument("--experiment", default=None, help="MLflow experiment name (default ablate-<name>)")
    p.add_argument("--episodes-file", default=None, help="evaluation episode file (default: the --split set)")
    p.add_argument("--split", default="test", choices=("test", "val"), help="fixed episode set (default test)")
    p.add_argument("--episodes", type=int, default=None, help="a balanced subset of that many episodes")
    p.add_argument("--eval-max-steps", type=int, default=EVAL_MAX_STEPS,
                   help="evaluation step limit per episode, as `rl eval --max-steps` (a sweep started with "
                   "another limit continues only with it: pass it again)")
    p.add_argument("--offline-cache-dir", default=None,
                   help="evaluate in offline-graph mode with feature tables (`mvfm rl eval --offline-cache-dir`)")
    p.add_argument("--jobs", type=int, default=1,
                   help="children trained and evaluated at once (default 1); each uses rl.torch_threads threads, "
                   "so keep jobs x rl.torch_threads <= the cores (e.g. --jobs 2 with rl.torch_threads=1 on 2 cores)")
    p.add_argument("--retime-inference", action="store_true",
                   help="only measure Table I's inference time of every finished run again, alone on the machine, "
                   "and log it in place of the time measured during the sweep (same arguments as the sweep)")
    p.add_argument("--references", default="random,oracle",
                   help="reference agents evaluated on the same episodes ('none' for none)")
    p.set_defaults(handler=_ablate)


class _DeprecatedOut(argparse.Action):
    """``--out SWEEPS_DIR``, the old spelling: the sweeps' parent folder itself, with a one-line note."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        import sys

        print(f"mvfm: warning: {option_string} is deprecated: use --runs-dir (sweeps in <runs-dir>/ablate/<name>)",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


def sweeps_folder(args: argparse.Namespace) -> tuple[str, str]:
    """The sweeps' parent folder and the tracking URI of ``mvfm ablate``'s arguments."""
    if args.sweeps_dir is not None and args.runs_dir is not None:
        raise ValueError("give --runs-dir only (--out is its deprecated spelling for the sweeps' folder itself)")
    if args.sweeps_dir is not None:
        return args.sweeps_dir, args.tracking_uri or DEFAULT_TRACKING_URI
    runs = args.runs_dir or "runs"
    uri = args.tracking_uri or (f"sqlite:///{runs}/mlflow.db" if args.runs_dir else DEFAULT_TRACKING_URI)
    return os.path.join(runs, "ablate"), uri


def _ablate(args: argparse.Namespace) -> int:
    from mvfm.experiments.ablate import Sweep, spec_from_args

    spec = spec_from_args(args)
    folder, uri = sweeps_folder(args)
    sweep = Sweep(spec, folder, uri, args.experiment, jobs=args.jobs)
    if args.retime_inference:
        sweep.retime()
    else:
        sweep.run()
    return 0
