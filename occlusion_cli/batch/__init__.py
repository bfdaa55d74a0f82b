"""Batch jobs over recorded runs: many recordings in, one catalog and per-recording tables out.

- :mod:`occlusion_cli.batch.catalog` finds the recordings, hashes their content and keeps the
  catalog table (``catalog.parquet``) that says what is done, with which configuration.
- :mod:`occlusion_cli.batch.tasks` is the per-recording job (read frames, process, write the
  recording's Parquet tables atomically); the processing itself is a pluggable function.
- :mod:`occlusion_cli.batch.backends` runs jobs in-process, on a local process pool, or on a
  Dask distributed cluster, with the same results.
- :mod:`occlusion_cli.batch.runner` ties them together: plan, skip what is done, run the rest,
  record each finished recording in the catalog.
"""

from __future__ import annotations
