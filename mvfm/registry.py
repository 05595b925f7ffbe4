"""One small plugin manager shared by the environment and head registries.

Plugins are named explicitly and point at a lazy ``"module:attr"`` string; nothing is imported until a
plugin is asked for. Third-party plugins arrive through ``importlib.metadata`` entry points. The manager
records which distribution supplied each plugin, can block plugins by name (``MVFM_BLOCK=name,other`` or
``block()``), validates what a plugin loads to, and keeps going with a warning when one fails to import.
"""

from __future__ import annotations

import importlib
import os
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

BUILTIN_DISTRIBUTION = "mvfm"


class PluginError(LookupError):
    """Raised for an unknown, blocked or broken plugin; the message says what is installed."""


@dataclass
class PluginSpec:
    """A registered plugin: its name, where it lives, and who supplied it."""

    name: str
    entry_point: str
    """``"package.module:attr"``, imported only when the plugin is loaded."""
    distribution: str = BUILTIN_DISTRIBUTION
    version: str = ""
    description: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Extra registry-specific fields (for environments: the gymnasium id and default kwargs)."""


def load_attr(entry_point: str) -> Any:
    """Import ``"module:attr"`` and return the attribute."""
    module_name, sep, attr = entry_point.partition(":")
    if not sep or not module_name or not attr:
        raise PluginError(f"entry point {entry_point!r} is not of the form 'package.module:attr'")
    obj: Any = importlib.import_module(module_name)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


class PluginRegistry:
    """Registry of named plugins of one kind (``group`` is the entry-point group, e.g. ``mvfm.envs``)."""

    def __init__(
        self,
        kind: str,
        group: str,
        list_command: str,
        validate: Callable[[str, Any], None] | None = None,
    ) -> None:
        self.kind = kind
        self.group = group
        self.list_command = list_command
        self._validate = validate
        self._specs: dict[str, PluginSpec] = {}
        self._loaded: dict[str, Any] = {}
        self._failed: dict[str, str] = {}
        self._blocked: set[str] = set()
        self._discovered = False

    # -- registration -------------------------------------------------------------------------------
    def register(
        self,
        name: str,
        entry_point: str,
        *,
        description: str = "",
        distribution: str = BUILTIN_DISTRIBUTION,
        version: str = "",
        metadata: dict[str, Any] | None = None,
        override: bool = False,
    ) -> PluginSpec:
        """Register ``name`` -> ``entry_point``; a second registration of a name raises unless ``override``."""
        if not name or any(c.isspace() for c in name):
            raise PluginError(f"{self.kind} name {name!r} must be a non-empty string without spaces")
        if name in self._specs and not override:
            old = self._specs[name]
            raise PluginError(
                f"{self.kind} {name!r} is already registered by {old.distribution} ({old.entry_point}); "
                f"pick another name or pass override=True"
            )
        spec = PluginSpec(name, entry_point, distribution, version, description, dict(metadata or {}))
        self._specs[name] = spec
        self._loaded.pop(name, None)
        self._failed.pop(name, None)
        return spec

    def discover(self) -> None:
        """Read third-party plugins from the entry-point group (once)."""
        if self._discovered:
            return
        self._discovered = True
        for ep in metadata.entry_points(group=self.group):
            dist = getattr(ep, "dist", None)
            dist_name = dist.metadata["Name"] if dist is not None else "unknown"
            version = dist.version if dist is not None else ""
            if ep.name in self._specs:
                old = self._specs[ep.name]
                warnings.warn(
                    f"{self.kind} {ep.name!r} from {dist_name} ignored: the name is taken by {old.distribution}",
                    stacklevel=2,
                )
                continue
            self.register(ep.name, ep.value, distribution=dist_name, version=version)

    # -- blocking -----------------------------------------------------------------------------------
    def block(self, *names: str) -> None:
        """Block plugins by name: they are listed as blocked and cannot be loaded."""
        self._blocked.update(names)

    def unblock(self, *names: str) -> None:
        self._blocked.difference_update(names)

    def blocked(self) -> set[str]:
        env = {n.strip() for n in os.environ.get("MVFM_BLOCK", "").split(",") if n.strip()}
        return self._blocked | env

    # -- lookup -------------------------------------------------------------------------------------
    def specs(self) -> list[PluginSpec]:
        self.discover()
        return [self._specs[n] for n in sorted(self._specs)]

    def names(self) -> list[str]:
        """Names that are registered and not blocked."""
        blocked = self.blocked()
        return [s.name for s in self.specs() if s.name not in blocked]

    def spec(self, name: str) -> PluginSpec:
        self.discover()
        if name in self.blocked():
            raise PluginError(
                f"{self.kind} {name!r} is blocked (MVFM_BLOCK or block()); installed and allowed: "
                f"{', '.join(self.names()) or 'none'}"
            )
        if name not in self._specs:
            raise PluginError(
                f"no {self.kind} named {name!r}. Installed: {', '.join(self.names()) or 'none'}. "
                f"Run `{self.list_command}` to see them with their distributions."
            )
        return self._specs[name]

    def load(self, name: str) -> Any:
        """Import and validate the plugin; raises PluginError naming the plugin if that fails."""
        spec = self.spec(name)
        if name in self._loaded:
            return self._loaded[name]
        try:
            obj = load_attr(spec.entry_point)
            if self._validate is not None:
                self._validate(name, obj)
        except Exception as exc:  # a broken plugin must be reported, not crash discovery
            self._failed[name] = f"{type(exc).__name__}: {exc}"
            raise PluginError(
                f"{self.kind} {name!r} from {spec.distribution} ({spec.entry_point}) failed to load: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        self._loaded[name] = obj
        return obj

    def load_all(self) -> Iterator[tuple[PluginSpec, Any | None, str | None]]:
        """Yield ``(spec, object or None, error or None)`` for every allowed plugin, warning on failures."""
        for spec in self.specs():
            if spec.name in self.blocked():
                continue
            try:
                yield spec, self.load(spec.name), None
            except PluginError as exc:
                warnings.warn(f"skipping {self.kind} {spec.name!r}: {exc}", stacklevel=2)
                yield spec, None, str(exc)

    def failures(self) -> dict[str, str]:
        return dict(self._failed)
