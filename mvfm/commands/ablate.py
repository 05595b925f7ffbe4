"""``mvfm ablate``: train and evaluate models x seeds with one recipe and budget, tracked in MLflow."""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

from mvfm.evaluation.runner import EVAL_MAX_STEPS
from mvfm.experiments.launchers import CLUSTER_INSTALL, LAUNCHERS, SLURM_EXECUTORS, SlurmOptions
from mvfm.tracking import DEFAULT_TRACKING_URI

if TYPE_CHECKING:
    from mvfm.experiments.launchers import Launcher


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ablate",
        help="compare models (ablations A-D, baselines) over seeds under one MLflow experiment",
        description="Train every model of --models with every seed of --seeds, with the same --config, overrides "
        "and env-step budget, evaluate each (and the random and oracle agents) on the same episodes, and track it "
        "all in one MLflow experiment: a parent run with one child run per (model, seed). Started again with the "
        "same arguments, a sweep continues: finished runs are skipped, an interrupted run resumes from its last "
        "checkpoint. `mvfm report EXPERIMENT` then writes Table I and the figures. --launcher picks where the "
        "children run: in this process (local), as Ray tasks (ray) or as SLURM jobs through submitit (slurm); each "
        "runs the same stages, status.json and MLflow child run, on a filesystem the sweep shares with the workers "
        f"(ray and slurm need `{CLUSTER_INSTALL}`).",
        epilog="examples:\n"
        "  mvfm ablate --models A,D,a3c,savn --seeds 0,1,2 --config configs/compare.yaml --jobs 2 \\\n"
        "      --pretrained runs/cpu_nav/pretrain/latest.json --episodes-file configs/compare_episodes.json \\\n"
        "      --eval-max-steps 200 --offline-cache-dir runs/offline_cache --name cpu88\n"
        "  # each child a Ray task of 2 CPUs, on a Ray instance started on this machine for the sweep\n"
        "  mvfm ablate --models A,D --seeds 0,1 --config configs/compare.yaml --name ray1 \\\n"
        "      --launcher ray --cpus-per-child 2 trainer.num_threads=2\n"
        "  # on a running Ray cluster (`ray start --head` on its head node), at most 8 children at once\n"
        "  mvfm ablate --models A,D --seeds 0,1 --config configs/compare.yaml --name ray2 \\\n"
        "      --launcher ray --ray-address auto --jobs 8\n"
        "  # one SLURM job array, from a login node; --slurm-executor local runs the same jobs on this machine\n"
        "  mvfm ablate --models A,D --seeds 0,1 --config configs/compare.yaml --name slurm1 \\\n"
        "      --launcher slurm --slurm-partition cpu --slurm-time-min 720 --cpus-per-child 4 \\\n"
        "      --slurm-mem-gb 16 --slurm-option account=nav trainer.num_threads=4",
    )
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides applied to every model")
    p.add_argument("--models", required=True, help="comma-separated model names (`mvfm models list`)")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (trainer.seed of each run; default 0,1,2)")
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
    p.add_argument("--jobs", type=int, default=None,
                   help="children trained and evaluated at once. local: this many (default 1); each uses "
                   "trainer.num_threads threads, so keep jobs x trainer.num_threads <= the cores (e.g. --jobs 2 with "
                   "trainer.num_threads=1 on 2 cores). ray: at most this many Ray tasks in flight (default: as many as "
                   "the cluster's CPUs take, --cpus-per-child each). slurm: the job array's parallelism (%%N; "
                   "default: SLURM's limits)")
    p.add_argument("--launcher", default="local", choices=LAUNCHERS,
                   help="where the children run: local (this process, --jobs at once; default), ray (one Ray task "
                   "each) or slurm (one SLURM job array through submitit)")
    p.add_argument("--cpus-per-child", type=float, default=None,
                   help="ray and slurm: CPUs each child asks for (Ray num_cpus, SLURM --cpus-per-task; default 1); "
                   "match trainer.num_threads")
    p.add_argument("--ray-address", default=None,
                   help="ray: the cluster to run on (ray.init(address=...): auto, HOST:PORT or ray://HOST:10001; "
                   "default: a Ray instance started on this machine, on 127.0.0.1, for the sweep)")
    p.add_argument("--slurm-executor", default=None, choices=SLURM_EXECUTORS,
                   help="slurm: submitit's executor, slurm (sbatch; default) or local (every child a process on "
                   "this machine, all at once: a small sweep or a test)")
    p.add_argument("--slurm-partition", default=None, help="slurm: the partition (default: the cluster's)")
    p.add_argument("--slurm-time-min", type=int, default=None,
                   help=f"slurm: wall-time limit of each child's job in minutes (default {SlurmOptions.time_min}); "
                   "a child stopped at it resumes from its checkpoint when the sweep is started again")
    p.add_argument("--slurm-mem-gb", type=float, default=None, help="slurm: memory of each child's job, GB")
    p.add_argument("--slurm-gpus-per-child", type=int, default=None, help="slurm: GPUs of each child's job (default 0)")
    p.add_argument("--slurm-option", action="append", default=[], metavar="NAME=VALUE",
                   help="slurm: a further sbatch option of each job (repeatable), e.g. account=nav or qos=long")
    p.add_argument("--retime-inference", action="store_true",
                   help="only measure Table I's inference time of every finished run again, alone on the machine, "
                   "and log it in place of the time measured during the sweep (same arguments as the sweep)")
    p.add_argument("--references", default="random,oracle",
                   help="reference agents evaluated on the same episodes ('none' for none)")
    p.set_defaults(handler=_ablate)


RAY_FLAGS = ("ray_address",)
SLURM_FLAGS = ("slurm_executor", "slurm_partition", "slurm_time_min", "slurm_mem_gb", "slurm_gpus_per_child",
               "slurm_option")


def launcher_from_args(args: argparse.Namespace) -> Launcher | None:
    """The launcher of ``--launcher`` and its flags (None: local); a flag of another launcher is refused."""
    from mvfm.experiments.launchers import RayLauncher, RayOptions, SlurmLauncher, SlurmOptions

    def given(names: tuple[str, ...]) -> list[str]:
        return ["--" + n.replace("_", "-") for n in names if getattr(args, n) not in (None, [])]

    other = {"local": given((*RAY_FLAGS, *SLURM_FLAGS, "cpus_per_child")), "ray": given(SLURM_FLAGS),
             "slurm": given(RAY_FLAGS)}[args.launcher]
    if other:
        raise ValueError(f"{', '.join(other)} {'is' if len(other) == 1 else 'are'} not an option of --launcher "
                         f"{args.launcher}: drop {'it' if len(other) == 1 else 'them'}, or pick the launcher "
                         f"{'it is' if len(other) == 1 else 'they are'} for (--launcher ray|slurm)")
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    if args.launcher == "ray":
        return RayLauncher(RayOptions(address=args.ray_address, cpus_per_child=args.cpus_per_child or 1.0,
                                      max_children=args.jobs))
    if args.launcher == "slurm":
        options: dict[str, str] = {}
        for item in args.slurm_option:
            name, eq, value = item.partition("=")
            if not eq or not name.strip():
                raise ValueError(f"--slurm-option {item!r}: give NAME=VALUE, e.g. --slurm-option account=nav")
            options[name.strip().lstrip("-").replace("-", "_")] = value
        cpus = args.cpus_per_child or 1
        if cpus != int(cpus):
            raise ValueError(f"--cpus-per-child must be a whole number for --launcher slurm, got {cpus}")
        return SlurmLauncher(SlurmOptions(
            executor=args.slurm_executor or "slurm", partition=args.slurm_partition,
            time_min=args.slurm_time_min or SlurmOptions.time_min, cpus_per_child=int(cpus),
            mem_gb=args.slurm_mem_gb, gpus_per_child=args.slurm_gpus_per_child or 0, array_parallelism=args.jobs,
            options=options))
    return None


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

    launcher = launcher_from_args(args)
    spec = spec_from_args(args)
    if launcher is not None and not args.retime_inference:
        launcher.check()  # the package and the engine, before anything is written
    folder, uri = sweeps_folder(args)
    sweep = Sweep(spec, folder, uri, args.experiment, jobs=args.jobs or 1,
                  launcher=None if args.retime_inference else launcher)
    if args.retime_inference:
        sweep.retime()
        return 0
    from mvfm.preemption import StageStopped

    try:
        sweep.run()
    except StageStopped:  # the sweep has said so, and how to continue
        pass
    return 0
