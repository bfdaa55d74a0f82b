"""Shared test fixtures.

Real third-party recordings live in ``../shared/data`` beside the project root (or where
``OCCLUDE_SHARED_DATA`` points). They are never copied into the repository. Under ``CI=true`` a
missing file fails the test; elsewhere (a user's clone without ../shared) the test skips with
the reason.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def shared_root() -> Path:
    """Where the shared real data lives."""
    env = os.environ.get("OCCLUDE_SHARED_DATA")
    return Path(env) if env else PROJECT_ROOT.parent / "shared" / "data"


def reference_root() -> Path:
    """Where peer programs' reference outputs live (``../shared/reference``)."""
    return shared_root().parent / "reference"


def _require(path: Path) -> Path:
    if not path.exists():
        message = f"shared test data not found: {path}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message + " (CI=true: missing shared data is a failure)")
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def shared_data():
    """``shared_data("pcl/office1.pcd")`` -> Path, failing under CI / skipping elsewhere."""
    return lambda rel: _require(shared_root() / rel)


@pytest.fixture(scope="session")
def shared_reference():
    """``shared_reference("core_milk/milk_default_c0.cov17")`` -> Path, like ``shared_data``."""
    return lambda rel: _require(reference_root() / rel)


@pytest.fixture(scope="session")
def rosbag2_mcap(tmp_path_factory) -> Path:
    """The real rosbag2 recording (``mcap/rosbag2_*.tar.xz``) unpacked once per session into a
    temporary folder: the path of its 164 MB ``.mcap``."""
    import tarfile

    archive = _require(shared_root() / "mcap" / "rosbag2_2023_08_05-16_08_51.tar.xz")
    folder = tmp_path_factory.mktemp("rosbag2")
    with tarfile.open(archive) as tar:
        tar.extractall(folder, filter="data")
    return next(folder.rglob("*.mcap"))


@pytest.fixture(autouse=True)
def _descriptor_cache_in_tmp(tmp_path_factory, monkeypatch):
    """Commands cache described dataset files under $OCCLUDE_CACHE_DIR: one fresh folder per
    test, so no test writes to the home folder or sees another test's entries."""
    monkeypatch.setenv("OCCLUDE_CACHE_DIR", str(tmp_path_factory.mktemp("occlude-cache")))


@pytest.fixture(params=["compiled", "fallback"])
def kernel_path(request, monkeypatch):
    """Run a test twice: with occlude's compiled kernels, and as an install without them runs
    (``_kernels.available()`` False: the numpy or k-d tree fallback). Both must give the same
    answers; the compiled case skips where the kernels are not built."""
    from occlusion_cli import _kernels

    if request.param == "fallback":
        monkeypatch.setattr(_kernels, "available", lambda: False)
    elif not _kernels.available():
        pytest.skip("compiled kernels not built")
    return request.param


@pytest.fixture(params=[True, False], ids=["vectors", "scalar"])
def moment_vectors(request):
    """Run a test with both copies of the compiled moment sums (the descriptors' and the plane
    inliers'): AVX2 vectors (the default where the CPU has them) and the scalar loops. Each
    must give the same sums bit for bit."""
    from occlusion_cli import _kernels

    if not _kernels.available():
        pytest.skip("compiled kernels not built")
    was = _kernels.set_moment_vectors(request.param)
    yield request.param
    _kernels.set_moment_vectors(was)
