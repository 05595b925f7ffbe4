"""Every ``mvfm ...`` command line the documentation prints works with the CLI as it is.

The command lines come from the code blocks of README.md, docs/*.md and docs/results/*.md and from the examples in
every subcommand's ``--help`` epilog. Each one is parsed by the real parser (``mvfm.cli.build_parser``, with
abbreviated flags refused: a documented flag must be spelt out, or a renamed flag would still match its old
prefix). Where a handler reads further, that is checked without training: ``rl fit``, ``ablate`` and ``bench ddp``
(the ``rl fit`` of each of its runs) load their config with every override (an unknown key fails), ``pretrain``
loads its recipe with its overrides, the room ids and heads named exist, and a path under ``configs/`` or
``pretrain/`` is a file shipped inside the package (so it works from a wheel too). The cheap commands (``envs list``, ``heads list|show``, ``models list|show``, ``sim
rooms``, ``pretrain --keys``, ``--help``) run for real. The test runs in an empty folder, as a user of a wheel would.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import re
import shlex
from pathlib import Path

import pytest

from mvfm.cli import build_parser, commands, main, parse

REPO = Path(__file__).resolve().parents[2]
DOCUMENTS = ("README.md", "docs/*.md", "docs/results/*.md")
"""The documentation whose code blocks are checked (globs relative to the checkout)."""
CHEAP = {("envs", "list"), ("heads", "list"), ("heads", "show"), ("models", "list"), ("models", "show"),
         ("sim", "rooms")}
"""Commands that take well under a second: they run for real (so a head or model name they show must exist)."""
SHIPPED = {"configs": "configs", "pretrain": "recipes"}
"""A path that starts with one of these folders names a file the package ships (``mvfm.config_files``)."""


def strict_parser() -> argparse.ArgumentParser:
    """The CLI's parser with abbreviations refused at every level."""
    parser = build_parser()
    for _, p in commands(parser):
        p.allow_abbrev = False
    return parser


def command_lines(text: str, where: str, in_code_blocks: bool = True) -> list[tuple[str, list[str]]]:
    """``(file:line, argv after "mvfm")`` of every command line of ``text`` that starts with ``mvfm``: in fenced
    code blocks (or, for a help epilog, anywhere). A line ending in a backslash continues on the next; a leading
    ``$``, environment assignments (``SDL_VIDEODRIVER=dummy``), an ``example:`` label and ``# comments`` are
    dropped; ``a|b|c`` stands for each of a, b and c, and ``ROOM...`` for one ROOM."""
    out: list[tuple[str, list[str]]] = []
    inside, pending, start = not in_code_blocks, "", 0
    for number, line in enumerate(text.splitlines(), 1):
        if in_code_blocks and line.lstrip().startswith("```"):
            inside, pending = not inside, ""
            continue
        if not inside:
            continue
        if not pending:
            start = number
        pending += line.rstrip()
        if pending.endswith("\\"):
            pending = pending[:-1] + " "
            continue
        logical, pending = re.sub(r"^\s*examples?:", "", pending), ""
        try:
            tokens = shlex.split(logical, comments=True)
        except ValueError:  # unbalanced quotes: prose, not a command
            continue
        while tokens and (tokens[0] == "$" or re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", tokens[0])):
            tokens = tokens[1:]
        tokens = launched(tokens)
        if not tokens or tokens[0] != "mvfm":
            continue
        choices = [t.removesuffix("...").split("|") if "|" in t and "=" not in t and "://" not in t
                   else [t.removesuffix("...")] for t in tokens[1:]]
        out.extend((f"{where}:{start}", list(argv)) for argv in itertools.product(*choices))
    return out


def launched(tokens: list[str]) -> list[str]:
    """The ``mvfm`` command of a launcher's line: ``torchrun [options] -m mvfm.cli ARGS`` and ``srun [options] mvfm
    ARGS`` are ``mvfm ARGS``; an srun line with a shell variable for an argument (``$RESUME``) is skipped, since
    what it expands to is the job script's."""
    if tokens[:1] == ["torchrun"] and "-m" in tokens:
        at = tokens.index("-m")
        return ["mvfm", *tokens[at + 2:]] if tokens[at + 1:at + 2] == ["mvfm.cli"] else tokens
    if tokens[:1] == ["srun"] and "mvfm" in tokens and all(t.startswith("-") for t in tokens[1:tokens.index("mvfm")]):
        rest = tokens[tokens.index("mvfm"):]
        return rest if not any(t.startswith("$") for t in rest) else []
    return tokens


def documented_commands() -> list[tuple[str, list[str]]]:
    """Every command line in the documentation's code blocks and in the help epilogs."""
    found: list[tuple[str, list[str]]] = []
    for pattern in DOCUMENTS:
        for file in sorted(REPO.glob(pattern)):
            found += command_lines(file.read_text(encoding="utf-8"), str(file.relative_to(REPO)))
    for path, parser in commands(build_parser(), ("mvfm",)):
        if parser.epilog:
            found += command_lines(parser.epilog, f"`{' '.join(path)} --help`", in_code_blocks=False)
    return found


def placeholder(value: str | None) -> bool:
    """Whether a documented value stands for the reader's own (``RUN_DIR``, ``C``, ``<run>``)."""
    return bool(value) and (str(value).isupper() or str(value).startswith("<"))


def _shipped(value: str) -> None:
    from mvfm.config_files import packaged

    folder, _, rest = value.partition("/")
    if folder in SHIPPED and rest and "<" not in rest:
        assert packaged(SHIPPED[folder]).joinpath(*rest.split("/")).is_file(), \
            f"{value} is not a file shipped in the package (mvfm/{SHIPPED[folder]}/{rest})"


def _rooms(value: str | None) -> None:
    """Room ids (comma-separated); an upper-case word is a placeholder."""
    from mvfm.envs.procroom.catalog import room_ids

    for room in (value or "").split(","):
        if room and not placeholder(room):
            assert room in room_ids("all"), f"room {room!r} does not exist (`mvfm sim rooms`)"


def _heads(names: list[str]) -> None:
    from mvfm.perception.head import HEADS

    for name in names:
        assert name in HEADS.names(), f"head {name!r} is not installed; installed: {', '.join(HEADS.names())}"


def _env(name: str) -> None:
    """A registered env (a ``gym:<id>`` is gymnasium's, and needs its own package)."""
    from mvfm.envs import ENVS

    if not name.startswith("gym:"):
        assert name in ENVS.names(), f"env {name!r} is not registered; registered: {', '.join(ENVS.names())}"


def _check_fit(args: argparse.Namespace) -> None:
    from mvfm.commands.rl import fit_config

    args.pretrained = None  # an earlier command's output (runs/...): the config is what is checked
    cfg = fit_config(args)
    _heads(cfg.heads.names)
    _env(cfg.env.name)


def _check_ablate(args: argparse.Namespace) -> None:
    from mvfm.rl.config import load_config
    from mvfm.rl.presets import get_preset

    [int(s) for s in args.seeds.split(",")]
    config = None if placeholder(args.config) else args.config
    for model in args.models.split(","):
        load_config(config, [*get_preset(model).config_overrides(), *args.overrides])


def _check_pretrain(args: argparse.Namespace) -> None:
    from mvfm.commands.pretrain import _parse_rest, recipe_of

    args = _parse_rest(args)
    if not args.keys:
        recipe_of(args)


def check_command(argv: list[str]) -> None:
    """Parse ``argv`` as ``mvfm`` would and check what its handler would read first (see the module docstring);
    an AssertionError or the CLI's own error says what drifted."""
    if "--help" in argv or "-h" in argv:
        with contextlib.redirect_stdout(io.StringIO()), pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 0, "--help failed"
        return
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = parse(strict_parser(), [a for a in argv if a != "--debug"])
    except SystemExit:
        raise AssertionError(f"the parser refuses it: {err.getvalue().strip()}") from None
    if "is deprecated" in err.getvalue():
        raise AssertionError(f"it uses an old spelling: {err.getvalue().strip()}")
    for value in argv:
        _shipped(value.partition("=")[2] if value.startswith("--") and "=" in value else value)
    command = tuple(a for a in argv if not a.startswith("-"))[:2]
    if command == ("rl", "fit"):
        _check_fit(args)
    elif command[:1] == ("ablate",):
        _check_ablate(args)
    elif command[:1] == ("pretrain",):
        _check_pretrain(args)
    elif command == ("bench", "ddp"):  # the rl fit every run of it starts
        from mvfm.bench.ddp import _settings, fit_command

        for processes, _mode, num_envs in _settings(args):
            _check_fit(parse(build_parser(), fit_command(args, processes, num_envs, "runs/rl", "check")))
    elif command == ("rl", "eval"):
        _env(args.env)
    elif command in {("sim", "render"), ("sim", "walk")}:
        _rooms(args.room)
    elif command == ("sim", "episodes"):
        _rooms(args.rooms)
    if command in CHEAP or (command[:1] == ("pretrain",) and "--keys" in argv):
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            rc = main(argv)
        assert rc == 0, f"exit code {rc}: {err.getvalue().strip()}"


COMMANDS = documented_commands()


def test_the_documentation_prints_commands():
    """The collector finds the command lines (a broken one would let every check pass on nothing)."""
    sources = {where.rpartition(":")[0] for where, _ in COMMANDS}
    assert {"README.md", "docs/training.md", "`mvfm pretrain --help`", "`mvfm rl eval --help`"} <= sources
    assert len(COMMANDS) >= 40


@pytest.mark.parametrize("argv", [argv for _, argv in COMMANDS], ids=[where for where, _ in COMMANDS])
def test_documented_command_works(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # packaged names must resolve without the checkout, as from a wheel
    check_command(argv)


@pytest.mark.parametrize("path", [path for path, _ in commands(build_parser())], ids=" ".join)
def test_every_command_has_help(path):
    check_command([*path, "--help"])


DRIFTED = [
    ("mvfm rl eval --agent oracle --max-step 200", "the parser refuses it"),  # an abbreviation of --max-steps
    ("mvfm rl fit --heads det,seg,dep rl.num_env=2", "unknown config key 'rl.num_env'"),
    ("mvfm rl fit --heads det,sge", "head 'sge' is not installed"),
    ("mvfm rl fit --config configs/cpu_fast.yaml", "cpu_fast.yaml is not a file shipped"),
    ("mvfm ablate --models A,Z --seeds 0 --name x --config configs/compare.yaml", "Z"),
    ("mvfm pretrain all --recipe pretrain/tiny.yaml trainer.max_step=5", "trainer.max_step"),
    ("mvfm sim render kitchen_99", "room 'kitchen_99' does not exist"),
    ("mvfm rl eval --agent oracle --env procrom", "env 'procrom' is not registered"),
    ("mvfm models show savm", "savm"),
    ("mvfm sim episodes --split val --num 4 --out x.json", "--num is deprecated: use --episodes"),
]


@pytest.mark.parametrize(("line", "reason"), DRIFTED, ids=[line for line, _ in DRIFTED])
def test_a_drifted_command_fails(line, reason, tmp_path, monkeypatch):
    """Each way a documented command can drift from the code is caught, with the reason."""
    monkeypatch.chdir(tmp_path)
    [(_, argv)] = command_lines(f"```\n{line}\n```\n", "scratch.md")
    with pytest.raises((AssertionError, ValueError, LookupError)) as caught:
        check_command(argv)
    assert reason in str(caught.value)


def test_continuations_alternatives_and_comments_are_read_as_a_shell_would():
    text = "prose: mvfm not a command\n```bash\n$ SDL_VIDEODRIVER=dummy mvfm rl fit --heads none \\\n" \
           "    rl.num_envs=2   # two envs\nmvfm bench sim|heads\npython -m something\n```\n"
    assert command_lines(text, "x.md") == [("x.md:3", ["rl", "fit", "--heads", "none", "rl.num_envs=2"]),
                                           ("x.md:5", ["bench", "sim"]), ("x.md:5", ["bench", "heads"])]


def test_a_launchers_line_is_read_as_the_mvfm_command_it_starts():
    text = "```bash\ntorchrun --nproc-per-node 2 -m mvfm.cli rl fit trainer.devices=2 \\\n    trainer.run_name=x\n" \
           "srun --kill-on-bad-exit=1 mvfm rl fit trainer.devices=4\nsrun mvfm rl fit $RESUME trainer.devices=4\n" \
           "torchrun -m other.cli rl fit\n```\n"
    assert command_lines(text, "x.md") == [("x.md:2", ["rl", "fit", "trainer.devices=2", "trainer.run_name=x"]),
                                           ("x.md:4", ["rl", "fit", "trainer.devices=4"])]
