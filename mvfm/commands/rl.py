"""``mvfm rl``: train (``fit``) and evaluate (``eval``) navigation policies."""

from __future__ import annotations

import argparse
import json
import os
import sys
from functools import partial

from mvfm.commands import deprecated_debug_flag
from mvfm.perception.latest import resolve_pretrained
from mvfm.tracking import DEFAULT_TRACKING_URI, tracking_uri_in

FIT_EXAMPLES = """\
examples:
  mvfm rl fit --heads det,seg,dep --config configs/tiny.yaml --pretrained latest
  mvfm rl fit --model D --config configs/cpu_nav.yaml rl.num_envs=4 trainer.max_steps=2000
  mvfm rl fit --heads none --no-meta --tracking-uri none    # plain A3C, no MLflow
  mvfm rl fit --resume runs/rl/<run>                        # continue from its newest checkpoint, its settings
  mvfm rl fit --keys                                        # every config key with its meaning
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rl", help="train and evaluate navigation policies (A3C + meta-SGD)")
    s = p.add_subparsers(dest="rl_command", metavar="SUBCOMMAND", required=True)
    fit = s.add_parser(
        "fit",
        help="train the MVFM policy",
        description="Train the MVFM navigation policy. Config: dataclass defaults <- --config YAML <- "
        "key=value overrides (e.g. rl.num_envs=2 env.frame_size_px=64; a group name alone picks a file: "
        "model=tiny loads configs/model/tiny.yaml).",
        epilog=FIT_EXAMPLES,
    )
    fit.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides")
    fit.add_argument("--config", default=None, help="a YAML file with env/model/heads/rl/trainer sections")
    fit.add_argument("--model", default=None, metavar="NAME",
                     help="a named model of the comparison: A, B, C, D (MVFM's ablations), a3c, savn, rpls, sp, "
                          "tdrl (sets model.arch, the heads and meta-SGD; `mvfm models list`)")
    fit.add_argument("--heads", default=None,
                     help="comma-separated head plugins to fuse (e.g. det,seg,dep); 'none': plain A3C on f_im")
    fit.add_argument("--env", default=None, help="env name (mvfm envs list), e.g. procroom or gym:<id>")
    fit.add_argument("--pretrained", default=None,
                     help="folder from `mvfm pretrain` with backbone.pt, <head>.pt; or a latest.json that `mvfm "
                          "pretrain` writes (e.g. runs/pretrain/latest.json), or 'latest' for that file")
    fit.add_argument("--meta", action=argparse.BooleanOptionalAction, default=None,
                     help="meta-SGD with the learned interaction loss (default on)")
    fit.add_argument("--resume", nargs="?", const=True, default=False, metavar="RUN_DIR|CKPT",
                     help="continue a run: RUN_DIR (its newest checkpoint that reads back), a .ckpt of it, or the run "
                          "named by trainer.run_name; without --config/--heads/--model/--env, with the settings "
                          "stored in that checkpoint (key=value overrides over them)")
    fit.add_argument("--tracking-uri", default=None, metavar="URI",
                     help="MLflow tracking URI, 'none' for no MLflow (the same as trainer.tracking_uri=URI|null; "
                          f"default {DEFAULT_TRACKING_URI})")
    fit.add_argument("--runs-dir", default=None, metavar="DIR",
                     help="outputs folder, as pretrain's: runs in DIR/rl/<run_name> (trainer.run_dir=DIR/rl) and "
                          "MLflow in sqlite:///DIR/mlflow.db unless --tracking-uri or trainer.tracking_uri says "
                          "otherwise (default: trainer.run_dir, runs/rl)")
    fit.add_argument("--keys", action="store_true", help="list every config key with its meaning and exit")
    deprecated_debug_flag(fit)
    fit.set_defaults(handler=_fit)
    curves = s.add_parser(
        "curves",
        help="PNG of runs' learning curves (SR, SPL vs env steps) read from MLflow",
        description="Draw the learning curves of `mvfm rl fit` runs: the rolling SR and SPL of the training episodes "
        "the policy acted in alone, from each run's MLflow run (the id in RUN_DIR/mlflow_run_id), and, where "
        "`mvfm rl eval --sweep RUN_DIR` wrote RUN_DIR/eval/sweep.csv, the evaluation of every checkpoint.",
    )
    curves.add_argument("runs", nargs="+", metavar="[LABEL=]RUN_DIR", help="run folders (LABEL names the curve)")
    curves.add_argument("--tracking-uri", action="append", default=None, metavar="URI",
                        help="MLflow tracking URI the runs logged to: once for all, or once per run in their order "
                             f"(default {DEFAULT_TRACKING_URI}, rl fit's own default)")
    curves.add_argument("--out", default="outputs/curves.png", help="PNG file (default outputs/curves.png)")
    curves.set_defaults(handler=_curves)
    from mvfm.evaluation.cli import add_eval_parser

    add_eval_parser(s)


def fit_overrides(args: argparse.Namespace) -> list[str]:
    """Command-line flags as config overrides: ``--model`` first (a model's own settings, which key=value
    overrides may then change), then the key=value ones, then the other flags (so flags win)."""
    out = []
    if getattr(args, "model", None):
        from mvfm.rl.presets import get_preset

        if args.heads is not None or args.meta is not None:
            raise ValueError(f"--model {args.model} fixes the heads and meta-SGD: drop --heads/--meta, or drop "
                             "--model and give model.arch, --heads and --meta yourself")
        out.extend(get_preset(args.model).config_overrides())
    out.extend(args.overrides)
    if args.heads is not None:
        out.append(f"heads.names=[{','.join(parse_heads(args.heads))}]")
    if args.env is not None:
        out.append(f"env.name={args.env}")
    if args.pretrained is not None:
        out.append(f"heads.pretrained={resolve_pretrained(args.pretrained)}")
    if args.meta is not None:
        out.append(f"rl.meta={str(args.meta).lower()}")
    if getattr(args, "tracking_uri", None) is not None:
        out.append(f"trainer.tracking_uri={'null' if args.tracking_uri.lower() == 'none' else args.tracking_uri}")
    runs_dir = getattr(args, "runs_dir", None)
    if runs_dir is not None:
        out.append(f"trainer.run_dir={os.path.join(runs_dir, 'rl')}")
        if args.tracking_uri is None and not any(o.startswith(("trainer.tracking_uri=", "trainer.mlflow_uri="))
                                                for o in args.overrides):
            out.append(f"trainer.tracking_uri={tracking_uri_in(runs_dir)}")
    return out


def parse_heads(value: str) -> list[str]:
    """``--heads det,seg`` -> ["det", "seg"]; ``none`` -> [] (plain A3C). An empty list, an empty entry or a head named
    twice is refused: each would train something other than what was asked for."""
    if value.strip().lower() == "none":
        return []
    names = [h.strip() for h in value.split(",")]
    if not value.strip():
        raise ValueError("--heads '' names no head: list the heads to fuse (e.g. --heads det,seg,dep; `mvfm heads "
                         "list`), or pass --heads none for plain A3C on f_im")
    if "" in names:
        raise ValueError(f"--heads {value!r} has an empty entry: separate head names by single commas, e.g. "
                         "--heads det,seg,dep")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"--heads {value!r} names {', '.join(twice)} more than once: each head is fused once, "
                         f"e.g. --heads {','.join(dict.fromkeys(names))}")
    return names


def _curves(args: argparse.Namespace) -> int:
    from mvfm.experiments.report import read_run_curves, run_curves_png

    uris = args.tracking_uri or [DEFAULT_TRACKING_URI]
    if len(uris) not in (1, len(args.runs)):
        raise ValueError(f"{len(uris)} --tracking-uri for {len(args.runs)} runs: give one for all runs or one per run")
    runs = []
    for i, spec in enumerate(args.runs):
        label, _, run_dir = spec.rpartition("=")
        runs.append(read_run_curves(run_dir, uris[i if len(uris) > 1 else 0], label or None))
    print(f"wrote {run_curves_png(runs, args.out)}")
    return 0


def fit_config(args: argparse.Namespace):
    """The validated FitConfig of ``mvfm rl fit``'s arguments (nothing is built or trained)."""
    from mvfm.rl.config import load_config

    if isinstance(args.resume, str) and "=" in args.resume and not os.path.exists(args.resume) \
            and not args.resume.endswith(".ckpt"):
        # `--resume key=value`: argparse took the first override for the optional RUN_DIR
        args.overrides.insert(0, args.resume)
        args.resume = True
    return load_config(args.config, fit_overrides(args))


def resumed_config(args: argparse.Namespace, cfg, run_dir, ckpt):
    """The config ``rl fit --resume`` continues with (``reconfigure`` of :func:`mvfm.rl.fit.fit`): the one stored
    in the checkpoint it resumes from, ``key=value`` overrides over it, where no flag names a config, heads, model
    or env; else ``cfg``, once it builds the run's model (one error line naming the keys that differ otherwise)."""
    from mvfm.rl.config import load_config
    from mvfm.safe_load import load_checkpoint

    stored = load_checkpoint(ckpt, mmap=True)["mvfm"].get("config")  # read safely: nothing in it runs
    alone = args.config is None and args.heads is None and not getattr(args, "model", None) and args.env is None
    if not isinstance(stored, dict):
        if alone:
            raise ValueError(f"--resume {run_dir}: {ckpt} stores no config (mvfm.config), so the run's settings are "
                             f"unknown: resume it with the run's own --config/--heads/--model and overrides")
        return cfg
    if alone:
        return load_config(None, fit_overrides(args), stored=stored)  # the run's settings, the overrides over them
    _check_same_model(stored, cfg, run_dir)
    return cfg


def _as_built(cfg):
    """A copy of ``cfg`` with the model keys :func:`mvfm.rl.build.load_backbone` sets from a pretrained backbone
    (``model.backbone``, ``backbone_channels``, ``backbone_stage``: the stored config has the stack's, not the
    flags' defaults)."""
    from mvfm.perception.ground_truth import GROUND_TRUTH_BACKBONE
    from mvfm.rl.build import load_backbone
    from mvfm.rl.config import from_dict, to_dict

    built = from_dict(to_dict(cfg))
    if built.heads.pretrained and built.model.backbone != GROUND_TRUTH_BACKBONE:
        load_backbone(built)
    return built


# The keys of a run's config that build its model's weights: a resume must keep them (model.* but the engine and
# storage of its frozen part, and the heads).
_RESUME_KEPT = ("heads.names",)
_RESUME_FREE = ("model.frozen_engine", "model.frozen_precision")


def _check_same_model(stored: dict, cfg, resume) -> None:
    """Refuse a resume whose flags build another model than the run's, naming the keys that differ. The keys the
    build itself sets (:func:`_as_built`) are compared as it sets them."""
    from mvfm.perception.ground_truth import GROUND_TRUTH_BACKBONE
    from mvfm.rl.config import flat_keys, from_dict, to_dict

    old, new = flat_keys(to_dict(from_dict(stored))), flat_keys(to_dict(_as_built(cfg)))
    keys = [k for k in new if (k.startswith("model.") and k not in _RESUME_FREE) or k in _RESUME_KEPT]
    if new.get("model.backbone") == GROUND_TRUTH_BACKBONE:  # its width: the env's class count, set with the env
        keys.remove("model.backbone_channels")
    differ = [k for k in keys if old.get(k) != new.get(k)]
    if differ:
        shown = "; ".join(f"{k}={old.get(k)!r} in the run, {new.get(k)!r} here" for k in differ[:4])
        more = f" (and {len(differ) - 4} more)" if len(differ) > 4 else ""
        raise ValueError(f"--resume {resume}: this command builds another model than the run's: {shown}{more}; "
                         f"resume with --resume {resume} alone (the run's stored settings) or with the run's own "
                         f"--config/--heads/--model")


def _fit(args: argparse.Namespace) -> int:
    if args.keys:
        from mvfm.config_files import describe_keys
        from mvfm.rl.config import FitConfig

        print("\n".join(describe_keys(FitConfig)))
        return 0
    import torch

    from mvfm.rl.fit import fit

    torch.set_num_threads(max(1, torch.get_num_threads()))
    cfg = fit_config(args)
    result = fit(cfg, resume=args.resume, reconfigure=partial(resumed_config, args))
    if result["rank"] == 0:
        json.dump({k: v for k, v in result.items() if k not in ("pid", "rank")}, sys.stdout, indent=2)
        print()
    return 0
