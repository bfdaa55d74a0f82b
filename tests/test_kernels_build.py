"""A compiled extension older than the code that calls it (the source pulled, the extension not
rebuilt) is reported as such, not as a ctypes AttributeError with a traceback."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from occlusion_cli import _kernels
from occlusion_cli.cloud import PointCloud
from occlusion_cli.io.pcd import write_pcd

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="compiled kernels not built")


@pytest.fixture
def stale_build(monkeypatch):
    """The loaded extension lacks a kernel the code names (as after `git pull` without a rebuild)."""
    monkeypatch.setitem(_kernels._SIGNATURES, "occ_kernel_this_build_lacks", (None, []))
    _kernels._library.cache_clear()
    yield
    monkeypatch.undo()
    _kernels._library.cache_clear()
    assert _kernels.available()


def test_a_stale_build_is_unavailable_with_the_way_out(stale_build):
    assert not _kernels.available()
    with pytest.raises(_kernels.KernelsUnavailableError, match="occ_kernel_this_build_lacks.*pip install -e"):
        _kernels._library()


def test_a_stale_build_is_one_error_line_in_the_cli(stale_build, tmp_path):
    from occlusion_cli.cli.main import cli

    frame = tmp_path / "frame.pcd"  # organized float32 frame: segmentation uses the kernels
    z = np.full((48, 64), 1.0, dtype=np.float32)
    v, u = np.mgrid[0:48, 0:64].astype(np.float32)
    pts = np.stack([(u - 32) / 60 * z, (v - 24) / 60 * z, z], axis=-1).reshape(-1, 3)
    write_pcd(frame, PointCloud(pts, shape=(48, 64)))
    result = CliRunner().invoke(cli, ["segment", str(frame), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error:") and "rebuild" in lines[0], result.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
