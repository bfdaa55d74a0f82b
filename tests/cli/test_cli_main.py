"""The command group: version, fast --help without heavy imports, TOML config checking."""

from __future__ import annotations

import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

from occlusion_cli import __version__
from occlusion_cli.cli.config import load_default_map
from occlusion_cli.cli.main import SUBCOMMANDS, cli
from occlusion_cli.errors import ConfigError


def test_version():
    result = CliRunner().invoke(cli, ["--version"])
    assert result.exit_code == 0
    assert __version__ in result.output


def test_help_lists_every_registered_subcommand_without_heavy_imports():
    code = (
        "import sys\n"
        "from occlusion_cli.cli.main import cli\n"
        "try:\n"
        "    cli(['--help'], prog_name='occlude')\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = [m for m in ('open3d', 'sklearn', 'matplotlib') if m in sys.modules]\n"
        "print('HEAVY=' + ','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "HEAVY=\n" in out.stdout, out.stdout
    for name in SUBCOMMANDS:
        assert name in out.stdout


def _toy_group() -> click.Group:
    @click.group()
    def group() -> None:
        pass

    @group.command()
    @click.option("--tolerance", type=float, default=0.02)
    @click.option("--min-size", type=int, default=10)
    def seg(tolerance: float, min_size: int) -> None:
        click.echo(f"{tolerance} {min_size}")

    return group


def test_config_maps_tables_to_subcommand_defaults(tmp_path):
    group = _toy_group()
    path = tmp_path / "c.toml"
    path.write_text("[seg]\ntolerance = 0.05\nmin-size = 3\n")
    ctx = click.Context(group)
    assert load_default_map(str(path), group, ctx) == {"seg": {"tolerance": 0.05, "min_size": 3}}


@pytest.mark.parametrize(
    "text, message",
    [
        ("[nope]\nx = 1\n", "unknown table"),
        ("[seg]\ntolerence = 1\n", "no option 'tolerence'"),
        ("[seg\n", "not valid TOML"),
        ("seg = 3\n", "must be a table"),
    ],
)
def test_config_errors_name_the_file_and_the_problem(tmp_path, text, message):
    group = _toy_group()
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_default_map(str(path), group, click.Context(group))
    assert str(path) in str(info.value)


def test_ctrl_c_exits_130_with_one_line(monkeypatch):
    import occlusion_cli.cli.info as info_module

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(info_module, "describe", interrupted)
    result = CliRunner().invoke(cli, ["info", __file__])
    assert result.exit_code == 130
    assert "interrupted" in result.output


def test_config_keys_are_the_option_names_of_help_and_values_are_checked_on_load(tmp_path):
    @click.group()
    def group() -> None:
        pass

    @group.command()
    @click.argument("files", nargs=-1)
    @click.option("--out", "out_dir")
    @click.option("--C", "c_grid")
    @click.option("--plane/--no-plane", "remove_plane", default=True)
    @click.option("--tolerance", type=click.FloatRange(min=0, min_open=True), default=0.02)
    def seg(files, out_dir, c_grid, remove_plane, tolerance) -> None:
        pass

    ctx = click.Context(group)
    path = tmp_path / "c.toml"
    path.write_text('[seg]\nout = "o"\nC = "1,10"\nplane = false\n')
    assert load_default_map(str(path), group, ctx) == {
        "seg": {"out_dir": "o", "c_grid": "1,10", "remove_plane": False}}
    path.write_text('[seg]\nout = "o"\nout_dir = "p"\n')
    with pytest.raises(ConfigError, match="twice"):
        load_default_map(str(path), group, ctx)
    path.write_text('[seg]\nfiles = ["a.pcd"]\n')  # positional arguments stay on the command line
    with pytest.raises(ConfigError, match="no option 'files'"):
        load_default_map(str(path), group, ctx)
    path.write_text("[seg]\ntolerance = -1.0\n")
    with pytest.raises(ConfigError, match=r"c\.toml: \[seg\] tolerance = -1\.0: .*0"):
        load_default_map(str(path), group, ctx)
