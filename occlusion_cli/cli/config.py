"""`--config FILE`: TOML defaults for subcommand options, checked against the real options.

Layout: one table per subcommand, keys named like the option in its --help (dashes or
underscores alike; the leading dashes left out):

    [segment]
    min-range = 0.0
    max-range = 1.5
    tolerance = 0.05

Unknown tables or keys are an error (a typo must not be silently ignored), and every value is
converted and range-checked when the file is read, so a bad one names the file it came from.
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
        options = option_keys(command)
        section_map: dict[str, Any] = {}
        for key, value in values.items():
            param = options.get(_normal(key))
            if param is None:
                known = ", ".join(sorted({_shown(p) for p in options.values()}))
                raise ConfigError(f"{path}: [{section}] has no option {key!r} (options: {known})")
            if str(param.name) in section_map:
                raise ConfigError(f"{path}: [{section}] sets option {_shown(param)!r} twice")
            _check_value(path, section, key, param, value, ctx)
            section_map[str(param.name)] = value
        default_map[section] = section_map
    return default_map


def _normal(key: str) -> str:
    return key.strip().lstrip("-").replace("-", "_")


def _shown(param: click.Option) -> str:
    """The name the --help text shows for an option, without its dashes."""
    return max(param.opts, key=len).lstrip("-")


def option_keys(command: click.Command) -> dict[str, click.Option]:
    """Every key a config table may use for ``command``: each option's flag names as --help
    shows them (``out``, ``C``, ``min-range``) and its parameter name (``out_dir``), dashes and
    underscores alike. Positional arguments are not options: they stay on the command line."""
    keys: dict[str, click.Option] = {}
    for param in command.params:
        if not isinstance(param, click.Option) or param.name in (None, "help"):
            continue
        for name in (param.name, *param.opts):
            keys[_normal(name)] = param
    return keys


def _check_value(path: str, section: str, key: str, param: click.Option, value: Any,
                 ctx: click.Context) -> None:
    """Convert the value as click will, now, so that a bad one names the file it came from."""
    try:
        param.type_cast_value(ctx, value)
    except click.BadParameter as exc:
        raise ConfigError(f"{path}: [{section}] {key} = {value!r}: {exc.message}") from None
