"""The environment registry: built-in envs by name, third-party envs through the ``mvfm.envs`` group.

``make("procroom", frame_size_px=128)`` builds an env; ``make("gym:highway-fast-v0")`` passes the part after
the colon to envs registered with ``takes_argument`` (as the ``env_id`` keyword). Every env is also a
gymnasium id (``gymnasium.make("mvfm/ProcRoom-v0")``) when it declares one.

:func:`env_factory` is the one place envs are built (``make``, ``mvfm rl fit``'s workers, ``mvfm rl eval``):
one ``name:argument`` parser (:func:`resolve`), one error type (:class:`EnvError`), and one policy for options:
an unknown option raises, listing the valid ones. Third-party envs (the ``mvfm.envs`` entry-point group, or an
import path ``package.module:Class`` as the name) declare their metadata as ``mvfm_env = {...}``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any

import gymnasium

from mvfm.registry import PluginError, PluginRegistry, PluginSpec, load_attr


def _validate_env(name: str, obj: Any) -> None:
    if not callable(obj):
        raise TypeError(f"env {name!r} must point at a gymnasium.Env subclass or a factory, got {obj!r}")


ENVS = PluginRegistry("env", "mvfm.envs", "mvfm envs list", validate=_validate_env)


def register_env(
    name: str,
    entry_point: str,
    *,
    description: str,
    gym_id: str | None = None,
    takes_argument: bool = False,
    argument_name: str = "env_id",
) -> PluginSpec:
    """Register a built-in env (third parties declare an entry point in group ``mvfm.envs`` instead)."""
    spec = ENVS.register(
        name,
        entry_point,
        description=description,
        metadata={"gym_id": gym_id, "takes_argument": takes_argument, "argument_name": argument_name},
    )
    if gym_id is not None and gym_id not in gymnasium.registry:
        gymnasium.register(id=gym_id, entry_point=entry_point)
    return spec


class EnvError(PluginError, ValueError):
    """A bad env name, ``:argument`` or option; the message lists what is valid.

    A ``PluginError`` (a ``LookupError``) like every registry error, and a ``ValueError`` like the option errors
    of the env constructors, so callers catch it either way.
    """


METADATA_KEYS = ("gym_id", "takes_argument", "argument_name", "description")
"""What an env may declare about itself: built-ins through :func:`register_env`, third-party and import-path
envs as a class (or factory) attribute ``mvfm_env = {"takes_argument": True, ...}`` (plain data, so the env
needs to import nothing from mvfm)."""


@dataclass(frozen=True)
class EnvRef:
    """An env name parsed once: the registered base name (or import path), its argument and its entry point."""

    name: str
    """As given: ``procroom``, ``gym:highway-fast-v0`` or an import path ``package.module:Class``."""
    base: str
    argument: str | None
    entry_point: str
    metadata: dict[str, Any]


def split_name(name: str) -> tuple[str, str | None]:
    """``"base:argument"`` -> ``(base, argument)``; ``(name, None)`` without a colon."""
    base, sep, arg = name.partition(":")
    return base, (arg if sep else None)


def _declared_metadata(obj: Any, where: str) -> dict[str, Any]:
    declared = getattr(obj, "mvfm_env", None) or {}
    if not isinstance(declared, dict):
        raise EnvError(f"{where}: mvfm_env must be a dict with keys among {', '.join(METADATA_KEYS)}")
    unknown = [k for k in declared if k not in METADATA_KEYS]
    if unknown:
        raise EnvError(f"{where}: unknown mvfm_env key {unknown[0]!r}; valid keys: {', '.join(METADATA_KEYS)}")
    return dict(declared)


def _metadata(spec: PluginSpec) -> dict[str, Any]:
    """A registered env's metadata: what ``register_env`` gave, else what the loaded env declares."""
    if "takes_argument" not in spec.metadata:  # an entry point of the mvfm.envs group: ask the env itself
        declared = _declared_metadata(ENVS.load(spec.name), f"env {spec.name!r} ({spec.entry_point})")
        spec.metadata.update({"takes_argument": False, "argument_name": "env_id", "gym_id": None, **declared})
        if not spec.description and declared.get("description"):
            spec.description = str(declared["description"])
        gym_id = spec.metadata.get("gym_id")
        if gym_id is not None and gym_id not in gymnasium.registry:
            gymnasium.register(id=gym_id, entry_point=spec.entry_point)
    return spec.metadata


def resolve(name: str) -> EnvRef:
    """Parse ``name`` (the one ``name:argument`` parser): a registered env, or an import path ``module:attr``.

    Raises :class:`EnvError` for an argument the env does not take or a missing one, and ``PluginError`` for
    an unknown name (listing the installed envs).
    """
    if not isinstance(name, str) or not name:
        raise EnvError(f"env name must be a non-empty string (`mvfm envs list`), got {name!r}")
    base, arg = split_name(name)
    if base not in ENVS.names() and "." in base and arg:  # an import path, e.g. tests.rl.toy_env:ToyRoomEnv
        try:
            obj = load_attr(name)
        except (ImportError, AttributeError) as exc:
            raise EnvError(f"env {name!r} is neither a registered env ({', '.join(ENVS.names())}) nor an importable "
                           f"'package.module:attr' ({type(exc).__name__}: {exc})") from exc
        _validate_env(name, obj)
        meta = {"takes_argument": False, "argument_name": "env_id", "gym_id": None,
                **_declared_metadata(obj, f"env {name!r}")}
        if meta["takes_argument"]:
            raise EnvError(f"env {name!r} declares takes_argument: register it by name to pass an argument")
        return EnvRef(name, name, None, name, meta)
    spec = ENVS.spec(base)
    meta = _metadata(spec)
    if arg is not None and not meta.get("takes_argument"):
        raise EnvError(f"env {base!r} takes no ':argument' (got {name!r}); use plain {base!r}")
    if arg is None and meta.get("takes_argument"):
        raise EnvError(f"env {base!r} needs an argument, e.g. '{base}:<id>'")
    return EnvRef(name, base, arg, spec.entry_point, dict(meta))


def env_class(name: str) -> Any:
    """The class (or factory) behind an env name, imported on demand."""
    return load_attr(resolve(name).entry_point)


def accepted_options(factory: Any) -> list[str] | None:
    """The keyword names a class or factory takes; None when it takes ``**kwargs`` (or has no signature)."""
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    return [n for n, p in params.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and n != "self"]


@dataclass(frozen=True)
class EnvFactory:
    """A picklable ``() -> env`` made by :func:`env_factory`: the name, its options and the resolved entry point.

    The entry point is resolved in the process that made the factory, so workers started with
    ``spawn``/``forkserver`` build envs that were registered there at run time.
    """

    name: str
    options: dict[str, Any]
    """The keywords the env is built with (the ``:argument`` excluded: it is part of ``name``)."""
    entry_point: str
    argument: tuple[str, str] | None = None
    """``(keyword, value)`` of the ``:argument``."""

    def kwargs(self) -> dict[str, Any]:
        out = dict(self.options)
        if self.argument is not None:
            out[self.argument[0]] = self.argument[1]
        return out

    def __call__(self) -> gymnasium.Env:
        return load_attr(self.entry_point)(**self.kwargs())


def env_factory(name: str, options: dict[str, Any] | None = None, *,
                offered: dict[str, Any] | None = None) -> EnvFactory:
    """The one env factory: every env mvfm builds (``make``, ``rl fit``, ``rl eval``) is built through it.

    Args:
        name: a registered env (``mvfm envs list``), ``name:argument``, or an import path ``module:attr``.
        options: keywords the env must take; an unknown one raises :class:`EnvError` listing the valid ones.
        offered: generic settings (a config's typed fields, the evaluator's split and frame size) passed only
            where the env's constructor takes them.
    """
    ref = resolve(name)
    factory = load_attr(ref.entry_point) if ref.entry_point != ref.name else load_attr(ref.name)
    valid = accepted_options(factory)
    options = dict(options or {})
    arg_name = str(ref.metadata.get("argument_name") or "env_id")
    if valid is not None:
        unknown = [k for k in options if k not in valid or (ref.argument is not None and k == arg_name)]
        if unknown:
            shown = [v for v in valid if ref.argument is None or v != arg_name]
            raise EnvError(f"unknown option {unknown[0]!r} for env {ref.base!r}; valid options: {', '.join(shown)}")
    for key, value in (offered or {}).items():
        if key not in options and (valid is None or key in valid) and key != arg_name:
            options[key] = value
    argument = (arg_name, ref.argument) if ref.argument is not None else None
    return EnvFactory(name, options, ref.entry_point, argument)


def make(name: str, **kwargs: Any) -> gymnasium.Env:
    """Build the env registered as ``name`` with explicit keyword arguments (unknown ones raise EnvError)."""
    return env_factory(name, kwargs)()


def describe(spec: PluginSpec) -> str:
    """One-line description: the registered one, else the first docstring line of the loaded class."""
    if spec.description:
        return spec.description
    try:
        obj = ENVS.load(spec.name)
    except PluginError as exc:
        return f"(failed to load: {exc})"
    doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
    return doc[0] if doc else ""
