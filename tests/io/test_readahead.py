"""Reading ahead on a second thread: the source's items and errors, in order, read on another
thread, bounded, and stopped (the source closed) when the consumer stops."""

from __future__ import annotations

import os
import threading
import time

import pytest

from occlusion_cli.io import readahead
from occlusion_cli.io.readahead import ReadAhead, default_depth

WAIT_S = 10.0  # a bound for the events below, never reached when the code is right


def test_items_come_out_in_the_sources_order():
    items = [object() for _ in range(500)]
    with ReadAhead(iter(items), depth=3) as ahead:
        assert list(ahead) == items
        assert list(ahead) == []  # exhausted stays exhausted


def test_a_source_error_is_raised_after_the_items_before_it():
    class Corrupt(ValueError):
        pass

    def source():
        yield 0
        yield 1
        raise Corrupt("frame 2 is corrupt")

    got = []
    with ReadAhead(source(), depth=2) as ahead:
        with pytest.raises(Corrupt, match="frame 2 is corrupt") as caught:
            for item in ahead:
                got.append(item)
    assert got == [0, 1]
    # the traceback still shows where the source raised
    assert any(frame.name == "source" for frame in caught.traceback)


def test_the_source_is_read_on_another_thread_while_the_consumer_holds_an_item():
    read_second = threading.Event()
    threads = []

    def source():
        threads.append(threading.get_ident())
        yield "first"
        threads.append(threading.get_ident())
        read_second.set()
        yield "second"

    with ReadAhead(source(), depth=1) as ahead:
        assert next(ahead) == "first"
        # the consumer has not asked for the second item, yet it is being read
        assert read_second.wait(WAIT_S)
        assert next(ahead) == "second"
    assert threads and all(t != threading.get_ident() for t in threads)


def test_reading_runs_at_most_depth_items_ahead():
    produced = []

    def counting():
        while True:
            produced.append(len(produced))
            yield produced[-1]

    with ReadAhead(counting(), depth=2) as ahead:
        assert next(ahead) == 0
        # one taken, two queued, one read and waiting for room: then the reader waits
        deadline = time.monotonic() + WAIT_S
        while len(produced) < 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # room for a reader that would not stop to run on
        assert len(produced) == 4
        assert [next(ahead) for _ in range(3)] == [1, 2, 3]


def test_closing_early_stops_the_reader_and_closes_the_source():
    closed = threading.Event()
    produced = []

    def endless():
        try:
            while True:
                produced.append(len(produced))
                yield produced[-1]
        finally:
            closed.set()

    ahead = ReadAhead(endless(), depth=2)
    assert [next(ahead) for _ in range(3)] == [0, 1, 2]
    ahead.close()
    assert closed.is_set()
    assert not ahead._thread.is_alive()
    assert len(produced) <= 3 + 2 + 1
    with pytest.raises(StopIteration):
        next(ahead)


def test_a_source_that_cannot_be_iterated_fails_the_consumer_not_the_thread():
    with ReadAhead(42, depth=1) as ahead:  # type: ignore[arg-type]
        with pytest.raises(TypeError, match="not iterable"):
            next(ahead)


def test_depth_must_be_positive():
    with pytest.raises(ValueError, match="depth"):
        ReadAhead(iter([]), depth=0)


def test_default_depth_reads_ahead_only_with_a_second_cpu(monkeypatch):
    monkeypatch.setattr(readahead.os, "sched_getaffinity", lambda pid: {3}, raising=False)
    assert default_depth() == 0
    monkeypatch.setattr(readahead.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert default_depth() == readahead.DEFAULT_DEPTH >= 1


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs CPU affinity and two CPUs")
def test_the_reader_thread_alone_is_pinned_to_its_cpus():
    mine = os.sched_getaffinity(0)
    cpu = max(mine)

    def source():
        yield os.sched_getaffinity(0)

    with ReadAhead(source(), depth=1, cpus={cpu}) as ahead:
        assert list(ahead) == [{cpu}]
    assert os.sched_getaffinity(0) == mine
    assert default_depth(reader_cpus=()) == 0 and default_depth(reader_cpus=(cpu,)) == readahead.DEFAULT_DEPTH
