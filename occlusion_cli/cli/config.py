"""`--config FILE`: TOML defaults for subcommand options, checked against the real options.

Layout: one table per subcommand, keys named like the option (dashes or underscores):

    [segment]
    min-range = 0.0
    max-range = 1.5
    tolerance = 0.05

Unknown tables or keys are an error (a typo must not be silently ignored).
"""

from __future__ import annotations

import sys
from typing import Any

import click

from occlusion_cli.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def load_default_map(path: str, group: click.Group, ctx: click.Context) -> dict[str, Any]:
    """Read ``path`` and return a click ``default_map`` for ``group``'s subcommands."""
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from exc
    default_map: dict[str, Any] = {}
    for section, values in data.items():
        command = group.get_command(ctx, section)
        if command is None:
            known = ", ".join(group.list_commands(ctx))
            raise ConfigError(f"{path}: unknown table [{section}] (subcommands: {known})")
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: [{section}] must be a table of option = value")
        params = {p.name: p for p in command.params if p.name}
        section_map: dict[str, Any] = {}
        for key, value in values.items():
            name = key.replace("-", "_")
            if name not in params:
                known = ", ".join(sorted(n.replace("_", "-") for n in params))
                raise ConfigError(f"{path}: [{section}] has no option {key!r} (options: {known})")
            section_map[name] = value
        default_map[section] = section_map
    return default_map
