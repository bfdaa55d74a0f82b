"""Backends: one thread per pool worker, and the same tables whichever backend runs the batch."""

from __future__ import annotations

import os

import pyarrow.parquet as pq
import pytest

from occlusion_cli.batch import backends
from occlusion_cli.batch.catalog import VOLATILE_COLUMNS
from occlusion_cli.batch.runner import BatchConfig, run_batch
from occlusion_cli.batch.synthetic import synthetic_segment_params
from occlusion_cli.errors import BatchError


def test_pool_workers_run_with_one_blas_and_openmp_thread():
    executor, _ = backends.pool_executor(1)
    try:
        report = executor.submit(backends.thread_report).result(timeout=120)
    finally:
        executor.shutdown()
    assert all(report["env"][name] == "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"))
    assert report["pools"], "numpy's BLAS should be loaded and visible to threadpoolctl"
    assert all(p["num_threads"] == 1 for p in report["pools"]), report["pools"]
    # open3d ignores OMP_NUM_THREADS and sizes its teams by the CPUs it may use: one.
    assert report["cpus"] == sorted(os.sched_getaffinity(0))[:1]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_a_pool_worker_reads_ahead_on_the_cpus_no_worker_holds():
    allowed = sorted(os.sched_getaffinity(0))
    assert backends.spare_cpus(1) == allowed[1:]
    assert backends.spare_cpus(len(allowed)) == []
    executor, _ = backends.pool_executor(1)
    try:
        report = executor.submit(backends.thread_report).result(timeout=120)
    finally:
        executor.shutdown()
    assert report["cpus"] == allowed[:1] and report["reader_cpus"] == allowed[1:]


def test_bad_worker_counts_are_refused():
    with pytest.raises(BatchError):
        backends.LocalPoolBackend(0)
    with pytest.raises(BatchError):
        backends.DaskBackend(workers=0)


def _tables(out):
    """Every output table of a batch, keyed by relative path; the catalog without the columns
    that say when and where (they differ between any two runs)."""
    tables = {}
    for path in sorted(out.rglob("*.parquet")):
        table = pq.read_table(path)
        if path.name == "catalog.parquet":
            table = table.drop_columns(list(VOLATILE_COLUMNS))
        tables[os.fspath(path.relative_to(out))] = table
    return tables


def test_local_pool_dask_and_serial_give_identical_tables(tmp_path, make_recordings, synthetic_model):
    folders, _ = make_recordings(3, frames=2, seed=1)
    config = BatchConfig(model_path=os.fspath(synthetic_model), segment=synthetic_segment_params())
    runs = {
        "local": backends.LocalPoolBackend(2),
        "dask": backends.DaskBackend(workers=2, processes=False),
        "serial": backends.SerialBackend(),
    }
    results = {}
    for name, backend in runs.items():
        summary = run_batch(folders, tmp_path / name, config, backend)
        assert summary.ok and summary.processed == 3, summary.failures
        results[name] = _tables(tmp_path / name)
    reference = results["local"]
    assert len(reference) == 1 + 3 * 3  # catalog + frames/segments/objects per recording
    assert sum(t.num_rows for k, t in reference.items() if k.endswith("segments.parquet")) == 3 * 2 * 3
    for name in ("dask", "serial"):
        assert results[name].keys() == reference.keys()
        for key, table in reference.items():
            assert results[name][key].equals(table), f"{name}: {key} differs from the local pool's"


def test_scheduler_address_runs_the_batch_on_that_cluster(tmp_path, make_recordings, model_file_any):
    from distributed import LocalCluster

    from occlusion_cli.batch.tasks import FRAME_SUMMARY_PROCESSOR

    folders, _ = make_recordings(2, frames=1)
    config = BatchConfig(model_path=os.fspath(model_file_any), processor=FRAME_SUMMARY_PROCESSOR)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        summary = run_batch(folders, tmp_path / "out", config, backends.DaskBackend(scheduler=cluster.scheduler_address))
    assert (summary.backend, summary.processed, summary.frames) == ("dask", 2, 2)


def test_unreachable_scheduler_is_a_batch_error(tmp_path, make_recordings, model_file_any):
    from occlusion_cli.batch.tasks import FRAME_SUMMARY_PROCESSOR

    folders, _ = make_recordings(1, frames=1)
    config = BatchConfig(model_path=os.fspath(model_file_any), processor=FRAME_SUMMARY_PROCESSOR)
    backend = backends.DaskBackend(scheduler="tcp://127.0.0.1:9", connect_timeout_s=1)
    with pytest.raises(BatchError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_batch(folders, tmp_path / "out", config, backend)


@pytest.fixture
def model_file_any(tmp_path):
    path = tmp_path / "any-model.bin"  # frame_summary ignores the model; only its hash counts
    path.write_bytes(b"model")
    return path
