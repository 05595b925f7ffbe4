"""The environment registry: built-in envs by name, third-party envs through the ``mvfm.envs`` group.

``make("procroom", frame_size_px=128)`` builds an env; ``make("gym:highway-fast-v0")`` passes the part after
the colon to envs registered with ``takes_argument`` (as the ``env_id`` keyword). Every env is also a
gymnasium id (``gymnasium.make("mvfm/ProcRoom-v0")``) when it declares one.
"""

from __future__ import annotations

from typing import Any

import gymnasium

from mvfm.registry import PluginError, PluginRegistry, PluginSpec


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


def split_name(name: str) -> tuple[str, str | None]:
    base, sep, arg = name.partition(":")
    return base, (arg if sep else None)


def env_class(name: str) -> Any:
    """The class (or factory) behind a registered env name, imported on demand."""
    return ENVS.load(split_name(name)[0])


def make(name: str, **kwargs: Any) -> gymnasium.Env:
    """Build the env registered as ``name`` with explicit keyword arguments."""
    base, arg = split_name(name)
    spec = ENVS.spec(base)
    if arg is not None:
        if not spec.metadata.get("takes_argument"):
            raise PluginError(f"env {base!r} takes no ':argument' (got {name!r}); use plain {base!r}")
        kwargs[spec.metadata.get("argument_name", "env_id")] = arg
    elif spec.metadata.get("takes_argument"):
        raise PluginError(f"env {base!r} needs an argument, e.g. '{base}:<id>'")
    factory = ENVS.load(base)
    _check_keywords(base, factory, kwargs)
    return factory(**kwargs)


def _check_keywords(name: str, factory: Any, kwargs: dict[str, Any]) -> None:
    """Reject unknown options by name, listing the valid ones (a bare TypeError lists none)."""
    import inspect

    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    valid = [n for n, p in params.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and n != "self"]
    unknown = [k for k in kwargs if k not in valid]
    if unknown:
        raise ValueError(f"unknown option {unknown[0]!r} for env {name!r}; valid options: {', '.join(valid)}")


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
