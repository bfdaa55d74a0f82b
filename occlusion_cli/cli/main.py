"""The `occlude` command group: global options, lazy subcommands, and error handling.

Subcommands are imported only when used (or listed by --help), and each subcommand module
imports heavy libraries (open3d, scikit-learn) inside its function, so `occlude --help` is fast.
Library errors (:class:`OccludeError`) become one line on stderr and exit code 1; bad flags
and missing paths are click usage errors, also one line (exit 2).
"""

from __future__ import annotations

import importlib
import logging
import sys
from typing import Any

import click

from occlusion_cli import __version__
from occlusion_cli.errors import OccludeError

# name -> "module:attribute". Each subcommand lives in its own module under occlusion_cli.cli.
SUBCOMMANDS: dict[str, str] = {
    "classify": "occlusion_cli.cli.classify:classify",
    "describe": "occlusion_cli.cli.describe:describe",
    "evaluate": "occlusion_cli.cli.evaluate:evaluate",
    "train": "occlusion_cli.cli.train:train",
    "batch": "occlusion_cli.cli.batch:batch",
    "demo": "occlusion_cli.cli.demo:demo",
    "info": "occlusion_cli.cli.info:info",
    "ingest": "occlusion_cli.cli.ingest:ingest",
    "segment": "occlusion_cli.cli.segment:segment",
    "simulate": "occlusion_cli.cli.simulate:simulate",
    "study": "occlusion_cli.cli.study:study",
    "replay-trajectory": "occlusion_cli.cli.replay:replay_trajectory",
}


class UsageLineError(click.ClickException):
    """A usage error (a bad flag, a path that does not exist) as one ``Error:`` line, exit 2."""

    exit_code = 2


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use, and whose library errors are
    reported as one line instead of a traceback."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(SUBCOMMANDS) | set(super().list_commands(ctx)))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = SUBCOMMANDS.get(cmd_name)
        if target is None:
            return super().get_command(ctx, cmd_name)
        module_name, attr = target.split(":")
        return getattr(importlib.import_module(module_name), attr)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.exceptions.NoArgsIsHelpError:
            raise  # a subcommand run bare: its help, as click shows it
        except click.UsageError as exc:
            # click would print the usage line and a hint before the error: one line instead,
            # which names the file or option, with where to look
            where = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
            raise UsageLineError(f"{exc.format_message()}{where}") from None
        except OccludeError as exc:
            raise click.ClickException(str(exc)) from exc
        except OSError as exc:
            # The last line of defence for a file the user named (the library turns the ones it
            # expects into InputError): one line naming the path, never a traceback.
            where = f"{exc.filename}: " if exc.filename else ""
            raise click.ClickException(f"{where}{exc.strerror or exc}") from exc
        except KeyboardInterrupt:
            # click would print "Aborted!" and exit 1; the shell convention for SIGINT is 130
            click.echo("occlude: interrupted", err=True)
            raise click.exceptions.Exit(130) from None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="occlude")
@click.option("-v", "--verbose", count=True, help="More log output on stderr (-vv for debug).")
@click.option("-q", "--quiet", count=True, help="Less log output on stderr (errors only).")
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="TOML file of defaults: one [table] per subcommand, keys named like its options "
    "(e.g. [segment] tolerance = 0.02). Flags given on the command line override it.",
)
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: int, config_path: str | None) -> None:
    """occlude: offline analysis of point clouds logged by mobile robots.

    Segment RGB-D frames, describe and classify objects with covariance descriptors, and
    replay the aiming-point motion law on recorded or simulated runs.
    """
    level = logging.WARNING - 10 * verbose + 10 * quiet
    logging.basicConfig(
        level=max(logging.DEBUG, min(logging.CRITICAL, level)),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if config_path is not None:
        from occlusion_cli.cli.config import load_default_map

        try:
            ctx.default_map = load_default_map(config_path, cli, ctx)
        except OccludeError as exc:
            raise click.ClickException(str(exc)) from exc


def main() -> None:
    """Console-script entry point."""
    from occlusion_cli.runtime import keep_freed_memory

    keep_freed_memory()  # frame after frame: reuse freed memory (occlusion_cli/runtime.py)
    cli(prog_name="occlude")
