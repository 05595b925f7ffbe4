"""Reading the YAML files users write (``rl fit --config``, config groups, pretraining recipes) with one-line errors.

A YAML syntax error, a file whose top level is not a mapping of sections, or a bad interpolation becomes one
:class:`ConfigFileError` (a ``ValueError``, so the CLI prints it as one ``mvfm: error:`` line) that names the file,
the line and column, and what to fix; PyYAML's own message spans several lines and names no fix.
"""

from __future__ import annotations

import os
import re
from typing import Any


class ConfigFileError(ValueError):
    """A YAML file mvfm could not use, with the file, the place and the fix in its message."""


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
        node = OmegaConf.load(path)  # OmegaConf's loader (it reads 1e-4 as a float, as the configs expect)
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
