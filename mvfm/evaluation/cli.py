"""``mvfm rl eval``: SR/SPL of a checkpoint or a reference agent on the fixed test/val episodes.

``add_eval_parser(rl_subparsers)`` is called by the ``mvfm rl`` command group (mvfm/commands/rl.py).
Examples::

    mvfm rl eval --agent oracle --episodes 8            # the evaluator's self-test: SR = SPL = 100%
    mvfm rl eval --checkpoint runs/x/checkpoints/env_steps=64000-update=400.ckpt --out outputs/eval.json
    mvfm rl eval --sweep runs/x                         # every checkpoint -> runs/x/eval/sweep.csv, sweep.png
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Sequence
from typing import Any

DEFAULT_ENV = "procroom"
_EXAMPLES = """examples:
  mvfm rl eval --agent oracle --episodes 8     # the evaluator's self-test: SR = SPL = 100%
  mvfm rl eval --checkpoint runs/x/checkpoints/env_steps=64000-update=400.ckpt --out outputs/eval.json
  mvfm rl eval --sweep runs/x                  # every checkpoint -> runs/x/eval/sweep.csv, sweep.png"""


def add_eval_parser(rl_subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``eval`` subcommand to the ``mvfm rl`` group and return its parser."""
    from mvfm.commands import deprecated_alias
    from mvfm.evaluation.agents import REFERENCE_AGENTS
    from mvfm.evaluation.episodes import DEFAULT_BASE_SEED, SPLITS
    from mvfm.evaluation.runner import EVAL_MAX_STEPS
    from mvfm.rl.action_choice import ACTION_CHOICES
    from mvfm.tracking import DEFAULT_TRACKING_URI

    p = rl_subparsers.add_parser(
        "eval",
        help="success rate and SPL on the fixed evaluation episodes",
        description="Success rate (Eq. 3) and SPL (Eq. 4) of a checkpoint or a reference agent on the fixed "
        "test/val episodes, with 95% CIs, per room type and on episodes of >= 5 optimal steps, and how the "
        "episodes ended (success, a failed Done near the target or elsewhere, the step limit).",
        epilog=_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", help="a checkpoint written by `mvfm rl fit`")
    which.add_argument("--agent", choices=REFERENCE_AGENTS, help="a reference agent instead of a checkpoint")
    which.add_argument("--sweep", metavar="RUN_DIR", help="evaluate every checkpoint under RUN_DIR (paper Fig. 3)")
    p.add_argument("--env", default=DEFAULT_ENV, help=f"registered env name (default {DEFAULT_ENV}; `mvfm envs list`)")
    p.add_argument("--split", default="test", choices=SPLITS, help="fixed episode set (default test)")
    p.add_argument(
        "--episodes", type=int, default=None, metavar="N",
        help="deterministic subset: the first N episodes balanced over room types (default: all)",
    )
    p.add_argument("--episodes-file", default=None, help="episode file to use instead of the shipped split")
    p.add_argument("--max-steps", type=int, default=EVAL_MAX_STEPS,
                   help="an episode without a Done by this many steps is a failure")
    p.add_argument("--frame-size-px", type=int, default=None,
                   help="frame height and width in pixels (default: the agent's own)")
    deprecated_alias(p, "--frame-size", "--frame-size-px")
    p.add_argument("--seed", type=int, default=0, help="seed of the random agent")
    p.add_argument("--action-choice", default="sample", choices=ACTION_CHOICES,
                   help="how a checkpoint's agent chooses each action from its policy: sample (the default, as A3C "
                        "and SAVN evaluate), greedy (the most probable action) or confident-done (sampled, but Done "
                        "only when it is the most probable action); the agent's name ends in -greedy or "
                        "-confident-done")
    p.add_argument("--base-seed", type=int, default=DEFAULT_BASE_SEED, help="first env reset seed")
    p.add_argument("--workers", type=int, default=1, help="evaluation processes, each with its own env (default 1)")
    p.add_argument("--num-threads", type=int, default=None, metavar="N",
                   help="intra-op threads of torch and of the frozen-stack engine in this process, as rl fit's "
                        "trainer.num_threads (default: torch's default, the cores; each --workers process uses 1)")
    p.add_argument("--device", default="cpu", help="device the checkpoint's policy runs on")
    p.add_argument("--offline-cache-dir", default=None, metavar="DIR",
                   help="offline-graph mode (ProcRoom): each episode's room is rendered once into DIR, and a "
                        "checkpoint's frozen features come from whole-scene feature tables (--feature-table-dir) "
                        "instead of the backbone at every step; the same episodes and success rules")
    p.add_argument("--feature-table-dir", default="runs/feature_tables", metavar="DIR",
                   help="with --offline-cache-dir: where feature tables are loaded from and kept (default "
                        "runs/feature_tables, where `mvfm rl fit` keeps its own); 'none': in memory only")
    p.add_argument("--out", default=None, help="report JSON (default outputs/eval/<agent>.json; sweeps: a folder). "
                   "Each finished episode is kept in OUT.partial.jsonl until the report is written: started again "
                   "with the same arguments, a killed evaluation continues from it")
    p.add_argument("--restart", action="store_true",
                   help="evaluate from the first episode even when OUT.partial.jsonl holds episodes of this "
                        "evaluation")
    p.add_argument(
        "--tracking-uri", default=DEFAULT_TRACKING_URI, help="MLflow tracking URI; 'none' skips"
    )
    p.add_argument("--experiment", default="mvfm-eval", help="MLflow experiment name")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--per-target", action="store_true",
                   help="also print SR, SPL and failed Dones per target class (the report's per_target, which "
                        "the report JSON always has)")
    p.set_defaults(handler=run_eval_command)
    return p


def _agent_loader(device: str, feature_table_dir: str | None = None, feature_tables: bool = False,
                  action_choice: str = "sample"):
    """``path -> Agent`` through the RL package's ``load_agent``."""
    from mvfm.rl.agent import load_agent

    return functools.partial(load_agent, device=device, feature_table_dir=feature_table_dir,
                             feature_tables=feature_tables, action_choice=action_choice)


def _agent_options(args: argparse.Namespace) -> dict[str, Any]:
    """``_agent_loader`` keywords: ``--action-choice``, and those of the feature-table fast path
    (``--offline-cache-dir``)."""
    choice = {"action_choice": args.action_choice} if getattr(args, "action_choice", "sample") != "sample" else {}
    if not getattr(args, "offline_cache_dir", None):
        return choice
    folder = args.feature_table_dir
    return {"feature_tables": True, "feature_table_dir": None if str(folder).lower() == "none" else folder, **choice}


def _offline_options(args: argparse.Namespace) -> dict[str, Any]:
    """Env keywords of offline-graph mode (episodes name their arrangement; the pool size only allows the mode)."""
    if not getattr(args, "offline_cache_dir", None):
        return {}
    return {"offline_cache_dir": args.offline_cache_dir, "arrangements_per_room": 1}


def _checkpoint_agent(path: str, device: str, env: Any, options: dict[str, Any] | None = None):
    """Worker-side agent factory for a checkpoint (module level, so it pickles)."""
    return _agent_loader(device, **(options or {}))(path)


class EpisodeProgress:
    """``rl eval``'s progress on stderr: the episodes done, the running SR of those that ended and the ETA, on one
    line redrawn in place in a terminal, and in a log file (where a redraw would be one endless line) once every
    tenth of the episodes. Called once per finished episode (a parallel run reports a chunk's at once)."""

    LOG_LINES = 10
    """Lines in a log file per evaluation (the last one at the end)."""

    def __init__(self, stream: Any = None, clock: Any = None, resumed: Sequence[Any] = ()) -> None:
        import time

        from mvfm.console import interactive

        self.stream = stream if stream is not None else sys.stderr
        self.redraw = interactive(self.stream)
        self.clock = clock or time.monotonic
        self.start = self.clock()
        self.successes = sum(bool(r.success) for r in resumed)  # episodes a resumed evaluation read from its journal
        self.first = self.shown = len(resumed)
        self.width = 0

    def __call__(self, done: int, total: int, result: Any) -> None:
        from mvfm.console import duration, eta_s

        self.successes += bool(result.success)
        if not (done == total or self.redraw or done - self.shown >= max(1, total // self.LOG_LINES)):
            return
        self.shown = done
        eta = eta_s(done, total, self.clock() - self.start, self.first)
        line = (f"  episode {done}/{total}  SR {100 * self.successes / done:.1f}% so far  "
                f"ETA {'-' if eta is None else duration(eta)}")
        if self.redraw:
            end = "\n" if done == total else ""
            self.stream.write("\r" + line.ljust(self.width) + end)
            self.width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _progress(quiet: bool, resumed: Sequence[Any] = ()):
    return None if quiet else EpisodeProgress(resumed=resumed)


def _evaluate(args: argparse.Namespace, episodes: list, frame: int | None, modalities, make_agent, agent=None,
              env_options: dict | None = None, journal: Any = None):
    """Run one agent on the episodes: in this process, or in ``--workers`` processes.

    ``make_agent(env)`` builds the agent (in each worker when parallel); ``agent``, when given, is used
    as is in this process. With a ``journal`` (:class:`~mvfm.evaluation.journal.EvalJournal`), the episodes it holds
    are not played again and each episode played is appended to it as it ends.
    """
    from mvfm.evaluation import runner
    from mvfm.evaluation.metrics import evaluate_results

    make_env = runner.eval_env_factory(args.env, split=args.split, max_steps=args.max_steps,
                                       frame_size_px=frame, modalities=modalities, options=env_options)
    if journal is not None:
        resumed = journal.ordered([ep for ep in episodes if ep.index in journal.results])
        todo = [ep for ep in episodes if ep.index not in journal.results]
        if resumed:
            print(f"{journal.path} holds {len(resumed)} of the {len(episodes)} episodes of this evaluation: "
                  f"evaluating the other {len(todo)} (--restart evaluates all)", file=sys.stderr)
        shown = _progress(args.quiet, resumed)

        def progress(done: int, total: int, result: Any) -> None:
            journal.append(result)
            if shown is not None:
                shown(done + len(resumed), total + len(resumed), result)

        if todo:
            _evaluate_episodes(args, make_env, todo, make_agent, agent, progress)
        return evaluate_results(journal.ordered(episodes))
    return _evaluate_episodes(args, make_env, episodes, make_agent, agent, _progress(args.quiet))


def _evaluate_episodes(args: argparse.Namespace, make_env: Any, episodes: list, make_agent, agent, progress: Any):
    """The evaluation of ``episodes`` (see :func:`_evaluate`), ``progress`` called once per finished episode."""
    from mvfm.evaluation import runner

    if args.workers > 1:
        # CUDA cannot be used in forked children of a process that has initialised it.
        start = None if args.device == "cpu" else "spawn"
        return runner.run_evaluation_parallel(make_env, make_agent, episodes, args.max_steps, args.workers,
                                       progress=progress, start_method=start)
    env = make_env()
    try:
        return runner.run_evaluation(env, agent if agent is not None else make_agent(env), episodes, args.max_steps,
                              progress=progress)
    finally:
        env.close()


def checkpoint_in_folder(folder: str) -> str:
    """``--checkpoint RUN_DIR`` (or its ``checkpoints/``): the run's newest checkpoint that reads back, announced on
    stderr; a folder without checkpoints is one error line that says what to pass."""
    from pathlib import Path

    from mvfm.rl.fit import checkpoints_newest_first, intact_checkpoint

    run_dir = Path(folder)
    if run_dir.name == "checkpoints" and not (run_dir / "checkpoints").is_dir():
        run_dir = run_dir.parent
    if not checkpoints_newest_first(run_dir):
        raise FileNotFoundError(f"--checkpoint {folder} is a folder without checkpoints/*.ckpt: pass a checkpoint file "
                                "(<run>/checkpoints/<name>.ckpt) or the run folder `mvfm rl fit` wrote (--sweep RUN_DIR "
                                "evaluates all of them)")
    ckpt = str(intact_checkpoint(run_dir, "--checkpoint"))
    print(f"--checkpoint {folder} is a run folder: evaluating its newest checkpoint {ckpt}", file=sys.stderr)
    return ckpt


def run_eval_command(args: argparse.Namespace) -> int:
    """Handler of ``mvfm rl eval``."""
    import torch

    from mvfm.evaluation.agents import REFERENCE_FRAME_SIZE_PX, make_reference_agent
    from mvfm.evaluation.episodes import evaluation_episodes
    from mvfm.evaluation.journal import EvalJournal, evaluation_key, journal_path
    from mvfm.files import check_output_file

    if args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.num_threads is not None:
        if args.num_threads < 1:
            raise ValueError(f"--num-threads must be >= 1, got {args.num_threads}")
        torch.set_num_threads(args.num_threads)
    if args.action_choice != "sample" and args.agent:
        raise ValueError(f"--action-choice applies to a checkpoint's agent (--checkpoint or --sweep); the {args.agent} "
                         "agent has no policy to choose from: leave --action-choice out")
    episodes = evaluation_episodes(args.env, args.split, args.episodes, args.base_seed, args.episodes_file)
    tracking = None if args.tracking_uri.lower() == "none" else args.tracking_uri
    if args.sweep:
        return _run_sweep(args, episodes, tracking)

    if args.checkpoint:
        if not os.path.exists(args.checkpoint):
            raise FileNotFoundError(f"checkpoint {args.checkpoint!r} does not exist")
        if os.path.isdir(args.checkpoint):
            args.checkpoint = checkpoint_in_folder(args.checkpoint)
        agent = _agent_loader(args.device, **_agent_options(args))(args.checkpoint)
        name = agent.name
        frame = args.frame_size_px or getattr(agent, "frame_size_px", None)
        modalities = getattr(agent, "modalities", None)
        make_agent = functools.partial(_checkpoint_agent, args.checkpoint, args.device,
                                       options=_agent_options(args))
    else:
        agent, name = None, args.agent
        frame = args.frame_size_px or REFERENCE_FRAME_SIZE_PX
        modalities = None
        make_agent = functools.partial(make_reference_agent, args.agent, seed=args.seed)
    env_options = {**_offline_options(args), **(getattr(agent, "env_options", None) or {})}
    out = args.out or os.path.join("outputs", "eval", f"{name}.json")
    check_output_file(out, "--out", example=f"{name}.json")  # before the episodes are played
    key = evaluation_key(agent=name, checkpoint=args.checkpoint, episodes=episodes, env=args.env, split=args.split,
                         max_steps=args.max_steps, frame_size_px=frame, seed=args.seed, base_seed=args.base_seed,
                         offline=bool(args.offline_cache_dir),
                         **({"action_choice": args.action_choice} if args.action_choice != "sample" else {}))
    with EvalJournal(journal_path(out), key, episodes, restart=args.restart) as journal:
        evaluation = _evaluate(args, episodes, frame, modalities, make_agent, agent, env_options or None, journal)
        _write_report(args, evaluation, episodes, name, frame, agent, out, tracking)
        journal.remove()
    return 0


def _write_report(args: argparse.Namespace, evaluation: Any, episodes: list, name: str, frame: int | None, agent: Any,
                  out: str, tracking: str | None) -> None:
    import torch

    from mvfm.evaluation.report import format_per_target, format_table, log_to_mlflow, report_dict, write_json

    table_steps = getattr(agent, "table_steps", None)
    metadata = {
        "agent": name, "checkpoint": args.checkpoint or "", "env": args.env, "split": args.split,
        "num_episodes": len(episodes), "max_steps": args.max_steps, "frame_size_px": frame or "",
        "seed": args.seed, "base_seed": args.base_seed, "workers": args.workers,
        "episodes_file": args.episodes_file or "", "offline_cache_dir": args.offline_cache_dir or "",
        "num_threads": 1 if args.workers > 1 else torch.get_num_threads(),  # of each evaluating process
        "action_choice": args.action_choice if args.checkpoint else "",
    }
    if table_steps is not None and args.workers == 1:
        metadata["feature_table_steps"] = table_steps
    write_json(out, report_dict(evaluation, metadata))
    print(format_table(evaluation, name))
    if args.per_target:
        print(format_per_target(evaluation))
    print(f"wrote {out}")
    if tracking is not None:
        run_id = log_to_mlflow(evaluation, metadata, tracking, args.experiment, run_name=f"eval-{name}",
                               artifact_path=out)
        print(f"logged MLflow run {run_id} to {tracking}")


def _run_sweep(args: argparse.Namespace, episodes: list, tracking: str | None) -> int:
    from mvfm.evaluation.report import log_to_mlflow, report_dict, write_json
    from mvfm.evaluation.sweep import find_checkpoints, run_sweep

    load = _agent_loader(args.device, **_agent_options(args))
    out_dir = args.out or os.path.join(args.sweep, "eval")
    # Checkpoints of one run share their frame size and modalities: ask the first one.
    probe = load(find_checkpoints(args.sweep)[0][1])
    frame = args.frame_size_px or getattr(probe, "frame_size_px", None)
    modalities = getattr(probe, "modalities", None)

    def evaluate_checkpoint(path: str):
        make_agent = functools.partial(_checkpoint_agent, path, args.device, options=_agent_options(args))
        return _evaluate(args, episodes, frame, modalities, make_agent, None if args.workers > 1 else load(path),
                         {**_offline_options(args), **(getattr(probe, "env_options", None) or {})} or None)

    def on_point(point) -> None:
        meta = {"checkpoint": point.checkpoint, "step": point.step, "env": args.env, "split": args.split,
                "num_episodes": len(episodes), "max_steps": args.max_steps,
                "action_choice": args.action_choice}
        name = os.path.splitext(os.path.basename(point.checkpoint))[0]
        path = write_json(os.path.join(out_dir, f"{name}.json"), report_dict(point.evaluation, meta))
        e = point.evaluation.overall
        print(f"step {point.step:>10}: SR {100 * e.success_rate:6.2f}%  SPL {100 * e.spl:6.2f}%  ({path})")
        if tracking is not None:
            log_to_mlflow(point.evaluation, meta, tracking, args.experiment,
                          run_name=f"sweep-{os.path.basename(os.path.normpath(args.sweep))}-{point.step}",
                          artifact_path=path, step=point.step)

    run_sweep(args.sweep, evaluate_checkpoint, out_dir, on_point=on_point)
    print(f"wrote {os.path.join(out_dir, 'sweep.csv')} and {os.path.join(out_dir, 'sweep.png')}")
    return 0
