"""Imports follow the layers: envs -> perception -> rl -> evaluation -> experiments -> commands.

A module may import its own stage and the stages below it, never one above; the shared top-level helpers
(``mvfm/*.py``: files, tracking, console, ...) import no stage at all. Every import counts, at the top of a module
or inside a function: a lazy import of a higher stage is the same dependency. Within a stage no two modules import
each other, directly or through others (imports under ``if TYPE_CHECKING:`` are annotations, not dependencies).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "mvfm"
STAGES = ("envs", "perception", "rl", "evaluation", "experiments", "commands")
HIGHER = {stage: STAGES[i + 1:] for i, stage in enumerate(STAGES)}
"""Each stage -> the stages it must not import."""
EDGES = {"cli.py", "contracts.py", "evaluation/cli.py"}
"""Modules above the stages: the CLI entry point, the shipped contract checks and ``mvfm rl eval``'s parser and
handler (a command of the CLI, kept beside the evaluation it runs)."""


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, root: Path, runtime_only: bool = False,
                     names: bool = False) -> list[tuple[str, int]]:
    """Every ``mvfm`` module ``path`` imports (absolute or relative, at any depth) with the line of the import;
    ``runtime_only``: without the imports under ``if TYPE_CHECKING:``; ``names``: ``from m import x`` as ``m.x``
    (``x`` may be a submodule)."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    typing_only = {id(n) for node in ast.walk(tree) if runtime_only and isinstance(node, ast.If)
                   and "TYPE_CHECKING" in ast.unparse(node.test) for stmt in node.body for n in ast.walk(stmt)}
    out = []
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            out += [(f"{base}.{alias.name}" if node.module is None or names else base, node.lineno)
                    for alias in node.names]
    return [(m, line) for m, line in out if m == "mvfm" or m.startswith("mvfm.")]


def library_files() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if p.relative_to(PACKAGE).parts[0] not in ("configs", "recipes"))


def stage_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in STAGES else None


def violations(path: Path, root: Path = PACKAGE) -> list[str]:
    """The imports of ``path`` that go against the layers, as ``file:line imports module``."""
    relative = path.relative_to(root)
    own = relative.parts[0] if len(relative.parts) > 1 else None
    if relative.as_posix() in EDGES:
        return []
    if own is not None and own not in STAGES:  # bench: measurements over every stage
        return []
    forbidden = set(HIGHER[own]) if own is not None else set(STAGES)
    return [f"mvfm/{relative}:{line} imports {module}" for module, line in imported_modules(path, root)
            if stage_of(module) in forbidden]


@pytest.mark.parametrize("stage", ["(helpers)", *STAGES[:-1]])
def test_no_stage_imports_a_higher_one(stage):
    files = [p for p in library_files()
             if (p.parent == PACKAGE if stage == "(helpers)" else p.relative_to(PACKAGE).parts[0] == stage)]
    assert files
    bad = [v for p in files for v in violations(p)]
    assert not bad, "imports against the layers (move the shared piece down, or pass it in):\n" + "\n".join(bad)


def test_the_checker_sees_lazy_and_relative_imports(tmp_path):
    fake = tmp_path / "mvfm"
    (fake / "envs").mkdir(parents=True)
    (fake / "envs" / "sim.py").write_text(
        "import os\n\ndef render():\n    from mvfm.perception.ground_truth import encode\n    from ..rl import agent\n")
    (fake / "tracking.py").write_text("def f():\n    from mvfm.evaluation.report import x\n")
    (fake / "envs" / "task.py").write_text("from mvfm.files import atomic_write\nfrom . import contract\n")
    assert violations(fake / "envs" / "sim.py", fake) == [
        "mvfm/envs/sim.py:4 imports mvfm.perception.ground_truth", "mvfm/envs/sim.py:5 imports mvfm.rl"]
    assert violations(fake / "tracking.py", fake) == ["mvfm/tracking.py:2 imports mvfm.evaluation.report"]
    assert violations(fake / "envs" / "task.py", fake) == []


def import_cycles(root: Path = PACKAGE) -> list[list[str]]:
    """Every group of modules under ``root`` that import each other at run time (directly or through others)."""
    files = sorted(p for p in root.rglob("*.py") if p.relative_to(root).parts[0] not in ("configs", "recipes"))
    modules = {module_name(p, root): p for p in files}

    def owner(module: str) -> str | None:  # "mvfm.a.b.name" -> the module that defines it
        while module and module not in modules:
            module = module.rpartition(".")[0]
        return module or None

    graph = {name: sorted({o for m, _ in imported_modules(path, root, runtime_only=True, names=True)
                           if (o := owner(m)) is not None and o != name}) for name, path in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = stack[stack.index(v):]
            del stack[stack.index(v):]
            if len(group) > 1:
                cycles.append(sorted(group))

    for name in graph:
        if name not in index:
            visit(name)
    return sorted(cycles)


def test_no_modules_import_each_other():
    cycles = import_cycles()
    assert not cycles, ("modules that import each other (move what both need into a module below them):\n"
                        + "\n".join(" <-> ".join(c) for c in cycles))


def test_the_cycle_checker_sees_lazy_and_indirect_cycles_and_skips_annotations(tmp_path):
    fake = tmp_path / "mvfm"
    (fake / "envs").mkdir(parents=True)
    (fake / "envs" / "env.py").write_text("from mvfm.envs.episodes import Episode\n")
    (fake / "envs" / "episodes.py").write_text("def make():\n    from .env import Env\n")
    (fake / "envs" / "a.py").write_text("from mvfm.envs import b\n")
    (fake / "envs" / "b.py").write_text("import mvfm.envs.c\n")
    (fake / "envs" / "c.py").write_text("from mvfm.envs.a import x\n")
    (fake / "envs" / "typed.py").write_text("from typing import TYPE_CHECKING\nfrom mvfm.envs.hints import H\n"
                                            "if TYPE_CHECKING:\n    from mvfm.envs.typed_user import U\n")
    (fake / "envs" / "hints.py").write_text("")
    (fake / "envs" / "typed_user.py").write_text("from mvfm.envs.typed import T\n")
    assert import_cycles(fake) == [["mvfm.envs.a", "mvfm.envs.b", "mvfm.envs.c"],
                                   ["mvfm.envs.env", "mvfm.envs.episodes"]]
