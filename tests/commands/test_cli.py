"""The CLI groups of mvfm/commands: each parses, lists what is installed and fails with one line, not a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mvfm.cli import main


def test_envs_list_shows_every_registered_env_with_its_gym_id(capsys):
    from mvfm.envs import ENVS

    assert main(["envs", "list"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split()[:3] == ["name", "distribution", "gym"]
    for name in ENVS.names():
        assert any(line.startswith(name + " ") for line in out.splitlines()), name
    assert "mvfm/ProcRoom-v0" in out


@pytest.mark.parametrize("group", ["envs", "sim", "heads", "pretrain", "rl", "data", "bench", "demo"])
def test_every_group_has_help(group, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([group, "--help"])
    assert exit_.value.code == 0 and f"mvfm {group}" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["pretrain", "seg", "--help"], ["pretrain", "all", "trainer.max_steps=3", "-h"],
                                  ["pretrain", "dep", "--recipe", "x.yaml", "--help"]])
def test_help_after_the_pretraining_target_is_the_commands_help(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # nothing is rendered or written
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and out.startswith("usage: mvfm pretrain ")
    assert "--recipe RECIPE" in out and "mvfm pretrain all --recipe pretrain/tiny.yaml" in out  # options, examples
    assert list(tmp_path.iterdir()) == []


def test_a_bad_config_fails_with_one_line(tmp_path, capsys):
    assert main(["rl", "fit", "--config", str(tmp_path / "nothing.yaml")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("mvfm: error: config file") and "packaged:" in err and "Traceback" not in err


def test_help_imports_no_torch():
    code = "import sys; from mvfm.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n" \
           "assert 'torch' not in sys.modules, 'torch imported by mvfm --help'"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def _fit_config(*argv: str):
    from mvfm.cli import build_parser, parse
    from mvfm.commands.rl import fit_config

    return fit_config(parse(build_parser(), ["rl", "fit", *argv]))


def test_rl_fit_tracking_uri_is_trainer_tracking_uri():
    """``--tracking-uri URI|none``, as every other command takes it, and ``trainer.tracking_uri=URI|null``."""
    assert _fit_config().trainer.tracking_uri == "sqlite:///runs/mlflow.db"
    assert _fit_config("--tracking-uri", "none").trainer.tracking_uri is None
    assert _fit_config("--tracking-uri", "sqlite:///x/m.db").trainer.tracking_uri == "sqlite:///x/m.db"
    assert _fit_config("trainer.tracking_uri=null").trainer.tracking_uri is None
    assert _fit_config("trainer.tracking_uri=none").trainer.tracking_uri is None
    # a flag wins over a key=value override, as --heads and --meta do
    assert _fit_config("trainer.tracking_uri=sqlite:///a.db", "--tracking-uri", "sqlite:///b.db").trainer.tracking_uri \
        == "sqlite:///b.db"


def test_rl_fit_runs_dir_is_pretrain_s_outputs_folder():
    cfg = _fit_config("--runs-dir", "runs/cpu_nav")
    assert cfg.trainer.run_dir == "runs/cpu_nav/rl" and cfg.trainer.tracking_uri == "sqlite:///runs/cpu_nav/mlflow.db"
    assert _fit_config().trainer.run_dir == "runs/rl"
    assert _fit_config("--runs-dir", "r", "--tracking-uri", "none").trainer.tracking_uri is None
    assert _fit_config("--runs-dir", "r", "trainer.tracking_uri=sqlite:///m.db").trainer.tracking_uri == "sqlite:///m.db"
    assert _fit_config("--runs-dir", "r", "trainer.run_dir=elsewhere").trainer.run_dir == "r/rl"  # the flag wins


def test_rl_fit_keys_lists_every_config_key_with_its_doc(capsys):
    import dataclasses

    from mvfm.rl import config

    assert main(["rl", "fit", "--keys"]) == 0
    lines = capsys.readouterr().out.splitlines()
    sections = {"env": config.EnvConfig, "model": config.ModelConfig, "heads": config.HeadsConfig,
                "rl": config.RLConfig, "trainer": config.TrainerConfig}
    keys = [f"{name}.{f.name}" for name, cls in sections.items() for f in dataclasses.fields(cls)]
    assert [line.partition(": ")[0] for line in lines] == keys
    assert all(line.partition(": ")[2].strip() for line in lines), [line for line in lines if line.endswith(": ")]
    assert any(line.startswith("trainer.tracking_uri: MLflow tracking URI") for line in lines)
    assert main(["pretrain", "--keys"]) == 0  # the same helper, the same format
    assert "trainer.max_steps: " in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["rl", "fit", "--bogus"], ["sim", "walk", "kitchen_01", "--nope"],
                                  ["heads", "list", "--x"], ["rl", "eval", "--agent", "oracle", "--bogus"]])
def test_an_unknown_option_prints_its_own_subcommands_usage(argv, capsys):
    command = " ".join(a for a in argv[:2] if not a.startswith("-"))
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2
    assert err.startswith(f"usage: mvfm {command} ") and f"mvfm {command}: error: unrecognized arguments" in err, err


def _options():
    import argparse

    from mvfm.cli import build_parser, commands

    for path, parser in commands(build_parser()):
        for action in parser._actions:
            if not isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
                yield " ".join(path), parser, action


def test_every_argument_has_help_that_shows_its_default():
    missing, no_default = [], []
    for command, parser, action in _options():
        name = "/".join(action.option_strings) or action.dest
        if not action.help:
            missing.append(f"mvfm {command} {name}")
            continue
        default = action.default
        if type(action).__name__ == "_Switch":  # --NAME/--no-NAME: the default in the switch's own words
            if "(default on)" not in action.help and "(default off)" not in action.help and \
                    f"(default --{action.dest.replace('_', '-')}" not in action.help and \
                    f"(default --no-{action.dest.replace('_', '-')}" not in action.help:
                no_default.append(f"mvfm {command} {name} (default {default})")
            continue
        if default is None or default is False or default == [] or default == "==SUPPRESS==":  # an old spelling's
            continue
        # a list default as it is typed: one comma-separated value (``--frame-sizes-px 128,224``), or words (nargs)
        shown = (("," if action.nargs is None else " ").join(map(str, default)) if isinstance(default, list)
                 else str(default))
        if shown not in parser._get_formatter()._expand_help(action):
            no_default.append(f"mvfm {command} {name} (default {shown})")
        elif isinstance(default, list) and action.nargs is None and callable(action.type):
            assert action.type(shown) == default, f"mvfm {command} {name}: the default shown, {shown}, is not it"
    assert not missing, f"arguments without help: {missing}"
    assert not no_default, f"help that hides its default: {no_default}"


def test_examples_in_help_are_printed_as_written(monkeypatch):
    """argparse re-wraps epilogs, breaking an example in the middle of a flag; examples stay as written."""
    from mvfm.cli import build_parser, commands

    monkeypatch.setenv("COLUMNS", "80")
    for path, parser in commands(build_parser()):
        if parser.epilog:
            text = parser.format_help()
            for line in parser.epilog.splitlines():
                assert line in text, f"`mvfm {' '.join(path)} --help` re-wraps {line!r}"


OLD_SPELLINGS = [
    (["sim", "episodes", "--num", "4"], "--num", "--episodes", "episodes", 4),
    (["sim", "render", "kitchen_01", "--size", "64"], "--size", "--frame-size-px", "frame_size_px", 64),
    (["sim", "walk", "kitchen_01", "--size", "64"], "--size", "--frame-size-px", "frame_size_px", 64),
    (["rl", "eval", "--agent", "oracle", "--frame-size", "64"], "--frame-size", "--frame-size-px", "frame_size_px", 64),
    (["bench", "rl", "--sizes", "64"], "--sizes", "--frame-sizes-px", "frame_sizes_px", "64"),
    (["bench", "sim", "--sizes", "64"], "--sizes", "--frame-sizes-px", "frame_sizes_px", "64"),
    (["bench", "heads", "--sizes", "64,96"], "--sizes", "--frame-sizes-px", "frame_sizes_px", [64, 96]),
    (["bench", "rl", "--cache-dir", "c"], "--cache-dir", "--offline-cache-dir", "offline_cache_dir", "c"),
    (["rl", "fit", "--traceback"], "--traceback", "--debug", "traceback", True),
    (["pretrain", "all", "--traceback"], "--traceback", "--debug", "traceback", True),
]


@pytest.mark.parametrize(("argv", "old", "new", "dest", "value"), OLD_SPELLINGS, ids=[" ".join(a) for a, *_ in OLD_SPELLINGS])
def test_an_old_spelling_still_works_with_a_deprecation_note(argv, old, new, dest, value, capsys):
    from mvfm.cli import build_parser, parse
    from mvfm.commands.pretrain import _parse_rest

    args = parse(build_parser(), argv)
    if argv[0] == "pretrain":  # its options after the target are parsed by its handler
        args = _parse_rest(args)
    assert getattr(args, dest) == value
    assert capsys.readouterr().err == f"mvfm: warning: {old} is deprecated: use {new}\n"
    if new != "--debug":  # the new spelling gives the same value, silently
        args = parse(build_parser(), [new if a == old else a for a in argv])
        assert getattr(args, dest) == value and capsys.readouterr().err == ""


def test_traceback_anywhere_on_the_line_shows_the_traceback_as_debug_does(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["pretrain", "all", "--recipe", "nowhere.yaml"]) == 1
    assert capsys.readouterr().err.startswith("mvfm: error: ")
    for argv in (["pretrain", "all", "--recipe", "nowhere.yaml", "--traceback"],
                 ["pretrain", "all", "--recipe", "nowhere.yaml", "--debug"]):
        with pytest.raises(Exception, match="recipe file nowhere.yaml does not exist"):  # raised, not one line
            main(argv)


def test_without_the_old_spelling_its_default_is_the_new_one_s():
    from mvfm.cli import build_parser, parse

    assert parse(build_parser(), ["sim", "render", "kitchen_01"]).frame_size_px == 300
    assert parse(build_parser(), ["rl", "fit"]).traceback is False


def test_one_evaluation_step_limit_everywhere():
    import inspect

    from mvfm.cli import build_parser, parse
    from mvfm.evaluation import runner, sweep
    from mvfm.experiments.ablate import SweepSpec

    assert runner.EVAL_MAX_STEPS == 200
    assert parse(build_parser(), ["rl", "eval", "--agent", "random"]).max_steps == 200
    assert parse(build_parser(), ["ablate", "--models", "A", "--name", "x"]).eval_max_steps == 200
    assert SweepSpec(name="x", models=["A"], seeds=[0]).eval_max_steps == 200
    for function in (runner.run_episode, runner.run_evaluation, runner.run_evaluation_parallel,
                     sweep.checkpoint_evaluator):
        assert inspect.signature(function).parameters["max_steps"].default == 200, function


@pytest.mark.parametrize(("argv", "settings", "note"), [
    ([], {"meta": [False, True], "overlap": [True], "imitation": [False], "feature_table": True}, ""),
    (["--meta"], {"meta": [True]}, ""),
    (["--no-meta", "--meta", "--no-overlap", "--imitation", "--no-feature-table"],
     {"meta": [False, True], "overlap": [False], "imitation": [True], "feature_table": False}, ""),
    (["--meta", "on,off"], {"meta": [True, False]}, "mvfm: warning: --meta on,off is deprecated: use --meta --no-meta\n"),
    (["--overlap", "off"], {"overlap": [False]}, "mvfm: warning: --overlap off is deprecated: use --no-overlap\n"),
    (["--feature-table", "off"], {"feature_table": False},
     "mvfm: warning: --feature-table off is deprecated: use --no-feature-table\n"),
], ids=["defaults", "one", "new-spellings", "old-list", "old-one", "old-single"])
def test_bench_rl_switches_are_on_off_flags_and_the_old_values_still_work(argv, settings, note, capsys):
    from mvfm.bench.rl import _settings
    from mvfm.cli import build_parser, parse

    args = parse(build_parser(), ["bench", "rl", *argv])
    assert {k: getattr(args, k) for k in settings} == settings
    assert capsys.readouterr().err == note
    assert _settings(args.meta) == list(args.meta) and _settings("off,on") == [False, True]


def test_bench_rl_switch_values_other_than_on_off_are_refused(capsys):
    from mvfm.cli import main

    for argv, message in ((["--meta", "yes"], "--meta takes no value: give --meta (on), --no-meta (off), or both"),
                          (["--feature-table", "on,off"], "--feature-table takes no value")):
        with pytest.raises(SystemExit) as stop:
            main(["bench", "rl", *argv])
        assert stop.value.code == 2 and message in capsys.readouterr().err


def test_ablate_takes_runs_dir_as_pretrain_and_rl_fit_and_out_still_works(capsys):
    from mvfm.cli import build_parser, parse
    from mvfm.commands.ablate import sweeps_folder

    base = ["ablate", "--models", "A", "--name", "t"]
    args = parse(build_parser(), [*base, "--runs-dir", "runs/x"])
    assert sweeps_folder(args) == ("runs/x/ablate", "sqlite:///runs/x/mlflow.db") and capsys.readouterr().err == ""
    assert sweeps_folder(parse(build_parser(), base)) == ("runs/ablate", "sqlite:///runs/mlflow.db")
    args = parse(build_parser(), [*base, "--out", "sweeps", "--tracking-uri", "sqlite:///m.db"])
    assert sweeps_folder(args) == ("sweeps", "sqlite:///m.db")
    assert capsys.readouterr().err == ("mvfm: warning: --out is deprecated: use --runs-dir (sweeps in "
                                       "<runs-dir>/ablate/<name>)\n")
