"""Where a batch's recordings are processed: in-process, a local process pool, or Dask.

Every backend runs the same function, :func:`occlusion_cli.batch.tasks.run_recording`, on the
same :class:`~occlusion_cli.batch.tasks.RecordingJob`, with one BLAS/OpenMP thread per worker,
so the results do not depend on the backend. A backend calls ``on_result(result)`` in the
calling thread for each finished recording (the runner records it in the catalog there) and
``on_frames(slug, frames_done)`` for frame progress while recordings run.

- :class:`SerialBackend`: one recording after another in this process (library use, tests).
- :class:`LocalPoolBackend`: ``workers`` spawned processes. A worker sets
  ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` / ``MKL_NUM_THREADS`` to 1 before anything
  imports numpy or open3d, caps the loaded thread pools with threadpoolctl, and pins itself to
  one CPU (open3d ignores ``OMP_NUM_THREADS``; see :func:`pin_to_one_cpu`), reading its frames
  ahead on a thread pinned to the CPUs no worker holds, if any (:func:`spare_cpus`); it dies with
  the parent (Linux ``PR_SET_PDEATHSIG`` sends it SIGTERM, on which it removes its temporary
  output folder and exits), so killing the batch never leaves a worker writing behind the next
  run's back.
- :class:`DaskBackend`: a Dask distributed cluster, given by its scheduler address
  (``tcp://host:8786``) or a :class:`distributed.LocalCluster` started here. Workers must see
  the inputs and the output folder at the same paths (a shared file system).

This module imports nothing heavy at the top: a pool worker imports it (for its initializer)
before the thread limits are set.
"""

from __future__ import annotations

import collections
import logging
import os
import queue
import signal
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from occlusion_cli.errors import BatchError

if TYPE_CHECKING:
    from occlusion_cli.batch.tasks import RecordingJob, RecordingResult

log = logging.getLogger(__name__)

OnResult = Callable[["RecordingResult"], None]
OnFrames = Callable[[str, int], None]

THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
_PROGRESS_TOPIC = "occlude-batch-frames"
_MAX_ATTEMPTS = 2  # a recording whose worker process died is tried once more, then failed


def limit_threads() -> None:
    """One thread for BLAS and OpenMP in this process: environment variables (for libraries not
    loaded yet) and threadpoolctl (for those already loaded)."""
    for name in THREAD_ENV_VARS:
        os.environ[name] = "1"
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        return
    import numpy  # noqa: F401  (load numpy's BLAS so that the limit reaches it)

    threadpool_limits(limits=1)


def _worker_cpu(allowed: list[int], index: int) -> int:
    """The CPU of pool worker ``index`` among the sorted ``allowed`` ones (round robin)."""
    return allowed[index % len(allowed)]


def pin_to_one_cpu(index: int) -> int | None:
    """Restrict this process to one of the CPUs it may run on (number ``index`` modulo their
    count) and return it; None where the platform has no CPU affinity.

    Why: open3d sizes its OpenMP teams by the CPUs it may use (``omp_get_num_procs``), not by
    ``OMP_NUM_THREADS``, so only the affinity mask keeps a worker's open3d on one thread.
    Call it before open3d is imported.
    """
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    cpu = _worker_cpu(allowed, index)
    if len(allowed) > 1:
        os.sched_setaffinity(0, {cpu})
    return cpu


def thread_report() -> dict[str, Any]:
    """This process's thread settings: the environment variables, threadpoolctl's view, the
    CPUs it may use and those its frames are read ahead on."""
    from threadpoolctl import threadpool_info

    from occlusion_cli.batch import tasks

    return {
        "env": {name: os.environ.get(name) for name in THREAD_ENV_VARS},
        "pools": [{"api": p.get("user_api"), "num_threads": p.get("num_threads")} for p in threadpool_info()],
        "cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "reader_cpus": tasks.reader_cpus(),
    }


def _die_with_parent(parent_pid: int) -> None:
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not fatal, only less tidy
        return
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _exit_on_signal(signum: int, frame: Any) -> None:
    # Not SystemExit: ProcessPoolExecutor's worker loop catches BaseException from a job and
    # goes back to waiting for the next one, which never comes once the parent is dead (the
    # worker holds both ends of its queue's pipe, so it never sees EOF). Remove the running
    # job's temporary folder ourselves and leave at once.
    from occlusion_cli.batch import tasks

    tasks.remove_work_dir()
    os._exit(128 + signum)


def spare_cpus(workers: int) -> list[int] | None:
    """The CPUs this process may use that none of a pool's ``workers`` is pinned to (worker k
    takes the CPU :func:`pin_to_one_cpu` gives it); None where the platform has no CPU affinity."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    taken = {_worker_cpu(allowed, k) for k in range(workers)}
    return [cpu for cpu in allowed if cpu not in taken]


def _init_pool_worker(progress_queue: Any, parent_pid: int, counter: Any, workers: int = 1) -> None:
    """Initializer of a local pool worker (runs before any job is unpickled)."""
    for name in THREAD_ENV_VARS:
        os.environ[name] = "1"
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    spare = spare_cpus(workers)  # before this worker's pinning narrows what it sees
    pin_to_one_cpu(index)  # worker k on CPU k: one thread for open3d too (see pin_to_one_cpu)
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGTERM, _exit_on_signal)
    # The parent handles Ctrl-C for the whole batch; a worker stops when the parent says so.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    limit_threads()
    from occlusion_cli.runtime import keep_freed_memory

    keep_freed_memory()  # spawned: the parent's setting is not inherited
    from occlusion_cli.batch import tasks

    def report(slug: str, frames: int) -> None:
        progress_queue.put_nowait((slug, frames))

    tasks.set_frame_reporter(report)
    # the worker reads its frames ahead on the CPUs no worker holds (none: it reads in turn)
    tasks.set_reader_cpus(spare)


def _worker_died_result(job: RecordingJob, exc: BaseException) -> RecordingResult:
    from occlusion_cli.batch.tasks import RecordingResult

    return RecordingResult(
        input_path=job.recording.path,
        slug=job.slug,
        status="failed",
        error_type="WorkerDied",
        error=f"{job.recording.path}: the worker process died while processing this recording "
        f"(or one running beside it): {type(exc).__name__}: {exc}",
    )


class SerialBackend:
    """Run recordings one after another in this process (threads limited to one)."""

    name = "serial"
    workers = 1

    def run(self, jobs: Sequence[RecordingJob], on_result: OnResult, on_frames: OnFrames) -> None:
        from occlusion_cli.batch import tasks

        limit_threads()
        previous = tasks._frame_reporter
        tasks.set_frame_reporter(on_frames)
        try:
            for job in jobs:
                on_result(tasks.run_recording(job))
        finally:
            tasks.set_frame_reporter(previous)


def pool_executor(workers: int, progress_queue: Any = None):
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes with the batch's initializer
    (one thread each, each on its own CPU, dies with this process).
    Returns (executor, progress_queue)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # spawn, not fork: a worker starts clean and sets its thread limits before importing numpy.
    context = multiprocessing.get_context("spawn")
    if progress_queue is None:
        progress_queue = context.Queue()
    counter = context.Value("i", 0)
    executor = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_init_pool_worker,
        initargs=(progress_queue, os.getpid(), counter, workers),
    )
    return executor, progress_queue


def _stop_executor(executor: Any) -> None:
    # Terminate the workers now instead of waiting for running recordings (their temporary
    # folders are removed by their SIGTERM handler). ProcessPoolExecutor has no public way to
    # do this; `_processes` is the documented-by-use attribute everyone relies on.
    processes = list(getattr(executor, "_processes", {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)


class LocalPoolBackend:
    """Run recordings on ``workers`` local processes (see the module doc)."""

    name = "local"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise BatchError(f"workers must be at least 1, not {workers}")
        self.workers = workers

    def run(self, jobs: Sequence[RecordingJob], on_result: OnResult, on_frames: OnFrames) -> None:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        from occlusion_cli.batch.tasks import run_recording

        if not jobs:
            return
        workers = min(self.workers, len(jobs))
        pending = collections.deque((job, 1) for job in jobs)
        executor, progress = pool_executor(workers)
        inflight: dict[Any, tuple[RecordingJob, int]] = {}
        finished = False
        try:
            while pending or inflight:
                # Only `workers` jobs in flight: when a worker dies, we know which jobs to retry.
                while pending and len(inflight) < workers:
                    job, attempt = pending.popleft()
                    inflight[executor.submit(run_recording, job)] = (job, attempt)
                done, _ = wait(list(inflight), timeout=0.2, return_when=FIRST_COMPLETED)
                self._drain(progress, on_frames)
                broken = False
                for future in done:
                    job, attempt = inflight.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool as exc:
                        broken = True
                        if attempt < _MAX_ATTEMPTS:
                            log.warning("%s: a worker process died; trying the recording again", job.recording.path)
                            pending.appendleft((job, attempt + 1))
                            continue
                        result = _worker_died_result(job, exc)
                    on_result(result)
                if broken:
                    for future in list(inflight):  # all fail the same way; requeue them
                        job, attempt = inflight.pop(future)
                        pending.appendleft((job, attempt))
                    _stop_executor(executor)
                    executor, progress = pool_executor(workers, progress)
            finished = True
        finally:
            if finished:
                executor.shutdown(wait=True)
            else:
                _stop_executor(executor)
            self._drain(progress, on_frames)

    @staticmethod
    def _drain(progress: Any, on_frames: OnFrames) -> None:
        while True:
            try:
                slug, frames = progress.get_nowait()
            except (queue.Empty, OSError, EOFError, ValueError):
                return
            on_frames(slug, frames)


_pinned = False


def _dask_run_recording(job: RecordingJob, submitter_pid: int) -> RecordingResult:
    """The Dask task: thread limits, frame progress as worker events, then the job."""
    global _pinned
    from occlusion_cli.batch import tasks

    try:
        from distributed import get_worker

        worker = get_worker()
        # A worker process of its own with one thread: pin it to one CPU like a pool worker
        # (LocalCluster / `dask worker --nworkers N` name them 0..N-1). A worker running as a
        # thread of the submitting process is left alone: that process is not ours to pin.
        if not _pinned and os.getpid() != submitter_pid and getattr(worker.state, "nthreads", 1) == 1:
            name = worker.name
            index = int(name) if isinstance(name, int) or str(name).isdigit() else os.getpid()
            pin_to_one_cpu(index)
            _pinned = True
            from occlusion_cli.runtime import keep_freed_memory

            keep_freed_memory()  # the worker is ours, as a pool worker is (occlusion_cli/runtime.py)
        limit_threads()

        def report(slug: str, frames: int) -> None:
            worker.log_event(_PROGRESS_TOPIC, {"slug": slug, "frames": frames})

        tasks.set_frame_reporter(report)
    except (ImportError, ValueError):  # not on a Dask worker (called directly)
        limit_threads()
    try:
        return tasks.run_recording(job)
    finally:
        tasks.set_frame_reporter(None)


class DaskBackend:
    """Run recordings on a Dask distributed cluster.

    - ``scheduler``: address of a running scheduler (``tcp://host:8786``); or None to start a
      :class:`distributed.LocalCluster` of ``workers`` worker processes, one thread each
      (``processes=False`` runs them as threads of this process instead).
    - ``connect_timeout_s``: how long to wait for the scheduler before giving up.
    """

    name = "dask"

    def __init__(
        self,
        scheduler: str | None = None,
        workers: int = 2,
        processes: bool = True,
        connect_timeout_s: float = 20.0,
    ) -> None:
        if scheduler is None and workers < 1:
            raise BatchError(f"workers must be at least 1, not {workers}")
        self.scheduler = scheduler
        self.workers = workers
        self.processes = processes
        self.connect_timeout_s = connect_timeout_s

    def _client(self):
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise BatchError(
                "running on Dask needs the 'distributed' package: pip install 'occlusion-cli[dask]'"
            ) from exc
        if self.scheduler is not None:
            try:
                return Client(self.scheduler, timeout=f"{self.connect_timeout_s}s"), None
            except (OSError, TimeoutError) as exc:
                raise BatchError(f"cannot reach the Dask scheduler at {self.scheduler}: {exc}") from exc
        cluster = LocalCluster(
            n_workers=self.workers,
            threads_per_worker=1,
            processes=self.processes,
            dashboard_address=None,
        )
        return Client(cluster), cluster

    def run(self, jobs: Sequence[RecordingJob], on_result: OnResult, on_frames: OnFrames) -> None:
        if not jobs:
            return
        from distributed import wait

        events: queue.SimpleQueue = queue.SimpleQueue()
        client, cluster = self._client()
        try:
            try:
                client.subscribe_topic(_PROGRESS_TOPIC, lambda event: events.put(event[1]))
            except Exception:  # progress is a nicety; a scheduler without it still runs the jobs
                log.debug("frame progress from Dask workers is not available", exc_info=True)
            futures = {}
            for job in jobs:
                key = f"occlude-recording-{job.slug}-{job.run_id}"
                futures[client.submit(_dask_run_recording, job, os.getpid(), key=key, pure=False, retries=0)] = job
            remaining = set(futures)
            while remaining:
                try:
                    done, _ = wait(list(remaining), timeout=0.25, return_when="FIRST_COMPLETED")
                except TimeoutError:  # nothing finished yet: show frame progress, keep waiting
                    done = set()
                self._drain(events, on_frames)
                for future in done:
                    remaining.discard(future)
                    job = futures[future]
                    try:
                        result = future.result()
                    except Exception as exc:  # KilledWorker, a lost connection: this one failed
                        result = _worker_died_result(job, exc)
                    on_result(result)
            self._drain(events, on_frames)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()

    @staticmethod
    def _drain(events: queue.SimpleQueue, on_frames: OnFrames) -> None:
        while True:
            try:
                message = events.get_nowait()
            except queue.Empty:
                return
            if isinstance(message, dict) and "slug" in message:
                on_frames(str(message["slug"]), int(message["frames"]))
