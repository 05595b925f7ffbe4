"""Configs and recipes shipped with the package, and the one loader of structured YAML configs.

The YAML files are package data: ``mvfm/configs`` (for ``mvfm rl fit``) and ``mvfm/recipes`` (for ``mvfm pretrain``)
are links to the checkout's top-level ``configs/`` and ``pretrain/``, which the wheel build copies into the
package (``package-data``). Both are found through :mod:`importlib.resources`, so an installed wheel has them
exactly as a checkout does, and ``--config configs/demo.yaml`` is a path in a checkout and, anywhere else, the
packaged config of that name.

:func:`load_structured` is the loader both use: the dataclass schema's defaults, then YAML layers, then
``key=value`` overrides, each merged with OmegaConf and validated as it arrives, so an unknown key or a wrong
type names the key, the file or override it came from, and the valid keys with their field docs (the words of those
messages are a :class:`Wording`: the rl configs keep their own). A key a schema renamed still loads under its old
name, with a :class:`DeprecatedKeyWarning` (:func:`rename_keys`).

:func:`load_yaml_mapping` reads every YAML file users write with one-line errors: a syntax error, a top level that
is not a mapping of sections, or a bad interpolation becomes one :class:`ConfigFileError` (a ``ValueError``, so the
CLI prints it as one ``mvfm: error:`` line) naming the file, the line and column, and what to fix.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import inspect
import os
import re
import typing
import warnings
from collections.abc import Callable, Mapping, Sequence
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, Literal, TypeVar

Kind = Literal["configs", "recipes"]
KINDS: dict[str, str] = {"configs": "configs", "recipes": "pretrain"}
"""Packaged folder -> the top-level folder of the checkout that links to it (and users write in paths)."""

T = TypeVar("T")


class ConfigFileError(ValueError):
    """A YAML file mvfm could not use, with the file, the place and the fix in its message."""


class DeprecatedKeyWarning(FutureWarning):
    """A config key was written under its old name (a schema's ``renamed_keys``); it is read as the new one."""


def load_yaml_mapping(path: str | os.PathLike, what: str = "config file", example: str = "rl: {num_envs: 2}") \
        -> dict[str, Any]:
    """The mapping at the top of the YAML file ``path`` as plain containers (interpolations resolved).

    Args:
        path: the file (it must exist; callers say how to find one).
        what: what the file is, for the messages ("config file", "recipe").
        example: a two-line example of the expected layout, for the message about a top level that is no mapping.

    Raises:
        ConfigFileError: a syntax error (with line and column), a top level that is a list or a scalar, or an
            interpolation that does not resolve.
    """
    import yaml
    from omegaconf import DictConfig, ListConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        node = OmegaConf.load(os.fspath(path))  # OmegaConf's loader (it reads 1e-4 as a float, as the configs expect)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigFileError(
            f"{what} {path}: YAML syntax error{where}: {problem}; fix the file there (YAML: `key: value`, one "
            f"section per indented block, lists as [a, b], quotes around values with ':' or '#')"
        ) from None
    except UnicodeDecodeError as exc:
        raise ConfigFileError(f"{what} {path} is not UTF-8 text ({exc.reason}); save it as a plain-text YAML file") \
            from None
    except OmegaConfBaseException:  # a scalar top level ("Invalid loaded object type")
        raise ConfigFileError(f"{what} {path}: its top level is a single value, not a mapping of sections; write "
                              f"`section:` lines with indented `key: value` pairs under them (e.g. {example})") from None
    if not isinstance(node, DictConfig):
        kind = "a list" if isinstance(node, ListConfig) else "not a mapping"
        raise ConfigFileError(
            f"{what} {path}: its top level is {kind}, not a mapping of sections; write `section:` lines with "
            f"indented `key: value` pairs under them (e.g. {example})"
        )
    try:
        return OmegaConf.to_container(node, resolve=True)  # type: ignore[return-value]
    except OmegaConfBaseException as exc:
        message = re.sub(r"\s+", " ", str(exc)).strip()
        raise ConfigFileError(f"{what} {path}: {message}; fix that entry of the file") from None


def packaged(kind: Kind) -> Traversable:
    """The packaged folder of ``configs`` or ``recipes`` (inside the installed ``mvfm``)."""
    if kind not in KINDS:
        raise ValueError(f"unknown config kind {kind!r}; choose from {', '.join(KINDS)}")
    return resources.files("mvfm") / kind


def packaged_names(kind: Kind, group: str | None = None) -> list[str]:
    """Names (without ``.yaml``) of the packaged files of a kind, or of one group folder of it."""
    folder = packaged(kind) if group is None else packaged(kind) / group
    if not folder.is_dir():
        return []
    return sorted(p.name.removesuffix(".yaml") for p in folder.iterdir() if p.name.endswith(".yaml"))


def find_file(kind: Kind, name: str | Path, error: type[Exception] = FileNotFoundError) -> Path | Traversable:
    """A config file by path, else by packaged name.

    ``name`` is tried as a path first; otherwise ``configs/demo.yaml``, ``demo.yaml`` and ``demo`` all name the
    packaged ``mvfm/configs/demo.yaml`` (``pretrain/tiny.yaml``, ``tiny``: ``mvfm/recipes/tiny.yaml``).
    """
    path = Path(name)
    if path.is_file():
        return path
    parts = list(path.parts)
    if parts and parts[0] in (KINDS[kind], kind):
        parts = parts[1:]
    if parts:
        parts[-1] = parts[-1] if Path(parts[-1]).suffix else f"{parts[-1]}.yaml"
        candidate = packaged(kind).joinpath(*parts)
        if candidate.is_file():
            return candidate
    raise error(f"{'config' if kind == 'configs' else 'recipe'} file {name} does not exist, as a path or as a "
                f"packaged name; packaged: {', '.join(packaged_names(kind)) or '-'}")


def shipped_file(name: str) -> str:
    """The file an option names: ``name`` when it is a file here, else the packaged file it names as
    :func:`find_file` reads it (``configs/compare_episodes.json`` is ``mvfm/configs/compare_episodes.json`` inside
    the installed package, ``pretrain/tiny.yaml`` ``mvfm/recipes/tiny.yaml``), else ``name`` unchanged, for the
    caller's own error. Every option that takes a shipped file resolves it so, from any folder."""
    if Path(name).is_file():
        return name
    for kind in KINDS:
        try:
            return str(find_file(kind, name))  # type: ignore[arg-type]  # a key of KINDS
        except FileNotFoundError:
            continue
    return name


def read_yaml(file: Path | Traversable, what: str = "config file", example: str = "rl: {num_envs: 2}") \
        -> dict[str, Any]:
    """A YAML file (a path or a packaged file) as a plain dict, through :func:`load_yaml_mapping`."""
    data = load_yaml_mapping(file if isinstance(file, (str, os.PathLike)) else str(file), what, example)
    return {str(k): v for k, v in data.items()}


def file_layers(kind: Kind, name: str | os.PathLike | Traversable, what: str, example: str,
                group_layer: Callable[[str, str], tuple[str, dict[str, Any]]] | None = None,
                label: str | None = None, _chain: tuple[str, ...] = ()) -> list[tuple[str, dict[str, Any]]]:
    """The layers of a config or recipe file: its ``defaults`` first, in their order, then its own keys.

    A ``defaults`` entry that is a string names a whole file of the same kind, found as ``--config`` and
    ``--recipe`` find theirs (a path, else a packaged name: ``cpu_nav``, ``configs/cpu_nav.yaml``), whose own
    ``defaults`` come first in turn; an entry ``{group: name}`` is a group file, read by ``group_layer`` (the rl
    configs' ``model: tiny``). A file named twice along one chain of defaults is a cycle, refused.

    Args:
        kind: ``configs`` or ``recipes``.
        name: the file (a path, a packaged name or a packaged file).
        what: what the file is, for the messages ("config file", "recipe").
        example: a short example of the layout, for the message about a top level that is no mapping.
        group_layer: ``(group, name) -> (source, data)`` for ``{group: name}`` entries; None: none are allowed.
        label: the source name of the file's own layer in messages (default: ``f"{what} {name}"``).
    """
    file = name if not isinstance(name, (str, os.PathLike)) else \
        find_file(kind, name if isinstance(name, str) else Path(name), ConfigFileError)
    key = str(Path(str(file)).resolve()) if isinstance(file, (str, os.PathLike)) else str(file)
    if key in _chain:
        raise ConfigFileError(f"{what} {name}: its defaults name {name} again (a cycle); remove that entry")
    data = load_yaml_mapping(file if isinstance(file, (str, os.PathLike)) else str(file), what, example)
    layers: list[tuple[str, dict[str, Any]]] = []
    entries = data.pop("defaults", None) or []
    if not isinstance(entries, list):
        raise ConfigFileError(f"{what} {name}: 'defaults' must be a list (e.g. defaults: [cpu_nav]), got {entries!r}")
    for entry in entries:
        if isinstance(entry, str):
            layers += file_layers(kind, entry, what, example, group_layer, None, (*_chain, key))
        elif group_layer is not None and isinstance(entry, dict) and len(entry) == 1:
            (group, value), = entry.items()
            try:
                layers.append(group_layer(str(group), str(value)))
            except ValueError as exc:
                raise ConfigFileError(f"{what} {name}: {exc}") from None
        else:
            kinds = "the name of a whole file (e.g. cpu_nav)" + (" or one 'group: name'" if group_layer else "")
            raise ConfigFileError(f"{what} {name}: each 'defaults' entry must be {kinds}, got {entry!r}")
    layers.append((label or f"{what} {name}", data))
    return layers


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string literal under each field); a field without one takes
    the docstring of the same field in a dataclass it derives from (``mvfm.run_engine.TrainerConfig``'s shared keys),
    else of the dataclass ``cls.field_docs_from`` names, where it names one (a section that offers another schema's
    options, such as ``mvfm.rl.config.EnvConfig``)."""
    source = getattr(cls, "field_docs_from", None)
    names = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else set()
    docs = {k: v for k, v in field_docs(source).items() if k in names} if isinstance(source, type) else {}
    for base in reversed(cls.__mro__[1:-1] if isinstance(cls, type) else ()):  # inherited fields: their docs
        if dataclasses.is_dataclass(base):
            docs.update({k: v for k, v in field_docs(base).items() if k in names})
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return docs
    body = tree.body[0].body  # type: ignore[attr-defined]
    for node, following in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant):
                docs[node.target.id] = " ".join(str(following.value.value).split())
    return {k: v for k, v in docs.items() if k in names or not names}


def describe_keys(cls: type, prefix: str = "") -> list[str]:
    """``key: doc`` lines for every field of a structured config, nested sections flattened (``--keys`` of
    ``mvfm pretrain`` and ``mvfm rl fit``); a list or mapping of sections is one key."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    lines = []
    for f in dataclasses.fields(cls):
        section = hints.get(f.name)
        if isinstance(section, type) and dataclasses.is_dataclass(section):
            lines += describe_keys(section, f"{prefix}{f.name}.")
        else:
            lines.append(f"{prefix}{f.name}: {docs.get(f.name, '')}")
    return lines


def valid_keys_message(cls: type | None) -> str:
    """``valid keys here: a (doc), b (doc)`` for a dataclass ('' for anything else; a key without a doc bare)."""
    if cls is None or not dataclasses.is_dataclass(cls):
        return ""
    docs = field_docs(cls)
    keys = [f"{f.name} ({docs[f.name]})" if docs.get(f.name) else f.name for f in dataclasses.fields(cls)]
    return "; valid keys here: " + ", ".join(keys)


class Wording:
    """The words of :func:`load_structured`'s errors, which the loader starts with the file or override at fault.

    One loader, two vocabularies: the recipes' (this class: "unknown key 'a.b'; valid keys here: b (its doc)",
    "key 'a.b' has the wrong type (...); expected int") and the rl configs' older one, which users and
    ``tests/test_bad_inputs.py`` know (``mvfm.rl.config.FitWording``). A subclass changes the words only: what is
    checked, in which order, and which source is named stay the loader's.
    """

    def not_key_value(self, item: str) -> str:
        """An override without ``=``."""
        return f"override {item!r} must look like key=value (e.g. trainer.max_steps=100)"

    def unknown_key(self, full_key: str, section: type | None) -> str:
        """``full_key`` is no field of ``section``, the dataclass it was written in (None: not known)."""
        return f"unknown key {full_key!r}{valid_keys_message(section)}"

    def bad_value(self, full_key: str, field: dataclasses.Field | None, reason: str) -> str:
        """OmegaConf refused the value of ``full_key`` (``field``: its dataclass field, if known) for ``reason``."""
        if field is None:
            return reason
        return f"key {full_key!r} has the wrong type ({reason}); expected {field.type}"


def _field(section: type | None, key: str) -> dataclasses.Field | None:
    """The field ``key`` of the dataclass ``section``, or None."""
    if section is None or not dataclasses.is_dataclass(section):
        return None
    return next((f for f in dataclasses.fields(section) if f.name == key), None)


def _explain(source: str, exc: Exception, wording: Wording) -> str:
    """An OmegaConf merge or conversion error as one line: the source, then ``wording``'s words."""
    from omegaconf.errors import ConfigKeyError

    full_key = str(getattr(exc, "full_key", None) or "")
    section = getattr(exc, "object_type", None)
    if isinstance(exc, ConfigKeyError):
        return f"{source}: {wording.unknown_key(full_key, section)}"
    reason = (getattr(exc, "msg", None) or str(exc)).splitlines()[0].strip()
    field = _field(section, str(getattr(exc, "key", ""))) if full_key else None
    return f"{source}: {wording.bad_value(full_key, field, reason)}"


def renamed_keys(schema: type) -> dict[str, str]:
    """``schema``'s renamed keys, old dotted name -> new dotted name (its ``renamed_keys`` class attribute)."""
    return dict(getattr(schema, "renamed_keys", None) or {})


def deprecated_key_message(source: str, old: str, new: str) -> str:
    """The one line that says a config key is written under its old name."""
    return f"{source}: config key {old} is deprecated: use {new}"


def rename_keys(data: Mapping[str, Any], renamed: Mapping[str, str], source: str, *,
                error: type[Exception] = ValueError, warn: bool = True) -> dict[str, Any]:
    """A copy of the nested mapping ``data`` with every old key of ``renamed`` moved to its new name.

    Each old key found is one :class:`DeprecatedKeyWarning` naming ``source`` and the replacement (``warn``: off
    for stored configs, such as a checkpoint's, which the user did not write). A mapping that sets an old key and
    its new one to different values is refused with ``error``: which one was meant cannot be told.
    """
    out = copy.deepcopy(dict(data))
    for old, new in renamed.items():
        found, value = _pop_path(out, old.split("."))
        if not found:
            continue
        present, current = _get_path(out, new.split("."))
        if present and current != value:
            raise error(f"{source}: sets both {old}={value!r} and {new}={current!r}; {old} is the deprecated name "
                        f"of {new}: keep {new} only")
        if warn:
            warnings.warn(deprecated_key_message(source, old, new), DeprecatedKeyWarning, stacklevel=3)
        _set_path(out, new.split("."), value)
    return out


def rename_override(item: str, renamed: Mapping[str, str], warn: bool = True) -> str:
    """A ``key=value`` override with an old key written under its new name (a :class:`DeprecatedKeyWarning`)."""
    key, sep, value = item.partition("=")
    if not sep or key.strip() not in renamed:
        return item
    new = renamed[key.strip()]
    if warn:
        warnings.warn(deprecated_key_message(f"override {item!r}", key.strip(), new), DeprecatedKeyWarning,
                      stacklevel=3)
    return f"{new}={value}"


def _get_path(data: Mapping[str, Any], path: list[str]) -> tuple[bool, Any]:
    node: Any = data
    for part in path:
        if not isinstance(node, Mapping) or part not in node:
            return False, None
        node = node[part]
    return True, node


def _pop_path(data: dict[str, Any], path: list[str]) -> tuple[bool, Any]:
    found, parent = _get_path(data, path[:-1])
    if not found or not isinstance(parent, dict) or path[-1] not in parent:
        return False, None
    return True, parent.pop(path[-1])


def _set_path(data: dict[str, Any], path: list[str], value: Any) -> None:
    node = data
    for part in path[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[path[-1]] = value


def load_structured(schema: type[T], layers: Sequence[tuple[str, dict[str, Any]]] = (),
                    overrides: Sequence[str | tuple[str, dict[str, Any]]] = (), *,
                    error: type[Exception] = ValueError, wording: Wording = Wording()) -> T:
    """The one loader: ``schema``'s defaults <- each ``(source, data)`` layer <- the overrides, in their order.

    An override is ``key=value`` or a ready ``(source, data)`` layer (the rl configs' ``model=tiny`` is a file):
    a file picked on the command line sits between the ``key=value`` overrides around it. Every layer and
    override is merged and validated as it arrives; an unknown key or a value of the wrong type raises ``error``
    with the file or override that brought it, then ``wording``'s message: by default "unknown key 'a.b'" and
    the valid keys of that section with their docs, or the key and the type it wants.

    A key the schema renamed (its ``renamed_keys``, old -> new) is read as its new name wherever it is written, in
    a layer or an override, with one :class:`DeprecatedKeyWarning` line naming the replacement; a layer that sets
    both names to different values is refused (:func:`rename_keys`). Overrides apply in their order, whichever
    name each uses.
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    renamed = renamed_keys(schema)
    merged = OmegaConf.structured(schema)
    steps: list[tuple[str, Any]] = [(source, rename_keys(data, renamed, source, error=error) if renamed else data)
                                    for source, data in layers]
    for item in overrides:
        if not isinstance(item, str):
            source, data = item
            steps.append((source, rename_keys(data, renamed, source, error=error) if renamed else data))
        elif "=" not in item:
            raise error(wording.not_key_value(item))
        else:
            steps.append((f"override {item!r}", OmegaConf.from_dotlist([rename_override(item, renamed)])))
    for source, data in steps:
        try:
            merged = OmegaConf.merge(merged, data)
        except OmegaConfBaseException as exc:
            raise error(_explain(source, exc, wording)) from None
    try:
        return OmegaConf.to_object(merged)  # type: ignore[return-value]
    except OmegaConfBaseException as exc:
        raise error(_explain("the config", exc, wording)) from None
